"""Closed-loop simulation of nonlinear CasADi plants with the ESO + DOBC controllers (3.17).

The plant is a :class:`~dobsym.NonlinearPlant` (a thesis :class:`~dobsym.examples.CaseStudy` is
one), or a bare CasADi Function ``plant: (x, u, d) -> x'`` in its own (absolute) coordinates,
where ``d`` are the known exogenous inputs of a scenario (rail velocity, meal glucose appearance)
that the controller does not see. The controller (:func:`dobsym.controller`,
:func:`dobsym.predictor_controller`, or any :class:`~dobsym.SampledController`) works in the
design model's deviation coordinates. :func:`simulate` maps between the two:

* the plant receives ``u_op + sat(u)``, where ``u`` is the controller's output, ``sat`` the
  plant-side actuator limits (``actuator_min``/``actuator_max``, model coordinates) and ``u_op``
  the operating input;
* the controller receives ``y = measure(x)``: the plant's ``measure`` (for a case study
  ``g(x) - g(x_op)``), by default ``Cy (x - x_op)``;
* the controlled output (for the cost (2.9) and the plots) is ``z = output(x)``: the plant's
  ``output`` (``h(x) - h(x_op)``), by default ``Cz (x - x_op)``.

Sampled-data controllers (``controller.Ts`` set) run at their period with a zero-order hold on u;
the plant's input delay ``h`` (``plant.delay``, by default the design model's ``delay``) delays
the held input by h (a delay that is not a multiple of Ts switches the input in the middle of a
period). A predictor controller (Sec. 5.3-5.4) carries its own input buffer in its state.
Continuous-time controllers (``Ts=None``) are integrated together with the plant on an output
grid ``dt``.

The loop itself is built and run by :mod:`dobsym._simloop`: the whole loop is one CasADi
Function, the step over one sampling period (plant integration with the held input composed
with ``controller.step``) repeated by ``mapaccum`` over the horizon. A state that leaves its
``bounds`` or becomes non-finite freezes the loop (the integrator is no longer called) and
:class:`SimulationDiverged` reports when and which state left which bound.

How the plant is integrated between samples (:mod:`dobsym._integrator`): by default
(``integrator="auto"``) fixed-step RK4 with substeps chosen from the plant's fastest mode and
checked after the run by step doubling, its error estimate at most ``rtol`` (1e-8) of each
state's range (run again with more substeps, then with CVODES, when it is not; CVODES for
a stiff plant), JIT-compiled to C when the run is long and a compiler is found; or CVODES (BDF,
``rtol``/``atol``); or RK4 with ``substeps`` steps per period.

With RK4 the step is one expanded SX Function, which ``compile=True`` (or a compiler command)
JIT-compiles to C (``-O2``): the same operations in the same order, without the virtual
machine's per-operation overhead. The compiled library is cached for the process and on disk
(:mod:`dobsym._jitcache`: ``$DOBSYM_CACHE`` or the user cache folder, ``~/.cache/dobsym``),
keyed on the serialized step and the compiler, so a loop compiles once per machine; nothing
is written to the working directory. CVODES cannot be generated as C and always runs in the
virtual machine.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, cast

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .. import noise as _noise
from .._validation import as_matrix, as_vector, check_positive
from ..controllers import (
    SampledController,
    check_controller,
    initial_reference,
    limits,
    reference_samples,
)
from ..errors import ArgumentTypeError, ModelError, OptionError, SolverError
from ..model import NonlinearPlant, as_plant, symbolic_map
from ._integrator import IntegratorOptions, plan
from ._integrator import run as _run_checked
from ._loop import LoopRun, LoopSpec

__all__ = ["IntegratorOptions", "SimulationDiverged", "SimulationResult", "simulate"]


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
        Measurements fed to the controller (model coordinates; with ``noise``, noisy).
    y_true : ndarray (N+1, p)
        The noise-free measurement ``measure(x)`` (``y`` itself in a run without noise).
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
        How the run was made: ``integrator`` (method and tolerance; for ``"auto"`` why),
        ``substeps`` (RK4; None for CVODES), ``error_estimate`` (the ``"auto"`` step-doubling
        estimate, relative to each state's range; None otherwise), ``compiled`` (whether the
        step ran as JIT-compiled C), ``jit`` (``built``, ``disk cache``, ``process cache`` or
        why not), ``build_time`` (building the CasADi Functions and the mapaccum loops, s),
        ``compile_time`` (C generation and compilation, s; 0 when cached or not compiled) and
        ``run_time`` (the loop itself, s; both runs when ``"auto"`` ran twice).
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
    y_true: np.ndarray = None  # type: ignore[assignment]  # None: y (set in __post_init__)

    def __post_init__(self) -> None:
        if self.y_true is None:
            object.__setattr__(self, "y_true", self.y)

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

        Parameters
        ----------
        axes : sequence of three matplotlib Axes, optional
            The panels to draw on (z, u, w_hat); default: a new figure.
        label : str, optional
            The run's name, prefixed to the legend entries.
        title : str, optional
            The title of the top panel.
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
        elif isinstance(key, int | np.integer) and not isinstance(key, bool) and 0 <= key < nx:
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




@dataclass(frozen=True, eq=False)
class SimulationRun:
    """A validated simulation: the loop's specification and everything around it."""

    spec: LoopSpec
    names: tuple[str, ...]
    x0: np.ndarray
    t_grid: np.ndarray
    gamma: float | None
    time_unit: str
    n: int
    r: int
    q: int
    notes: dict[str, Any] = field(default_factory=dict)
    inputs: dict[str, np.ndarray] = field(default_factory=dict)  # the loop's optional inputs


def _resolve_plant(plant: object, m: int, *, x_op: ArrayLike | None, u_op: ArrayLike | None,
                   measure: object, output: object) -> NonlinearPlant:
    """The plant as a NonlinearPlant, with the loose keywords (for a bare Function, or to
    override a plant's own) applied."""
    p = as_plant(plant)
    if p.m != m:
        raise ModelError(f"the plant's input u must have {m} entries (m = {m} of the "
                         f"controller); got {p.m}")
    changes = {"x_op": x_op, "u_op": u_op, "measure": measure, "output": output}
    return p.with_(**changes) if any(v is not None for v in changes.values()) else p


def _maps(plant: NonlinearPlant, ctrl: SampledController) -> tuple[ca.Function, ca.Function]:
    """``measure`` (x -> y) and ``output`` (x -> z) in model coordinates: the plant's own, else
    ``Cy (x - x_op)`` / ``Cz (x - x_op)`` of the design model (which needs nx = n)."""
    model = ctrl.model
    out = []
    for name, fun, C in (("measure", plant.measure, model.Cy), ("output", plant.output,
                                                                  model.Cz)):
        if fun is None:
            if plant.nx != model.n:
                raise ModelError(f"the plant has {plant.nx} states but the model n = "
                                 f"{model.n}: pass {name}=")
            xop = ca.DM(plant.x_op)
            fun = symbolic_map(name, lambda x, C=C, xop=xop: ca.mtimes(ca.DM(C), x - xop),
                               plant.nx)
        out.append(cast(ca.Function, fun))
    meas, outp = out
    p = ctrl.eso.p
    if meas.numel_out(0) != p:
        raise ModelError(f"measure must return {p} values (p = {p} of the ESO); got "
                         f"{meas.numel_out(0)}")
    return meas, outp


def _weights(ctrl: SampledController, gamma: float | None,
             R: ArrayLike | None) -> tuple[float | None, np.ndarray]:
    """gamma and R of the cost (2.9): given, else the controller's DOBC's, else (None, I)."""
    m = ctrl.eso.m
    design = getattr(ctrl, "design", None)
    if gamma is None and design is not None:
        gamma_: float | None = float(design.gamma)
    else:
        gamma_ = None if gamma is None else check_positive("gamma", gamma)
    if R is not None:
        R_ = as_matrix("R", R, rows=m, cols=m, rows_label=f"m = {m}")
    elif design is not None:
        R_ = np.array(design.R)
    else:
        R_ = np.eye(m)
    return gamma_, R_


def _grid(ctrl: SampledController, t_final: float, dt: float | None,
          delay: float) -> tuple[float, np.ndarray]:
    """The loop period and the sample instants 0, period, ..., t_final."""
    T_end = check_positive("t_final", t_final)
    if ctrl.Ts is None:
        if delay > 0:
            raise ModelError("an input delay with a continuous-time controller is not "
                             "supported; use a sampled controller (controller(..., Ts=...))")
        period = T_end / 1000 if dt is None else check_positive("dt", dt)
    else:
        period = ctrl.Ts
        if dt is not None:
            raise OptionError("dt is the output grid of continuous controllers; a sampled "
                              "controller runs at its Ts")
    N = int(round(T_end / period))
    if N < 1 or abs(N * period - T_end) > 1e-9 * max(T_end, period):
        what = "Ts" if ctrl.Ts is not None else "dt"
        raise ModelError(f"t_final = {T_end:.6g} must be a positive multiple of {what} = "
                         f"{period:.6g}")
    return period, period * np.arange(N + 1)


def setup_run(plant: object, controller: object, opts: IntegratorOptions,
              kw: dict[str, Any]) -> SimulationRun:
    """Validate every argument of :func:`simulate` (keywords ``kw``) into a run."""
    ctrl = check_controller(controller, "simulate", sampled=False)
    eso = ctrl.eso
    pl = _resolve_plant(plant, eso.m, x_op=kw["x_op"], u_op=kw["u_op"], measure=kw["measure"],
                        output=kw["output"])
    nx = pl.nx
    x_init = pl.x_op.copy() if kw["x0"] is None else as_vector("x0", kw["x0"], size=nx)
    names_in = kw["state_names"] if kw["state_names"] is not None else pl.state_names
    names = tuple(f"x[{i}]" for i in range(nx)) if names_in is None else tuple(names_in)
    if len(names) != nx:
        raise ModelError(f"state_names must have {nx} entries; got {len(names)}")
    lo_b, hi_b = _resolve_bounds(kw["bounds"], nx, names)
    if np.any(x_init < lo_b) or np.any(x_init > hi_b):
        i = int(np.argmax((x_init < lo_b) | (x_init > hi_b)))
        raise ModelError(f"x0: the state {names[i]} = {x_init[i]:.6g} is outside its bound "
                         f"[{lo_b[i]:.6g}, {hi_b[i]:.6g}]")
    actuator = limits(kw["actuator_min"], kw["actuator_max"], eso.m,
                      names=("actuator_min", "actuator_max"))
    gamma_, R_ = _weights(ctrl, kw["gamma"], kw["R"])
    meas, outp = _maps(pl, ctrl)
    ts = ca.SX.sym("t")
    d_f = ca.Function("exogenous", [ts], [_exogenous_expr(kw["exogenous"], ts, pl.nd)], ["t"],
                      ["d"])
    if pl.nd and not np.all(np.isfinite(np.array(d_f(0.0)))):
        raise ModelError("exogenous gives non-finite values at t = 0 (was it written with "
                         "numpy instead of casadi operations?)")
    delay = ctrl.model.delay if pl.delay is None else pl.delay
    period, t_grid = _grid(ctrl, kw["t_final"], kw["dt"], delay)
    inputs, steps = _noise.loop_inputs(pl, eso.p, t_grid.size, kw["noise"],
                                       kw["process_noise"], kw["params"])
    ref_rows = reference_samples(ctrl, kw.get("reference"), t_grid)
    if ref_rows is not None:
        inputs["ref_k"] = ref_rows
    spec = LoopSpec(plant=pl, measure=meas, output=outp, exogenous=d_f,
                    controller=ctrl, actuator=actuator, R=R_, period=period, delay=delay,
                    bounds=(lo_b, hi_b), method="rk", noise="v_k" in inputs,
                    process_noise="w_k" in inputs, quantize=steps, reference="ref_k" in inputs)
    pad = np.zeros(eso.l if ctrl.Ts is None else 0)  # a continuous controller at rest
    spec, notes = plan(opts, spec, [np.concatenate([v, pad]) for v in (pl.x_op, x_init)],
                       inputs.get("p"))
    return SimulationRun(spec=spec, names=names, x0=x_init, t_grid=t_grid, gamma=gamma_,
                time_unit=kw["time_unit"], n=eso.n, r=eso.r, q=eso.q, notes=notes,
                inputs=inputs)


def initial_loop_state(run: SimulationRun, eta_hat0: ArrayLike | None,
                       u_prev: ArrayLike | None) -> np.ndarray:
    """The loop state at t = 0: plant state, controller state, the held inputs before t = 0."""
    spec, ctrl = run.spec, run.spec.controller
    l, m = ctrl.eso.l, spec.m
    e0 = None if eta_hat0 is None else as_vector("eta_hat0", eta_hat0, size=l)
    up0 = np.zeros(m) if u_prev is None else as_vector("u_prev", u_prev, size=m)
    y0 = np.array(spec.measure(ca.DM(run.x0))).reshape(-1)
    if "v_k" in run.inputs:  # what the controller sees at t = 0
        y0 = _noise.quantize(y0 + run.inputs["v_k"][0], spec.quantize)
    elif spec.quantize is not None:
        y0 = _noise.quantize(y0, spec.quantize)
    eta0 = ctrl.initial_state(e0, u_prev=up0, y0=y0,
                              **initial_reference(ctrl, run.inputs.get("ref_k")))
    return np.concatenate([run.x0, eta0, np.tile(up0, spec.buffer_size)])


def run_metrics(run: SimulationRun, raw: LoopRun, z: np.ndarray, ua: np.ndarray, t_out: np.ndarray,
               K_rows: int) -> dict[str, float]:
    """The metrics of :class:`SimulationResult` from the quadratures of the kept periods."""
    spec = run.spec
    nz, m = z.shape[1], spec.m
    quads = raw.quads[:, : max(K_rows - 1, 0)]
    qsum = quads.sum(axis=1) if quads.size else np.zeros(spec.nquad)
    int_z2, int_u2 = qsum[:nz], qsum[nz:nz + m]
    int_uRu, int_u = float(qsum[nz + m]), qsum[nz + m + 1:]
    horizon = max(t_out[-1], np.finfo(float).tiny)
    metrics: dict[str, float] = {"int_zz": float(int_z2.sum()), "int_uRu": int_uRu}
    if run.gamma is not None:
        metrics["cost"] = float(int_z2.sum() + run.gamma * int_uRu)
    for i in range(nz):
        metrics[f"peak_z[{i}]"] = float(np.max(np.abs(z[:, i])))
        metrics[f"rms_z[{i}]"] = float(np.sqrt(max(int_z2[i], 0.0) / horizon))
    for j in range(m):
        metrics[f"peak_u[{j}]"] = float(np.max(np.abs(ua[:, j])))
        metrics[f"rms_u[{j}]"] = float(np.sqrt(max(int_u2[j], 0.0) / horizon))
        metrics[f"int_u[{j}]"] = float(int_u[j])
    return metrics


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.flags.writeable = False
    return a


def _y_true(run: SimulationRun, raw: LoopRun, K_rows: int) -> np.ndarray | None:
    """measure(x) at the kept samples when the controller saw a noisy or quantized y (None:
    it saw that, and ``y_true`` is ``y``)."""
    spec = run.spec
    if not spec.noise and spec.quantize is None:
        return None
    X = raw.states[:spec.nx, :K_rows]
    return _ro(np.array(spec.measure.map(X.shape[1])(X)).T)


def collect_result(run: SimulationRun, raw: LoopRun,
                   diagnostics: dict[str, object]) -> SimulationResult:
    """The result of the kept samples; SimulationDiverged if the run stopped early."""
    spec = run.spec
    alive_row = raw.samples[-1, :] > 0.5
    k_stop = None if alive_row.all() else int(np.argmin(alive_row))
    if raw.failure is not None:
        k_stop = raw.samples.shape[1] - 1
    K_rows = raw.samples.shape[1] if k_stop is None else k_stop + 1
    samples = raw.samples[:, :K_rows]
    cols, off = [], 0
    for size in spec.sample_sizes:
        cols.append(samples[off:off + size, :].T)
        off += size
    y_a, ucmd_a, ua_a, eh_a, z_a, d_a = cols
    t_out = run.t_grid[:K_rows]
    metrics = run_metrics(run, raw, z_a, ua_a, t_out, K_rows)
    result = SimulationResult(
        t=_ro(t_out), x=_ro(raw.states[:spec.nx, :K_rows].T), y=_ro(y_a), u=_ro(ua_a),
        u_command=_ro(ucmd_a), eta_hat=_ro(eh_a), x_hat=_ro(eh_a[:, :run.n]),
        w_hat=_ro(eh_a[:, run.n:].reshape(-1, run.r + 1, run.q)), z=_ro(z_a), d=_ro(d_a),
        x_op=_ro(spec.plant.x_op), u_op=_ro(spec.plant.u_op), Ts=spec.controller.Ts,
        metrics=MappingProxyType(metrics), state_names=run.names, time_unit=run.time_unit,
        diagnostics=MappingProxyType(diagnostics),
        y_true=_y_true(run, raw, K_rows),  # type: ignore[arg-type]  # None: y
    )
    if raw.failure is not None or k_stop is not None:
        raise _diverged(run, result, raw.failure, K_rows)
    return result


def _diverged(run: SimulationRun, result: SimulationResult, failure: str | None,
              K_rows: int) -> SimulationDiverged:
    tu, names = run.time_unit, run.names
    k = K_rows - 1
    if failure is not None:
        state = ", ".join(f"{nm} = {v:.6g}" for nm, v in zip(names, result.x[k], strict=True))
        return SimulationDiverged(
            f"the simulation diverged: the integrator failed in the period starting at "
            f"t = {result.t[k]:.6g} {tu} (state there: {state}); {failure}",
            t=float(result.t[k]), state="", value=float("nan"), bound=(-np.inf, np.inf),
            result=result)
    lo_b, hi_b = run.spec.bounds
    xk = result.x[k]
    bad = ~np.isfinite(xk) | (xk < lo_b) | (xk > hi_b)
    i = int(np.argmax(bad))
    what = ("became non-finite" if not np.isfinite(xk[i]) else
            f"= {xk[i]:.6g} left its bound [{lo_b[i]:.6g}, {hi_b[i]:.6g}]")
    return SimulationDiverged(
        f"the simulation diverged: at t = {result.t[k]:.6g} {tu} the state {names[i]} {what}; "
        f"the run was stopped there ({K_rows} samples kept in exc.result)",
        t=float(result.t[k]), state=names[i], value=float(xk[i]),
        bound=(float(lo_b[i]), float(hi_b[i])), result=result)


def simulate(
    plant: object,
    controller: SampledController,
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
    integrator: str = "auto",
    rtol: float = 1e-8,
    atol: float = 1e-10,
    substeps: int | None = None,
    compile: bool | str = "auto",
    time_unit: str = "s",
    noise: object = None,
    process_noise: object = None,
    params: Mapping[str, float] | None = None,
    reference: object = None,
) -> SimulationResult:
    """Simulate a nonlinear plant in closed loop with an ESO + DOBC controller (3.17).

    Parameters
    ----------
    plant : NonlinearPlant or casadi.Function
        The plant: a :class:`~dobsym.NonlinearPlant` (every thesis
        :class:`~dobsym.examples.CaseStudy` is one: ``rhs``, ``x_op``, ``u_op`` and its
        ``g``/``h`` as ``measure``/``output``), or a bare ``(x, u, d) -> x'`` (or
        ``(x, u) -> x'``) in plant coordinates with the operating point of ``x_op``/``u_op``.
    controller : SampledController or Controller
        A sampled controller (:func:`dobsym.controller` with ``Ts``,
        :func:`dobsym.predictor_controller`), or a continuous one (``Ts=None``).
    t_final : float
        Horizon (> 0); for a sampled controller a multiple of its Ts.
    x0 : array_like (nx,), optional
        Initial plant state (plant coordinates); default ``x_op``.
    exogenous : callable, casadi.Function or array_like, optional
        ``d(t)`` for the plant (absolute time): a function evaluated on CasADi symbols, or a
        constant vector; zero by default.
    measure, output : callable or casadi.Function, optional
        ``x -> y`` and ``x -> z`` in model (deviation) coordinates, replacing the plant's own
        (see the module docstring for the defaults).
    x_op, u_op : array_like, optional
        Operating point, replacing the plant's own (default zero for a bare Function).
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
    integrator : {"auto", "cvodes", "rk"}
        ``"auto"`` (default): classical RK4 with ``substeps`` chosen from the fastest mode of
        the plant (and of a continuous controller) at the operating point and x0 (the
        smallest n >= 2 with ``(period / n) |lambda|_max <= (120 rtol)^(1/4)``, 0.033 at the
        default rtol), checked after the run by step doubling on a sample of the periods.
        Stated accuracy: the error estimate, every plant state's error relative to that
        state's largest magnitude over the run, is at most ``rtol``; when it is not, the run
        is made again with the substeps the estimate asks for, and with CVODES if that is
        still not enough. A plant that would need more than 100 substeps (stiff) runs with
        CVODES. Measured on MAGLEV (1 kHz sampled r = 2 DOBC, sine rail of Fig. 3.2): 2
        substeps, error 2.5e-11 against RK4 with 64 substeps (the old default, CVODES at
        rtol 1e-8: 7.7e-6).
        ``"cvodes"``: CVODES (BDF) with ``rtol``/``atol``; ``"rk"``: RK4 with ``substeps``
        steps per period (10 when None), unchecked. ``result.diagnostics`` holds the choice
        (``integrator``, ``substeps``, ``mode_rate`` = h |lambda|_max) and the check
        (``error_estimate``, ``check_periods``, ``check_time``).
    rtol, atol : float
        CVODES's relative and absolute tolerances; ``rtol`` is also the target of the
        ``"auto"`` error estimate.
    substeps : int, optional
        RK4 steps per period; None: chosen (``"auto"``) or 10 (``"rk"``). Given with
        ``"auto"``: used as is, checked, a RuntimeWarning when the estimate exceeds ``rtol``.
    compile : "auto", bool or str
        JIT-compile the RK4 loop step to C (same trajectory, several times faster per step;
        compiling costs about half a second once per loop and machine: the library is cached
        on disk, in ``$DOBSYM_CACHE`` or ``~/.cache/dobsym``). ``"auto"`` (default): with
        ``integrator="auto"``, compile when ``$CC`` or ``gcc`` is found and the run is long
        (steps x substeps x loop-state size >= 200 000); a failed compilation runs the
        virtual machine silently (``result.diagnostics["jit"]`` says why). With
        ``integrator="rk"``: ``True`` uses ``$CC`` or ``gcc``, a string is the compiler
        command (``"clang"``, ``"/usr/bin/gcc-12"``); when it is missing or fails a
        RuntimeWarning is issued and the run continues uncompiled. ``False``: the CasADi
        virtual machine. ``result.diagnostics["compiled"]`` tells, ``["jit"]`` how (``built``,
        ``disk cache``, ``process cache``) or why not.
    time_unit : str
        Label of the time axis in plots.
    noise : dobsym.noise model or sequence of them, optional
        Measurement noise: one model for all measured outputs (independent samples per
        output) or one per output (:class:`~dobsym.noise.White`, :class:`~dobsym.noise.AR1`,
        :class:`~dobsym.noise.Sequence`, :class:`~dobsym.noise.Quantized`). Drawn for the
        whole grid before the run (seeded: the same seeds give the same run, bit for bit)
        and added to y_k before the controller sees it; ``result.y`` is that noisy
        measurement. Continuous controllers see v_k held over each output period.
    process_noise : dobsym.noise model or sequence of them, optional
        Noise added to the plant's exogenous input d, held over each period (not Quantized).
    params : mapping, optional
        Values of the plant's parameters (``NonlinearPlant(params=...)``) for this run,
        replacing the nominal ones; the compiled loop is the same for every value.
    reference : callable, array_like, optional
        The reference argument of a controller with a reference input (model coordinates):
        ``reference(t)``, a constant, or samples (one row per instant); zero when omitted. A
        reference filter starts at rest on the first sample.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ModelError, OptionError, ArgumentTypeError
        Bad shapes or values, ``t_final <= 0``, a horizon that is not a multiple of Ts, bad
        options, an argument of the wrong kind (all :class:`~dobsym.DobsymError`).
    SimulationDiverged
        A state left its bounds or became non-finite, or the integrator failed.

    See Also
    --------
    controller : The sampled ESO + DOBC controller that closes the loop.
    NonlinearPlant : The plant a loop is simulated on.
    campaign : Many such loops, in parallel, on one compiled loop.
    SimulationResult : The trajectories and metrics of the run.
    """

    t_start = time.perf_counter()
    opts = IntegratorOptions(method=integrator, rtol=rtol, atol=atol, substeps=substeps,
                             compile=compile)
    run = setup_run(plant, controller, opts, {
        "t_final": t_final, "x0": x0, "exogenous": exogenous, "measure": measure,
        "output": output, "x_op": x_op, "u_op": u_op, "actuator_min": actuator_min,
        "actuator_max": actuator_max, "bounds": bounds, "state_names": state_names,
        "gamma": gamma, "R": R, "dt": dt, "time_unit": time_unit, "noise": noise,
        "process_noise": process_noise, "params": params, "reference": reference})
    s0 = initial_loop_state(run, eta_hat0, u_prev)
    t_setup = time.perf_counter() - t_start
    out = _run_checked(opts, run.spec, run.notes, s0, run.t_grid, run.inputs)
    if out.compile_failure is not None:
        warnings.warn(f"compile: could not JIT-compile the loop ({out.compile_failure}); "
                      "running it uncompiled", RuntimeWarning, stacklevel=2)
    if out.warning is not None:
        warnings.warn(out.warning, RuntimeWarning, stacklevel=2)
    out.diagnostics["build_time"] += t_setup
    return collect_result(dataclasses.replace(run, spec=out.spec), out.raw, out.diagnostics)
