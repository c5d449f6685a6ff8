"""The dobsym command: demo (the main job of issue 2) and argument handling."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from dobsym import cli


def test_demo_prints_gains_beside_thesis(capsys):
    assert cli.main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "MAGLEV DOBC (thesis Sec. 3.5.2)" in out
    for label in ("Kx", "K_w,0", "K_w,1", "K_w,2", "K~_w (3.24)"):
        assert label in out
    # our value and the thesis' printed value stand on the same line
    kx_line = next(line for line in out.splitlines() if line.startswith("Kx"))
    assert "-60.58" in kx_line and "591.177" in kx_line and "591.18" in kx_line
    assert "40061" in kx_line
    kw0_line = next(line for line in out.splitlines() if line.startswith("K_w,0"))
    assert "-529.127" in kw0_line and "-529.13" in kw0_line


def test_console_script_installed():
    exe = shutil.which("dobsym")
    if exe is None:  # running from a source tree without the entry point on PATH
        exe_cmd = [sys.executable, "-m", "dobsym.cli"]
    else:
        exe_cmd = [exe]
    res = subprocess.run([*exe_cmd, "demo"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "K_w,2" in res.stdout


def test_unknown_command_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["frobnicate"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_reproduce_gains_writes_files(tmp_path, capsys):
    assert cli.main(["reproduce", "gains", "--out", str(tmp_path)]) == 0
    import json

    data = json.loads((tmp_path / "gains" / "gains.json").read_text())
    assert abs(data["glucose"]["Kw"][0][0][0] - 1945.3) < 0.05  # thesis Sec. 3.6.1
    assert abs(data["maglev"]["Kx"][0][2] - 40061) < 0.5  # thesis Sec. 3.5.2
    assert "Glucose DOBC" in capsys.readouterr().out
    md = (tmp_path / "gains" / "gains.md").read_text()
    assert "```" not in md  # Markdown tables, not a fenced text block
    tables = [t for t in md.split("\n\n") if t.startswith("| ")]
    assert len(tables) == 2
    for t in tables:
        rows = [[c.strip() for c in r.strip().strip("|").split("|")] for r in t.splitlines()]
        assert rows[0] == ["gain", "dobsym", "thesis"] and rows[1] == ["---"] * 3
        assert all(len(r) == 3 for r in rows)
    assert "| K_w,0..2 | [1945.3, " in md  # thesis Sec. 3.6.1, ours to its digits


def test_reproduce_servo_writes_the_table_json_and_figures(tmp_path, capsys):
    import json

    assert cli.REPRODUCERS["servo"] == "dobsym.examples.servo_study:reproduce"
    assert cli.main(["reproduce", "servo", "--out", str(tmp_path)]) == 0
    out = tmp_path / "servo"
    for name in ("servo.md", "servo.json", "servo_signals.png", "servo_load.png"):
        assert (out / name).stat().st_size > 0, name
    data = json.loads((out / "servo.json").read_text())
    assert set(data["metrics"]) == {"step", "trapezoid"}
    assert set(data["metrics"]["step"]) == {"dobc_r0", "dobc_r1", "pid", "adrc"}
    assert data["metrics"]["step"]["dobc_r0"]["settle_load"] is None  # not settled: null
    assert "| step | DOBC r = 1 |" in capsys.readouterr().out


def test_version_prints_the_version(capsys):
    import dobsym

    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"dobsym {dobsym.__version__}"
    res = subprocess.run([sys.executable, "-m", "dobsym.cli", "--version"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == f"dobsym {dobsym.__version__}"
