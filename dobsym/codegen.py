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

:func:`verify_c` builds the package with the machine's compiler through its Makefile, replays a
recorded closed-loop trace (:func:`record_trace`) through a C harness and compares with the
Python/CasADi step. Double precision must agree to ``1e-12`` (relative to each signal's peak);
single precision must stay within the first-order round-off bound of :func:`roundoff_bound`.

The templates and the C-side test harness live at the top of the repository in
``codegen/templates/`` (installed as the package data ``dobsym.templates``); ``codegen/`` also
holds the example model files of ``dobsym design`` and a guide to the files.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ._controller import Controller, PredictorController
from ._validation import as_vector, check_choice, check_instance, check_nonneg_int
from .errors import ArgumentTypeError, DobsymError, ModelError

if TYPE_CHECKING:
    from .observer import DiscreteObserver

__all__ = [
    "CBuildError",
    "CPackage",
    "CRun",
    "CVerification",
    "ClosedLoopTrace",
    "STRICT_CFLAGS",
    "generate_c",
    "record_trace",
    "roundoff_bound",
    "run_c",
    "verify_c",
]

#: The flags the generated package must pass (issue 8): warnings are errors.
STRICT_CFLAGS = "-std=c99 -Wall -Wextra -pedantic -Werror -O2"

#: Relative agreement required of a double-precision build.
DOUBLE_RTOL = 1e-12

Precision = Literal["double", "float"]

_UNIT_ROUNDOFF = {"double": 2.0**-53, "float": 2.0**-24}
_CTYPE = {"double": "double", "float": "float"}
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while main".split()
)
_TEMPLATES = ("wrapper.h.in", "wrapper.c.in", "main.c.in", "Makefile.in", "README.md.in")


class CBuildError(DobsymError, RuntimeError):
    """Building or running the generated C failed; ``status`` is the exit status, ``log`` the
    compiler/program output."""

    def __init__(self, message: str, status: object = None, log: str = "") -> None:
        super().__init__(message)
        self.status = status
        self.log = log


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


@dataclass(frozen=True, eq=False)
class ClosedLoopTrace:
    """A closed-loop run of a sampled controller on its linear design model (time-major).

    ``eta[k]`` is the carried state fed to the step at sample k, ``u_prev[k]`` the input applied
    over the previous period, ``u[k]`` and ``eta_next[k]`` the step's outputs; ``saturated[k]``
    tells whether a limit was active in ``u[k]``.
    """

    t: np.ndarray  # (N,)
    x: np.ndarray  # (N, n) plant state at t_k
    w: np.ndarray  # (N, q) disturbance held over [t_k, t_k+1)
    y: np.ndarray  # (N, p)
    u_prev: np.ndarray  # (N, m)
    eta: np.ndarray  # (N, state_size): l, or l + d m for a PredictorController
    u: np.ndarray  # (N, m)
    eta_next: np.ndarray  # (N, state_size)
    saturated: np.ndarray  # (N,) bool


@dataclass(frozen=True, eq=False)
class CRun:
    """Outputs of the C step on a sequence of samples (:func:`run_c`), time-major."""

    rc: np.ndarray  # (N,) return codes
    u: np.ndarray  # (N, m)
    eta: np.ndarray  # (N, l) state after each step


@dataclass(frozen=True, eq=False)
class CVerification:
    """Result of :func:`verify_c`: the compiled C against the Python/CasADi step.

    ``max_abs_diff`` is the largest absolute difference over the trace and over every entry of
    u and of the carried state; ``max_rel_diff`` divides each entry's largest difference by that
    entry's peak magnitude over the trace. ``bound_u`` / ``bound_eta`` are the a priori
    round-off bounds of :func:`roundoff_bound` (per entry) and ``bound_rel`` their relative
    size. ``passed``: double agrees to ``tolerance_rel`` (1e-12); float stays within the bound.
    """

    package: CPackage
    cflags: str
    steps: int
    max_abs_diff: float
    max_rel_diff: float
    bound_u: np.ndarray
    bound_eta: np.ndarray
    bound_rel: float
    tolerance_rel: float
    passed: bool
    saturated_steps: int
    trace: ClosedLoopTrace
    c: CRun
    build_log: str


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


AnyController = Controller | PredictorController


def _check_controller(controller: object) -> AnyController:
    ctrl: AnyController = check_instance("controller", controller,
                                         (Controller, PredictorController),
                                         what="dobsym Controller or PredictorController")
    if ctrl.step is None or ctrl.discrete is None:
        raise ModelError(
            "generate_c needs a sampled controller: build it with dobsym.controller(..., Ts=...)"
        )
    return ctrl


def _sampled(ctrl: AnyController) -> tuple[ca.Function, DiscreteObserver, float]:
    """``step``, ``discrete`` and ``Ts`` of a controller that passed :func:`_check_controller`."""
    step, d, Ts = ctrl.step, ctrl.discrete, ctrl.Ts
    if step is None or d is None or Ts is None:
        raise ModelError(
            "generate_c needs a sampled controller: build it with dobsym.controller(..., Ts=...)"
        )
    return step, d, Ts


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


def _docs(ctrl: AnyController, d: DiscreteObserver) -> dict[str, str]:
    """The controller-specific text of the header and README (already filled)."""
    r, Ts, meth = ctrl.eso.r, f"{d.Ts:.17g}", d.method.upper()
    lim = f"u_min = {_fmt_limits(ctrl.u_min)}, u_max = {_fmt_limits(ctrl.u_max)}"
    if isinstance(ctrl, PredictorController):
        dl, N, l, m = ctrl.delay_samples, ctrl.horizon_samples, ctrl.eso.l, ctrl.eso.m
        h, Dt = f"{ctrl.predictor.delay:.17g}", f"{ctrl.predictor.horizon:.17g}"
        z = ("x_hat(t_k + Dt)" if ctrl.K.shape[1] == ctrl.eso.n
             else "[x_hat; w_hat_r](t_k + Dt)")
        header = [
            f"Controller for an input delay h = {h} ({dl} samples): high-order ESO (5.14a)",
            f"with r = {r}, fed u(t - h), sampled at Ts = {Ts} ({meth} hold on y); the DOBP",
            "prediction (5.14b)/(5.16) x_hat(t_k + Dt) = Psi(Dt) eta_hat + sum_j Gamma_u,j",
            f"u_(k-d+j), Dt = {Dt} ({N} samples, Thm 5.2.1), and the law",
            f"u = clamp(K {z}, u_min, u_max) (5.19).",
            f"Carried state eta = [zeta ({l}); u_(k-1-d), ..., u_(k-2) ({dl} x {m}, oldest",
            "first)]: the causal ESO state, then the past inputs the delay still holds.",
        ]
        steps = [
            "1. estimate  `eta_hat = zeta + Gamma_u u_(k-1-d) + Gamma_2 y_k`  (high-order ESO "
            "(5.14a)",
            f"   fed the delayed input; exact {meth} discretization; "
            f"`eta_hat = [x_hat; w_hat; w_hat'; ...]`, r = {r}),",
            "2. predict   `x_hat(t_k + Dt) = Psi(Dt) eta_hat + sum_j Gamma_u,j u_(k-d+j)`, "
            f"j = 0..{N - 1}",
            f"   (DOBP (5.14b)/(5.16), Dt = {Dt}, input delay h = {h} = {dl} samples),",
            f"3. control   `u_k = clamp(K {z}, u_min, u_max)`  (FSA law (5.19)),",
            f"   limits: {lim},",
            "4. propagate `zeta = Phi eta_hat + (Gamma_1 - Gamma_2) y_k`, shift the input "
            "buffer",
            "   (drop u_(k-1-d), append u_prev), remember `u_prev = u_k`.",
            "",
            f"The carried state is `eta = [zeta ({l}); u_(k-1-d), ..., u_(k-2)]` ({dl} inputs "
            f"of {m},",
            "oldest first): `Controller.initial_state(eta_hat0, u_history=...)` builds it.",
        ]
        nx_doc = (f"size of the carried state eta: ESO state (l = {l}) + {dl} past inputs of "
                  f"{m} (h / Ts)")
        title = "ESO + DOBP predictor-based controller"
    else:
        header = [
            f"Controller: high-order ESO (3.17a) with r = {r}, sampled at Ts = {Ts} ({meth} "
            "hold on y),",
            "and the DOBC law u = clamp(K eta_hat, u_min, u_max) (3.17b), K = [Kx, Kv Phi] "
            "(Thm 3.3.1).",
        ]
        steps = [
            "1. estimate  `eta_hat = eta + Gamma_u u_prev + Gamma_2 y_k`  (high-order ESO "
            "(3.17a),",
            f"   exact {meth} discretization; `eta_hat = [x_hat; w_hat; w_hat'; ...]`, "
            f"r = {r}),",
            "2. control   `u_k = clamp(K eta_hat, u_min, u_max)`  (DOBC law (3.17b), "
            "`K = [Kx, Kv Phi]`),",
            f"   limits: {lim},",
            "3. propagate `eta = Phi eta_hat + (Gamma_1 - Gamma_2) y_k`, remember "
            "`u_prev = u_k`.",
        ]
        nx_doc = "size of the carried observer state eta (l = n + (r+1) q)"
        title = "ESO + DOBC controller"
    return {
        "TITLE": title,
        "HEADER_DOC": "\n".join(f" * {line}" for line in header),
        "NX_DOC": nx_doc,
        "README_STEPS": "\n".join(steps),
    }


def _fmt_limits(v: np.ndarray | None) -> str:
    return "none" if v is None else "[" + ", ".join(f"{x:.17g}" for x in v) + "]"


def generate_c(
    controller: AnyController,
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
    controller : Controller
        A sampled controller (``dobsym.controller(..., Ts=...)``); its ``u_min``/``u_max`` are
        applied inside the step.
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
    ctrl = _check_controller(controller)
    name = _check_name(name)
    check_choice("precision", precision, ("double", "float"))
    step, d, _ = _sampled(ctrl)
    if not step.is_a("SXFunction"):
        step = step.expand()  # pragma: no cover - controller() builds SX already
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from . import __version__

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
        **_docs(ctrl, d),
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


# --------------------------------------------------------------------------- closed-loop trace


def _zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    import scipy.linalg

    n, k = B.shape
    M = np.zeros((n + k, n + k))
    M[:n, :n] = A * Ts
    M[:n, n:] = B * Ts
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def _default_disturbance(horizon: float, q: int) -> Callable[[float], np.ndarray]:
    t_on, rise = 0.1 * horizon, 0.05 * horizon
    omega = 2 * np.pi * 3.0 / horizon

    def w(t: float) -> np.ndarray:
        s = np.clip((t - t_on) / rise, 0.0, 1.0)
        smooth = s * s * (3 - 2 * s)
        return np.array([smooth + 0.5 * np.sin(omega * t + j) for j in range(q)])

    return w


def record_trace(
    controller: AnyController,
    steps: int = 1000,
    *,
    disturbance: Callable[[float], object] | None = None,
    x0: ArrayLike | None = None,
    noise: float = 0.0,
    seed: int = 0,
) -> ClosedLoopTrace:
    """Run the sampled controller in closed loop with its linear design model (2.8).

    The plant ``x' = A x + Bu u + Bw w`` is discretized exactly with u and w held over each
    period; for a :class:`~dobsym.PredictorController` the plant sees the input
    delayed by h = d Ts (5.1), ``u(t) = u_{k-d}`` on [t_k, t_{k+1}) (zero before t = 0);
    ``y_k = Cy x_k`` (plus white noise of standard deviation ``noise``); the controller
    ``step`` closes the loop, fed the input it applied. The default disturbance is a smooth step
    at 10 % of the horizon plus a sinusoid of three periods per horizon in every channel.
    """
    ctrl = _check_controller(controller)
    N = check_nonneg_int("steps", steps)
    if N == 0:
        raise ModelError("steps must be at least 1; got 0")
    model = ctrl.eso.model
    n, m, q, p, l = model.n, model.m, model.q, model.p, ctrl.state_size
    register = [np.zeros(m) for _ in range(ctrl.delay_samples
                                           if isinstance(ctrl, PredictorController) else 0)]
    step, _, Ts = _sampled(ctrl)
    Ad, Bd = _zoh(model.A, np.hstack([model.Bu, model.Bw]), Ts)
    wfun = disturbance if disturbance is not None else _default_disturbance(N * Ts, q)
    x = np.zeros(n) if x0 is None else as_vector("x0", x0, size=n)
    rng = np.random.default_rng(seed)
    out: dict[str, list[Any]] = {
        k: [] for k in ("t", "x", "w", "y", "u_prev", "eta", "u", "eta_next", "sat")
    }
    eta = np.zeros(l)
    u_prev = np.zeros(m)
    for k in range(N):
        t = k * Ts
        w = as_vector("disturbance(t)", np.atleast_1d(np.asarray(wfun(t), dtype=float)),
                      size=q)
        y = model.Cy @ x + (noise * rng.standard_normal(p) if noise else 0.0)
        eta_next, u = (np.asarray(v, dtype=float).reshape(-1) for v in step(eta, y, u_prev))
        if isinstance(ctrl, PredictorController):
            u_raw = np.asarray(ctrl.law(eta, y, u_prev), dtype=float).reshape(-1)
        else:
            estimate = ctrl.estimate
            if estimate is None:  # set on every sampled Controller
                raise RuntimeError("internal: a sampled controller without estimate")
            u_raw = ctrl.K @ np.asarray(estimate(eta, y, u_prev), dtype=float).reshape(-1)
        for key, val in (("t", t), ("x", x), ("w", w), ("y", y), ("u_prev", u_prev),
                         ("eta", eta), ("u", u), ("eta_next", eta_next)):
            out[key].append(val)
        out["sat"].append(bool(np.any(np.abs(u - u_raw) > 1e-12 * (1 + np.abs(u_raw)))))
        register.append(u)
        x = Ad @ x + Bd @ np.concatenate([register.pop(0), w])
        eta, u_prev = eta_next, u
    arrays = {k: np.array(v) for k, v in out.items()}
    for a in arrays.values():
        a.flags.writeable = False
    return ClosedLoopTrace(
        t=arrays["t"], x=arrays["x"], w=arrays["w"], y=arrays["y"], u_prev=arrays["u_prev"],
        eta=arrays["eta"], u=arrays["u"], eta_next=arrays["eta_next"], saturated=arrays["sat"],
    )


# --------------------------------------------------------------------------- round-off bound


def _gamma(k: int, eps: float) -> float:
    return k * eps / (1 - k * eps)


def _abs_power_sum(Phi: np.ndarray, *, max_terms: int = 1_000_000) -> np.ndarray:
    """sum_{i >= 0} |Phi^i| (entrywise), to relative accuracy 1e-6; inf if Phi is not Schur."""
    rho = float(max(abs(np.linalg.eigvals(Phi))))
    if rho >= 1.0:
        return np.full(Phi.shape, np.inf)
    S = np.eye(Phi.shape[0])
    P = np.eye(Phi.shape[0])
    for _ in range(max_terms):
        P = Phi @ P
        a = np.abs(P)
        S += a
        if a.max() / (1 - rho) <= 1e-6 * S.max():
            break
    return S


def roundoff_bound(
    controller: AnyController, trace: ClosedLoopTrace, precision: Precision
) -> tuple[np.ndarray, np.ndarray]:
    """First-order a priori bound on |C - Python| for u and for the carried state eta.

    Standard model of floating-point arithmetic (Higham, *Accuracy and Stability of Numerical
    Algorithms*, Sec. 3.1): a sum of k products computed in unit roundoff eps, with the inputs
    and the constants rounded to the working type, errs by at most gamma_{k+2} times the sum of
    the absolute products, gamma_k = k eps / (1 - k eps). Along the trace (inputs y_k, u_prev_k
    fed to both) the state error obeys e_{k+1} = Phi (e_k + d1_k) + d2_k, so
    |e_k| <= sum_i |Phi^i| max_j (|Phi| |d1_j| + |d2_j|); u = clamp(K eta_hat) adds |K| |d1| and
    the rounding of K eta_hat and of the limits (the clamp is 1-Lipschitz). The unit roundoff
    of the Python reference (double) is added to that of the C build.

    Returns
    -------
    bound_u : ndarray (m,)
    bound_eta : ndarray (l,)
    """
    check_choice("precision", precision, ("double", "float"))
    ctrl = _check_controller(controller)
    eps = _UNIT_ROUNDOFF[precision] + _UNIT_ROUNDOFF["double"]
    if isinstance(ctrl, PredictorController):
        return _predictor_roundoff_bound(ctrl, trace, eps)
    _, d, _ = _sampled(ctrl)
    l, m, p = ctrl.eso.l, ctrl.eso.m, ctrl.eso.p
    Phi, Gu, G2 = d.Phi, d.Gamma_u, d.Gamma_2
    Gy = d.Gamma_1 - d.Gamma_2
    aPhi, aGu, aG2, aGy, aK = (np.abs(M) for M in (Phi, Gu, G2, Gy, ctrl.K))
    eta_hat = trace.eta + trace.u_prev @ Gu.T + trace.y @ G2.T
    mag1 = np.abs(trace.eta) + np.abs(trace.u_prev) @ aGu.T + np.abs(trace.y) @ aG2.T
    d1 = _gamma(1 + m + p + 2, eps) * mag1  # (N, l)
    d2 = _gamma(l + p + 2, eps) * (np.abs(eta_hat) @ aPhi.T + np.abs(trace.y) @ aGy.T)
    c = d1 @ aPhi.T + d2
    E = _abs_power_sum(Phi) @ c.max(axis=0)
    du = (E + d1.max(axis=0)) @ aK.T + _gamma(l + 2, eps) * (np.abs(eta_hat) @ aK.T).max(axis=0)
    for lim in (ctrl.u_min, ctrl.u_max):
        if lim is not None:
            du = du + eps * np.abs(lim)
    return du, E


def _predictor_roundoff_bound(
    ctrl: PredictorController, trace: ClosedLoopTrace, eps: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`roundoff_bound` for the ESO + DOBP step: the ESO part as above with the delayed
    input v_k = u_{k-1-d} in place of u_prev; the input buffer only copies (rounded) inputs; the
    prediction x_pred = Psi eta_hat + sum_j G_j u_j is a sum of l + N m products, to which the
    propagated estimate error adds |Psi| |e_hat|, and u = clamp(K z) one more sum."""
    d = ctrl.discrete
    l, m, p, n = ctrl.eso.l, ctrl.eso.m, ctrl.eso.p, ctrl.eso.n
    D, N = ctrl.delay_samples, ctrl.horizon_samples
    Phi, Gu, G2 = d.Phi, d.Gamma_u, d.Gamma_2
    Gy = d.Gamma_1 - d.Gamma_2
    aPhi, aGu, aG2, aGy = (np.abs(M) for M in (Phi, Gu, G2, Gy))
    zeta = trace.eta[:, :l]
    window = np.concatenate([trace.eta[:, l:].reshape(-1, D, m), trace.u_prev[:, None, :]],
                            axis=1)  # (T, d + 1, m): u_{k-1-d}, ..., u_{k-1}
    v = window[:, 0]
    eta_hat = zeta + v @ Gu.T + trace.y @ G2.T
    mag1 = np.abs(zeta) + np.abs(v) @ aGu.T + np.abs(trace.y) @ aG2.T
    d1 = _gamma(1 + m + p + 2, eps) * mag1 + np.abs(v) @ aGu.T * eps  # v rounded to the type
    d2 = _gamma(l + p + 2, eps) * (np.abs(eta_hat) @ aPhi.T + np.abs(trace.y) @ aGy.T)
    E = _abs_power_sum(Phi) @ (d1 @ aPhi.T + d2).max(axis=0)
    e_hat = E + d1.max(axis=0)  # bound on the error of eta_hat (l,)
    P = ctrl.predictor
    aPsi = np.abs(P.Psi)
    aG = np.abs(P.input_gains(ctrl.Ts))  # (N, n, m)
    U = window[:, 1 : N + 1]  # (T, N, m)
    mag_x = np.abs(eta_hat) @ aPsi.T + np.einsum("jnm,tjm->tn", aG, np.abs(U))
    e_x = aPsi @ e_hat + _gamma(l + N * m + 2, eps) * mag_x.max(axis=0) \
        + eps * np.einsum("jnm,jm->n", aG, np.abs(U).max(axis=0))
    x_pred = eta_hat @ P.Psi.T + np.einsum("jnm,tjm->tn", P.input_gains(ctrl.Ts), U)
    if ctrl.K.shape[1] == n:
        e_z, z = e_x, x_pred
    else:
        import scipy.linalg

        ahead = scipy.linalg.expm(ctrl.eso.A[n:, n:] * P.horizon)
        e_z = np.concatenate([e_x, np.abs(ahead) @ e_hat[n:]
                              + _gamma(l - n + 2, eps) * (np.abs(eta_hat[:, n:])
                                                          @ np.abs(ahead).T).max(axis=0)])
        z = np.hstack([x_pred, eta_hat[:, n:] @ ahead.T])
    aK = np.abs(ctrl.K)
    du = aK @ e_z + _gamma(ctrl.K.shape[1] + 2, eps) * (np.abs(z) @ aK.T).max(axis=0)
    for lim in (ctrl.u_min, ctrl.u_max):
        if lim is not None:
            du = du + eps * np.abs(lim)
    be_buf = np.tile(eps * np.abs(trace.u_prev).max(axis=0), D)
    return du, np.concatenate([E, be_buf])


# --------------------------------------------------------------------------- build and run


def _make(pkg: CPackage, target: str, *, cflags: str, cc: str, make: str) -> str:
    cmd = [make, "-B", "-C", str(pkg.out_dir), f"CC={cc}", f"CFLAGS={cflags}", target]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except FileNotFoundError as exc:
        raise CBuildError(f"cannot run {make!r}: {exc}", status=None) from exc
    log = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise CBuildError(
            f"building {target!r} of {pkg.name} failed (make exit status {proc.returncode}):\n"
            f"{log}", status=proc.returncode, log=log)
    return log


def _fmt_rows(rows: np.ndarray) -> str:
    return "\n".join(" ".join(repr(float(v)) for v in row) for row in rows) + "\n"


def run_c(
    package: CPackage,
    y: ArrayLike,
    *,
    u_applied: ArrayLike | None = None,
    eta0: ArrayLike | None = None,
    u_prev0: ArrayLike | None = None,
    cflags: str = STRICT_CFLAGS,
    cc: str = "gcc",
    make: str = "make",
    wrapper: tuple[str, ...] = (),
) -> CRun:
    """Run the compiled C step on the samples ``y`` (N, p) through the C harness.

    With ``u_applied`` (N, m), ``<name>_set_applied_input`` is called with row k before step k
    (replay of a recorded trace); without it the step feeds back its own output. ``eta0`` and
    ``u_prev0`` set the initial state (zeros by default). Non-finite entries of ``y`` are
    passed through (they exercise the error path). ``wrapper`` prefixes the command (e.g.
    ``("valgrind", "--error-exitcode=99")``). The harness is (re)built with ``cflags``.
    """
    Y = np.atleast_2d(np.asarray(y, dtype=float))
    if Y.shape[1] != package.ny:
        raise ModelError(f"y must have {package.ny} columns (p = {package.ny}); got {Y.shape}")
    N = Y.shape[0]
    e0 = np.zeros(package.nx) if eta0 is None else as_vector(
        "eta0", eta0, size=package.nx)
    u0 = np.zeros(package.nu) if u_prev0 is None else as_vector(
        "u_prev0", u_prev0, size=package.nu)
    mode = "own"
    lines = Y
    if u_applied is not None:
        U = np.atleast_2d(np.asarray(u_applied, dtype=float))
        if U.shape != (N, package.nu):
            raise ModelError(f"u_applied must have shape {(N, package.nu)}; got {U.shape}")
        lines = np.hstack([Y, U])
        mode = "replay"
    harness = package.out_dir / "harness.c"
    harness.write_text(_fill(_template("harness.c.in"), {
        "NAME": package.name, "UPPER": package.name.upper()}), encoding="utf-8")
    _make(package, "harness", cflags=cflags, cc=cc, make=make)
    exe = package.out_dir / f"{package.name}_harness"
    text = _fmt_rows(np.concatenate([e0, u0])[None, :]) + _fmt_rows(lines)
    proc = subprocess.run([*wrapper, str(exe), mode], input=text, capture_output=True,
                          text=True, timeout=600)
    if proc.returncode != 0:
        raise CBuildError(f"the harness of {package.name} failed (exit status "
                          f"{proc.returncode}):\n{proc.stderr[-4000:]}", status=proc.returncode,
                          log=proc.stderr)
    out = np.array([[float(v) for v in row.split()] for row in proc.stdout.splitlines()])
    out = out.reshape(N, 1 + package.nu + package.nx)
    return CRun(rc=out[:, 0].astype(int), u=out[:, 1 : 1 + package.nu],
                eta=out[:, 1 + package.nu :])


def _rel(diff: np.ndarray, ref: np.ndarray) -> np.ndarray:
    peak = np.abs(ref).max(axis=0)
    dmax = diff.max(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(peak > 0, dmax / np.where(peak > 0, peak, 1.0),
                        np.where(dmax > 0, np.inf, 0.0))


def verify_c(
    controller: AnyController,
    out_dir: str | os.PathLike[str],
    *,
    steps: int = 1000,
    name: str = "dobsym_controller",
    precision: Precision = "double",
    trace: ClosedLoopTrace | None = None,
    cflags: str = STRICT_CFLAGS,
    cc: str = "gcc",
    make: str = "make",
) -> CVerification:
    """Generate, build and run the C step; compare it with the Python/CasADi step.

    The package is (re)generated into ``out_dir`` by :func:`generate_c` (so what is verified is
    what ships), built through its Makefile with ``make CFLAGS=<cflags>`` (warnings are errors
    by default) together with the harness, and fed the samples and applied inputs of a recorded
    closed-loop trace (``trace``, or :func:`record_trace` of ``steps`` samples). Its u and
    carried state are compared with those of ``controller.step`` along the trace.

    Returns
    -------
    CVerification
        ``passed`` when a double build agrees to 1e-12 relative, or a float build stays within
        the round-off bound of :func:`roundoff_bound` entry by entry.
    """
    ctrl = _check_controller(controller)
    tr = trace if trace is not None else record_trace(ctrl, steps)
    if not isinstance(tr, ClosedLoopTrace):
        raise ArgumentTypeError(f"trace must be a ClosedLoopTrace; got {type(tr).__name__}")
    if not np.all(np.isfinite(tr.y)):
        raise ModelError("the trace must be finite (NaN/Inf samples are tested with run_c)")
    if shutil.which(cc) is None:
        raise CBuildError(f"the C compiler {cc!r} was not found on PATH")
    pkg = generate_c(ctrl, out_dir, name=name, precision=precision)
    log = _make(pkg, "all", cflags=cflags, cc=cc, make=make)
    run = run_c(pkg, tr.y, u_applied=tr.u_prev, eta0=tr.eta[0], u_prev0=tr.u_prev[0],
                cflags=cflags, cc=cc, make=make)
    if np.any(run.rc != 0):
        k = int(np.flatnonzero(run.rc != 0)[0])
        raise CBuildError(f"the C step returned error {run.rc[k]} at sample {k} of a finite "
                          "trace", status=int(run.rc[k]))
    du = np.abs(run.u - tr.u)
    de = np.abs(run.eta - tr.eta_next)
    rel = np.concatenate([_rel(du, tr.u), _rel(de, tr.eta_next)])
    bu, be = roundoff_bound(ctrl, tr, precision)
    brel = np.concatenate([_rel(np.broadcast_to(bu, tr.u.shape), tr.u),
                           _rel(np.broadcast_to(be, tr.eta_next.shape), tr.eta_next)])
    max_rel = float(rel.max())
    if precision == "double":
        tol = DOUBLE_RTOL
        passed = max_rel <= tol
    else:
        tol = float(brel.max())
        passed = bool(np.all(du <= bu) and np.all(de <= be))
    return CVerification(
        package=pkg, cflags=cflags, steps=len(tr.t),
        max_abs_diff=float(max(du.max(), de.max())), max_rel_diff=max_rel,
        bound_u=bu, bound_eta=be, bound_rel=float(brel.max()), tolerance_rel=tol,
        passed=passed, saturated_steps=int(np.sum(tr.saturated)), trace=tr, c=run,
        build_log=log,
    )
