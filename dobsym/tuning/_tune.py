"""Differentiable tuning of the sampled ESO + DOBC design: :func:`tune`.

The design parameters theta (:func:`dobsym.design_space`: gamma through the DARE of the
sampled-data DOBC, the Kalman ESO's noise ratios through the filter DARE or the blocks of a
given gain, the scalings of K_w,i) map to the controller's matrices symbolically; the closed
loops of a batch of scenarios (noise seeds, parameter sets, disturbances) are one CasADi graph
(:mod:`dobsym._tuning_loop`: the simulator's RK4 plant step and the controller step on those
matrices, ``mapaccum`` over time, ``map`` over scenarios); IPOPT minimizes the mean objective
with its exact gradient by reverse-mode AD (limited-memory Hessian; the result is the
feasible iterate of least objective), subject to a
differentiable certificate of the design model's sampled loop M(theta):

    log ||M^k||_F / k <= log(max_radius),     k = 2^power,

an upper bound of log rho(M) (rho(M)^k <= ||M^k||), formed by repeated squaring with
rescaling. The result is re-built by the ordinary numeric path and certified, and the mean
objective is reported on the training and on held-out scenarios by :func:`dobsym.campaign`
(the exact clamp, the simulator's loop), beside the given baselines.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_matrix, check_choice, check_instance, check_int, check_positive
from ..campaigns import campaign
from ..controllers import Controller, SampledController
from ..errors import ArgumentTypeError, DesignError, ModelError, OptionError, SolverError
from ._loop import SCENARIO_KEYS, TrainingLoop, pack, setup_runs
from ._space import DesignSpace

__all__ = ["TuningObjective", "TuningProblem", "TuningResult", "tune", "tuning_problem"]

_SOLVERS = ("ipopt", "grid")


@dataclass(frozen=True)
class TuningObjective:
    """What :func:`dobsym.tune` minimizes per scenario (then averaged over the scenarios).

    ``kind="cost"``: the cost (2.9) ``int z'z + gamma u'Ru dt`` over the run (``gamma``,
    ``R``: the weights of the cost, fixed while the design's own gamma is tuned);
    ``"risk"``: the glucose risk index with a penalty below 54 mg/dl (:meth:`risk`);
    ``"rms"``: sqrt(int s_i^2 dt / T) of signal ``signal`` (``"z"`` or ``"u"``, the applied
    input) entry ``index``; ``"peak"``: the smoothed peak of |s_i| over the sample instants,
    ``tau log sum_k exp(sqrt(s_ik^2 + tau^2) / tau)`` (log-sum-exp of temperature ``tau``, in
    the units of the signal: at most ``tau (1 + log N)`` above the exact peak). Build with
    :meth:`cost`, :meth:`rms`, :meth:`peak`, :meth:`risk`.

    Examples
    --------
    >>> import dobsym
    >>> dobsym.TuningObjective.peak("z", 2, tau=1e-5).metric
    'peak_z[2]'
    """

    kind: str
    gamma: float = 1.0
    R: np.ndarray | None = None
    signal: str = "z"
    index: int = 0
    tau: float = 1.0
    offset: float = 0.0
    hypo: float = 54.0
    penalty: float = 0.0

    @classmethod
    def cost(cls, gamma: float, R: ArrayLike | None = None) -> TuningObjective:
        """The cost (2.9) with weights ``gamma``, ``R`` (identity by default).

        Parameters
        ----------
        gamma : float
            The control weight gamma > 0 of the cost (fixed while the design's gamma is
            tuned).
        R : array_like (m, m), optional
            The control weighting matrix (identity by default).
        """
        Rm = None if R is None else np.atleast_2d(np.asarray(R, dtype=float))
        return cls(kind="cost", gamma=check_positive("gamma", gamma), R=Rm)

    @classmethod
    def rms(cls, signal: str, index: int) -> TuningObjective:
        """The RMS of entry ``index`` of ``signal`` (``"z"`` or ``"u"``).

        Parameters
        ----------
        signal : {"z", "u"}
            The controlled output z or the applied input u.
        index : int
            The entry of the signal.
        """
        check_choice("signal", signal, ("z", "u"))
        return cls(kind="rms", signal=signal, index=check_int("index", index))

    @classmethod
    def peak(cls, signal: str, index: int, *, tau: float) -> TuningObjective:
        """The smoothed peak of |entry ``index`` of ``signal``| (temperature ``tau``).

        Parameters
        ----------
        signal : {"z", "u"}
            The controlled output z or the applied input u.
        index : int
            The entry of the signal.
        tau : float
            The temperature of the log-sum-exp (> 0, in the units of the signal).
        """
        check_choice("signal", signal, ("z", "u"))
        return cls(kind="peak", signal=signal, index=check_int("index", index),
                   tau=check_positive("tau", tau))

    @classmethod
    def risk(cls, index: int = 0, *, offset: float, hypo: float = 54.0,
             penalty: float = 100.0, width: float = 1.0) -> TuningObjective:
        """The glucose risk index of Kovatchev et al. (LBGI + HBGI, the mean over the samples
        of ``10 f(G)^2``, ``f(G) = 1.509 (ln(G)^1.084 - 5.381)``, G in mg/dl) of the output
        ``z[index]`` (a deviation: ``G = offset + z``), plus ``penalty`` times the mean of
        ``(width softplus((hypo - G) / width))^2``: a steep, smooth penalty below ``hypo``
        (54 mg/dl, level-2 hypoglycaemia). The exact metric (:meth:`exact`) is the index
        itself and ``hypo_readings`` counts the samples below ``hypo``.

        Parameters
        ----------
        index : int
            The entry of z that is the glucose deviation (default 0).
        offset : float
            The glucose at z = 0 (mg/dl, > 0): G = offset + z.
        hypo : float
            The threshold of the penalty (mg/dl; default 54).
        penalty : float
            The weight of the penalty below ``hypo`` (>= 0; default 100).
        width : float
            The width of the softplus (mg/dl, > 0; default 1).
        """
        return cls(kind="risk", signal="z", index=check_int("index", index),
                   tau=check_positive("width", width),
                   offset=check_positive("offset", offset), hypo=check_positive("hypo", hypo),
                   penalty=check_positive("penalty", penalty, allow_zero=True))

    @property
    def metric(self) -> str:
        """The exact metric of :class:`~dobsym.SimulationResult` the objective smooths."""
        if self.kind == "risk":
            return "risk_index"
        return "cost" if self.kind == "cost" else f"{self.kind}_{self.signal}[{self.index}]"

    def exact(self, result: Any) -> dict[str, float]:
        """The exact metric of a :class:`~dobsym.SimulationResult` (for the risk index, with
        ``hypo_readings``: the samples below ``hypo``); others read ``result.metrics``.

        Parameters
        ----------
        result : SimulationResult
            A finished run.

        Returns
        -------
        dict of str to float
        """
        if self.kind != "risk":
            return {self.metric: float(result.metrics[self.metric])}
        G = self.offset + np.asarray(result.z)[:, self.index]
        f = 1.509 * (np.log(np.maximum(G, 1.0)) ** 1.084 - 5.381)
        return {"risk_index": float(np.mean(10.0 * f * f)),
                "hypo_readings": float(np.sum(G < self.hypo))}

    def per_run(self, nz: int, m: int) -> Any:
        """``(quads, samples, horizon) -> J`` (MX) for the loop's layouts: quads rows
        int z_i^2 (nz), int u_j^2 (m), int u'Ru, int u_j (m); samples rows z (nz), u (m).

        Parameters
        ----------
        nz : int
            The size of the controlled output z.
        m : int
            The number of inputs.
        """
        size = nz if self.signal == "z" else m
        if self.kind != "cost" and not self.index < size:
            raise ModelError(f"index must be below {size} (the size of {self.signal}); got "
                             f"{self.index}")

        def f(Q: Any, S: Any, horizon: float) -> Any:
            if self.kind == "cost":
                return ca.sum2(ca.sum1(Q[:nz, :]) + self.gamma * Q[nz + m, :])
            row = self.index if self.signal == "z" else nz + self.index
            if self.kind == "risk":
                G = self.offset + S[row, :]
                f = 1.509 * (ca.log(ca.fmax(G, 1.0)) ** 1.084 - 5.381)
                v = (self.hypo - G) / self.tau
                soft = self.tau * (ca.fmax(v, 0) + ca.log1p(ca.exp(-ca.fabs(v))))
                return ca.sum2(10.0 * f**2 + self.penalty * soft**2) / S.size2()
            if self.kind == "rms":
                qrow = self.index if self.signal == "z" else nz + self.index
                return ca.sqrt(ca.sum2(Q[qrow, :]) / horizon)
            a = ca.sqrt(S[row, :] ** 2 + self.tau ** 2) / self.tau
            top = ca.mmax(a)
            return self.tau * (top + ca.log(ca.sum2(ca.exp(a - top))))

        return f


@dataclass(frozen=True, eq=False)
class TuningResult:
    """The outcome of :func:`dobsym.tune`.

    Attributes
    ----------
    names, theta, theta0 : the parameters (:attr:`DesignSpace.names`), tuned and start.
    controller : Controller
        The tuned design built by the ordinary numeric path, certified (``certify=True``).
    spectral_radius : float
        Its certificate: the spectral radius of the design model's sampled loop (< 1).
    radius_bound : float
        The differentiable bound ``||M^k||_F^(1/k)`` at theta (>= spectral_radius).
    objective : str
        The exact metric evaluated (``"cost"``, ``"peak_z[2]"``, ...).
    train, holdout : float
        Mean of that metric over the training and the held-out scenarios, evaluated by
        :func:`dobsym.campaign` with the exact clamp (inf when a run diverged).
    train_runs, holdout_runs : ndarray
        Per scenario (NaN: diverged).
    training_objective : float
        The (smoothed) objective of the symbolic loop at theta.
    baselines : Mapping[str, Mapping[str, float]]
        ``{"start": ..., name: ...}``: ``train``/``holdout`` means of the start design and of
        each given baseline controller, on the same scenarios.
    solver : str
    status : str
        The solver's return status (``"grid"`` for the grid search).
    evaluations : int
        Objective evaluations (each one run of every training scenario; IPOPT's gradient
        evaluations are counted in ``gradient_evaluations``).
    gradient_evaluations : int
    wall_time : float
        Seconds, for the whole call.
    diagnostics : Mapping
        ``iterations`` (IPOPT), ``grid_values`` (grid search), and for the risk objective
        ``hypo_runs``: per design, the training and held-out runs with any reading below
        ``hypo`` (a diverged run counts).
    """

    names: tuple[str, ...]
    theta: np.ndarray
    theta0: np.ndarray
    controller: Controller
    spectral_radius: float
    radius_bound: float
    objective: str
    train: float
    holdout: float | None
    train_runs: np.ndarray
    holdout_runs: np.ndarray | None
    training_objective: float
    baselines: Mapping[str, Mapping[str, float | None]]
    solver: str
    status: str
    evaluations: int
    gradient_evaluations: int
    wall_time: float
    diagnostics: Mapping[str, Any] = field(default_factory=dict)

    def table(self) -> str:
        """A Markdown table of the tuned design beside the baselines."""
        rows = ["| design | train | held-out |", "| --- | --- | --- |"]

        def fmt(v: float | None) -> str:
            return "-" if v is None else f"{v:.6g}"

        rows.append(f"| tuned ({self.solver}) | {fmt(self.train)} | {fmt(self.holdout)} |")
        for name, b in self.baselines.items():
            rows.append(f"| {name} | {fmt(b['train'])} | {fmt(b.get('holdout'))} |")
        return "\n".join(rows)


def radius_bound(M: Any, power: int) -> Any:
    """``log ||M^(2^power)||_F / 2^power`` (MX), by repeated squaring with rescaling."""
    A, logscale = M, 0
    for _ in range(power):
        nrm = ca.norm_fro(A)
        A = ca.mtimes(A / nrm, A / nrm)
        logscale = 2 * (logscale + ca.log(nrm))
    return (logscale + ca.log(ca.norm_fro(A))) / 2.0 ** power


def _evaluate(plant: object, ctrl: SampledController, scenarios: Sequence[Mapping[str, Any]],
              obj: TuningObjective, common: dict[str, Any]) -> tuple[np.ndarray, int | None]:
    """The exact metric per scenario by :func:`dobsym.campaign` (NaN: diverged) and, for the
    risk index, the number of runs with a reading below ``hypo`` (a diverged run counts)."""
    res = campaign(plant, ctrl, scenarios=list(scenarios),
                   metrics=obj.exact if obj.kind == "risk" else None, **common)
    nan = np.full(len(scenarios), np.nan)
    v = np.asarray(res.metrics.get(obj.metric, nan), dtype=float)
    if obj.kind != "risk":
        return v, None
    h = np.asarray(res.metrics.get("hypo_readings", nan), dtype=float)
    return v, int(np.sum(~(h == 0)))


def _mean(v: np.ndarray) -> float:
    return float(np.mean(v)) if np.all(np.isfinite(v)) else math.inf


def _grid_points(space: DesignSpace, budget: int, seed: int) -> np.ndarray:
    """theta_0 and budget - 1 points of the tensor grid over the bounds: per parameter k >= 2
    levels evenly spread from its lower to its upper bound, and its theta_0 (so that every
    level set holds the start); a seeded random subset when the grid exceeds the budget."""
    d = space.size
    k = max(2, int(math.floor((budget - 1) ** (1.0 / d) + 1e-9))) if budget > 1 else 2
    levels = [np.unique(np.append(np.linspace(lo, hi, k), t0))
              for lo, hi, t0 in zip(space.lower, space.upper, space.theta0, strict=True)]
    shape = tuple(lv.size for lv in levels)
    total = int(np.prod(shape))
    rng = np.random.default_rng(seed)
    count = min(budget - 1, total)
    pick = rng.choice(total, size=count, replace=False) if total > count else np.arange(total)
    pts = [space.theta0]
    for flat in pick:
        idx = np.unravel_index(int(flat), shape)
        pt = np.array([levels[j][idx[j]] for j in range(d)])
        if not np.array_equal(pt, space.theta0):
            pts.append(pt)
    return np.array(pts)


def _check_tune_args(space: object, objective: object, solver: str, max_radius: float | None,
                     max_iter: int) -> None:
    check_choice("solver", solver, _SOLVERS)
    if max_radius is not None:
        mr = check_positive("max_radius", max_radius)
        if not mr <= 1.0:
            raise OptionError(f"max_radius must be in (0, 1]; got {max_radius!r}")
    check_int("max_iter", max_iter, minimum=0, error=OptionError)


class TuningProblem:
    """The training objective of :func:`dobsym.tune` as CasADi Functions of theta.

    Built by :func:`dobsym.tuning_problem`. ``value(theta)`` is the mean objective over the
    scenarios (one forward run of the batch), ``gradient(theta)`` the value and its exact
    gradient (reverse-mode AD through the loop, the DAREs and the ESO's sampling),
    ``radius_bound(theta)`` the differentiable certificate bound ``||M^k||_F^(1/k)`` of the
    design model's sampled loop, ``trajectory(theta, i)`` the loop of scenario ``i``.
    """

    def __init__(self, space: DesignSpace, objective: TuningObjective, loop: TrainingLoop,
                 nz: int, power: int, ctrl0: Controller, R: np.ndarray,
                 shared: Mapping[str, Any]) -> None:
        self.space, self.objective, self.loop, self.nz = space, objective, loop, nz
        self.ctrl0, self.R, self.shared = ctrl0, R, dict(shared)
        th = ca.MX.sym("theta", space.size)
        mats = space.matrices(th)
        self.c = pack(mats)
        self.J = loop.objective(self.c, objective.per_run(nz, loop.m))
        self.g = radius_bound(space.loop_matrix(mats), power)
        self.theta = th
        self._value = ca.Function("tune_objective", [th], [self.J, self.g], ["theta"],
                                  ["J", "log_radius_bound"])
        self._grad: ca.Function | None = None

    def value(self, theta: ArrayLike) -> float:
        """The mean objective over the scenarios at ``theta``.

        Parameters
        ----------
        theta : array_like (space.size,)
            The design parameters, in the order of ``space.names`` (finite).
        """
        return float(self._value(self._theta(theta))[0])

    def radius_bound(self, theta: ArrayLike) -> float:
        """``||M^k||_F^(1/k)`` at ``theta`` (an upper bound of the spectral radius).

        Parameters
        ----------
        theta : array_like (space.size,)
            The design parameters, in the order of ``space.names`` (finite).
        """
        return math.exp(float(self._value(self._theta(theta))[1]))

    def gradient(self, theta: ArrayLike) -> tuple[float, np.ndarray]:
        """The objective and its gradient (reverse-mode AD) at ``theta``.

        Parameters
        ----------
        theta : array_like (space.size,)
            The design parameters, in the order of ``space.names`` (finite).

        Returns
        -------
        value : float
        gradient : ndarray (space.size,)
        """
        if self._grad is None:
            self._grad = ca.Function("tune_gradient", [self.theta],
                                     [self.J, ca.gradient(self.J, self.theta)], ["theta"],
                                     ["J", "grad"])
        J, G = self._grad(self._theta(theta))
        return float(J), np.array(G).reshape(-1)

    def trajectory(self, theta: ArrayLike, i: int) -> dict[str, np.ndarray]:
        """Scenario ``i`` at ``theta``: ``s`` the loop states after each period (rows:
        periods; columns x, zeta, u_prev), ``quad`` the period integrals, ``sample`` z and
        the applied u at each instant.

        Parameters
        ----------
        theta : array_like (space.size,)
            The design parameters, in the order of ``space.names`` (finite).
        i : int
            The scenario, 0 <= i < len(scenarios).
        """
        i = check_int("i", i)
        if not i < len(self.loop.runs):
            raise ModelError(f"i must be below {len(self.loop.runs)} (the scenarios); got {i}")
        S, Q, Smp = self.loop.trajectory(self.c, i)
        f = ca.Function("tune_trajectory", [self.theta], [S, Q, Smp])
        return {k: np.array(v).T for k, v in zip(("s", "quad", "sample"),
                                                  f(self._theta(theta)), strict=True)}

    def _theta(self, theta: ArrayLike) -> np.ndarray:
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.size != self.space.size or not np.all(np.isfinite(th)):
            raise ModelError(f"theta must be {self.space.size} finite numbers "
                             f"({', '.join(self.space.names)}); got {np.shape(theta)}")
        return th


def tuning_problem(
    space: DesignSpace,
    plant: object,
    scenarios: Sequence[Mapping[str, Any]],
    objective: TuningObjective,
    *,
    t_final: float,
    substeps: int = 2,
    smooth: float = 0.0,
    power: int = 14,
    **simulate_kw: Any,
) -> TuningProblem:
    """The training objective of :func:`dobsym.tune` (parameters as there), differentiable.

    Parameters
    ----------
    space : DesignSpace
        From :func:`dobsym.design_space`.
    plant : NonlinearPlant or CaseStudy
        As for :func:`dobsym.simulate` (no input delay).
    scenarios : sequence of mappings
        One mapping of :func:`dobsym.simulate` keywords per run (see :func:`tune`).
    objective : TuningObjective
        What is minimized per scenario, then averaged.
    t_final : float
        The horizon of every run.
    substeps : int
        RK4 steps per period (>= 1, default 2).
    smooth : float
        The smooth clamp's width (>= 0; default 0, the exact clamp).
    power : int
        k = 2^power in the certificate bound (>= 1, default 14).
    **simulate_kw
        Keywords shared by all scenarios (``exogenous``, ``bounds``, ...).

    Returns
    -------
    TuningProblem

    See Also
    --------
    tune : Minimizes the problem's objective.
    design_space : The parameters theta.
    TuningObjective : The objectives per scenario.
    simulate : The closed loop each scenario is.

    Examples
    --------
    >>> import numpy as np, casadi as ca, dobsym
    >>> m = dobsym.DisturbedModel(A=[[0.0]], Bu=[[1.0]], Bw=[[1.0]], Cy=[[1.0]], Cz=[[1.0]])
    >>> sp = dobsym.design_space(m, r=0, Ts=0.01, gamma=1.0,
    ...                          observer={"Q_w": [[1.0]], "R_v": [[1e-2]]})
    >>> x, u = ca.SX.sym("x"), ca.SX.sym("u")
    >>> plant = dobsym.NonlinearPlant(ca.Function("f", [x, u], [u + 0.1]))
    >>> pb = dobsym.tuning_problem(sp, plant, [{"x0": [0.1]}],
    ...                            dobsym.TuningObjective.cost(1.0), t_final=0.2)
    >>> J, g = pb.gradient(sp.theta0)
    >>> g.shape
    (3,)
    """
    sp = check_instance("space", space, DesignSpace, what="dobsym.design_space(...)")
    obj = check_instance("objective", objective, TuningObjective,
                         what="dobsym.TuningObjective")
    check_int("substeps", substeps, minimum=1, error=OptionError)
    check_positive("smooth", smooth, allow_zero=True, error=OptionError)
    check_int("power", power, minimum=1, error=OptionError)
    bad = set(simulate_kw) - set(SCENARIO_KEYS)
    if bad:
        raise OptionError(f"tune: unknown keyword(s) {', '.join(sorted(bad))}")
    T = check_positive("t_final", t_final)
    m = sp.model.m
    R = np.eye(m) if obj.R is None else as_matrix("objective R", obj.R, rows=m, cols=m)
    ctrl0 = sp.controller(sp.theta0)
    runs = setup_runs(plant, ctrl0, scenarios, t_final=T, gamma=obj.gamma, R=R,
                      substeps=substeps, shared=simulate_kw)
    keys = [sc.get("exogenous", simulate_kw.get("exogenous")) for sc in scenarios]
    loop = TrainingLoop(runs, (sp.eso.l, sp.eso.p, m), (sp.u_min, sp.u_max), smooth, keys)
    nz = runs[0].spec.output.numel_out(0)
    return TuningProblem(sp, obj, loop, nz, power, ctrl0, R, simulate_kw)


class _BestIterate(ca.Callback):
    """IPOPT's iteration callback: keeps the feasible iterate of least objective (IPOPT's last
    iterate need not be it on a nonconvex problem: its filter may accept increases of f)."""

    def __init__(self, nx: int, ng: int, g_max: float) -> None:
        ca.Callback.__init__(self)
        self.nx, self.ng, self.g_max = nx, ng, g_max
        self.f = math.inf
        self.x: np.ndarray | None = None
        self.construct("tune_iterations", {})

    def get_n_in(self) -> int:
        return int(ca.nlpsol_n_out())

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return str(ca.nlpsol_out(i))

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg: Any) -> list[Any]:
        f = float(arg[1])
        g = np.array(arg[2]).reshape(-1)
        if math.isfinite(f) and f < self.f and np.all(g <= self.g_max + 1e-12):
            self.f, self.x = f, np.array(arg[0]).reshape(-1)
        return [0]


def _solve_ipopt(space: DesignSpace, th: Any, J: Any, g: Any, max_radius: float | None,
                 max_iter: int, options: Mapping[str, Any] | None) -> tuple[np.ndarray, str,
                                                                            dict]:
    """IPOPT (limited-memory Hessian, no watchdog) from theta_0; the best feasible iterate."""
    g_max = math.log(max_radius) if max_radius is not None else math.inf
    best = _BestIterate(space.size, 1 if max_radius is not None else 0, g_max)
    opts: dict[str, Any] = {"ipopt.hessian_approximation": "limited-memory",
                            "ipopt.max_iter": int(max_iter), "ipopt.print_level": 0,
                            "print_time": False, "ipopt.tol": 1e-6,
                            "ipopt.acceptable_iter": 3,
                            "ipopt.watchdog_shortened_iter_trigger": 0,
                            "ipopt.sb": "yes", "iteration_callback": best}
    opts.update(dict(options or {}))
    nlp: dict[str, Any] = {"x": th, "f": J}
    lbg: list[float] = []
    ubg: list[float] = []
    if max_radius is not None:
        nlp["g"] = g
        lbg, ubg = [-math.inf], [g_max]
    try:
        S = ca.nlpsol("tune", "ipopt", nlp, opts)
        sol = S(x0=space.theta0, lbx=space.lower, ubx=space.upper, lbg=lbg, ubg=ubg)
    except RuntimeError as exc:
        raise SolverError(f"tune: IPOPT failed ({exc})") from None
    st = dict(S.stats())
    x = np.array(sol["x"]).reshape(-1)
    st["best_iterate_objective"] = best.f
    if best.x is not None and best.f < float(sol["f"]):
        x = best.x
    return x, str(st.get("return_status", "")), st


def tune(
    space: DesignSpace,
    plant: object,
    scenarios: Sequence[Mapping[str, Any]],
    objective: TuningObjective,
    *,
    t_final: float,
    holdout: Sequence[Mapping[str, Any]] | None = None,
    baselines: Mapping[str, SampledController] | None = None,
    max_radius: float | None = 0.9995,
    solver: str = "ipopt",
    max_iter: int = 20,
    grid_points: int = 20,
    seed: int = 0,
    substeps: int = 2,
    smooth: float = 0.0,
    power: int = 14,
    workers: int | None = None,
    solver_options: Mapping[str, Any] | None = None,
    **simulate_kw: Any,
) -> TuningResult:
    """Tune the sampled ESO + DOBC design by the gradient of its closed-loop outcome.

    Minimizes the mean of ``objective`` over the closed loops of ``scenarios`` (the nonlinear
    ``plant`` with the controller of theta, RK4 with ``substeps`` per period) over theta in
    the bounds of ``space``, the design model's sampled loop certified with a margin (see the
    module docstring, ``max_radius``); then builds the tuned design by the ordinary path
    (:meth:`DesignSpace.controller`, certified) and evaluates it, the start design and the
    ``baselines`` on the training and ``holdout`` scenarios by :func:`dobsym.campaign`.

    Parameters
    ----------
    space : DesignSpace
        From :func:`dobsym.design_space`.
    plant : NonlinearPlant or CaseStudy
        As for :func:`dobsym.simulate` (no input delay).
    scenarios, holdout : sequence of mappings
        One mapping per run of :func:`dobsym.simulate` keywords ``x0``, ``exogenous``,
        ``noise``, ``params``, ``process_noise``, ``bounds`` (seeded noise models, so that a
        scenario is the same run every time). ``holdout``: other seeds and parameter draws,
        never seen by the solver.
    objective : TuningObjective
    t_final : float
        The horizon of every run.
    baselines : mapping of name to controller, optional
        Designs evaluated beside the tuned one (e.g. the thesis' design).
    max_radius : float or None
        The bound on the differentiable certificate (None: no stability constraint).
    solver : {"ipopt", "grid"}
        ``"grid"``: the best of ``grid_points`` evaluations (theta_0 and points of the tensor
        grid over the bounds whose levels include theta_0, a random subset seeded by ``seed``
        when it has more points): the baseline of a grid search.
    max_iter : int
        IPOPT iterations.
    grid_points : int
        ``solver="grid"``: the number of evaluations (default 20).
    seed : int
        ``solver="grid"``: the seed of the random subset of the tensor grid (default 0).
    substeps, smooth : int, float
        RK4 steps per period; the smooth clamp's width (0: the exact clamp; see
        :mod:`dobsym._tuning_loop`).
    power : int
        k = 2^power in the certificate bound.
    workers : int, optional
        Threads of the evaluating campaigns.
    solver_options : mapping, optional
        Options passed to ``casadi.nlpsol`` (``"ipopt.tol"``, ...).
    **simulate_kw :
        Keywords shared by all scenarios (``exogenous``, ``bounds``, ...).

    Returns
    -------
    TuningResult

    Raises
    ------
    ArgumentTypeError, ModelError, OptionError
        Bad arguments (naming them).
    DesignError
        The tuned design fails the ordinary path's certificate.
    SolverError
        IPOPT failed.

    See Also
    --------
    design_space : The parameters that are tuned.
    tuning_problem : The differentiable training objective.
    campaign : Evaluates the designs on the scenarios.
    dobc : The DOBC design the tuning starts from.
    """
    t_start = time.perf_counter()
    _check_tune_args(space, objective, solver, max_radius, max_iter)
    pb = tuning_problem(space, plant, scenarios, objective, t_final=t_final,
                        substeps=substeps, smooth=smooth, power=power, **simulate_kw)
    sp, obj, ctrl0, R, T = pb.space, pb.objective, pb.ctrl0, pb.R, float(t_final)
    if holdout is not None:
        setup_runs(plant, ctrl0, holdout, t_final=T, gamma=obj.gamma, R=R,
                   substeps=substeps, shared=simulate_kw, what="holdout")
    for name, b in (baselines or {}).items():
        if not isinstance(b, SampledController):
            raise ArgumentTypeError(f"baselines[{name!r}] must be a sampled controller; got "
                                    f"{type(b).__name__}")
    Jf = pb._value
    diag: dict[str, Any] = {}
    if solver == "ipopt":
        theta, status, st = _solve_ipopt(sp, pb.theta, pb.J, pb.g, max_radius, max_iter,
                                         solver_options)
        n_f, n_g = int(st.get("n_call_nlp_f", 0)), int(st.get("n_call_nlp_grad_f", 0))
        diag["iterations"] = int(st.get("iter_count", 0))
    else:
        pts = _grid_points(sp, check_int("grid_points", grid_points, minimum=1,
                                         error=OptionError), seed)
        vals = []
        for pt in pts:
            Jv, gv = (float(v) for v in Jf(pt))
            ok = math.isfinite(Jv) and (max_radius is None or gv <= math.log(max_radius))
            vals.append(Jv if ok else math.inf)
        if not np.isfinite(np.min(vals)):
            raise DesignError("tune: no grid point gives a finite objective within the "
                              "certificate bound")
        theta, status, n_f, n_g = pts[int(np.argmin(vals))], "grid", len(pts), 0
        diag["grid_values"] = np.array(vals)
    J_opt, g_opt = (float(v) for v in Jf(theta))
    ctrl = sp.controller(theta, certify=True)  # the ordinary numeric path re-checks
    common = {"t_final": T, "integrator": "rk", "substeps": substeps, "gamma": obj.gamma,
              "R": R, "workers": workers, **simulate_kw}
    ev = {"train": list(scenarios), "holdout": None if holdout is None else list(holdout)}

    def both(c: SampledController) -> tuple[np.ndarray, np.ndarray | None, list]:
        tr, h_tr = _evaluate(plant, c, ev["train"] or [], obj, common)
        ho, h_ho = (None, None) if ev["holdout"] is None else _evaluate(plant, c, ev["holdout"],
                                                                       obj, common)
        return tr, ho, [h_tr, h_ho]

    tr, ho, hypo = both(ctrl)
    base: dict[str, dict[str, float | None]] = {}
    hypo_runs = {"tuned": hypo}
    for name, c in {"start": ctrl0, **dict(baselines or {})}.items():
        btr, bho, hypo_runs[name] = both(c)
        base[name] = {"train": _mean(btr), "holdout": None if bho is None else _mean(bho)}
    if obj.kind == "risk":  # runs with a reading below hypo: (training, held-out)
        diag["hypo_runs"] = hypo_runs
    return TuningResult(
        names=sp.names, theta=theta, theta0=sp.theta0.copy(), controller=ctrl,
        spectral_radius=float(ctrl.spectral_radius), radius_bound=math.exp(g_opt),
        objective=obj.metric, train=_mean(tr), holdout=None if ho is None else _mean(ho),
        train_runs=tr, holdout_runs=ho, training_objective=J_opt, baselines=base,
        solver=solver, status=status, evaluations=n_f, gradient_evaluations=n_g,
        wall_time=time.perf_counter() - t_start, diagnostics=diag)
