"""Closed-loop simulation of nonlinear CasADi plants with the ESO + DOBC controllers (3.17).

The plant is a CasADi Function ``plant: (x, u, d) -> x'`` in its own (absolute) coordinates,
where ``d`` are the known exogenous inputs of a scenario (rail velocity, meal glucose appearance)
that the controller does not see. The controller (:func:`dobsym.controller`) works in the design
model's deviation coordinates. :func:`simulate` maps between the two:

* the plant receives ``u_op + sat(u)``, where ``u`` is the controller's output, ``sat`` the
  plant-side actuator limits (``actuator_min``/``actuator_max``, model coordinates) and ``u_op``
  the operating input;
* the controller receives ``y = measure(x)``, by default ``g(x) - g(x_op)`` for a
  :class:`~dobsym.examples.CaseStudy` (its ``g``) or ``Cy (x - x_op)`` for a bare Function;
* the controlled output (for the cost (2.9) and the plots) is ``z = output(x)``, by default
  ``h(x) - h(x_op)`` or ``Cz (x - x_op)``.

Sampled-data controllers (``controller.Ts`` set) run at their period with a zero-order hold on u;
an input delay ``h`` of the design model (``model.delay``) delays the held input by h (a delay
that is not a multiple of Ts switches the input in the middle of a period). Continuous-time
controllers (``Ts=None``) are integrated together with the plant on an output grid ``dt``.

The plant is integrated between samples by a CasADi integrator (CVODES, BDF with relative
tolerance ``rtol`` and absolute tolerance ``atol``, by default 1e-8 and 1e-10; or fixed-step RK4
with ``substeps`` steps per sampling period), and the whole loop is one compiled CasADi
Function: the step over one sampling period (plant integration with the held input composed with
``controller.step``) repeated by ``mapaccum`` over the horizon. A state that leaves its ``bounds``
or becomes non-finite freezes the loop (the integrator is no longer called) and
:class:`SimulationDiverged` reports when and which state left which bound.

With RK4 the step is one expanded SX Function, which ``compile=True`` (or a compiler command)
JIT-compiles to C with CasADi's shell compiler (``-O2``): the same operations in the same order,
without the virtual machine's per-operation overhead. The compiled code is cached for the
process (keyed on the serialized step and the compiler), so repeated runs of the same loop
compile once; the temporary ``.c``/``.so`` files live in a private temporary directory that is
removed after loading. CVODES cannot be generated as C and always runs in the virtual machine.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import tempfile
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, TypeVar, cast

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ._controller import Controller
from ._validation import as_matrix, as_vector, check_choice, check_instance, check_positive
from .errors import ArgumentTypeError, ModelError, SolverError

__all__ = ["SimulationDiverged", "SimulationResult", "simulate"]

_Sym = TypeVar("_Sym", ca.SX, ca.MX)  # saturation keeps the symbol class
_INTEGRATORS = ("cvodes", "rk")
_CHUNK = 2000  # steps per compiled mapaccum call
_JIT_FLAGS = ("-O2",)
# (compiler, sha256 of the step) -> (compiled step, its mapaccum loops by length)
_JIT_CACHE: dict[tuple[str, str], tuple[ca.Function, dict[int, ca.Function]]] = {}
_JIT_CACHE_SIZE = 16


class SimulationDiverged(SolverError):
    """A closed-loop run left the admissible state region (or the integrator failed).

    Attributes
    ----------
    t : float
        Time of the first sample outside the bounds (or start of the failed period).
    state : str
        Name of the offending state (``""`` when the integrator failed).
    value : float
        Its value at ``t`` (NaN when unknown).
    bound : tuple of float
        The (lower, upper) bound it left.
    result : SimulationResult
        The run up to and including the offending sample.
    """

    def __init__(self, message: str, *, t: float, state: str, value: float,
                 bound: tuple[float, float], result: SimulationResult) -> None:
        super().__init__(message, status="diverged")
        self.t = t
        self.state = state
        self.value = value
        self.bound = bound
        self.result = result


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """A closed-loop run. Trajectories are time-major: one row per sample instant ``t[k]``.

    Attributes
    ----------
    t : ndarray (N+1,)
        Sample instants (the output grid ``dt`` for continuous controllers).
    x : ndarray (N+1, nx)
        Plant state, absolute (plant) coordinates.
    y : ndarray (N+1, p)
        Measurements fed to the controller (model coordinates).
    u : ndarray (N+1, m)
        Input applied to the plant from ``t[k]`` on, model coordinates (after the actuator
        limits and the input delay); the plant receives ``u_op + u``.
    u_command : ndarray (N+1, m)
        The controller's output at ``t[k]`` (clamped by its own ``u_min``/``u_max``): the input
        its observer is fed.
    eta_hat : ndarray (N+1, l)
        The ESO estimate [x_hat; w_hat; w_hat'; ...] of (3.17a) at ``t[k]``.
    x_hat : ndarray (N+1, n)
        Estimated model state.
    w_hat : ndarray (N+1, r+1, q)
        ``w_hat[:, i, :]`` is the estimate of the i-th derivative of the disturbance.
    z : ndarray (N+1, nz)
        Controlled output (model coordinates).
    d : ndarray (N+1, nd)
        Exogenous plant input at ``t[k]``.
    x_op, u_op : ndarray
        Operating point used for the coordinate maps.
    Ts : float or None
        Controller period (None: continuous controller, ``t`` is the output grid).
    metrics : Mapping[str, float]
        ``cost`` (2.9), ``int_zz`` = int z'z dt, ``int_uRu`` = int u'Ru dt (applied input,
        integrated with the plant), and per component ``peak_z[i]``/``rms_z[i]`` (z),
        ``peak_u[j]``/``rms_u[j]``/``int_u[j]`` (applied u). ``cost`` is present when gamma is
        known (given or from ``controller.design``).
    state_names : tuple of str
    time_unit : str
    diagnostics : Mapping[str, object]
        How the run was made: ``integrator`` (method and tolerance), ``compiled`` (whether the
        step ran as JIT-compiled C), ``build_time`` (building the CasADi Functions and the
        mapaccum loops, s), ``compile_time`` (C generation and compilation, s; 0 when cached or
        not compiled) and ``run_time`` (the loop itself, s).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    u_command: np.ndarray
    eta_hat: np.ndarray
    x_hat: np.ndarray
    w_hat: np.ndarray
    z: np.ndarray
    d: np.ndarray
    x_op: np.ndarray
    u_op: np.ndarray
    Ts: float | None
    metrics: Mapping[str, float]
    state_names: tuple[str, ...]
    time_unit: str = "s"
    diagnostics: Mapping[str, object] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def u_abs(self) -> np.ndarray:
        """Applied input in plant coordinates, ``u_op + u`` (N+1, m)."""
        return self.u + self.u_op

    @property
    def x_dev(self) -> np.ndarray:
        """Plant state as deviation from the operating point, ``x - x_op`` (N+1, nx)."""
        return self.x - self.x_op

    def plot(self, *, axes: Sequence[Any] | None = None, label: str | None = None,
             title: str | None = None) -> Any:
        """Draw the standard panels: controlled output z, applied input u, disturbance estimate.

        Pass the ``axes`` (three Axes) of a previous call to overlay runs; returns the Figure.
        Signals are in model (deviation) coordinates.
        """
        if axes is None:
            import matplotlib.pyplot as plt

            fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7), layout="constrained")
        else:
            if len(axes) != 3:
                raise ModelError(f"axes must hold 3 Axes; got {len(axes)}")
            fig = axes[0].figure
        tu = self.time_unit
        pre = f"{label}: " if label else ""
        for i in range(self.z.shape[1]):
            axes[0].plot(self.t, self.z[:, i], label=f"{pre}z[{i}]" if self.z.shape[1] > 1
                         else (label or "z"))
        for j in range(self.u.shape[1]):
            lines = axes[1].step(self.t, self.u[:, j], where="post",
                                 label=f"{pre}u[{j}] applied" if self.u.shape[1] > 1
                                 else (f"{pre}u applied" if label else "u applied"))
            if not np.allclose(self.u_command[:, j], self.u[:, j]):
                axes[1].step(self.t, self.u_command[:, j], where="post", ls="--",
                             color=lines[0].get_color(), label=f"{pre}u[{j}] commanded")
        q = self.w_hat.shape[2]
        for i in range(q):
            axes[2].plot(self.t, self.w_hat[:, 0, i],
                         label=f"{pre}w_hat[{i}]" if q > 1 else (label or "w_hat"))
        axes[0].set_ylabel("z (deviation)")
        axes[1].set_ylabel("u (deviation)")
        axes[2].set_ylabel("estimated w")
        axes[2].set_xlabel(f"t [{tu}]")
        for ax in axes:
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize="small")
        if title:
            axes[0].set_title(title)
        return fig


def _coordinate_map(name: str, fun: object, case_fun: ca.Function | None, C: np.ndarray,
                    xs: ca.SX, xop: np.ndarray, n: int) -> ca.SX:
    """y (or z) in model coordinates as an SX expression of the plant state ``xs``.

    A user map ``fun`` wins; else the case study's output function minus its value at the
    operating point; else ``C (x - x_op)``, which needs the plant to have the model's n states.
    """
    if fun is not None:
        return _as_sym_fun(name, fun, xs)
    if case_fun is not None:
        return ca.vec(case_fun(xs) - case_fun(ca.DM(xop)))
    if xs.numel() != n:
        raise ModelError(f"the plant has {xs.numel()} states but the model n = {n}: pass "
                         f"{name}=")
    return ca.mtimes(ca.DM(C), xs - ca.DM(xop))


def _as_sym_fun(name: str, fun: object, x: ca.SX) -> ca.SX:
    try:
        out = fun(x)  # type: ignore[operator]
    except Exception as exc:
        raise ArgumentTypeError(
            f"{name} must be a casadi.Function or a callable on CasADi symbols; calling it on a "
            f"CasADi SX failed ({exc})"
        ) from exc
    if isinstance(out, dict):
        out = next(iter(out.values()))
    out = ca.SX(out) if not isinstance(out, ca.SX) else out
    return ca.vec(out)


def _exogenous_expr(exogenous: object, t: ca.SX, nd: int) -> ca.SX:
    if nd == 0:
        return ca.SX(0, 1)
    if exogenous is None:
        return ca.SX.zeros(nd)
    if callable(exogenous):
        try:
            out = exogenous(t)
        except Exception as exc:
            raise ArgumentTypeError(
                "exogenous must be a casadi.Function or a callable of the time that accepts a "
                f"CasADi symbol (use casadi functions such as ca.sin, ca.if_else); it failed "
                f"on a symbol ({exc})"
            ) from exc
        if isinstance(out, dict):
            out = next(iter(out.values()))
        expr = ca.vec(ca.SX(out) if not isinstance(out, ca.SX) else out)
        if expr.numel() == 1 and nd > 1:
            raise ModelError(f"exogenous must return {nd} values (the plant's d); got 1")
        if expr.numel() != nd:
            raise ModelError(f"exogenous must return {nd} values (the plant's d); got "
                             f"{expr.numel()}")
        return expr
    val = as_vector("exogenous", exogenous, size=nd)
    return ca.SX(ca.DM(val))


def _resolve_bounds(bounds: object, nx: int, names: tuple[str, ...]) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    lo = np.full(nx, -np.inf)
    hi = np.full(nx, np.inf)
    if bounds is None:
        return lo, hi
    if not isinstance(bounds, Mapping):
        raise ArgumentTypeError("bounds must be a mapping {state index or name: (lower, upper)}")
    for key, pair in bounds.items():
        if isinstance(key, str):
            if key not in names:
                raise ModelError(f"bounds: unknown state {key!r}; the states are {names}")
            i = names.index(key)
        elif isinstance(key, (int, np.integer)) and not isinstance(key, bool) and 0 <= key < nx:
            i = int(key)
        else:
            raise ModelError(f"bounds: state index must be in 0..{nx - 1}; got {key!r}")
        try:
            a, b = (float(v) for v in pair)
        except (TypeError, ValueError) as exc:
            raise ModelError(
                f"bounds[{key!r}] must be a pair (lower, upper); got {pair!r}"
            ) from exc
        if not a < b:
            raise ModelError(f"bounds[{key!r}]: lower must be < upper; got ({a}, {b})")
        lo[i], hi[i] = a, b
    return lo, hi


def _segment(dae: dict, plugin: str, opts: dict, substeps: int) -> ca.Function:
    """Integrate ``dae`` over tau in [0, 1]: ``(x0, p) -> (xf, qf)``.

    ``"cvodes"``: the CasADi CVODES integrator; ``"rk"``: classical RK4 with ``substeps``
    steps, written out in SX (quadratures integrated as extra states).
    """
    if plugin == "cvodes":
        return ca.integrator("plant_segment", "cvodes", dae, 0.0, 1.0, opts)
    x, p, t = dae["x"], dae["p"], dae["t"]
    nxs, nq = x.numel(), dae["quad"].numel()
    f = ca.Function("f", [x, p, t], [ca.vertcat(dae["ode"], dae["quad"])])
    x0 = ca.SX.sym("x0", nxs)
    p0 = ca.SX.sym("p", p.numel())
    h = 1.0 / substeps
    xa = ca.vertcat(x0, ca.SX.zeros(nq))
    for i in range(substeps):
        ti = i * h

        def rhs(xx: ca.SX, tt: float) -> ca.SX:
            return f(xx[:nxs], p0, tt)

        k1 = rhs(xa, ti)
        k2 = rhs(xa + 0.5 * h * k1, ti + 0.5 * h)
        k3 = rhs(xa + 0.5 * h * k2, ti + 0.5 * h)
        k4 = rhs(xa + h * k3, ti + h)
        xa = xa + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("plant_segment", [x0, p0], [xa[:nxs], xa[nxs:]], ["x0", "p"],
                       ["xf", "qf"])


def _guard(plugin: str, integ: ca.Function, hold: ca.Function, alive: ca.MX,
           *args: ca.MX) -> Sequence[ca.MX]:
    """Advance only while ``alive``: a CVODES call is skipped (Switch), RK4 is selected."""
    if plugin == "cvodes":
        # a multi-output Function call returns its outputs as a tuple (stubs: a single MX)
        return cast("Sequence[ca.MX]",
                    ca.Function.if_else("guarded_advance", integ, hold)(alive, *args))
    a, b = integ(*args), hold(*args)
    return [ca.if_else(alive, ai, bi) for ai, bi in zip(a, b, strict=True)]


def _resolve_compiler(compile: bool | str) -> str | None:
    """The compiler command of the ``compile`` option (None: run in the virtual machine)."""
    if isinstance(compile, bool):
        return (os.environ.get("CC") or "gcc").strip() if compile else None
    if isinstance(compile, str) and compile.strip():
        return compile.strip()
    raise ArgumentTypeError(f"compile must be True, False or a C compiler command (str); got "
                    f"{compile!r}")


def _jit(fn: ca.Function, compiler: str) -> tuple[ca.Function, dict[int, ca.Function], float,
                                                 str | None]:
    """JIT-compile the SX Function ``fn`` with ``compiler`` (CasADi shell compiler, -O2).

    Returns ``(function, loops, seconds, failure)``, ``loops`` the (cached) mapaccum Functions
    of the compiled step by length; on failure ``fn`` itself, no loops and the reason. The
    result is cached per process on (compiler, serialized ``fn``). Sources and objects are
    written to a fresh temporary directory (no collision between parallel or repeated runs),
    removed once the library is loaded.
    """
    key = (compiler, hashlib.sha256(fn.serialize().encode()).hexdigest())
    if key in _JIT_CACHE:
        return (*_JIT_CACHE[key], 0.0, None)
    try:
        words = shlex.split(compiler)
    except ValueError:
        words = []
    if not words or shutil.which(words[0]) is None:
        return fn, {}, 0.0, f"the C compiler {compiler!r} was not found"
    t0 = time.perf_counter()
    tmp = tempfile.mkdtemp(prefix="dobsym_jit_")
    try:
        sx = fn.sx_in()
        opts: dict[str, Any] = {
                "jit": True, "compiler": "shell", "jit_name": fn.name(), "jit_cleanup": False,
                "jit_temp_suffix": True,
                "jit_options": {"compiler": compiler, "flags": list(_JIT_FLAGS),
                                "verbose": False, "directory": tmp + os.sep, "cleanup": False}}
        out = ca.Function(fn.name(), sx, fn.call(sx), fn.name_in(), fn.name_out(), opts)
    except RuntimeError as exc:
        lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
        return fn, {}, time.perf_counter() - t0, (lines[-1] if lines else "compilation failed")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # the loaded library stays mapped
    if len(_JIT_CACHE) >= _JIT_CACHE_SIZE:
        _JIT_CACHE.pop(next(iter(_JIT_CACHE)))
    _JIT_CACHE[key] = (out, {})
    return out, _JIT_CACHE[key][1], time.perf_counter() - t0, None


def simulate(
    plant: object,
    controller: Controller,
    *,
    t_final: float,
    x0: ArrayLike | None = None,
    exogenous: object = None,
    measure: object = None,
    output: object = None,
    x_op: ArrayLike | None = None,
    u_op: ArrayLike | None = None,
    eta_hat0: ArrayLike | None = None,
    u_prev: ArrayLike | None = None,
    actuator_min: ArrayLike | None = None,
    actuator_max: ArrayLike | None = None,
    bounds: Mapping[int | str, tuple[float, float]] | None = None,
    state_names: Sequence[str] | None = None,
    gamma: float | None = None,
    R: ArrayLike | None = None,
    dt: float | None = None,
    integrator: str = "cvodes",
    rtol: float = 1e-8,
    atol: float = 1e-10,
    substeps: int = 10,
    compile: bool | str = False,
    time_unit: str = "s",
) -> SimulationResult:
    """Simulate a nonlinear plant in closed loop with an ESO + DOBC controller (3.17).

    Parameters
    ----------
    plant : casadi.Function or CaseStudy
        ``(x, u, d) -> x'`` (or ``(x, u) -> x'``) in plant coordinates. A
        :class:`~dobsym.examples.CaseStudy` supplies ``plant``, ``x_op``, ``u_op`` and its
        ``g``/``h`` for the default ``measure``/``output``.
    controller : Controller
        From :func:`dobsym.controller`; sampled (``Ts``) or continuous.
    t_final : float
        Horizon (> 0); for a sampled controller a multiple of its Ts.
    x0 : array_like (nx,), optional
        Initial plant state (plant coordinates); default ``x_op``.
    exogenous : callable, casadi.Function or array_like, optional
        ``d(t)`` for the plant (absolute time): a function evaluated on CasADi symbols, or a
        constant vector; zero by default.
    measure, output : callable or casadi.Function, optional
        ``x -> y`` and ``x -> z`` in model (deviation) coordinates; see the module docstring
        for the defaults.
    x_op, u_op : array_like, optional
        Operating point (default: the case study's, else zero).
    eta_hat0 : array_like (l,), optional
        Initial ESO estimate (default zero: the operating point, no disturbance).
    u_prev : array_like (m,), optional
        Input applied before t = 0 (model coordinates; default zero).
    actuator_min, actuator_max : array_like (m,), optional
        Plant-side actuator limits in model coordinates, applied after the controller. A
        controller built with the same ``u_min``/``u_max`` feeds its observer the applied
        input; one built without them feeds the unsaturated command.
    bounds : mapping, optional
        ``{state index or name: (lower, upper)}`` in plant coordinates; leaving a bound (or a
        non-finite state) stops the run with :class:`SimulationDiverged`.
    state_names : sequence of str, optional
        Names of the plant states for messages (default ``x[0]``, ``x[1]``, ...).
    gamma, R : optional
        Weights of the cost (2.9) ``int z'z + gamma u'Ru dt``; default from
        ``controller.design`` (R = I when there is none).
    dt : float, optional
        Output grid of a continuous controller (default ``t_final / 1000``).
    integrator : {"cvodes", "rk"}
        CVODES with ``rtol``/``atol``, or fixed-step RK4 with ``substeps`` steps per period.
    compile : bool or str
        JIT-compile the RK4 loop step to C (same trajectory, several times faster per step;
        compiling costs about half a second once per loop and process). ``True`` uses ``$CC``
        or ``gcc``; a string is the compiler command (``"clang"``, ``"/usr/bin/gcc-12"``).
        Default False: the CasADi virtual machine, no compiler needed. When the compiler is
        missing or fails, a RuntimeWarning is issued and the run continues uncompiled
        (``result.diagnostics["compiled"]`` tells). Only with ``integrator="rk"``.
    time_unit : str
        Label of the time axis in plots.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError, TypeError
        Bad shapes, ``t_final <= 0``, a horizon that is not a multiple of Ts, bad options.
    SimulationDiverged
        A state left its bounds or became non-finite, or the integrator failed.
    """
    from .examples._base import CaseStudy

    t_start = time.perf_counter()
    check_instance("controller", controller, Controller, what="dobsym Controller")
    eso = controller.eso
    model = eso.model
    n, m, p, l, q, r = eso.n, eso.m, eso.p, eso.l, eso.q, eso.r
    case = plant if isinstance(plant, CaseStudy) else None
    fplant = case.plant if case is not None else plant
    if not isinstance(fplant, ca.Function):
        raise ArgumentTypeError(f"plant must be a casadi.Function (x, u, d) -> xdot or a "
                                f"CaseStudy; got {type(plant).__name__}")
    if fplant.n_in() not in (2, 3) or fplant.n_out() < 1:
        raise ModelError(f"plant must have inputs (x, u[, d]) and output xdot; got "
                         f"{fplant.n_in()} inputs")
    nx = fplant.numel_in(0)
    if fplant.numel_in(1) != m:
        raise ModelError(f"the plant's input u must have {m} entries (m = {m} of the "
                         f"controller); got {fplant.numel_in(1)}")
    if fplant.numel_out(0) != nx:
        raise ModelError(f"the plant's output xdot must have {nx} entries (nx = {nx}); got "
                         f"{fplant.numel_out(0)}")
    nd = fplant.numel_in(2) if fplant.n_in() == 3 else 0
    T_end = check_positive("t_final", t_final)
    check_choice("integrator", integrator, _INTEGRATORS)
    rtol_ = check_positive("rtol", rtol)
    atol_ = check_positive("atol", atol)
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ModelError(f"substeps must be a positive integer; got {substeps!r}")
    compiler = _resolve_compiler(compile)
    if compiler is not None and integrator != "rk":
        raise ModelError("compile needs integrator='rk': CVODES cannot be generated as C "
                         "(use compile=False, or integrator='rk' with enough substeps)")

    def _vec(name: str, v: ArrayLike | None, size: int, default: np.ndarray) -> np.ndarray:
        return default.copy() if v is None else as_vector(name, v, size=size)

    xop = _vec("x_op", x_op, nx, np.array(case.x_op) if case is not None else np.zeros(nx))
    uop = _vec("u_op", u_op, m, np.array(case.u_op) if case is not None else np.zeros(m))
    x_init = _vec("x0", x0, nx, xop)
    names = tuple(f"x[{i}]" for i in range(nx)) if state_names is None else tuple(state_names)
    if len(names) != nx:
        raise ModelError(f"state_names must have {nx} entries; got {len(names)}")
    lo_b, hi_b = _resolve_bounds(bounds, nx, names)
    if np.any(x_init < lo_b) or np.any(x_init > hi_b):
        i = int(np.argmax((x_init < lo_b) | (x_init > hi_b)))
        raise ModelError(f"x0: the state {names[i]} = {x_init[i]:.6g} is outside its bound "
                         f"[{lo_b[i]:.6g}, {hi_b[i]:.6g}]")
    a_lo = None if actuator_min is None else as_vector(
        "actuator_min", np.broadcast_to(actuator_min, (m,)), size=m)
    a_hi = None if actuator_max is None else as_vector(
        "actuator_max", np.broadcast_to(actuator_max, (m,)), size=m)
    gamma_: float | None
    if gamma is None and controller.design is not None:
        gamma_ = float(controller.design.gamma)
    else:
        gamma_ = None if gamma is None else check_positive("gamma", gamma)
    if R is not None:
        R_ = as_matrix("R", R, rows=m, cols=m, rows_label=f"m = {m}")
    elif controller.design is not None:
        R_ = np.array(controller.design.R)
    else:
        R_ = np.eye(m)

    # --- coordinate maps (symbolic) ---------------------------------------------------------
    xs = ca.SX.sym("x", nx)
    y_expr = _coordinate_map("measure", measure, case.g if case is not None else None,
                             model.Cy, xs, xop, n)
    if y_expr.numel() != p:
        raise ModelError(f"measure must return {p} values (p = {p} of the ESO); got "
                         f"{y_expr.numel()}")
    z_expr = _coordinate_map("output", output, case.h if case is not None else None,
                             model.Cz, xs, xop, n)
    nz = z_expr.numel()
    meas_f = ca.Function("measure", [xs], [y_expr], ["x"], ["y"])
    out_f = ca.Function("output", [xs], [z_expr], ["x"], ["z"])
    ts = ca.SX.sym("t")
    d_f = ca.Function("exogenous", [ts], [_exogenous_expr(exogenous, ts, nd)], ["t"], ["d"])
    if nd and not np.all(np.isfinite(np.array(d_f(0.0)))):
        raise ModelError("exogenous gives non-finite values at t = 0 (was it written with numpy "
                         "instead of casadi operations?)")

    def sat(u: _Sym) -> _Sym:
        if a_lo is not None:
            u = ca.fmax(u, ca.DM(a_lo))
        if a_hi is not None:
            u = ca.fmin(u, ca.DM(a_hi))
        return u

    def plant_rhs(x: ca.SX, ua: ca.SX, t: ca.SX) -> ca.SX:
        args = [x, ca.DM(uop) + ua] + ([d_f(t)] if nd else [])
        return fplant(*args)

    def quad_rhs(x: ca.SX, ua: ca.SX) -> ca.SX:
        z = out_f(x)
        return ca.vertcat(z**2, ua**2, ca.mtimes([ua.T, ca.DM(R_), ua]), ua)

    nquad = nz + 2 * m + 1
    if controller.Ts is None:
        if model.delay > 0:
            raise ModelError("an input delay with a continuous-time controller is not "
                             "supported; use a sampled controller (controller(..., Ts=...))")
        period = T_end / 1000 if dt is None else check_positive("dt", dt)
    else:
        period = controller.Ts
        if dt is not None:
            raise ModelError("dt is the output grid of continuous controllers; a sampled "
                             "controller runs at its Ts")
    N = int(round(T_end / period))
    if N < 1 or abs(N * period - T_end) > 1e-9 * max(T_end, period):
        what = "Ts" if controller.Ts is not None else "dt"
        raise ModelError(f"t_final = {T_end:.6g} must be a positive multiple of {what} = "
                         f"{period:.6g}")

    # --- integrator over one segment, time scaled to [0, 1] ---------------------------------
    opts: dict[str, Any] = {}
    plugin = "cvodes" if integrator == "cvodes" else "rk"
    if plugin == "cvodes":
        opts.update({"abstol": atol_, "reltol": rtol_, "max_num_steps": 100000,
                     "disable_internal_warnings": True})

    tau = ca.SX.sym("tau")
    t0s = ca.SX.sym("t0")
    hs = ca.SX.sym("h")
    if controller.Ts is None:
        eta_s = ca.SX.sym("eta", l)
        state = ca.vertcat(xs, eta_s)
        u_cmd = controller.output(eta_s)
        ua = sat(u_cmd)
        t_abs = t0s + hs * tau
        ode = hs * ca.vertcat(plant_rhs(xs, ua, t_abs),
                              controller.rhs(eta_s, meas_f(xs), u_cmd))
        dae = {"x": state, "p": ca.vertcat(t0s, hs), "t": tau, "ode": ode,
               "quad": hs * quad_rhs(xs, ua)}
        seg = _segment(dae, plugin, opts, int(substeps))
        ns = nx + l
    else:
        ua_s = ca.SX.sym("ua", m)
        t_abs = t0s + hs * tau
        dae = {"x": xs, "p": ca.vertcat(ua_s, t0s, hs), "t": tau,
               "ode": hs * plant_rhs(xs, ua_s, t_abs), "quad": hs * quad_rhs(xs, ua_s)}
        seg = _segment(dae, plugin, opts, int(substeps))
        D = int(np.floor(model.delay / period + 1e-9))
        frac = model.delay - D * period
        if frac < 1e-9 * period:
            frac = 0.0
        ns = nx + l + (D + 1) * m

    # --- one sampling step, symbolic in MX ---------------------------------------------------
    S = ca.MX.sym("s", ns)
    tk = ca.MX.sym("t_k")
    X = S[:nx]
    lo_dm, hi_dm = ca.DM(lo_b), ca.DM(hi_b)
    finite = ca.logic_and(X == X, ca.fabs(X) < np.inf)
    inside = ca.logic_and(X >= lo_dm, X <= hi_dm)
    alive = ca.mmin(ca.logic_and(finite, inside))
    if controller.Ts is None:
        E = S[nx:]
        y_k = meas_f(X)
        u_k = controller.output(E)
        ua_k = sat(u_k)
        eta_hat_k = E
        Xm = ca.MX.sym("xi", ns)
        Tm = ca.MX.sym("t0")
        res = seg(x0=Xm, p=ca.vertcat(Tm, period))
        integ = ca.Function("advance", [Xm, Tm], [res["xf"], res["qf"]])
        hold = ca.Function("hold", [Xm, Tm], [Xm, ca.MX.zeros(nquad)])
        s_next, qk = _guard(plugin, integ, hold, alive, S, tk)
    else:
        E = S[nx:nx + l]
        B = ca.reshape(S[nx + l:], m, D + 1)  # column j: u_{k-D-1+j}
        y_k = meas_f(X)
        step, estimate = controller.step, controller.estimate
        if step is None or estimate is None:  # set on every sampled controller (Ts given)
            raise RuntimeError("internal: a sampled controller without step/estimate")
        eta_next, u_k = step(E, y_k, B[:, D])
        eta_hat_k = estimate(E, y_k, B[:, D])
        u_main = B[:, 1] if D >= 1 else u_k
        segs = [(B[:, 0], frac), (u_main, period - frac)] if frac > 0 else [(u_main, period)]
        ua_k = sat(segs[0][0])
        Xm = ca.MX.sym("xi", nx)
        Tm = ca.MX.sym("t0")
        Us = [ca.MX.sym(f"u{i}", m) for i in range(len(segs))]
        qi: ca.MX | float
        xi, qi, t_seg = Xm, 0, Tm
        for (_, h_seg), Ui in zip(segs, Us, strict=True):
            res = seg(x0=xi, p=ca.vertcat(sat(Ui), t_seg, h_seg))
            xi, qi, t_seg = res["xf"], qi + res["qf"], t_seg + h_seg
        integ = ca.Function("advance", [Xm, Tm, *Us], [xi, qi])
        hold = ca.Function("hold", [Xm, Tm, *Us], [Xm, ca.MX.zeros(nquad)])
        x_next, qk = _guard(plugin, integ, hold, alive, X, tk, *[u for u, _ in segs])
        B_next = ca.horzcat(B[:, 1:], u_k) if D >= 1 else u_k
        s_next = ca.if_else(alive, ca.vertcat(x_next, eta_next, ca.vec(B_next)), S)
    samp = ca.vertcat(y_k, u_k, ua_k, eta_hat_k, out_f(X), d_f(tk), alive)
    step_f = ca.Function("closed_loop_step", [S, tk], [s_next, samp, qk],
                         ["s", "t_k"], ["s_next", "sample", "quad"])
    sample_f = ca.Function("closed_loop_sample", [S, tk], [samp], ["s", "t_k"], ["sample"])
    if plugin == "rk":  # all explicit: one SX Function per step (no virtual-machine calls)
        step_f = step_f.expand()
    t_compile, why = 0.0, None
    loops: dict[int, ca.Function] = {}
    if compiler is not None:
        step_f, loops, t_compile, why = _jit(step_f, compiler)
        if why is not None:
            warnings.warn(f"compile: could not JIT-compile the loop ({why}); running it "
                          "uncompiled", RuntimeWarning, stacklevel=2)
    compiled = compiler is not None and why is None

    # --- initial carried state -------------------------------------------------------------------
    e0 = None if eta_hat0 is None else as_vector("eta_hat0", eta_hat0, size=l)
    up0 = np.zeros(m) if u_prev is None else as_vector("u_prev", u_prev, size=m)
    y0 = np.array(meas_f(ca.DM(x_init))).reshape(-1)
    eta0 = controller.initial_state(e0, u_prev=up0, y0=y0)
    if controller.Ts is None:
        s0 = np.concatenate([x_init, eta0])
    else:
        s0 = np.concatenate([x_init, eta0, np.tile(up0, D + 1)])
    t_grid = period * np.arange(N + 1)

    # mapaccum over chunks of at most _CHUNK steps (building one mapaccum over a very long
    # horizon costs more than running it); the run stops after a chunk with a dead state.
    # Each chunk is evaluated through a FunctionBuffer straight into numpy arrays (a DM output
    # would be converted element by element); CasADi's layout is column-major, so an (nk, rows)
    # C-ordered array is the (rows, nk) output, time-major.
    C = min(N, _CHUNK)
    if C not in loops:
        loops[C] = step_f.mapaccum("closed_loop", C)
    t_loop = time.perf_counter()
    failure: str | None = None
    st_parts, smp_parts, q_parts = [s0[:, None]], [], []
    s_k = np.ascontiguousarray(s0, dtype=float)
    nsmp = step_f.numel_out(1)
    dead = False
    for k0 in range(0, N, C):
        nk = min(C, N - k0)
        if nk not in loops:
            loops[nk] = step_f.mapaccum("closed_loop_rest", nk)
        t_row = np.ascontiguousarray(t_grid[k0:k0 + nk])
        S_c, smp_c, q_c = np.empty((nk, ns)), np.empty((nk, nsmp)), np.empty((nk, nquad))
        buf, evaluate = loops[nk].buffer()
        # ignores: casadi's stub wants (buffer, size) where its typemap takes a memoryview,
        # and numpy's stub gives ndarray __buffer__ only for Python >= 3.12
        for i, a in enumerate((s_k, t_row)):
            buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        for i, a in enumerate((S_c, smp_c, q_c)):
            buf.set_res(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        try:
            evaluate()
            if buf.ret() != 0:  # rerun through the ordinary call to get the error message
                loops[nk](s_k, t_row)
                raise RuntimeError("the integrator failed")
        except RuntimeError as exc:
            # The integrator itself failed inside a period: replay this chunk step by step.
            failure = str(exc).strip().splitlines()[-1]
            s_d = ca.DM(s_k)
            for k in range(k0, k0 + nk):
                try:
                    s_n, smp, qq = step_f(s_d, t_grid[k])
                except RuntimeError:
                    smp_parts.append(np.array(sample_f(s_d, t_grid[k])))
                    break
                smp_parts.append(np.array(smp))
                q_parts.append(np.array(qq))
                s_d = s_n
                st_parts.append(np.array(s_d))
            break
        st_parts.append(S_c.T)
        smp_parts.append(smp_c.T)
        q_parts.append(q_c.T)
        s_k = np.ascontiguousarray(S_c[-1])
        if np.any(smp_c[:, -1] < 0.5):
            dead = True
            break
    t_run = time.perf_counter() - t_loop
    states = np.hstack(st_parts)
    samples = np.hstack(smp_parts)
    quads = np.hstack(q_parts) if q_parts else np.zeros((nquad, 0))
    if failure is None and not dead:
        samples = np.hstack([samples, np.array(sample_f(ca.DM(states[:, -1]), t_grid[-1]))])

    alive_row = samples[-1, :] > 0.5
    k_stop = None if alive_row.all() else int(np.argmin(alive_row))
    if failure is not None:
        k_stop = samples.shape[1] - 1
    K_rows = samples.shape[1] if k_stop is None else k_stop + 1
    states = states[:, :K_rows]
    samples = samples[:, :K_rows]
    quads = quads[:, : max(K_rows - 1, 0)]
    off = 0
    cols = []
    for size in (p, m, m, l, nz, nd):
        cols.append(samples[off:off + size, :].T)
        off += size
    y_a, ucmd_a, ua_a, eh_a, z_a, d_a = cols
    t_out = t_grid[:K_rows]
    qsum = quads.sum(axis=1) if quads.size else np.zeros(nquad)
    int_z2 = qsum[:nz]
    int_u2 = qsum[nz:nz + m]
    int_uRu = float(qsum[nz + m])
    int_u = qsum[nz + m + 1:]
    horizon = max(t_out[-1], np.finfo(float).tiny)
    metrics: dict[str, float] = {"int_zz": float(int_z2.sum()), "int_uRu": int_uRu}
    if gamma_ is not None:
        metrics["cost"] = float(int_z2.sum() + gamma_ * int_uRu)
    for i in range(nz):
        metrics[f"peak_z[{i}]"] = float(np.max(np.abs(z_a[:, i])))
        metrics[f"rms_z[{i}]"] = float(np.sqrt(max(int_z2[i], 0.0) / horizon))
    for j in range(m):
        metrics[f"peak_u[{j}]"] = float(np.max(np.abs(ua_a[:, j])))
        metrics[f"rms_u[{j}]"] = float(np.sqrt(max(int_u2[j], 0.0) / horizon))
        metrics[f"int_u[{j}]"] = float(int_u[j])

    def ro(a: np.ndarray) -> np.ndarray:
        a = np.ascontiguousarray(a, dtype=float)
        a.flags.writeable = False
        return a

    result = SimulationResult(
        t=ro(t_out), x=ro(states[:nx, :].T), y=ro(y_a), u=ro(ua_a), u_command=ro(ucmd_a),
        eta_hat=ro(eh_a), x_hat=ro(eh_a[:, :n]), w_hat=ro(eh_a[:, n:].reshape(-1, r + 1, q)),
        z=ro(z_a), d=ro(d_a), x_op=ro(xop), u_op=ro(uop), Ts=controller.Ts,
        metrics=MappingProxyType(metrics), state_names=names, time_unit=time_unit,
        diagnostics=MappingProxyType({
            "integrator": (f"CVODES (BDF, rtol={rtol_:g}, atol={atol_:g})" if plugin == "cvodes"
                           else f"RK4 (fixed step, {int(substeps)} steps per period)"),
            "compiled": compiled, "build_time": t_loop - t_start - t_compile,
            "compile_time": t_compile, "run_time": t_run}),
    )
    if failure is not None:
        k = K_rows - 1
        raise SimulationDiverged(
            f"the simulation diverged: the integrator failed in the period starting at "
            f"t = {t_out[k]:.6g} {time_unit} (state there: "
            f"{', '.join(f'{nm} = {v:.6g}' for nm, v in zip(names, result.x[k], strict=True))}"
            f"); {failure}",
            t=float(t_out[k]), state="", value=float("nan"), bound=(-np.inf, np.inf),
            result=result,
        )
    if k_stop is not None:
        xk = result.x[k_stop]
        bad = ~np.isfinite(xk) | (xk < lo_b) | (xk > hi_b)
        i = int(np.argmax(bad))
        what = ("became non-finite" if not np.isfinite(xk[i]) else
                f"= {xk[i]:.6g} left its bound [{lo_b[i]:.6g}, {hi_b[i]:.6g}]")
        raise SimulationDiverged(
            f"the simulation diverged: at t = {t_out[k_stop]:.6g} {time_unit} the state "
            f"{names[i]} {what}; the run was stopped there ({K_rows} samples kept in "
            "exc.result)",
            t=float(t_out[k_stop]), state=names[i], value=float(xk[i]),
            bound=(float(lo_b[i]), float(hi_b[i])), result=result,
        )
    return result
