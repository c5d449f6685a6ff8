"""The README's Python examples run as printed (the front door must not lie)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


def _blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def _run_alone(code: str, cwd: Path) -> str:
    """One README block in a fresh interpreter, as a reader pastes it into a new session."""
    proc = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True,
                          text=True, timeout=900, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, f"the block failed when run alone:\n{code}\n{proc.stderr}"
    return proc.stdout


def test_readme_has_the_blocks_these_tests_read():
    assert len(_blocks()) == 4


def test_block_1_prints_the_gains_of_sec_3_5_2(tmp_path):
    out = _run_alone(_blocks()[0], tmp_path)
    assert "-60.57999611" in out  # Kx of Sec. 3.5.2, printed by the first block


def test_block_2_certifies_and_verifies_the_sampled_loop(tmp_path):
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("the sampled-data example builds its C with gcc and make")
    out = _run_alone(_blocks()[1], tmp_path)
    rho = float(out.split()[0])
    assert 0.0 < rho < 1.0  # "the sampled loop is certified (< 1)"
    assert (tmp_path / "maglev_c" / "maglev.h").is_file()


def test_block_3_tracks_without_steady_state_error(tmp_path):
    out = _run_alone(_blocks()[2], tmp_path)
    assert float(out.split()[0]) < 1e-3  # "no steady-state error" (rad, after 15 s)


def test_block_4_campaign_survives_and_prints_its_median(tmp_path):
    lines = _run_alone(_blocks()[3], tmp_path).strip().splitlines()
    assert lines[0] == "['ok', 'ok', 'ok']"
    # "about 1.9": the cost of the 950 kg run (the mass error dominates it; the noise moves
    # it in the fourth digit)
    assert float(lines[1]) == pytest.approx(1.9, abs=0.1)
