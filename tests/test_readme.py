"""The README's Python examples run as printed (the front door must not lie)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_blocks_run(tmp_path, monkeypatch, capsys):
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("the sampled-data example builds its C with gcc and make")
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    assert len(blocks) >= 2
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for code in blocks:  # the blocks continue each other, as a reader types them
        exec(compile(code, "README.md", "exec"), namespace)
    out = capsys.readouterr().out
    assert "-60.57999611" in out  # Kx of Sec. 3.5.2, printed by the first block
    assert namespace["ctrl"].spectral_radius < 1
    assert (tmp_path / "maglev_c" / "maglev.h").is_file()
