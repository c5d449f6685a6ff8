"""JIT compilation of the loop step to C, cached in the process and on disk.

:func:`jit` generates C for an SX Function (CasADi's code generator), compiles it to a shared
library with the user's compiler (``-O2 -fPIC -shared``) and loads it back as a CasADi
``external``: the same operations in the same order as the virtual machine, without its
per-operation overhead.

The compiled library is cached

* in the process, on the key below (a second run of the same loop costs nothing);
* on disk, as ``loop-<key>.so`` in a folder that belongs to dobsym: ``$DOBSYM_CACHE`` when
  set, else the platform's user cache folder (``~/.cache/dobsym`` on Linux,
  ``$XDG_CACHE_HOME/dobsym`` when set, ``~/Library/Caches/dobsym`` on macOS,
  ``%LOCALAPPDATA%\\dobsym\\Cache`` on Windows), created when first needed.

The key is the sha256 of the serialized Function, the compiler command, the flags and the
CasADi version. Files are built in a private ``.build-*`` folder inside the cache folder and
moved into place with ``os.replace`` (atomic: a parallel process sees the whole file or none);
nothing is written anywhere else. An entry that does not load, or that loads but does not
compute what the Function computes (a corrupt or foreign file), is ignored and rebuilt. When
the cache folder cannot be created, the library is built in a private temporary folder that is
removed after loading (the run is compiled, just not cached).
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ArgumentTypeError

__all__ = ["JitResult", "cache_dir", "jit", "jit_cached", "resolve_compiler"]

_JIT_FLAGS = ("-O2", "-fPIC", "-shared")
# key -> (compiled step, its mapaccum loops by length)
_JIT_CACHE: dict[str, tuple[ca.Function, dict[int, ca.Function]]] = {}
_JIT_CACHE_SIZE = 16
_COMPILE_TIMEOUT = 600.0  # s


@dataclass(frozen=True, eq=False)
class JitResult:
    """The outcome of :func:`jit_cached`: the function (``fn`` itself on failure), its mapaccum
    loops, the compilation time (0 when cached), the failure (None) and where the library came
    from: ``"built"``, ``"disk cache"``, ``"process cache"`` (``""`` on failure)."""

    function: ca.Function
    loops: dict[int, ca.Function]
    seconds: float
    failure: str | None
    origin: str


def resolve_compiler(compile: bool | str) -> str | None:
    """The compiler command of the ``compile`` option (None: run in the virtual machine)."""
    if isinstance(compile, bool):
        return (os.environ.get("CC") or "gcc").strip() if compile else None
    if isinstance(compile, str) and compile.strip():
        return compile.strip()
    raise ArgumentTypeError(f"compile must be True, False or a C compiler command (str); got "
                            f"{compile!r}")


def compiler_found(compiler: str) -> bool:
    """Whether the first word of ``compiler`` is an executable on the PATH (or a path)."""
    try:
        words = shlex.split(compiler)
    except ValueError:
        return False
    return bool(words) and shutil.which(words[0]) is not None


def cache_dir() -> Path:
    """dobsym's cache folder: ``$DOBSYM_CACHE``, else the platform's user cache folder."""
    env = os.environ.get("DOBSYM_CACHE", "").strip()
    if env:
        return Path(env).expanduser()
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA") or str(Path.home() / "AppData" / "Local")
        return Path(base) / "dobsym" / "Cache"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "dobsym"
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(xdg) if xdg else Path.home() / ".cache") / "dobsym"


def _key(fn: ca.Function, compiler: str) -> str:
    h = hashlib.sha256()
    for part in (fn.serialize(), compiler, " ".join(_JIT_FLAGS), ca.CasadiMeta.version()):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def _probe(fn: ca.Function) -> list[ca.DM]:
    """A deterministic, non-trivial input of ``fn`` (for checking a loaded library)."""
    out = []
    for i in range(fn.n_in()):
        sp = fn.sparsity_in(i)
        vals = 0.3 + 0.137 * np.arange(sp.nnz()) % 1.0
        out.append(ca.DM(sp, vals))
    return out


def _load(fn: ca.Function, path: Path) -> ca.Function | None:
    """The library at ``path`` as an external of ``fn``'s name, if it computes what ``fn``
    computes (None: it does not load, or it is another function)."""
    try:
        ext = ca.external(fn.name(), str(path))
        if (ext.n_in(), ext.n_out()) != (fn.n_in(), fn.n_out()):
            return None
        for i in range(fn.n_in()):
            if ext.sparsity_in(i) != fn.sparsity_in(i):
                return None
        probe = _probe(fn)
        want, got = fn.call(probe), ext.call(probe)
    except RuntimeError:
        return None
    for a, b in zip(want, got, strict=True):
        if a.sparsity() != b.sparsity() or not np.allclose(np.array(a), np.array(b),
                                                           rtol=1e-9, atol=1e-12,
                                                           equal_nan=True):
            return None
    return ext


def _compile(fn: ca.Function, compiler: str, build: Path) -> tuple[Path | None, str | None]:
    """C for ``fn`` and its shared library in the folder ``build``: (library, failure)."""
    words = shlex.split(compiler)
    cg = ca.CodeGenerator("loop.c", {"with_header": False})
    cg.add(fn)
    cg.generate(str(build) + os.sep)
    lib = build / "loop.so"
    cmd = [*words, *_JIT_FLAGS, str(build / "loop.c"), "-o", str(lib), "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=_COMPILE_TIMEOUT,
                              check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"the C compiler {compiler!r} failed ({exc})"
    if proc.returncode != 0 or not lib.is_file():
        lines = [ln for ln in (proc.stderr or "").strip().splitlines() if ln.strip()]
        tail = lines[-1] if lines else f"exit status {proc.returncode}"
        return None, f"the C compiler {compiler!r} failed: {tail}"
    return lib, None


def _remember(key: str, out: ca.Function) -> dict[int, ca.Function]:
    if len(_JIT_CACHE) >= _JIT_CACHE_SIZE:
        _JIT_CACHE.pop(next(iter(_JIT_CACHE)))
    _JIT_CACHE[key] = (out, {})
    return _JIT_CACHE[key][1]


def _build(fn: ca.Function, compiler: str, key: str) -> tuple[ca.Function | None, str | None]:
    """Compile ``fn``, load it from its private build folder and move the library into the
    cache folder (when that folder is usable)."""
    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        build = Path(tempfile.mkdtemp(prefix=".build-", dir=folder))
        cached = True
    except OSError:
        build, cached = Path(tempfile.mkdtemp(prefix="dobsym_jit_")), False
    try:
        lib, why = _compile(fn, compiler, build)
        if lib is None:
            return None, why
        out = _load(fn, lib)
        if out is None:
            return None, f"the library built by {compiler!r} does not load or does not match"
        if cached:
            try:
                os.replace(lib, folder / f"loop-{key}.so")
            except OSError:
                pass  # compiled but not cached
        return out, None
    except RuntimeError as exc:  # code generation
        lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
        return None, lines[-1] if lines else "code generation failed"
    finally:
        shutil.rmtree(build, ignore_errors=True)  # the loaded library stays mapped


def jit_cached(fn: ca.Function, compiler: str) -> JitResult:
    """JIT-compile the SX Function ``fn`` with ``compiler``, through the process and disk
    caches (see the module docstring). On failure: ``fn`` itself and the reason."""
    key = _key(fn, compiler)
    if key in _JIT_CACHE:
        return JitResult(*_JIT_CACHE[key], 0.0, None, "process cache")
    if not compiler_found(compiler):
        return JitResult(fn, {}, 0.0, f"the C compiler {compiler!r} was not found", "")
    path = cache_dir() / f"loop-{key}.so"
    if path.is_file():
        out = _load(fn, path)
        if out is not None:
            return JitResult(out, _remember(key, out), 0.0, None, "disk cache")
    t0 = time.perf_counter()
    built, why = _build(fn, compiler, key)
    seconds = time.perf_counter() - t0
    if built is None:
        return JitResult(fn, {}, seconds, why, "")
    return JitResult(built, _remember(key, built), seconds, None, "built")


def jit(fn: ca.Function, compiler: str) -> tuple[ca.Function, dict[int, ca.Function], float,
                                                 str | None]:
    """:func:`jit_cached` as ``(function, loops, seconds, failure)``."""
    res = jit_cached(fn, compiler)
    return res.function, res.loops, res.seconds, res.failure
