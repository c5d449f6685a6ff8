"""The output folder of ``dobsym design``: written whole or not at all, and replaced only when
dobsym itself wrote it.

:func:`prepare_output` checks ``--out`` before anything is computed; :func:`staging` creates the
temporary sibling folder the job writes into and removes it (and any parent folders it had to
create) when anything goes wrong, SIGINT and SIGTERM included; :func:`write_marker` writes the
marker ``.dobsym-design`` (the dobsym version and every file of the folder) last;
:func:`commit` moves the finished folder to ``--out``.

The rules:

- A folder is replaced (``force=True``, ``--force``) only when it carries the marker and holds
  nothing but the files the marker lists: dobsym never deletes a file it did not write. It
  never replaces the current folder or one of its parents, nor a folder holding the model file,
  nor a symbolic link (not even one to a dobsym folder), nor anything that is not a folder.
- The final step is atomic and refuses a target that appeared, or changed, while the job ran
  (another run, a user's ``mkdir``): ``os.mkdir`` claims the path (it fails with ``EEXIST`` for
  anything there, a dangling link included), and ``os.rename`` of the finished folder onto that
  claim — an empty folder of ours — replaces it in one step; had someone put a file into the
  claim in between, ``rename`` fails with ``ENOTEMPTY`` and their file stays. Of two
  concurrent runs on one ``--out`` the first to finish wins, the other exits with status 2.
  A folder to replace is first moved into a private ``.dobsym.old-*`` folder (one rename),
  checked again there, and deleted only after the new folder is in place; on any failure it
  is moved back.
- Every refusal is an :class:`OutputFolderError` (an :class:`~dobsym.OptionError`: ``--out``
  is a bad option) or, for an existing folder, an :class:`OutputExistsError`
  (``FileExistsError``), each naming the path and the reason; an ``OSError`` of the file system
  (read-only, a pseudo file system, a name over ``NAME_MAX``) becomes an OutputFolderError.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from ..errors import DobsymError, OptionError

__all__ = ["MARKER", "OutputExistsError", "OutputFolderError", "OutputTarget", "commit",
           "prepare_output", "staging", "write_marker"]

#: The marker file of every folder ``dobsym design`` writes: JSON with the dobsym version and
#: the list of the folder's files (the only files a later ``--force`` may delete).
MARKER = ".dobsym-design"
_MARKER_MAX_BYTES = 1_000_000
_TMP_PREFIX = ".dobsym.tmp-"
_OLD_PREFIX = ".dobsym.old-"


class OutputFolderError(OptionError):
    """The output folder cannot be used (refused, or the file system failed); the message
    names the path and the reason."""


class OutputExistsError(FileExistsError):
    """The output folder exists (pass ``force=True`` / ``--force``), or appeared or changed
    while the job ran."""


@dataclass(frozen=True)
class OutputTarget:
    """A checked ``--out``: the absolute ``path`` (its parent resolved) and, when a dobsym
    folder there is to be replaced, its identity ``(st_dev, st_ino)`` when it was checked."""

    path: Path
    replaces: tuple[int, int] | None
    protect: tuple[Path, ...] = ()


def _absolute(out_dir: str | os.PathLike[str]) -> Path:
    raw = os.fspath(out_dir)
    if not raw:
        raise OutputFolderError("the output folder is empty ('')")
    p = Path(raw).absolute()
    if p.name in ("", ".."):  # "/", "..", "a/..": the folder meant is the resolved one
        return p.resolve()
    return p.parent.resolve() / p.name


def _name_max(folder: Path) -> int:
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        return int(os.pathconf(folder, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):  # pragma: no cover - not POSIX
        return 255


def _is_within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def prepare_output(out_dir: str | os.PathLike[str], *, force: bool = False,
                   protect: Iterable[str | os.PathLike[str]] = ()) -> OutputTarget:
    """Check ``out_dir`` before the job: a new folder, or (``force``) a dobsym folder to replace.

    ``protect`` names paths (the model file) whose folders must never be replaced; the
    current folder and its parents are always protected.
    """
    path = _absolute(out_dir)
    name = path.name or str(path)
    limit = _name_max(path.parent)
    if len(os.fsencode(name)) > limit:
        shown = path if len(name) <= 60 else path.parent / f"{name[:40]}..."
        raise OutputFolderError(f"{shown}: the name is {len(os.fsencode(name))} bytes long, over "
                                f"the file system's limit of {limit} (NAME_MAX)")
    kept = (Path.cwd().resolve(), *(Path(p).resolve() for p in protect))
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        _check_parent(path)
        return OutputTarget(path, None, kept)
    except OSError as exc:
        raise OutputFolderError(f"{path}: cannot use it ({exc.strerror})") from None
    if path.is_symlink():
        state = "" if path.exists() else " (dangling)"
        raise OutputFolderError(f"{path}: is a symbolic link{state}; give a new folder, or with "
                                "--force a folder dobsym wrote, by its own path")
    if not force:
        raise OutputExistsError(f"{path} already exists (pass force=True / --force to replace "
                                "a folder dobsym wrote)")
    if not path.is_dir():
        raise OutputFolderError(f"{path}: exists and is not a folder; --force replaces only a "
                                "folder dobsym wrote")
    check_replaceable(path, kept)
    return OutputTarget(path, (st.st_dev, st.st_ino), kept)


def _check_parent(path: Path) -> None:
    """The nearest existing ancestor of ``path`` must be a folder we may write into."""
    anc = path.parent
    while not os.path.lexists(anc) and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise OutputFolderError(f"{path}: cannot create it, {anc} is not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputFolderError(f"{path}: cannot create it, {anc} is not writable")


def check_replaceable(folder: Path, protect: Iterable[Path] = ()) -> None:
    """Raise :class:`OutputFolderError` unless ``folder`` is a dobsym folder that may be
    replaced: not holding a protected path, carrying the marker, and nothing else than the
    files the marker lists."""
    cwd = Path.cwd().resolve()
    for kept in protect:
        if _is_within(kept, folder.resolve()):
            what = "the current folder" if kept == cwd else kept
            raise OutputFolderError(f"{folder}: is or holds {what}; --force never replaces it")
    marker = folder / MARKER
    try:
        if not marker.is_file() or marker.is_symlink():
            raise ValueError
        with marker.open("rb") as fh:
            listed = set(json.loads(fh.read(_MARKER_MAX_BYTES + 1).decode("utf-8"))["files"])
    except (OSError, ValueError, KeyError, TypeError):
        raise OutputFolderError(f"{folder}: has no valid {MARKER} marker, so dobsym did not write "
                                "it; --force replaces only a folder dobsym wrote (remove it "
                                "yourself or choose another --out)") from None
    foreign = [e for e in _entries(folder) if e not in listed and e != MARKER]
    if foreign:
        shown = ", ".join(sorted(foreign)[:3]) + (", ..." if len(foreign) > 3 else "")
        raise OutputFolderError(f"{folder}: holds files dobsym did not write ({shown}); "
                                "--force does not delete them (move them away first)")


def _entries(folder: Path) -> list[str]:
    """Every file and folder below ``folder`` (links not followed), as POSIX relative paths."""
    out = []
    for root, dirs, files in os.walk(folder, followlinks=False):
        rel = Path(root).relative_to(folder)
        out += [(rel / n).as_posix() for n in (*dirs, *files)]
    return out


def write_marker(folder: Path) -> None:
    """Write ``folder/.dobsym-design`` listing every file now in ``folder`` (call it last)."""
    from .._version import __version__

    data = {"written_by": "dobsym design", "dobsym_version": __version__,
            "files": sorted(_entries(folder))}
    (folder / MARKER).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")


class _Terminated(SystemExit):
    """Raised by the SIGTERM handler of :func:`staging`: the job ends like on SIGINT, through
    its cleanup, with exit status 128 + SIGTERM."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise _Terminated(128 + signum)


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers belong to the main thread; elsewhere SIGTERM is left alone
        return
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _makedirs(folder: Path) -> list[Path]:
    """``mkdir -p folder``; return the folders created (outermost first)."""
    missing = []
    while not os.path.lexists(folder) and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    created = []
    for d in reversed(missing):
        try:
            os.mkdir(d)
        except FileExistsError:  # made meanwhile by someone else: not ours to remove
            continue
        created.append(d)
    return created


@contextlib.contextmanager
def staging(target: OutputTarget) -> Iterator[Path]:
    """The temporary folder the job writes into, next to ``target.path``.

    On any exception (SIGINT's KeyboardInterrupt, SIGTERM, which raises while inside) the
    temporary folder and the parent folders created for it are removed; an ``OSError`` becomes
    an :class:`OutputFolderError` naming the path.
    """
    created: list[Path] = []
    tmp: Path | None = None
    with _sigterm_raises():
        try:
            with _os_errors(target.path):
                created = _makedirs(target.path.parent)
                tmp = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=target.path.parent))
                umask = os.umask(0)
                os.umask(umask)
                tmp.chmod(0o777 & ~umask)  # mkdtemp creates 0700; the result is a plain folder
            with _os_errors(target.path):
                yield tmp
        except BaseException:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
            for d in reversed(created):
                with contextlib.suppress(OSError):
                    os.rmdir(d)
            raise


@contextlib.contextmanager
def _os_errors(path: Path) -> Iterator[None]:
    try:
        yield
    except (DobsymError, OutputExistsError):
        raise
    except OSError as exc:
        file = f" ({exc.filename})" if exc.filename not in (None, str(path)) else ""
        raise OutputFolderError(f"cannot write {path}: {exc.strerror or exc}{file}") from None


def commit(tmp: Path, target: OutputTarget) -> None:
    """Move the finished folder ``tmp`` to ``target.path`` (see the module docstring)."""
    old = _move_aside(target) if target.replaces is not None else None
    try:
        try:
            os.mkdir(target.path)
        except FileExistsError:
            raise OutputExistsError(f"{target.path} appeared while the job ran; not replaced "
                                    "(the new design was not written)") from None
        try:
            os.rename(tmp, target.path)
        except OSError as exc:
            with contextlib.suppress(OSError):
                os.rmdir(target.path)  # our claim, unless someone has put a file into it
            if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
            raise OutputExistsError(f"{target.path} was written to while the job ran; not "
                                    "replaced (the new design was not written)") from None
    except BaseException:
        if old is not None:
            _restore(old, target.path)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _move_aside(target: OutputTarget) -> Path | None:
    """Move the dobsym folder to replace into a private ``.dobsym.old-*`` folder; None if it
    is gone."""
    path = target.path
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    if (st.st_dev, st.st_ino) != target.replaces:
        raise OutputExistsError(f"{path} was replaced by another folder while the job ran; "
                                "not replaced (the new design was not written)")
    check_replaceable(path, target.protect)
    box = Path(tempfile.mkdtemp(prefix=_OLD_PREFIX, dir=path.parent))
    os.rename(path, box / "old")
    try:
        check_replaceable(box / "old")  # a file added between the check and the rename
    except BaseException:
        _restore(box, path)
        raise
    return box


def _restore(box: Path, path: Path) -> None:
    """Move the old folder back from ``box`` (onto nothing or onto our empty claim)."""
    try:
        os.rename(box / "old", path)
    except OSError as exc:
        raise OutputFolderError(f"{path}: could not put the previous folder back "
                                f"({exc.strerror}); it is kept in {box / 'old'}") from None
    with contextlib.suppress(OSError):
        os.rmdir(box)
