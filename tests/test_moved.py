"""The module paths of dobsym 0.1 that moved into sub-packages still import, with a warning."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from dobsym._moved import MOVED

# run in a fresh interpreter: a module imported once is not imported (nor warned about) again
PROBE = r"""
import importlib, json, sys, warnings
how, moved = sys.argv[1], json.loads(sys.argv[2])
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import dobsym
out = {}
for old, target_name in moved.items():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if how == "import":
            module = importlib.import_module("dobsym." + old)
        else:
            module = getattr(dobsym, old)
    target = importlib.import_module(target_name)
    names = list(getattr(target, "__all__", []))
    out[old] = {
        "same": all(getattr(module, n) is getattr(target, n) for n in names)
                and module.__doc__ == target.__doc__,
        "names": len(names),
        "warnings": [[w.category.__name__, str(w.message), w.filename] for w in caught
                     if "moved to" in str(w.message)],
    }
print(json.dumps(out))
"""


@pytest.mark.parametrize("how", ["import", "attribute"])
def test_an_old_path_gives_the_same_objects_and_warns(how, tmp_path):
    script = tmp_path / "user_script.py"
    script.write_text(PROBE, encoding="utf-8")
    moved = {old: new[0] for old, new in MOVED.items()}
    proc = subprocess.run([sys.executable, str(script), how, json.dumps(moved)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert sorted(out) == sorted(MOVED)
    for old, got in out.items():
        assert got["same"] and got["names"] > 0, old
        assert len(got["warnings"]) == 1, (old, got["warnings"])
        category, message, filename = got["warnings"][0]
        assert category == "DeprecationWarning"
        assert f"dobsym.{old} moved to {MOVED[old][1]}" in message
        # the warning points at the user's line, not at the import machinery
        assert filename == str(script), (old, filename)


def test_the_new_paths_do_not_warn(tmp_path):
    code = ("import warnings\nwarnings.simplefilter('error')\nimport dobsym\n"
            "from dobsym.deploy import verify_c, generate_c\nfrom dobsym.job import run_design\n"
            "from dobsym.model import NonlinearPlant\nfrom dobsym.feedback import preview_law\n"
            "print('ok')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr
