"""The compiled closed loop of :func:`dobsym.simulate`: build one sampling step, run it.

:func:`build_loop` turns a validated :class:`LoopSpec` (the plant's right-hand side, the
coordinate maps, the controller, the sampling) into one CasADi Function per sampling period,

    closed_loop_step: (s, t_k[, v_k][, w_k][, p]) -> (s_next, sample, quad),

the plant integrated over the period (CVODES, or RK4 written out in SX) with the held input
composed with the controller's ``step``; ``s`` is the loop state ``[x; eta; u buffer]``, ``sample``
the signals recorded at t_k and ``quad`` the integrals of the cost (2.9) over the period. A
state that leaves its bounds or becomes non-finite freezes the loop (the integrator is no
longer called). With RK4 the step is one expanded SX Function, which can be JIT-compiled to C
(:func:`jit`, cached in the process and on disk). :func:`run_loop` repeats it by ``mapaccum``
in chunks, straight into numpy.

The optional inputs exist only when used (a run without noise or parameters builds today's
two-input step): ``v_k`` the measurement noise added to y_k before the controller sees it
(then quantized where the noise model says so), ``w_k`` the process noise added to the
exogenous input d over the period, both drawn for the whole grid before the run; ``p`` the
plant parameters, a constant input (the same column at every step), so one compiled loop
serves every parameter set.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import casadi as ca
import numpy as np

from ..controllers import SampledController
from ..model import NonlinearPlant
from ._jitcache import _JIT_CACHE as _JIT_CACHE  # the process cache, seen from here
from ._jitcache import jit, jit_cached, resolve_compiler

__all__ = ["Loop", "LoopRun", "LoopSpec", "build_loop", "jit", "mode_rate", "resolve_compiler",
           "run_loop", "segment"]

CHUNK_STEPS = 2000  # steps per compiled mapaccum call


@dataclass(frozen=True, eq=False)
class LoopSpec:
    """What the loop is made of (validated by :func:`dobsym.simulate`).

    ``plant`` gives the right-hand side ``(x, u[, d]) -> x'`` and the operating input;
    ``measure`` / ``output`` / ``exogenous`` are the resolved SX Functions ``x -> y``,
    ``x -> z``, ``t -> d``; ``actuator`` the plant-side limits; ``R`` the input weight of the
    cost (2.9); ``period`` the controller's Ts (or the output grid of a continuous controller);
    ``delay`` the plant's input delay h; ``bounds`` the admissible box of the plant state.
    """

    plant: NonlinearPlant
    measure: ca.Function
    output: ca.Function
    exogenous: ca.Function
    controller: SampledController
    actuator: tuple[np.ndarray | None, np.ndarray | None]
    R: np.ndarray
    period: float
    delay: float
    bounds: tuple[np.ndarray, np.ndarray]
    method: str  # "cvodes" or "rk"
    cvodes: dict[str, Any] = field(default_factory=dict)
    substeps: int = 10
    noise: bool = False  # a per-step input v_k (measurement noise)
    process_noise: bool = False  # a per-step input w_k (added to d)
    quantize: np.ndarray | None = None  # per measured output: step (0: not quantized)
    reference: bool = False  # a per-step input ref_k (the controller's reference argument)

    @property
    def npar(self) -> int:
        return int(self.plant.param_values.size)

    def inputs(self) -> list[tuple[str, int]]:
        """The optional inputs after (s, t_k): name and size."""
        out = []
        if self.noise:
            out.append(("v_k", self.controller.eso.p))
        if self.process_noise:
            out.append(("w_k", self.nd))
        if self.reference:
            out.append(("ref_k", self.controller.reference_size))
        if self.npar:
            out.append(("p", self.npar))
        return out

    @property
    def nx(self) -> int:
        return self.plant.nx

    @property
    def m(self) -> int:
        return self.plant.m

    @property
    def nd(self) -> int:
        return self.plant.nd

    @property
    def continuous(self) -> bool:
        return self.controller.Ts is None

    @property
    def delay_split(self) -> tuple[int, float]:
        """(D, frac): the delay is D whole periods plus ``frac`` of one (0 when on the grid)."""
        D = int(np.floor(self.delay / self.period + 1e-9))
        frac = self.delay - D * self.period
        return D, (0.0 if frac < 1e-9 * self.period else frac)

    @property
    def buffer_size(self) -> int:
        """Past inputs carried in the loop state (the delay's D + 1; none when continuous)."""
        return 0 if self.continuous else self.delay_split[0] + 1

    @property
    def sample_sizes(self) -> tuple[int, ...]:
        """Sizes of the recorded signals y, u_command, u_applied, eta_hat, z, d (and alive)."""
        ctrl = self.controller
        return (ctrl.eso.p, self.m, self.m, ctrl.eso.l, self.output.numel_out(0), self.nd)

    @property
    def nquad(self) -> int:
        """Quadratures per period: int z_i^2 (nz), int u_j^2 (m), int u'Ru, int u_j (m)."""
        return self.output.numel_out(0) + 2 * self.m + 1


@dataclass(frozen=True, eq=False)
class Loop:
    """The built loop: ``step`` (possibly JIT-compiled), ``sample`` (the recorded signals of a
    state), the loop state size and the compilation outcome."""

    step: ca.Function
    sample: ca.Function
    size: int
    nquad: int
    compiled: bool
    compile_time: float
    loops: dict[int, ca.Function]
    inputs: tuple[str, ...] = ()  # the optional inputs after (s, t_k), in order
    origin: str = ""  # of the compiled step: "built", "disk cache", "process cache"


@dataclass(frozen=True, eq=False)
class LoopRun:
    """The raw output of :func:`run_loop`: loop states (size, K), samples (rows, K), quadratures
    (nquad, K - 1), and the integrator's failure message (None when it did not fail)."""

    states: np.ndarray
    samples: np.ndarray
    quads: np.ndarray
    failure: str | None
    run_time: float


def _sat(u: Any, lo: np.ndarray | None, hi: np.ndarray | None) -> Any:
    if lo is not None:
        u = ca.fmax(u, ca.DM(lo))
    if hi is not None:
        u = ca.fmin(u, ca.DM(hi))
    return u


def segment(dae: dict, plugin: str, opts: dict, substeps: int) -> ca.Function:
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


def extra_symbols(spec: LoopSpec, kind: Any) -> dict[str, Any]:
    """Symbols (SX or MX, ``kind``) of the optional inputs, by name."""
    return {name: kind.sym(name, size) for name, size in spec.inputs()}


def measured_output(spec: LoopSpec, X: Any, ex: dict[str, Any]) -> Any:
    """What the controller sees: measure(x) + v_k, quantized where asked."""
    y = spec.measure(X)
    if "v_k" in ex:
        y = y + ex["v_k"]
    if spec.quantize is not None:
        q = spec.quantize
        y = ca.vertcat(*[q[i] * ca.floor(y[i] / q[i] + 0.5) if q[i] > 0 else y[i]
                         for i in range(q.size)])
    return y


def _disturbance(spec: LoopSpec, t: Any, ex: dict[str, Any]) -> Any:
    d = spec.exogenous(t)
    return d + ex["w_k"] if "w_k" in ex else d


def dae_params(ex: dict[str, Any]) -> list[Any]:
    return [ex[k] for k in ("w_k", "p") if k in ex]


def _plant_dae(spec: LoopSpec, xs: ca.SX, ua: ca.SX, t: ca.SX,
               ex: dict[str, Any]) -> tuple[ca.SX, ca.SX]:
    """The plant's x' = rhs(x, u_op + u, d(t) [+ w][, p]) and the cost quadratures (2.9)."""
    args: list[Any] = [xs, ca.DM(spec.plant.u_op) + ua]
    if spec.nd:
        args.append(_disturbance(spec, t, ex))
    if "p" in ex:
        args.append(ex["p"])
    z = spec.output(xs)
    quad = ca.vertcat(z**2, ua**2, ca.mtimes([ua.T, ca.DM(spec.R), ua]), ua)
    return spec.plant.rhs(*args), quad


def _alive(spec: LoopSpec, X: ca.MX) -> ca.MX:
    """1 while the plant state is finite and inside its bounds."""
    lo, hi = spec.bounds
    finite = ca.logic_and(X == X, ca.fabs(X) < np.inf)
    inside = ca.logic_and(X >= ca.DM(lo), X <= ca.DM(hi))
    return ca.mmin(ca.logic_and(finite, inside))


def _continuous_dae(spec: LoopSpec) -> dict[str, ca.SX]:
    """Plant and continuous controller over one output period, time scaled to tau in [0, 1]:
    state [x; eta], parameters (t0, h[, v_k][, w_k][, p])."""
    ctrl = spec.controller
    rhs_c, out_c = ctrl.rhs, ctrl.output  # type: ignore[attr-defined]  # a continuous Controller
    xs, eta_s = ca.SX.sym("x", spec.nx), ca.SX.sym("eta", ctrl.eso.l)
    tau, t0s, hs = ca.SX.sym("tau"), ca.SX.sym("t0"), ca.SX.sym("h")
    u_cmd = out_c(eta_s)
    ua = _sat(u_cmd, *spec.actuator)
    ex_s = extra_symbols(spec, ca.SX)
    xdot, quad = _plant_dae(spec, xs, ua, t0s + hs * tau, ex_s)
    return {"x": ca.vertcat(xs, eta_s), "p": ca.vertcat(t0s, hs, *ex_s.values()), "t": tau,
            "ode": hs * ca.vertcat(xdot, rhs_c(eta_s, measured_output(spec, xs, ex_s), u_cmd)),
            "quad": hs * quad}


def sampled_dae(spec: LoopSpec) -> dict[str, ca.SX]:
    """The plant with a held input over one segment, time scaled to tau in [0, 1]: state x,
    parameters (u, t0, h[, w_k][, p])."""
    xs, ua_s = ca.SX.sym("x", spec.nx), ca.SX.sym("ua", spec.m)
    tau, t0s, hs = ca.SX.sym("tau"), ca.SX.sym("t0"), ca.SX.sym("h")
    ex_s = extra_symbols(spec, ca.SX)
    xdot, quad = _plant_dae(spec, xs, ua_s, t0s + hs * tau, ex_s)
    return {"x": xs, "p": ca.vertcat(ua_s, t0s, hs, *dae_params(ex_s)), "t": tau,
            "ode": hs * xdot, "quad": hs * quad}


def mode_rate(spec: LoopSpec, states: Sequence[np.ndarray],
              params: np.ndarray | None = None) -> float:
    """The fastest mode of what is integrated over one period: the largest ``|lambda| * period``
    over the eigenvalues of the Jacobian of the (time-scaled) right-hand side, at each of the
    loop ``states`` (the plant state first, a continuous controller's state after it), with
    the held input and the noise at zero, at t = 0 and the parameters ``params``."""
    dae = _continuous_dae(spec) if spec.continuous else sampled_dae(spec)
    J = ca.Function("ode_jacobian", [dae["x"], dae["p"], dae["t"]],
                    [ca.jacobian(dae["ode"], dae["x"])])
    npx = dae["p"].numel()
    p = np.zeros(npx)  # t0 = 0, no held input, no noise
    p[1 if spec.continuous else spec.m + 1] = spec.period  # h
    if spec.npar and params is not None:
        p[npx - spec.npar:] = params
    nxs = dae["x"].numel()
    rate = 0.0
    for s in states:
        Jk = np.array(J(np.asarray(s, dtype=float)[:nxs], p, 0.0))
        if not np.all(np.isfinite(Jk)):
            continue
        rate = max(rate, float(np.max(np.abs(np.linalg.eigvals(Jk)), initial=0.0)))
    return rate


def _continuous_step(spec: LoopSpec) -> tuple[ca.MX, ca.MX, dict[str, ca.MX], ca.MX,
                                              Sequence[ca.MX]]:
    """A continuous controller integrated together with the plant over one output period."""
    ctrl = spec.controller
    out_c = ctrl.output  # type: ignore[attr-defined]  # a continuous Controller
    nx, l = spec.nx, ctrl.eso.l
    seg = segment(_continuous_dae(spec), spec.method, spec.cvodes, spec.substeps)
    ns = nx + l
    S, tk = ca.MX.sym("s", ns), ca.MX.sym("t_k")
    ex = extra_symbols(spec, ca.MX)
    X, E = S[:nx], S[nx:]
    u_k = out_c(E)
    Xm, Tm = ca.MX.sym("xi", ns), ca.MX.sym("t0")
    exm = list(extra_symbols(spec, ca.MX).values())
    res = seg(x0=Xm, p=ca.vertcat(Tm, spec.period, *exm))
    integ = ca.Function("advance", [Xm, Tm, *exm], [res["xf"], res["qf"]])
    hold = ca.Function("hold", [Xm, Tm, *exm], [Xm, ca.MX.zeros(spec.nquad)])
    s_next, qk = _guard(spec.method, integ, hold, _alive(spec, X), S, tk, *ex.values())
    samp = ca.vertcat(measured_output(spec, X, ex), u_k, _sat(u_k, *spec.actuator), E,
                      spec.output(X), _disturbance(spec, tk, ex), _alive(spec, X))
    return S, tk, ex, s_next, [samp, qk]


def _sampled_step(spec: LoopSpec) -> tuple[ca.MX, ca.MX, dict[str, ca.MX], ca.MX,
                                           Sequence[ca.MX]]:
    """A sampled controller: the plant integrated with the held (delayed) input over one
    period, then the controller ``step``. Loop state ``[x; eta; u_{k-D-1}, ..., u_{k-1}]``."""
    ctrl = spec.controller
    step, _, _ = ctrl.sampled_parts("simulate")
    estimate = ctrl.estimate
    nx, m, ns_c = spec.nx, spec.m, ctrl.state_size
    seg = segment(sampled_dae(spec), spec.method, spec.cvodes, spec.substeps)
    D, frac = spec.delay_split
    period = spec.period
    S, tk = ca.MX.sym("s", nx + ns_c + (D + 1) * m), ca.MX.sym("t_k")
    ex = extra_symbols(spec, ca.MX)
    X, E = S[:nx], S[nx:nx + ns_c]
    B = ca.reshape(S[nx + ns_c:], m, D + 1)  # column j: u_{k-D-1+j}
    y_k = measured_output(spec, X, ex)
    ref_k = [ex["ref_k"]] if "ref_k" in ex else []  # the reference argument of the step
    eta_next, u_k = step(E, y_k, B[:, D], *ref_k)
    eta_hat_k = estimate(E, y_k, B[:, D], *ref_k)  # type: ignore[misc]  # set with step
    u_main = B[:, 1] if D >= 1 else u_k
    segs = [(B[:, 0], frac), (u_main, period - frac)] if frac > 0 else [(u_main, period)]
    Xm, Tm = ca.MX.sym("xi", nx), ca.MX.sym("t0")
    Us = [ca.MX.sym(f"u{i}", m) for i in range(len(segs))]
    exd = {k: v for k, v in extra_symbols(spec, ca.MX).items() if k not in ("v_k", "ref_k")}
    qi: ca.MX | float
    xi, qi, t_seg = Xm, 0, Tm
    for (_, h_seg), Ui in zip(segs, Us, strict=True):
        res = seg(x0=xi, p=ca.vertcat(_sat(Ui, *spec.actuator), t_seg, h_seg,
                                      *dae_params(exd)))
        xi, qi, t_seg = res["xf"], qi + res["qf"], t_seg + h_seg
    integ = ca.Function("advance", [Xm, Tm, *Us, *exd.values()], [xi, qi])
    hold = ca.Function("hold", [Xm, Tm, *Us, *exd.values()], [Xm, ca.MX.zeros(spec.nquad)])
    alive = _alive(spec, X)
    x_next, qk = _guard(spec.method, integ, hold, alive, X, tk, *[u for u, _ in segs],
                        *[ex[k] for k in exd])
    B_next = ca.horzcat(B[:, 1:], u_k) if D >= 1 else u_k
    s_next = ca.if_else(alive, ca.vertcat(x_next, eta_next, ca.vec(B_next)), S)
    samp = ca.vertcat(y_k, u_k, _sat(segs[0][0], *spec.actuator), eta_hat_k, spec.output(X),
                      _disturbance(spec, tk, ex), alive)
    return S, tk, ex, s_next, [samp, qk]


def build_loop(spec: LoopSpec, compiler: str | None) -> tuple[Loop, str | None]:
    """One sampling step of the closed loop as a CasADi Function (JIT-compiled with
    ``compiler`` when given, through the caches of :mod:`dobsym._jitcache`: RK4 only).
    Returns the loop and why compilation failed (None)."""
    S, tk, ex, s_next, (samp, qk) = (_continuous_step(spec) if spec.continuous
                                     else _sampled_step(spec))
    ins, names = [S, tk, *ex.values()], ["s", "t_k", *ex]
    step_f = ca.Function("closed_loop_step", ins, [s_next, samp, qk], names,
                         ["s_next", "sample", "quad"])
    sample_f = ca.Function("closed_loop_sample", ins, [samp], names, ["sample"])
    if spec.method == "rk":  # all explicit: one SX Function per step (no virtual-machine calls)
        step_f = step_f.expand()
    t_compile, why, origin = 0.0, None, ""
    loops: dict[int, ca.Function] = {}
    if compiler is not None and spec.method != "rk":
        why = "CVODES cannot be generated as C"
    elif compiler is not None:
        res = jit_cached(step_f, compiler)
        step_f, loops, t_compile, why, origin = (res.function, res.loops, res.seconds,
                                                 res.failure, res.origin)
    return Loop(step=step_f, sample=sample_f, size=int(S.numel()), nquad=spec.nquad,
                compiled=compiler is not None and why is None, compile_time=t_compile,
                loops=loops, inputs=tuple(ex), origin=origin), why


def _chunk(loop: Loop, nk: int, s_k: np.ndarray, t_row: np.ndarray, nsmp: int,
           extra: Sequence[np.ndarray] = ()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``nk`` steps through a FunctionBuffer straight into numpy (a DM output would be
    converted element by element). CasADi's layout is column-major, so an (nk, rows)
    C-ordered array is the (rows, nk) output, time-major. RuntimeError if the integrator
    failed."""
    if nk not in loop.loops:
        loop.loops[nk] = loop.step.mapaccum("closed_loop_chunk", nk)
    S_c, smp_c, q_c = np.empty((nk, loop.size)), np.empty((nk, nsmp)), np.empty((nk, loop.nquad))
    buf, evaluate = loop.loops[nk].buffer()
    # untyped on purpose: casadi's stub wants (buffer, size) where its typemap takes a
    # memoryview, and numpy's stubs give ndarray __buffer__ only for Python >= 3.12 (and not
    # in every numpy version alike)
    raw: Any = buf
    for i, a in enumerate((s_k, t_row, *extra)):
        raw.set_arg(i, memoryview(cast(Any, a)))
    for i, a in enumerate((S_c, smp_c, q_c)):
        raw.set_res(i, memoryview(cast(Any, a)))
    evaluate()
    if buf.ret() != 0:  # rerun through the ordinary call to get the error message
        loop.loops[nk](s_k, t_row, *[ca.DM(a.T) for a in extra])
        raise RuntimeError("the integrator failed")
    return S_c, smp_c, q_c


def _replay(loop: Loop, s_k: np.ndarray, ts: np.ndarray,
            parts: tuple[list, list, list], extra: Sequence[np.ndarray] = ()) -> None:
    """Step by step from ``s_k`` until the integrator fails (the chunk that failed);
    ``extra`` the optional inputs of these steps, one row per step."""
    st_parts, smp_parts, q_parts = parts
    s_d = ca.DM(s_k)
    for j, t in enumerate(ts):
        args = [ca.DM(a[j]) for a in extra]
        try:
            s_n, smp, qq = loop.step(s_d, t, *args)
        except RuntimeError:
            smp_parts.append(np.array(loop.sample(s_d, t, *args)))
            return
        smp_parts.append(np.array(smp))
        q_parts.append(np.array(qq))
        s_d = s_n
        st_parts.append(np.array(s_d))


def input_rows(name: str, a: np.ndarray, n: int) -> np.ndarray:
    """An optional input as n rows (a constant vector repeated)."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:  # a constant input (the parameters)
        return np.ascontiguousarray(np.broadcast_to(a, (n, a.size)))
    if a.shape[0] < n:
        raise ValueError(f"{name}: {a.shape[0]} rows for {n} instants")
    return np.ascontiguousarray(a[:n])


def run_loop(loop: Loop, s0: np.ndarray, t_grid: np.ndarray,
             inputs: dict[str, np.ndarray] | None = None) -> LoopRun:
    """Run the loop from ``s0`` over ``t_grid`` (N + 1 instants) by mapaccum over chunks of at
    most 2000 steps (building one mapaccum over a very long horizon costs more than running
    it); the run stops after a chunk with a dead state, or where the integrator failed.

    ``inputs`` gives the loop's optional inputs by name: ``v_k``/``w_k`` an (N + 1, size)
    array (one row per instant), ``p`` a vector (the same at every step)."""
    N = len(t_grid) - 1
    rows = [input_rows(name, (inputs or {})[name], N + 1) for name in loop.inputs]
    t_loop = time.perf_counter()
    failure: str | None = None
    parts: tuple[list, list, list] = ([s0[:, None]], [], [])
    s_k = np.ascontiguousarray(s0, dtype=float)
    nsmp = loop.step.numel_out(1)
    dead = False
    C = min(N, CHUNK_STEPS)
    for k0 in range(0, N, C):
        nk = min(C, N - k0)
        try:
            S_c, smp_c, q_c = _chunk(loop, nk, s_k, np.ascontiguousarray(t_grid[k0:k0 + nk]),
                                     nsmp, [np.ascontiguousarray(r[k0:k0 + nk]) for r in rows])
        except RuntimeError as exc:
            failure = str(exc).strip().splitlines()[-1]
            _replay(loop, s_k, t_grid[k0:k0 + nk], parts, [r[k0:k0 + nk] for r in rows])
            break
        for part, arr in zip(parts, (S_c, smp_c, q_c), strict=True):
            part.append(arr.T)
        s_k = np.ascontiguousarray(S_c[-1])
        if np.any(smp_c[:, -1] < 0.5):
            dead = True
            break
    t_run = time.perf_counter() - t_loop
    states, samples = np.hstack(parts[0]), np.hstack(parts[1])
    quads = np.hstack(parts[2]) if parts[2] else np.zeros((loop.nquad, 0))
    if failure is None and not dead:
        last = [ca.DM(r[N]) for r in rows]
        samples = np.hstack([samples, np.array(loop.sample(ca.DM(states[:, -1]), t_grid[-1],
                                                           *last))])
    return LoopRun(states=states, samples=samples, quads=quads, failure=failure, run_time=t_run)
