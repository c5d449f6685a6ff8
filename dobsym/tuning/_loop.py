"""The closed loop of :func:`dobsym.tune` as one differentiable CasADi graph.

The scenarios are validated and their noise samples and parameter vectors drawn by
:func:`dobsym.simulate`'s own ``setup_run`` (the same seeds give the same samples as
``simulate``/``campaign``); the plant over one period is :func:`dobsym._simloop.segment` of
the simulator's ``sampled_dae`` (RK4, ``substeps`` explicit), the measurement, noise and
disturbance terms the simulator's helpers. What differs from ``closed_loop_step`` is only the
controller: its matrices (the discrete ESO's ``Phi, Gamma_u, Gamma_1, Gamma_2`` and ``K``)
are an input ``c`` of the step, so that ``c = c(theta)`` can be differentiated, and the loop
is not frozen when a state leaves its bounds (a divergent run gives a large or non-finite
objective, which IPOPT's line search rejects). The step is ``mapaccum``-ed over the time
grid, and the run of one scenario ``map``-ped over the scenarios of each group (scenarios that
share the exogenous input and the noise structure).

Limits (the controller's and the actuator's) are exact clamps (``smooth=0``), or the smooth
clamp ``lo + w softplus((u - lo)/w) - w softplus((u - hi)/w)`` of width ``w = smooth`` (model
units of u) for a gradient that sees beyond an active limit; the result is always re-checked
with the exact clamp by :func:`dobsym.simulate`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..controllers import SampledController
from ..errors import ArgumentTypeError, ModelError
from ..simulation import (
    IntegratorOptions,
    LoopSpec,
    SimulationRun,
    dae_params,
    extra_symbols,
    measured_output,
    sampled_dae,
    segment,
    setup_run,
)

__all__ = ["SCENARIO_KEYS", "TrainingLoop", "pack", "setup_runs"]

#: The keywords of :func:`dobsym.simulate` a scenario may set.
SCENARIO_KEYS = ("x0", "exogenous", "noise", "params", "process_noise", "bounds", "x_op",
                 "u_op", "actuator_min", "actuator_max")
_SIM = ("x0", "exogenous", "measure", "output", "x_op", "u_op", "eta_hat0", "u_prev",
        "actuator_min", "actuator_max", "bounds", "state_names", "gamma", "R", "dt",
        "time_unit", "process_noise", "t_final", "noise", "params")
_MATS = ("Phi", "Gamma_u", "Gamma_1", "Gamma_2", "K")


def pack(mats: Mapping[str, Any]) -> Any:
    """The controller matrices as one column ``c`` (vec of each, in the order of _MATS)."""
    return ca.vertcat(*[ca.vec(mats[k]) for k in _MATS])


def _unpack(c: Any, l: int, p: int, m: int) -> dict[str, Any]:
    shapes = {"Phi": (l, l), "Gamma_u": (l, m), "Gamma_1": (l, p), "Gamma_2": (l, p),
              "K": (m, l)}
    out, k = {}, 0
    for name in _MATS:
        r, cols = shapes[name]
        out[name] = ca.reshape(c[k:k + r * cols], r, cols)
        k += r * cols
    return out


def _clamp(u: Any, lo: np.ndarray | None, hi: np.ndarray | None, smooth: float) -> Any:
    if smooth <= 0:
        if lo is not None:
            u = ca.fmax(u, ca.DM(lo))
        if hi is not None:
            u = ca.fmin(u, ca.DM(hi))
        return u
    w = smooth

    def softplus(v: Any) -> Any:
        return ca.fmax(v, 0) + ca.log1p(ca.exp(-ca.fabs(v)))

    out = u
    if lo is not None:
        out = ca.DM(lo) + w * softplus((out - ca.DM(lo)) / w)
    if hi is not None:
        out = ca.DM(hi) - w * softplus((ca.DM(hi) - out) / w)
    return out


def setup_runs(plant: object, ctrl0: SampledController, scenarios: Sequence[Mapping[str, Any]],
               *, t_final: float, gamma: float, R: np.ndarray, substeps: int,
               shared: Mapping[str, Any], what: str = "scenarios") -> list[SimulationRun]:
    """Every scenario validated by :func:`dobsym.simulate`'s ``setup_run`` (RK4, ``substeps``)."""
    if isinstance(scenarios, str | bytes | Mapping) or not isinstance(scenarios, Sequence):
        raise ArgumentTypeError(f"{what} must be a sequence of mappings of simulate keywords "
                                f"({', '.join(SCENARIO_KEYS)}); got {type(scenarios).__name__}")
    if not scenarios:
        raise ModelError(f"{what} must not be empty")
    opts = IntegratorOptions(method="rk", substeps=substeps, compile=False)
    runs = []
    for i, sc in enumerate(scenarios):
        if not isinstance(sc, Mapping):
            raise ArgumentTypeError(f"{what}[{i}] must be a mapping of simulate keywords; got "
                                    f"{type(sc).__name__}")
        bad = set(sc) - set(SCENARIO_KEYS)
        if bad:
            raise ModelError(f"{what}[{i}]: unknown keyword(s) {', '.join(sorted(map(str, bad)))}"
                             f"; a scenario sets {', '.join(SCENARIO_KEYS)}")
        kw: dict[str, Any] = {k: None for k in _SIM}
        kw.update(shared)
        kw.update(sc)
        kw.update(t_final=t_final, gamma=gamma, R=R, time_unit=kw["time_unit"] or "s")
        runs.append(setup_run(plant, ctrl0, opts, kw))
    if runs[0].spec.delay:
        raise ModelError("tune: the plant has an input delay; the tuned loop has none")
    return runs


@dataclass(frozen=True, eq=False)
class _Group:
    """Scenarios that share one step Function (exogenous input, noise structure, operating
    point and actuator limits)."""

    spec: LoopSpec
    runs: list[SimulationRun]
    index: list[int]


class TrainingLoop:
    """The scenarios' closed loops on symbolic controller matrices (see the module docstring).

    ``objective(c)`` is the mean over the scenarios of ``per_run(quads, samples, horizon)``
    (MX), ``trajectory(c, i)`` the loop states, quadratures and samples of scenario ``i``.
    """

    def __init__(self, runs: list[SimulationRun], eso_sizes: tuple[int, int, int],
                 limits: tuple[np.ndarray | None, np.ndarray | None], smooth: float,
                 keys: Sequence[object]) -> None:
        self.runs = runs
        self.l, self.p, self.m = eso_sizes
        self.limits = limits
        self.smooth = float(smooth)
        groups: dict[tuple, _Group] = {}
        for i, (run, key) in enumerate(zip(runs, keys, strict=True)):
            sp = run.spec
            q = None if sp.quantize is None else tuple(sp.quantize.tolist())
            op = tuple(np.concatenate([sp.plant.x_op, sp.plant.u_op]).tolist())
            act = tuple(None if a is None else tuple(a.tolist()) for a in sp.actuator)
            g = (id(key), sp.noise, sp.process_noise, q, run.t_grid.size, op, act)
            if g not in groups:
                groups[g] = _Group(spec=sp, runs=[], index=[])
            groups[g].runs.append(run)
            groups[g].index.append(i)
        self.groups = list(groups.values())
        self._steps: dict[int, ca.Function] = {}

    @property
    def nc(self) -> int:
        l, p, m = self.l, self.p, self.m
        return l * l + l * m + 2 * l * p + m * l

    def step(self, g: _Group) -> ca.Function:
        """``tune_step: (s, t_k, [v_k, w_k, p,] c) -> (s_next, quad, sample)`` (SX):
        s = [x; zeta; u_prev], sample = [z_k; u applied over the period]."""
        key = id(g)
        if key in self._steps:
            return self._steps[key]
        spec = g.spec
        nx, l, m = spec.nx, self.l, self.m
        seg = segment(sampled_dae(spec), "rk", {}, spec.substeps)
        S, tk, c = ca.SX.sym("s", nx + l + m), ca.SX.sym("t_k"), ca.SX.sym("c", self.nc)
        ex = extra_symbols(spec, ca.SX)
        X, Z, U = S[:nx], S[nx:nx + l], S[nx + l:]
        M = _unpack(c, l, self.p, m)
        y = measured_output(spec, X, ex)
        eta_hat = Z + ca.mtimes(M["Gamma_u"], U) + ca.mtimes(M["Gamma_2"], y)
        u = _clamp(ca.mtimes(M["K"], eta_hat), *self.limits, self.smooth)
        ua = _clamp(u, *spec.actuator, self.smooth)
        exd = {k: v for k, v in ex.items() if k != "v_k"}
        res = seg(x0=X, p=ca.vertcat(ua, tk, spec.period, *dae_params(exd)))
        z_next = ca.mtimes(M["Phi"], eta_hat) + ca.mtimes(M["Gamma_1"] - M["Gamma_2"], y)
        s_next = ca.vertcat(res["xf"], z_next, u)
        sample = ca.vertcat(spec.output(X), ua)
        f = ca.Function("tune_step", [S, tk, *ex.values(), c], [s_next, res["qf"], sample],
                        ["s", "t_k", *ex, "c"], ["s_next", "quad", "sample"])
        self._steps[key] = f
        return f

    def _initial(self, g: _Group, run: SimulationRun, c: Any) -> Any:
        """The loop state at t = 0: x0, the controller state forming eta_hat_0 = 0 with
        u_prev = 0 (``initial_state``: zeta = -Gamma_2 y_0), u_prev = 0."""
        spec = g.spec
        M = _unpack(c, self.l, self.p, self.m)
        y0 = np.array(spec.measure(ca.DM(run.x0))).reshape(-1)
        if "v_k" in run.inputs:
            y0 = y0 + run.inputs["v_k"][0]
        if spec.quantize is not None:
            from ..noise import quantize

            y0 = quantize(y0, spec.quantize)
        return ca.vertcat(ca.DM(run.x0), -ca.mtimes(M["Gamma_2"], ca.DM(y0)),
                          ca.DM.zeros(self.m))

    def _data(self, g: _Group, run: SimulationRun) -> list[Any]:
        N = run.t_grid.size - 1
        data: list[Any] = [ca.DM(run.t_grid[:N]).T]
        for name, _ in g.spec.inputs():
            a = run.inputs[name]
            data.append(ca.repmat(ca.DM(a), 1, N) if a.ndim == 1 else ca.DM(a[:N].T))
        return data

    def trajectory(self, c: Any, i: int) -> tuple[Any, Any, Any]:
        """(states, quads, samples) of scenario ``i``, one column per period."""
        for g in self.groups:
            if i in g.index:
                run = g.runs[g.index.index(i)]
                F = self.step(g).mapaccum("tune_loop", run.t_grid.size - 1)
                out = F(self._initial(g, run, c), *self._data(g, run), c)
                return out[0], out[1], out[2]
        raise ModelError(f"no scenario {i}")  # pragma: no cover - internal

    def objective(self, c: Any, per_run: Any, *, parallelization: str = "serial") -> Any:
        """The mean over the scenarios of ``per_run(quads, samples, horizon)`` (MX)."""
        total = 0
        for g in self.groups:
            run0 = g.runs[0]
            N = run0.t_grid.size - 1
            F = self.step(g).mapaccum("tune_loop", N)
            s0 = ca.MX.sym("s0", F.size1_in(0))
            args = [ca.MX.sym(f"a{j}", *F.size_in(j)) for j in range(1, F.n_in() - 1)]
            cs = ca.MX.sym("c", self.nc)
            _, Q, Smp = F(s0, *args, cs)
            J = per_run(Q, Smp, float(run0.t_grid[-1] - run0.t_grid[0]))
            H = ca.Function("tune_run", [s0, *args, cs], [J])
            Hm = H.map(len(g.runs), parallelization)
            s0s = ca.horzcat(*[self._initial(g, run, c) for run in g.runs])
            data = [self._data(g, run) for run in g.runs]
            stacked = [ca.horzcat(*[d[j] for d in data]) for j in range(len(args))]
            total = total + ca.sum2(Hm(s0s, *stacked, c))
        return total / len(self.runs)
