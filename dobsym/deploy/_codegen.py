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
last good state and writes the last applied input (hold); a measurement beyond
``<NAME>_INPUT_MAX`` in magnitude gives ``<NAME>_ERR_RANGE`` (3), and an update that is not
finite or leaves ``<NAME>_STATE_MAX`` gives ``<NAME>_ERR_NONFINITE_RESULT`` (2), both with the
same behaviour (``<name>_set_applied_input`` refuses an input beyond ``<NAME>_INPUT_MAX`` with
``<NAME>_ERR_RANGE`` and changes nothing). ``<NAME>_STATE_MAX`` is computed at generation time
from the step's instructions (:func:`_magnitude_bound`): with the stored state and the inputs
within it, no intermediate of the update can overflow, and a value beyond it is never stored, so
a fault cannot leave in the state a value that makes every later step fail: the next admissible
sample resumes.

:mod:`dobsym.verify` builds the package and checks it against the Python step
(:func:`dobsym.verify_c`). Every kind of sampled controller (:class:`dobsym.SampledController`)
is generated the same way: its ``step``, ``state_size`` and ``describe()`` are all that is used.

The templates and the C-side test harness live at the top of the repository in
``codegen/templates/`` (installed as the package data ``dobsym.templates``); ``codegen/`` also
holds the example model files of ``dobsym design`` and a guide to the files.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

import casadi as ca
import numpy as np

from .._validation import check_choice, check_positive
from ..controllers import SampledController, check_controller
from ..errors import ModelError

__all__ = ["CPackage", "STRICT_CFLAGS", "generate_c"]

#: The flags the generated package must pass: warnings are errors.
STRICT_CFLAGS = "-std=c99 -Wall -Wextra -pedantic -Werror -O2"

Precision = Literal["double", "float"]

_CTYPE = {"double": "double", "float": "float"}
_REALMAX = {"double": float(np.finfo(np.float64).max), "float": float(np.finfo(np.float32).max)}
#: Keywords of C99, C11 and C23 (the package must stay valid C whatever the user's standard).
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary _Alignas _Alignof _Atomic "
    "_Generic _Noreturn _Static_assert _Thread_local alignas alignof bool constexpr false "
    "nullptr static_assert thread_local true typeof typeof_unqual _BitInt _Decimal32 "
    "_Decimal64 _Decimal128".split()
)
#: Standard headers (a package ``<name>.h`` of that name would shadow them under ``-I``), the
#: library identifiers the generated files use and the file names they take.
_C_LIBRARY_NAMES = frozenset(
    "assert complex ctype errno fenv float inttypes iso646 limits locale math setjmp signal "
    "stdalign stdarg stdatomic stdbool stddef stdint stdio stdlib stdnoreturn string tgmath "
    "threads time uchar wchar wctype main harness isfinite fabs printf fprintf strtod fgets "
    "strcmp strchr feof stdin stdout stderr NULL FILE EOF size_t".split()
)
#: What the wrapper defines after ``<name>_`` and after ``<NAME>_`` (checked against CasADi's).
_WRAPPER_SYMBOLS = ("init", "step", "set_applied_input", "state", "real", "all_within",
                    "check_input", "u_op")
_WRAPPER_MACROS = ("H", "NX", "NY", "NU", "NR", "TS", "OK", "ERR_ARG", "ERR_NONFINITE_Y",
                   "ERR_NONFINITE_RESULT", "ERR_RANGE", "INPUT_MAX", "STATE_MAX", "SZ_ARG",
                   "SZ_RES", "SZ_IW", "SZ_W")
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
    nr : int
        Width of the step's reference argument ``ref`` (``<NAME>_NR``; 0: no reference, the
        step is ``<name>_step(s, y, u)``, else ``<name>_step(s, y, ref, u)``).
    nx, ny, nu : int
        Sizes of the carried state eta (``controller.state_size``: l, or l + d m with the input
        buffer of a :class:`~dobsym.PredictorController`), of y (p) and of u (m).
    work_reals : int
        Size of the real work array of the step (``sz_w``), on the stack.
    n_instructions : int
        Number of SX instructions of the step (a size measure of the generated code).
    input_max, state_max : float
        ``<NAME>_INPUT_MAX`` (largest accepted magnitude of y and of an applied input) and
        ``<NAME>_STATE_MAX`` (largest magnitude ever stored in the state; with everything
        within it the update cannot overflow).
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
    input_max: float = math.inf
    state_max: float = math.inf
    nr: int = 0


# --------------------------------------------------------------------------- generation


def check_c_name(name: object) -> str:
    """``name`` as a C prefix that cannot break the package (ModelError naming it and why)."""
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,39}", name):
        raise ModelError(
            f"name must be a C identifier of at most 40 characters (letters, digits, '_', not "
            f"starting with a digit); got {name!r}"
        )
    if name in _C_KEYWORDS:
        raise ModelError(f"name must not be a C keyword (C99/C11/C23); got {name!r}")
    if name.startswith("_"):
        raise ModelError(
            f"name must not start with '_': such identifiers are reserved at file scope, and "
            f"with an uppercase letter or a second '_' for any use (C99 7.1.3); got {name!r}")
    if "__" in name or name.endswith("_"):
        raise ModelError(
            f"name must not contain '__' or end with '_': '{name}_step' would hold a double "
            f"underscore (reserved in C++, refused by CasADi's code generator); got {name!r}")
    if name.lower().startswith("casadi"):
        raise ModelError(f"name must not start with 'casadi' (CasADi's prefix); got {name!r}")
    if name in _C_LIBRARY_NAMES:
        raise ModelError(
            f"name must not be a C standard header, a C library identifier the package uses "
            f"or one of its file names (main.c, harness.c); got {name!r}")
    return name


def _check_collisions(name: str, casadi_source: str, func: str) -> None:
    """ModelError when a symbol the wrapper defines is also an identifier of the CasADi source
    (e.g. name ``"dobc"`` for the step ``dobc_step``: both define ``dobc_step``)."""
    code = re.sub(r"/\*.*?\*/", " ", casadi_source, flags=re.S)
    taken = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", code))
    ours = {f"{name}_{s}" for s in _WRAPPER_SYMBOLS}
    ours |= {f"{name.upper()}_{s}" for s in _WRAPPER_MACROS}
    clash = sorted(ours & taken)
    if clash:
        raise ModelError(
            f"name {name!r} makes the wrapper define {', '.join(clash)}, which the CasADi code "
            f"of the step Function {func!r} defines too; choose another name")


_OPS_SUM = {ca.OP_ADD, ca.OP_SUB}
_OPS_SAME = {ca.OP_NEG, ca.OP_ASSIGN, ca.OP_FABS}
_OPS_MAX = {ca.OP_FMIN, ca.OP_FMAX}


def _magnitude_bound(step: ca.Function, bound: float) -> float:
    """Upper bound on the magnitude of every intermediate and output of the SX ``step`` when
    every input entry is at most ``bound`` in magnitude (inf for an operation it cannot bound).

    Interval arithmetic on magnitudes over CasADi's instruction list: |a +- b| <= |a| + |b|,
    |a b| <= |a| |b|, |a / c| = |a| / |c| for a constant c, |min/max(a, b)| <= max(|a|, |b|).
    """
    mag: dict[int, float] = {}
    const: dict[int, float] = {}
    peak = 0.0
    for k in range(step.n_instructions()):
        op = step.instruction_id(k)
        if op == ca.OP_OUTPUT:
            continue
        ins = step.instruction_input(k)
        a = [mag.get(i, math.inf) for i in ins] if op != ca.OP_INPUT else []
        o = step.instruction_output(k)[0]
        const.pop(o, None)
        if op == ca.OP_CONST:
            val = float(step.instruction_constant(k))
            v, const[o] = abs(val), val
        elif op == ca.OP_INPUT:
            v = bound
        elif op in _OPS_SUM:
            v = a[0] + a[1]
        elif op == ca.OP_MUL:
            v = a[0] * a[1]
        elif op == ca.OP_DIV and const.get(ins[1], 0.0) != 0.0:
            v = a[0] / abs(const[ins[1]])
        elif op in _OPS_SAME:
            v = a[0]
        elif op == ca.OP_TWICE:
            v = 2.0 * a[0]
        elif op == ca.OP_SQ:
            v = a[0] * a[0]
        elif op in _OPS_MAX:
            v = max(a)
        else:
            v = math.inf  # pragma: no cover - the sampled steps are linear maps and clamps
        mag[o] = v
        peak = max(peak, v)
    return peak


def _limits(step: ca.Function, precision: str, input_max: float | None) -> tuple[float, float]:
    """(INPUT_MAX, STATE_MAX): STATE_MAX is the largest number of two significant digits whose
    magnitude bound on the update (:func:`_magnitude_bound`) stays below half the type's
    largest finite value (the factor 2 covers the rounding of every operation); INPUT_MAX is
    ``input_max`` or, by default, 10^(e//2) for STATE_MAX ~ 10^e (far beyond any physical
    deviation, with as large a factor again left to the state before its bound)."""
    top = _REALMAX[precision] / 2.0
    e = math.floor(math.log10(top))
    while e > 0 and not _magnitude_bound(step, 10.0**e) <= top:
        e -= 1
    if e <= 0:  # pragma: no cover - needs a step gain near the type's range
        raise ModelError(f"the step {step.name()!r} cannot be bounded against overflow in "
                         f"{precision}")
    lo, hi = 10, 100  # STATE_MAX = k 10^(e-1), k in [lo, hi): bisect the largest admissible k
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _magnitude_bound(step, float(f"{mid}e{e - 1}")) <= top:
            lo = mid
        else:
            hi = mid
    state_max = float(f"{lo}e{e - 1}")
    if input_max is None:
        return 10.0 ** (e // 2), state_max
    v = check_positive("input_max", input_max)
    if v > state_max:
        raise ModelError(f"input_max must not exceed the state bound {state_max:.2g} of this "
                         f"step in {precision}; got {input_max!r}")
    return v, state_max


def _template(name: str) -> str:
    """A C template: from the installed package data ``dobsym.templates``, or, when dobsym is
    imported from a source checkout (e.g. ``python -m pytest`` at the repository root), from
    the checkout's ``codegen/templates``."""
    try:
        root = resources.files("dobsym.templates")
    except ModuleNotFoundError:
        root = Path(__file__).resolve().parents[2] / "codegen" / "templates"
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


def _loop_text(ctrl: SampledController) -> str:
    """The certificate line of the README and header: the sampled loop with the design model."""
    try:
        rho = ctrl.sampled_loop().spectral_radius
    except ModelError as exc:
        return f"Sampled loop with the design model: not available ({exc})."
    verdict = "< 1: stable" if rho < 1.0 else ">= 1: NOT stable with the design model"
    return f"Sampled loop with the design model: spectral radius {rho:.6g} ({verdict})."


def _values(ctrl: SampledController, step: ca.Function, name: str, precision: str,
            limits: tuple[float, float]) -> dict[str, str]:
    """The placeholders of the templates."""
    from .._version import __version__

    _, d, _ = ctrl.sampled_parts("generate_c")
    prec_note = (
        "Single precision: the round-off of this build against the double-precision design is "
        "bounded by `dobsym.roundoff_bound(controller, trace, \"float\")`, reported by "
        "`dobsym.verify_c`."
        if precision == "float"
        else ""
    )
    return {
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
        "INPUT_MAX": repr(limits[0]),
        "STATE_MAX": f"{limits[1]:.2g}",
        "EXAMPLE_Y": " ".join(["0"] * (ctrl.eso.p + ctrl.reference_size)),
        "EXAMPLE_Y_MORE": " ".join(["0"] * (ctrl.eso.p + ctrl.reference_size + 1)),
        "LOOP": _loop_text(ctrl),
        "U_MIN": _fmt_limits(ctrl.u_min),
        "U_MAX": _fmt_limits(ctrl.u_max),
        "PRECISION_NOTE": prec_note,
        **_docs(ctrl),
        **_boundary_values(ctrl, name),
    }


def _vec(v: np.ndarray) -> str:
    return ", ".join(repr(float(x)) for x in v)


def ref_values(name: str, nr: int) -> dict[str, str]:
    """The placeholders of the reference argument (``nr`` entries, 0: none), shared by the
    package templates and the harness of :func:`dobsym.run_c`."""
    up, real = name.upper(), f"{name}_real"
    return {
        "NAME": name,
        "UPPER": up,
        "NR": str(nr),
        "STEP_PARAMS": (f"const {real} *y, {real} *u" if nr == 0 else
                        f"const {real} *y, const {real} *ref, {real} *u"),
        "STEP_CALL": "y, u" if nr == 0 else "y, ref, u",
        "MAIN_CALL": "y, u" if nr == 0 else f"y, y + {up}_NY, u",
        "REF_NULL": "" if nr == 0 else " || ref == NULL",
        "REF_CHECK": "" if nr == 0 else (
            f"  if (rc == {up}_OK) rc = {name}_check_input(ref, {up}_NR);\n"),
        "REF_ARG": "" if nr == 0 else "  arg[3] = ref;\n",
        "REF_DECL": "" if nr == 0 else f"    {real} ref[{up}_NR];\n",
        "REF_READ": "" if nr == 0 else (
            f"    for (i = 0; i < {up}_NR; ++i) ref[i] = ({real})buf[{up}_NY + i];\n"),
    }


def _boundary_values(ctrl: SampledController, name: str) -> dict[str, str]:
    """The placeholders of the reference argument, the rate limits and the operating point."""
    nr, m = ctrl.reference_size, ctrl.eso.m
    op = ctrl.operating_point
    absolute = op is not None and not op.is_zero
    u_op = np.zeros(m) if op is None else op.u_op
    ref = ctrl.reference
    if ref is None:
        ref_doc = "none: the step takes no reference"
    elif ref.kind == "samples":
        ref_doc = (f"ref_k ({nr} numbers), filtered inside the step (reference filter of order "
                   f"{ref.order}, bandwidth {ref.filter.bandwidth:g}; its state is in eta)"
                   if ref.filter is not None else "")
    else:
        ref_doc = (f"[rho; rho'; ...; rho^({ref.order})] ({nr} numbers, derivative-major), "
                   "given by the caller")
    rate = ("none" if ctrl.rate_limit is None else
            "[" + ", ".join(f"{v:.17g}" for v in ctrl.rate_limit) + "] per time unit "
            "(|u_k - u_(k-1)| <= rate Ts, before the magnitude limits)")
    units = ("absolute units: y, ref, u and u_prev include the operating point (the step "
             "subtracts y_op, ref_op and u_op and adds u_op to u)" if absolute else
             "deviations from the operating point of the design model")
    return {
        **ref_values(name, nr),
        "NLINE": str(ctrl.eso.p + nr),
        "U_OP": _vec(u_op),
        "UNITS": units,
        "REF_DOC": ref_doc,
        "RATE": rate,
        "OP_DOC": ("none (zero)" if not absolute else
                   f"y_op = [{_vec(op.y_op)}], u_op = [{_vec(op.u_op)}]"  # type: ignore[union-attr]
                   + (f", ref_op = [{_vec(op.ref_op)}]" if nr else "")),  # type: ignore[union-attr]
    }


def generate_c(
    controller: SampledController,
    out_dir: str | os.PathLike[str],
    *,
    name: str = "dobsym_controller",
    precision: Precision = "double",
    input_max: float | None = None,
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
        C identifier prefixing the package's symbols and file names. Refused (ModelError):
        C keywords (C99/C11/C23), identifiers reserved by the C standard (a leading ``_``),
        ``__`` or a trailing ``_``, a ``casadi`` prefix, standard header and C library names
        the package uses, and names whose symbols collide with the CasADi code of the step
        (``"dobc"`` for the step ``dobc_step``).
    precision : {"double", "float"}
        The C floating-point type of the package.
    input_max : float, optional
        Largest magnitude of a measurement or applied input the step accepts
        (``<NAME>_INPUT_MAX``; beyond it: ``<NAME>_ERR_RANGE``, state kept). At most the
        state bound ``<NAME>_STATE_MAX`` computed from the step; default 10^(e/2) for
        ``STATE_MAX`` = 10^e (1e152 in double for a step of moderate gains). Set it to the
        physical range of the sensors and actuators when known: an absurd sample admitted
        below it enters the state, where the controller's own dynamics may carry it to
        ``STATE_MAX`` (error 2 at every later step, until ``<name>_init``).

    Returns
    -------
    CPackage

    See Also
    --------
    controller : The sampled ESO + DOBC controller whose step is generated.
    verify_c : Builds the package and checks it against the Python step.
    run_c : Runs the compiled step on given samples.
    """
    ctrl = check_controller(controller, "generate_c")
    ctrl.sampled_parts("generate_c")
    step = ctrl.boundary_step()  # absolute units at the boundary when an operating point is set
    ctrl.check_finite("generate_c")  # no package whose every step fails
    name = check_c_name(name)
    check_choice("precision", precision, ("double", "float"))
    if not step.is_a("SXFunction"):
        step = step.expand()  # pragma: no cover - controller() builds SX already
    limits = _limits(step, precision, input_max)
    src = f"{name}_casadi.c"
    cg = ca.CodeGenerator(src, {"casadi_real": _CTYPE[precision], "casadi_int": "int",
                                "with_header": False})
    cg.add(step)
    _check_collisions(name, cg.dump(), step.name())
    values = _values(ctrl, step, name, precision, limits)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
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
    cg.generate(str(out) + os.sep)
    files.append(out / src)
    return CPackage(
        name=name, out_dir=out, precision=precision, files=tuple(files), function=step.name(),
        nx=ctrl.state_size, ny=ctrl.eso.p, nu=ctrl.eso.m, work_reals=int(step.sz_w()),
        n_instructions=int(step.n_instructions()), input_max=limits[0], state_max=limits[1],
        nr=ctrl.reference_size,
    )
