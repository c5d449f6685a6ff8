"""``dobsym design`` never loses a user's files, refuses bad files and folders with one line and
exit status 2, and ships its examples and format reference (issue 12, classes 1, 6, 8).

The jobs run on a one-state plant (about a second each); the refusals happen before anything is
computed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

import dobsym
import dobsym.job._job as job
from dobsym.cli import example_files, main
from dobsym.job import _schema as design_schema
from dobsym.job._io import MARKER

ROOT = Path(__file__).resolve().parents[1]
CODEGEN = ROOT / "codegen"
EXAMPLES = ("dc_motor", "dc_motor_servo", "delayed_oscillator", "glucose", "maglev",
            "maglev_poles")

TINY = """name = "tiny"
[model]
A = [[0.0]]
Bu = [[1.0]]
Bw = [[1.0]]
[design]
gamma = 1.0
[observer]
bandwidth = 5.0
[sampling]
Ts = 0.01
"""


def _run(args, capsys):
    rc = main(["design", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_line(err: str) -> str:
    """The message of a refusal: one line 'dobsym design: ...', no traceback."""
    assert "Traceback" not in err
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1 and lines[0].startswith("dobsym design: "), err
    return lines[0]


def _names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def user(tmp_path):
    """A user's folder: a file of theirs and the model file."""
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "tiny.toml").write_text(TINY)
    return tmp_path


def _intact(folder: Path, *extra: str) -> None:
    assert (folder / "notes.txt").read_text() == "mine"
    assert (folder / "tiny.toml").read_text() == TINY
    assert _names(folder) == sorted(["notes.txt", "tiny.toml", *extra])  # no .tmp-/.old- left


# ----------------------------------------------------------------------------- class 1: data loss


def test_force_never_replaces_the_current_folder(user, monkeypatch, capsys):
    monkeypatch.chdir(user)
    for out in (str(user), ".", "./", "../" + user.name):
        rc, stdout, err = _run(["tiny.toml", "--out", out, "--force"], capsys)
        assert rc == 2 and stdout == ""
        assert "is or holds the current folder; --force never replaces it" in _one_line(err)
        _intact(user)
    sub = user / "work"
    sub.mkdir()
    monkeypatch.chdir(sub)  # a parent of the current folder
    rc, _, err = _run([str(user / "tiny.toml"), "--out", "..", "--force"], capsys)
    assert rc == 2 and "--force never replaces it" in _one_line(err)
    _intact(user, "work")


def test_force_never_replaces_a_parent_of_the_model_file(user, monkeypatch, capsys):
    (user / "elsewhere").mkdir()
    monkeypatch.chdir(user / "elsewhere")
    models = user / "models"
    models.mkdir()
    (models / "plant.toml").write_text(TINY)
    rc, _, err = _run([str(models / "plant.toml"), "--out", str(models), "--force"], capsys)
    assert rc == 2
    assert f"is or holds {models / 'plant.toml'}; --force never replaces it" in _one_line(err)
    assert (models / "plant.toml").read_text() == TINY
    # the copy of the model file inside an old output is protected the same way
    out = user / "out"
    assert main(["design", "../tiny.toml", "--out", str(out)]) == 0
    capsys.readouterr()
    rc, _, err = _run([str(out / "model.toml"), "--out", str(out), "--force"], capsys)
    assert rc == 2 and "model.toml; --force never replaces it" in _one_line(err)
    assert (out / "design.json").is_file() and (out / MARKER).is_file()
    _intact(user, "elsewhere", "models", "out")


def test_force_never_replaces_a_folder_dobsym_did_not_write(user, capsys):
    theirs = user / "theirs"
    theirs.mkdir()
    (theirs / "data.csv").write_text("1,2")
    link = user / "link"
    link.symlink_to(theirs)
    for out, why in ((theirs, f"has no valid {MARKER} marker, so dobsym did not write it"),
                     (link, "is a symbolic link"),
                     (user / "notes.txt", "exists and is not a folder")):
        rc, _, err = _run([str(user / "tiny.toml"), "--out", str(out), "--force"], capsys)
        assert rc == 2 and why in _one_line(err), err
    assert (theirs / "data.csv").read_text() == "1,2" and link.is_symlink()
    _intact(user, "link", "theirs")


def test_force_keeps_a_foreign_file_in_an_old_output(user, capsys):
    out = user / "out"
    rc, _, err = _run([str(user / "tiny.toml"), "--out", str(out)], capsys)
    assert rc == 0, err
    marker = json.loads((out / MARKER).read_text())
    assert marker["dobsym_version"] == dobsym.__version__
    assert {"design.json", "report.md", "model.toml", "c", "c/tiny.c"} <= set(marker["files"])
    (out / "c" / "tiny.o").write_text("built by the user")
    before = (out / "design.json").read_text()
    rc, _, err = _run([str(user / "tiny.toml"), "--out", str(out), "--force"], capsys)
    assert rc == 2 and "holds files dobsym did not write (c/tiny.o)" in _one_line(err)
    assert (out / "c" / "tiny.o").read_text() == "built by the user"
    assert (out / "design.json").read_text() == before
    # without the foreign file, --force replaces dobsym's own folder
    (out / "c" / "tiny.o").unlink()
    rc, _, err = _run([str(user / "tiny.toml"), "--out", str(out), "--force"], capsys)
    assert rc == 0, err
    assert (out / MARKER).is_file() and (out / "c" / "tiny.c").is_file()
    _intact(user, "out")


def _appear_during_the_job(monkeypatch, make):
    """Run ``make()`` just before the job's final rename (the marker is written last)."""
    real = job.write_marker

    def and_then(folder):
        real(folder)
        make()

    monkeypatch.setattr(job, "write_marker", and_then)


@pytest.mark.parametrize("what", ["empty folder", "user's file", "another run"])
def test_a_target_appearing_during_the_job_is_left_alone(what, user, monkeypatch, capsys):
    out = user / "out"
    model = str(user / "tiny.toml")

    def make():
        if what == "another run":  # a second dobsym design on the same --out finishes first
            monkeypatch.undo()
            job.run_design(design_schema.load_design_file(model), out)
        else:
            out.mkdir()
            if what == "user's file":
                (out / "theirs.txt").write_text("theirs")

    _appear_during_the_job(monkeypatch, make)
    rc, stdout, err = _run([model, "--out", str(out)], capsys)
    assert rc == 2 and stdout == ""
    assert f"{out} appeared while the job ran; not replaced" in _one_line(err)
    if what == "empty folder":
        assert _names(out) == []
    elif what == "user's file":
        assert _names(out) == ["theirs.txt"]
    else:
        assert (out / MARKER).is_file() and (out / "design.json").is_file()
    _intact(user, "out")


def test_force_refuses_a_target_replaced_during_the_job(user, monkeypatch, capsys):
    out = user / "out"
    model = str(user / "tiny.toml")
    assert main(["design", model, "--out", str(out)]) == 0
    capsys.readouterr()

    def swap():
        os.rename(out, user / "moved")
        out.mkdir()
        (out / "theirs.txt").write_text("theirs")

    _appear_during_the_job(monkeypatch, swap)
    rc, _, err = _run([model, "--out", str(out), "--force"], capsys)
    assert rc == 2 and "was replaced by another folder while the job ran" in _one_line(err)
    assert _names(out) == ["theirs.txt"] and (user / "moved" / MARKER).is_file()
    _intact(user, "moved", "out")


def test_sigterm_during_the_job_removes_the_temporary_folder(user, monkeypatch, capsys):
    real = job.generate_c
    before = signal.getsignal(signal.SIGTERM)

    def terminated(*args, **kwargs):
        pkg = real(*args, **kwargs)
        # without the job's handler SIGTERM would end pytest itself: check it is there first
        assert signal.getsignal(signal.SIGTERM) not in (before, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(200):  # the handler raises at the next bytecode; wait for it at most 2 s
            time.sleep(0.01)
        return pkg

    monkeypatch.setattr(job, "generate_c", terminated)
    with pytest.raises(SystemExit) as exc:
        main(["design", str(user / "tiny.toml"), "--out", str(user / "out")])
    assert exc.value.code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before  # the previous handler is back
    _intact(user)  # no out/, no .dobsym.tmp-*


def test_sigint_during_the_job_removes_the_temporary_folder(user, monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(job, "generate_c", interrupted)
    rc, _, err = _run([str(user / "tiny.toml"), "--out", str(user / "a" / "b")], capsys)
    assert rc == 130 and "interrupted; no output written" in _one_line(err)
    _intact(user)  # the parent folder a/ made for the job is gone too


# ----------------------------------------------------------------------------- class 6: limits


def _file_cases(tmp: Path) -> dict[str, tuple[str, str]]:
    """name -> (model path, expected message) of files refused before any computation."""
    maglev = (CODEGEN / "maglev.toml").read_text()
    osc = (CODEGEN / "delayed_oscillator.toml").read_text()

    def write(name: str, text: str | bytes) -> str:
        p = tmp / name
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        return str(p)

    fifo = tmp / "pipe.toml"
    os.mkfifo(fifo)
    big_a = "[" + ", ".join(["[" + ", ".join(["0"] * 201) + "]"] * 201) + "]"
    wide_w = "[[" + ", ".join(["1.0"] * 19) + "]]"
    return {
        "deep nesting": (write("deep.toml", "a = " + "[" * 5000 + "]" * 5000),
                         r"\(file\): nested too deeply"),
        "3-D array": (write("a3.toml", maglev.replace("R = [[1.0]]", "R = [[[1.0]]]")),
                      r"design.R\[0\]\[0\]: arrays nest at most 2 deep"),
        "device": ("/dev/zero", r"\(file\): /dev/zero is not a regular file"),
        "folder": (str(tmp), r"is not a regular file \(a folder, device or pipe\)"),
        "pipe": (str(fifo), r"pipe.toml is not a regular file"),
        "over 1 MB": (write("big.toml", maglev + "#" * 1_000_000),
                      r"\(file\): .*big.toml is 1\d{6} bytes, over the limit of 1000000"),
        "not UTF-8": (write("bin.toml", b'name = "\xff"'), r"\(file\): not UTF-8 text"),
        "r = 1e9": (write("r.toml", maglev.replace("\nr = 2", "\nr = 1000000000")),
                    r"design.r: r = 1000000000 is over the limit of 10"),
        "n = 201": (write("n.toml", f"[model]\nA = {big_a}\nBu = 1\nBw = 1\n"
                          "[design]\ngamma = 1\n[observer]\nbandwidth = 1\n[sampling]\nTs = 1\n"),
                    r"model.A: n = 201 is over the limit of 200"),
        "l = 210": (write("l.toml", f"[model]\nA = 0\nBu = 1\nBw = {wide_w}\n[design]\n"
                          "gamma = 1\nr = 10\n[observer]\nbandwidth = 1\n[sampling]\nTs = 1\n"),
                    r"observer: the ESO order l = n \+ \(r\+1\) q = 210 is over the limit of "
                    r"200"),
        "delay = 1e6": (write("d.toml", osc.replace("delay = 0.5 ", "delay = 1e6 ")),
                        r"model.delay: h / Ts = 20000000 samples of m = 1 inputs is a delay "
                        r"line of 20000000 inputs, over the limit of 2000"),
    }


def test_bad_model_files_exit_2_with_one_line(tmp_path, capsys):
    cases = _file_cases(tmp_path)
    for name, (path, message) in cases.items():
        rc, stdout, err = _run([path, "--out", str(tmp_path / "out")], capsys)
        assert rc == 2 and stdout == "", name
        assert re.search(message, _one_line(err)), (name, err)
        assert not (tmp_path / "out").exists(), name


def test_limits_are_documented():
    doc = design_schema.__doc__ or ""
    fmt = (CODEGEN / "FORMAT.md").read_text()
    for value, const in (("1 MB", "MAX_FILE_BYTES"), ("200", "MAX_DIM"), ("10", "MAX_R"),
                         ("200", "MAX_ORDER"), ("2000", "MAX_DELAY_INPUTS")):
        assert f"``{const}``" in doc and const in fmt
        assert value in doc and value in fmt
    assert design_schema.MAX_FILE_BYTES == 1_000_000 and design_schema.MAX_DIM == 200
    assert design_schema.MAX_R == 10 and design_schema.MAX_ORDER == 200
    assert design_schema.MAX_DELAY_INPUTS == 2000


def test_bad_output_folders_exit_2_with_one_line(user, capsys):
    (user / "dangling").symlink_to(user / "nowhere")
    cases = {
        "/proc/dobsym-test-out": r"cannot write /proc/dobsym-test-out: ",
        str(user / ("x" * 300)): r"the name is 300 bytes long, over the file system's limit of "
                                 r"\d+ \(NAME_MAX\)",
        str(user / "dangling"): r"dangling\b.*is a symbolic link \(dangling\)",
        str(user / "notes.txt" / "out"): r"notes.txt/out: cannot use it \(Not a directory\)",
    }
    if os.geteuid() != 0:  # root writes into a read-only folder
        ro = user / "ro"
        ro.mkdir(mode=0o555)
        cases[str(ro / "out")] = r"ro/out: cannot create it, .*ro is not writable"
    for out, message in cases.items():
        for force in ([], ["--force"]):
            rc, stdout, err = _run([str(user / "tiny.toml"), "--out", out, *force], capsys)
            assert rc == 2 and stdout == "", out
            assert re.search(message, _one_line(err)), (out, err)
    assert (user / "dangling").is_symlink() and not (user / "nowhere").exists()
    assert "Traceback" not in err
    _intact(user, "dangling", *(["ro"] if os.geteuid() != 0 else []))


def test_oserror_while_writing_names_the_path(user, monkeypatch, capsys):
    def full(*args, **kwargs):
        raise OSError(28, "No space left on device", str(user / "x.c"))

    monkeypatch.setattr(job, "generate_c", full)
    rc, _, err = _run([str(user / "tiny.toml"), "--out", str(user / "out")], capsys)
    assert rc == 2
    assert _one_line(err) == (f"dobsym design: cannot write {user / 'out'}: No space left on "
                              f"device ({user / 'x.c'})")
    _intact(user)


def test_console_refusals_print_no_traceback(tmp_path):
    res = subprocess.run([sys.executable, "-m", "dobsym.cli", "design", "/dev/zero", "--out",
                          str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip() == ("dobsym design: /dev/zero: (file): /dev/zero is not a regular "
                                  "file (a folder, device or pipe); give a TOML model file")


# ----------------------------------------------------------------------------- class 8: the CLI


def test_list_examples_and_help_point_to_the_format(capsys):
    assert main(["design", "--list-examples"]) == 0
    out = capsys.readouterr().out
    for name in EXAMPLES:
        assert any(line.startswith(name + " ") for line in out.splitlines()), name
    assert "MAGLEV, thesis Sec. 3.5" in out
    with pytest.raises(SystemExit) as exc:
        main(["design", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "codegen/FORMAT.md" in text and "--example NAME" in text
    assert "Shipped examples (--example NAME): dc_motor, dc_motor_servo, delayed_oscillator, " \
           "glucose, maglev, maglev_poles." in text


def test_example_designs_a_shipped_example(tmp_path, capsys):
    out = tmp_path / "maglev-design"
    rc, stdout, err = _run(["--example", "maglev_poles", "--out", str(out)], capsys)
    assert rc == 0, err
    assert "maglev" in stdout
    assert (out / "model.toml").read_text() == (CODEGEN / "maglev_poles.toml").read_text()
    assert json.loads((out / "design.json").read_text())["source"] == str(
        example_files()["maglev_poles"])
    with pytest.raises(SystemExit) as exc:
        main(["design", "--example", "nope", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and "invalid choice: 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["design", str(CODEGEN / "maglev.toml"), "--example", "maglev", "--out", "x"])
    assert exc.value.code == 2 and "not both" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["design", "--example", "maglev"])
    assert exc.value.code == 2 and "--out" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_the_format_reference_documents_every_key():
    fmt = (CODEGEN / "FORMAT.md").read_text()
    for section, (required, optional) in design_schema._KEYS.items():
        if section:
            assert f"## `[{section}]`" in fmt, section
        for key in required | optional:
            if key not in design_schema._KEYS:  # a table, not a key
                assert f"| `{key}` |" in fmt, (section, key)


def test_examples_are_in_the_installed_package(tmp_path):
    """The files setuptools installs (build_py, what a wheel holds) include the examples and
    FORMAT.md as ``dobsym.model_files``, found by importlib.resources without the checkout."""
    build = tmp_path / "lib"
    res = subprocess.run([sys.executable, "-c", "from setuptools import setup; setup()", "-q",
                          "build_py", "--build-lib", str(build)], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    shipped = build / "dobsym" / "model_files"
    assert sorted(p.name for p in shipped.iterdir()) == sorted(
        ["FORMAT.md", *(f"{n}.toml" for n in EXAMPLES)])
    probe = ("import sys; sys.path[:0] = [sys.argv[1]]; sys.path.append(sys.argv[2])\n"
             "from importlib import resources\n"
             "import dobsym, dobsym.cli\n"
             "root = resources.files('dobsym.model_files')\n"
             "print(dobsym.__file__)\n"
             "print(sorted(p.name for p in root.iterdir()))\n"
             "print(sorted(str(p) for p in dobsym.cli.example_files().values()))\n")
    res = subprocess.run([sys.executable, "-S", "-c", probe, str(build),
                          sysconfig.get_paths()["purelib"]], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    where, names, paths = res.stdout.splitlines()
    assert where == str(build / "dobsym" / "__init__.py")
    assert eval(names) == sorted(["FORMAT.md", *(f"{n}.toml" for n in EXAMPLES)])
    assert eval(paths) == sorted(str(shipped / f"{n}.toml") for n in EXAMPLES)


def test_examples_found_from_this_install():
    files = example_files()
    assert sorted(files) == sorted(EXAMPLES)
    for name, path in files.items():
        assert path.read_text() == (CODEGEN / f"{name}.toml").read_text()


@pytest.mark.numerics
@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                    reason="needs gcc and make")
@pytest.mark.parametrize("name", EXAMPLES)
def test_every_shipped_example_verifies_within_its_stated_bound(name, tmp_path, capsys):
    # dobsym design --example NAME --verify: exit 0 on any CPU; the verdict states the a priori
    # round-off bound it used (a fixed 1e-12 failed dc_motor_servo under two BLAS kernels)
    out = tmp_path / name
    rc, stdout, err = _run(["--example", name, "--out", str(out), "--verify"], capsys)
    assert rc == 0, err
    line = next(ln for ln in stdout.splitlines() if "C verified over" in ln)
    assert "within the a priori round-off bound" in line and "x safety 2" in line, line
    v = json.loads((out / "design.json").read_text())["verification"]
    assert v["passed"] and v["max_rel_diff"] <= v["tolerance_rel"] < 1e-6
    assert v["tolerance_rel"] == pytest.approx(2 * v["bound_rel"])
