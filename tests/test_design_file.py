"""Tests of ``dobsym design MODEL.toml`` (dobsym.design_file) on the example files in codegen/."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from dobsym.cli import main
from dobsym.design_file import ModelFileError, load_design_file, parse_design

CODEGEN = Path(__file__).resolve().parents[1] / "codegen"
HAVE_CC = shutil.which("gcc") is not None and shutil.which("make") is not None

# thesis Sec. 3.5.2 (rounded in the text)
MAGLEV_KX = [-60.58, 591.18, 40061]
MAGLEV_KW = [[-0.098, 30.63, -529.13], [0.17, -0.4, -137.5], [0.007, -0.105, -4.08]]
# thesis Sec. 3.6.1
GLUCOSE_KX = [-23.255, -22.434, -31920, 3.0263]
GLUCOSE_KW = [1945.3, 3.495e5, 4.438e7]


def _close_to_printed(ours, printed):
    """Equal to the thesis' printed value within its last printed digit (or 2 % for the
    two-significant-digit entries such as 0.17 or 0.007)."""
    ours, printed = np.ravel(ours), np.ravel(printed)
    return np.all(np.abs(ours - printed) <= np.maximum(0.02 * np.abs(printed), 6e-3))


def _leftovers(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


def _run(args, capsys):
    rc = main(["design", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_maglev_file(tmp_path, capsys):
    out = tmp_path / "maglev-design"
    rc, stdout, err = _run([str(CODEGEN / "maglev.toml"), "--out", str(out)], capsys)
    assert rc == 0, err
    assert "maglev" in stdout
    d = json.loads((out / "design.json").read_text())
    assert _close_to_printed(d["dobc"]["Kx"], MAGLEV_KX)
    for ours, printed in zip(d["dobc"]["Kw"], MAGLEV_KW, strict=True):
        assert _close_to_printed(ours, printed)
    assert d["dobc"]["r"] == 2 and d["sampling"]["Ts"] == 1e-3
    assert d["observer"]["L"][9] == [1.739e05, -13.21, 8.021]  # Sec. 3.5.3, copied through
    assert d["certificates"]["are_residual"] < 1e-9
    assert 0 < d["certificates"]["sampled_closed_loop_spectral_radius"] < 1
    for f in ("design.json", "report.md", "response.png", "poles.png", "model.toml",
              "c/maglev.h", "c/maglev.c", "c/maglev_casadi.c", "c/Makefile", "c/main.c",
              "c/README.md"):
        assert (out / f).is_file(), f
    report = (out / "report.md").read_text()
    assert "![pole map](poles.png)" in report and "| Kx |" in report
    assert _leftovers(tmp_path) == []


@pytest.mark.skipif(not HAVE_CC, reason="needs gcc and make")
def test_glucose_file_with_verification(tmp_path, capsys):
    out = tmp_path / "g"
    rc, stdout, err = _run([str(CODEGEN / "glucose.toml"), "--out", str(out), "--verify"],
                           capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    assert _close_to_printed(d["dobc"]["Kx"], GLUCOSE_KX)
    assert _close_to_printed([k[0][0] for k in d["dobc"]["Kw"]], GLUCOSE_KW)
    assert d["sampling"]["method"] == "foh" and d["sampling"]["Ts"] == 5.0
    assert d["saturation"]["u_min"] == [-27647.348951911223]
    v = d["verification"]
    assert v["passed"] and v["max_rel_diff"] <= 1e-12 and v["steps"] == 1000
    assert "-Werror" in v["cflags"]
    # the verification's build products do not stay in the shipped package
    assert sorted(p.name for p in (out / "c").iterdir()) == [
        "Makefile", "README.md", "glucose.c", "glucose.h", "glucose_casadi.c", "main.c"]
    assert "C verified over 1000 steps" in stdout


def test_no_file_designs_the_builtin_maglev(tmp_path, capsys):
    out = tmp_path / "default"
    rc, stdout, err = _run(["--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    assert d["name"] == "maglev" and "built-in" in d["source"]
    assert _close_to_printed(d["dobc"]["Kx"], MAGLEV_KX)
    assert not (out / "model.toml").exists()


def test_poles_file_places_the_requested_poles(tmp_path, capsys):
    out = tmp_path / "p"
    rc, _, err = _run([str(CODEGEN / "maglev_poles.toml"), "--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    got = np.sort_complex(np.round([z["re"] + 1j * z["im"] for z in d["observer"]["poles"]], 6))
    want = np.sort_complex(np.array([-18.0, -18.5, -19.0, -19.5, -20.0, -20.5, -21.0, -21.5,
                                     -20 + 3j, -20 - 3j, -22 + 2j, -22 - 2j]))
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert d["saturation"] == {"u_min": [-100.0], "u_max": [100.0]}


def test_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc, _, err = _run([str(CODEGEN / "maglev.toml"), "--out", str(out)], capsys)
    assert rc == 2 and "already exists" in err
    assert (out / "keep.txt").read_text() == "mine"
    rc, _, err = _run([str(CODEGEN / "maglev.toml"), "--out", str(out), "--force"], capsys)
    assert rc == 0, err
    assert not (out / "keep.txt").exists() and (out / "design.json").exists()
    assert _leftovers(tmp_path) == []


MAGLEV_TEXT = (CODEGEN / "maglev.toml").read_text()

BROKEN = {
    "missing key": (
        ("Bu = [[0.47619047619047616], [0.0], [0.0]]   # 1 / L_eff\n", ""),
        "model.Bu: missing required key"),
    "wrong shape": (
        ("Bw = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
         "Bw = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]"),
        r"model.Bw: must have 3 rows \(n = 3\); got shape \(2, 3\)"),
    "non-numeric entry": (
        ("[-1.962, 0.0, 1308.0]", '[-1.962, "x", 1308.0]'),
        r"model.A\[1\]\[1\]: expected a number, got 'x'"),
    "ragged rows": (
        ("[-1.962, 0.0, 1308.0]", "[-1.962, 1308.0]"),
        r"model.A: rows must all have the same length; got \[3, 2, 3\]"),
    "observer gain shape": (
        ("[14.13, 117, 1.735e05]]", "[14.13, 117, 1.735e05], [1, 2, 3]]"),
        r"observer.L: must have 12 rows \(l = n \+ \(r\+1\) q = 12\); got shape \(13, 3\)"),
    "unknown key": (
        ("\ngamma = 0.1\n", "\ngama = 0.1\n"),
        r"design.gama: unknown key \(known keys: R, gamma, r\); did you mean 'gamma'\?"),
    "negative Ts": (
        ("Ts = 0.001", "Ts = -1"), r"sampling.Ts: must be finite and > 0; got -1"),
    "bad method": (
        ('method = "zoh"', 'method = "tustin"'),
        r"sampling.method: must be one of 'zoh', 'foh'; got 'tustin'"),
    "string gamma": (
        ("\ngamma = 0.1\n", '\ngamma = "0.1"\n'),
        r"design.gamma: expected a number, got '0.1' \(str\)"),
    "invalid TOML": (("\ngamma = 0.1\n", "\ngamma = = 0.1\n"), r"\(file\): not valid TOML"),
    "delay": (("Cz = [[1.0,", "delay = 0.01\nCz = [[1.0,"), r"model.delay: a delayed model"),
    "unstable observer": (
        ("[75.98, -634.9, 9.207e-4]", "[-75.98e6, -634.9, 9.207e-4]"),
        r"the observer A_bar - L C_bar is not Hurwitz"),
    "bad name": (('name = "maglev"', 'name = "my-plant"'), r"name: name must be a C ident"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_file_exit_2_names_key_no_output(case, tmp_path, capsys):
    (old, new), message = BROKEN[case]
    assert old in MAGLEV_TEXT
    path = tmp_path / "broken.toml"
    path.write_text(MAGLEV_TEXT.replace(old, new, 1))
    out = tmp_path / "out"
    rc, stdout, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 2
    assert err.startswith("dobsym design: ")
    import re

    assert re.search(message, err), err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.toml"]


def test_missing_table_and_observer_choice():
    base = {"model": {"A": [[0.0]], "Bu": [[1.0]], "Bw": [[1.0]]}, "design": {"gamma": 1.0},
            "sampling": {"Ts": 0.1}}
    with pytest.raises(ModelFileError, match=r"^observer: missing required table \[observer\]"):
        parse_design(base)
    with pytest.raises(ModelFileError, match="give exactly one of L, poles, bandwidth"):
        parse_design({**base, "observer": {"L": [[1.0], [1.0]], "bandwidth": 3.0}})
    with pytest.raises(ModelFileError, match=r"observer.poles: needs l = n \+ \(r\+1\) q = 2"):
        parse_design({**base, "observer": {"poles": [-1.0]}})
    with pytest.raises(ModelFileError, match=r"observer.region.radius: unknown region"):
        parse_design({**base, "observer": {"region": {"radius": 1.0}}})
    with pytest.raises(ModelFileError, match=r"observer.region.disk: is \[center, radius\]"):
        parse_design({**base, "observer": {"region": {"disk": 1.0}}})
    with pytest.raises(ModelFileError, match=r"observer.delta: only applies with"):
        parse_design({**base, "observer": {"bandwidth": 3.0, "delta": 1.0}})
    with pytest.raises(ModelFileError, match=r"saturation.u_min: must have m = 1 entries"):
        parse_design({**base, "observer": {"bandwidth": 3.0},
                      "saturation": {"u_min": [1.0, 2.0]}})
    spec = parse_design({**base, "observer": {"bandwidth": 3.0}}, name="plant")
    assert spec.name == "plant" and spec.model.n == 1 and spec.r == 0
    err = pytest.raises(ModelFileError, parse_design, {**base, "observer": {"L": "x"}})
    assert err.value.key == "observer.L"


def test_load_errors(tmp_path):
    with pytest.raises(ModelFileError, match=r"\(file\): cannot read"):
        load_design_file(tmp_path / "nope.toml")
    spec = load_design_file(CODEGEN / "glucose.toml")
    assert spec.name == "glucose" and spec.method == "foh" and spec.u_min.tolist() == [
        -27647.348951911223]


def test_lmi_region_observer(tmp_path, capsys):
    # Lemma 3.4.1 on a scalar integrator plant (n = 1, r = 1): eigenvalues in the disk
    path = tmp_path / "lmi.toml"
    path.write_text("""name = "integrator"
[model]
A = [[0.0]]
Bu = [[1.0]]
Bw = [[1.0]]
[design]
gamma = 1.0
r = 1
[observer]
region = { disk = [-6.0, 4.0] }
delta = 1.0
[sampling]
Ts = 0.01
""")
    out = tmp_path / "o"
    rc, _, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    poles = np.array([z["re"] + 1j * z["im"] for z in d["observer"]["poles"]])
    assert np.all(np.abs(poles + 6.0) < 4.0)
    lmi = d["observer"]["lmi"]
    assert lmi["delta"] == 1.0 and lmi["alpha"] > 0 and lmi["region"] == {"disk": [-6.0, 4.0]}
