"""The module paths of dobsym 0.1 that moved into sub-packages, kept importable with a warning.

``import dobsym.verify`` (or ``from dobsym.codegen import generate_c``, or the attribute
``dobsym.design_job``) still works for one release: it gives a module that forwards every name
to the one that now holds the code, and warns with a :class:`DeprecationWarning` naming the new
path. The names themselves are unchanged; ``dobsym.X`` at the top level is the stable spelling.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from typing import Any

#: old module (below ``dobsym.``) -> the module that now holds its code, and the public path
MOVED: dict[str, tuple[str, str]] = {
    "plant": ("dobsym.model._plant", "dobsym.model"),
    "preview": ("dobsym.feedback._preview", "dobsym.feedback"),
    "codegen": ("dobsym.deploy._codegen", "dobsym.deploy"),
    "verify": ("dobsym.deploy._verify", "dobsym.deploy"),
    "design_schema": ("dobsym.job._schema", "dobsym.job"),
    "design_job": ("dobsym.job._job", "dobsym.job"),
    "design_report": ("dobsym.job._report", "dobsym.job"),
    "design_io": ("dobsym.job._io", "dobsym.job"),
}
_PREFIX = "dobsym."


def _caller_stacklevel() -> int:
    """The ``stacklevel`` of :func:`warn_moved` that points at the importing line.

    Counted as :func:`warnings.warn` counts: the import system's ``_bootstrap`` frames are
    skipped without counting; this module, the package ``__init__`` and ``importlib`` are
    counted and passed over.
    """
    passed = (__file__, __file__.replace("_moved.py", "__init__.py"), importlib.__file__)
    frame = sys._getframe(2)  # the caller of warn_moved
    level = 1
    while frame is not None:
        name = frame.f_code.co_filename
        if not ("importlib" in name and "_bootstrap" in name):
            level += 1
            if name not in passed:
                return level
        frame = frame.f_back  # type: ignore[assignment]
    return 2  # pragma: no cover - there is always a caller


def warn_moved(old: str) -> None:
    """Warn that ``dobsym.<old>`` moved (once per import, at the importing line)."""
    new = MOVED[old][1]
    warnings.warn(
        f"dobsym.{old} moved to {new} in dobsym 0.2; import the names from {new} (or from "
        f"dobsym itself). The old path goes in the next release.",
        DeprecationWarning,
        stacklevel=_caller_stacklevel(),
    )


class _Forward(types.ModuleType):
    """A module that forwards every attribute to the module the code moved to."""

    _target: types.ModuleType

    def __getattr__(self, name: str) -> Any:
        return getattr(self._target, name)

    def __dir__(self) -> list[str]:
        return sorted(set(dir(self._target)))


class _Loader(importlib.abc.Loader):
    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        old = spec.name[len(_PREFIX):]
        target = importlib.import_module(MOVED[old][0])
        module = _Forward(spec.name, target.__doc__)
        module._target = target
        if hasattr(module._target, "__all__"):
            module.__all__ = list(module._target.__all__)  # type: ignore[attr-defined]
        return module

    def exec_module(self, module: types.ModuleType) -> None:
        warn_moved(module.__name__[len(_PREFIX):])


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: Any = None,
                  target: Any = None) -> importlib.machinery.ModuleSpec | None:
        if fullname.startswith(_PREFIX) and fullname[len(_PREFIX):] in MOVED:
            return importlib.machinery.ModuleSpec(fullname, _Loader())
        return None


def install() -> None:
    """Put the finder of the moved paths on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())


def moved_module(old: str) -> types.ModuleType:
    """``dobsym.<old>`` as the package attribute: the forwarding module (it warns)."""
    return importlib.import_module(_PREFIX + old)
