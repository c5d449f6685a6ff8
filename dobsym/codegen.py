"""Deployable C for the sampled ESO + DOBC step (3.17), generated from the simulated Function.

:func:`generate_c` writes a self-contained C99 package around the very ``casadi.Function``
``controller.step`` ``(eta, y, u_prev) -> (eta_next, u)`` that dobsym simulates, with the input
limits applied inside the step as in simulation:

- ``<name>_casadi.c``: CasADi's SX code generation of ``controller.step`` (never edited);
- ``<name>.h`` / ``<name>.c``: a small wrapper with a fixed-size state struct, ``<name>_init``,
  ``<name>_step`` and ``<name>_set_applied_input`` (no heap, no static mutable state, work
  arrays sized at generation time). The wrapper's translation unit includes the CasADi source
  inside a ``#pragma GCC diagnostic`` push/pop, so the package compiles warning-free under
  ``-std=c99 -Wall -Wextra -pedantic -Werror``;
- ``Makefile`` (honours ``CC``/``CFLAGS``), an example ``main.c`` (y on stdin, u on stdout) and a
  ``README.md`` for the embedded engineer.

NaN or Inf in a measurement: ``<name>_step`` returns ``<NAME>_ERR_NONFINITE_Y`` (1), keeps the
last good state and writes the last applied input (hold); a non-finite update gives
``<NAME>_ERR_NONFINITE_RESULT`` (2) with the same behaviour.

:mod:`dobsym.verify` builds the package and checks it against the Python step
(:func:`dobsym.verify_c`). Every kind of sampled controller (:class:`dobsym.SampledController`)
is generated the same way: its ``step``, ``state_size`` and ``describe()`` are all that is used.

The templates and the C-side test harness live at the top of the repository in
``codegen/templates/`` (installed as the package data ``dobsym.templates``); ``codegen/`` also
holds the example model files of ``dobsym design`` and a guide to the files.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

import casadi as ca
import numpy as np

from ._controller_base import SampledController, check_controller
from ._validation import check_choice
from .errors import ModelError

__all__ = ["CPackage", "STRICT_CFLAGS", "generate_c"]

#: The flags the generated package must pass (issue 8): warnings are errors.
STRICT_CFLAGS = "-std=c99 -Wall -Wextra -pedantic -Werror -O2"

Precision = Literal["double", "float"]

_CTYPE = {"double": "double", "float": "float"}
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while main".split()
)
_TEMPLATES = ("wrapper.h.in", "wrapper.c.in", "main.c.in", "Makefile.in", "README.md.in")


@dataclass(frozen=True)
class CPackage:
    """A generated C package (:func:`generate_c`).

    Attributes
    ----------
    name : str
        C identifier prefixing every symbol (``<name>_step``, ``<NAME>_NX``, ...).
    out_dir : Path
        Folder holding the files.
    precision : {"double", "float"}
    files : tuple of Path
        The files written, wrapper first.
    function : str
        Name of the CasADi Function the C was generated from (``controller.step.name()``).
    nx, ny, nu : int
        Sizes of the carried state eta (``controller.state_size``: l, or l + d m with the input
        buffer of a :class:`~dobsym.PredictorController`), of y (p) and of u (m).
    work_reals : int
        Size of the real work array of the step (``sz_w``), on the stack.
    n_instructions : int
        Number of SX instructions of the step (a size measure of the generated code).
    """

    name: str
    out_dir: Path
    precision: str
    files: tuple[Path, ...]
    function: str
    nx: int
    ny: int
    nu: int
    work_reals: int
    n_instructions: int


# --------------------------------------------------------------------------- generation


def _check_name(name: object) -> str:
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,39}", name):
        raise ModelError(
            f"name must be a C identifier of at most 40 characters (letters, digits, '_', not "
            f"starting with a digit); got {name!r}"
        )
    if name in _C_KEYWORDS or name.startswith("casadi"):
        raise ModelError(f"name must not be a C keyword or start with 'casadi'; got {name!r}")
    return name


def _template(name: str) -> str:
    """A C template: from the installed package data ``dobsym.templates``, or, when dobsym is
    imported from a source checkout (e.g. ``python -m pytest`` at the repository root), from
    the checkout's ``codegen/templates``."""
    try:
        root = resources.files("dobsym.templates")
    except ModuleNotFoundError:
        root = Path(__file__).resolve().parent.parent / "codegen" / "templates"
    return root.joinpath(name).read_text(encoding="utf-8")


def _fill(text: str, values: dict[str, str]) -> str:
    out = re.sub(r"@([A-Z_]+)@", lambda m: values[m.group(1)], text)
    return out


def _docs(ctrl: SampledController) -> dict[str, str]:
    """The controller-specific text of the header and README (already filled)."""
    desc = ctrl.describe()
    return {
        "TITLE": desc.title,
        "HEADER_DOC": "\n".join(f" * {line}" for line in desc.summary),
        "NX_DOC": desc.state,
        "README_STEPS": "\n".join(desc.steps),
    }


def _fmt_limits(v: np.ndarray | None) -> str:
    return "none" if v is None else "[" + ", ".join(f"{x:.17g}" for x in v) + "]"


def generate_c(
    controller: SampledController,
    out_dir: str | os.PathLike[str],
    *,
    name: str = "dobsym_controller",
    precision: Precision = "double",
) -> CPackage:
    """Write the C99 package of the sampled controller step (ESO (3.17a) + DOBC law (3.17b)).

    The C is generated by CasADi from ``controller.step`` itself (an SX Function, so the
    generated code is straight-line scalar arithmetic with the gains inlined), wrapped as
    described in the module docstring. Existing files of the same names are overwritten.

    Parameters
    ----------
    controller : SampledController
        A sampled controller (``dobsym.controller(..., Ts=...)`` or
        ``dobsym.predictor_controller``); its ``u_min``/``u_max`` are applied inside the step.
    out_dir : path
        Folder to write into (created if needed).
    name : str
        C identifier prefixing the package's symbols and file names.
    precision : {"double", "float"}
        The C floating-point type of the package.

    Returns
    -------
    CPackage
    """
    ctrl = check_controller(controller, "generate_c")
    step, d, _ = ctrl.sampled_parts("generate_c")
    name = _check_name(name)
    check_choice("precision", precision, ("double", "float"))
    if not step.is_a("SXFunction"):
        step = step.expand()  # pragma: no cover - controller() builds SX already
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from ._version import __version__

    src = f"{name}_casadi.c"
    cg = ca.CodeGenerator(src, {"casadi_real": _CTYPE[precision], "casadi_int": "int",
                                "with_header": False})
    cg.add(step)
    cg.generate(str(out) + os.sep)
    prec_note = (
        "Single precision: the round-off of this build against the double-precision design is "
        "bounded by `dobsym.roundoff_bound(controller, trace, \"float\")`, reported by "
        "`dobsym.verify_c`."
        if precision == "float"
        else ""
    )
    values = {
        "NAME": name,
        "UPPER": name.upper(),
        "VERSION": __version__,
        "FUNC": step.name(),
        "R": str(ctrl.eso.r),
        "TS": f"{d.Ts:.17g}",
        "METHOD": d.method.upper(),
        "PRECISION": precision,
        "CTYPE": _CTYPE[precision],
        "NX": str(ctrl.state_size),
        "NY": str(ctrl.eso.p),
        "NU": str(ctrl.eso.m),
        "SZ_ARG": str(max(1, int(step.sz_arg()))),
        "SZ_RES": str(max(1, int(step.sz_res()))),
        "SZ_IW": str(max(1, int(step.sz_iw()))),
        "SZ_W": str(max(1, int(step.sz_w()))),
        "U_MIN": _fmt_limits(ctrl.u_min),
        "U_MAX": _fmt_limits(ctrl.u_max),
        "PRECISION_NOTE": prec_note,
        **_docs(ctrl),
    }
    targets = {
        "wrapper.h.in": f"{name}.h",
        "wrapper.c.in": f"{name}.c",
        "main.c.in": "main.c",
        "Makefile.in": "Makefile",
        "README.md.in": "README.md",
    }
    files = []
    for tpl in _TEMPLATES:
        path = out / targets[tpl]
        path.write_text(_fill(_template(tpl), values), encoding="utf-8")
        files.append(path)
    files.append(out / src)
    return CPackage(
        name=name, out_dir=out, precision=precision, files=tuple(files), function=step.name(),
        nx=ctrl.state_size, ny=ctrl.eso.p, nu=ctrl.eso.m, work_reals=int(step.sz_w()),
        n_instructions=int(step.n_instructions()),
    )
