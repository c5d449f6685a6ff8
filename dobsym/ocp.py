"""Direct preview optimal control (3.1) with CasADi Opti + IPOPT, and its cross-checks.

Three independent ways to the optimal control of (2.8) for the cost (2.9)/(3.1) with a known
disturbance w, to verify the closed form (3.9) of :mod:`dobsym.preview`:

* :func:`solve_preview_ocp` - the finite-horizon problem (3.1) transcribed by direct
  collocation or by multiple shooting and solved by IPOPT;
* :func:`backward_sweep` - the backward integration of the Riccati and costate equations
  (3.4a)-(3.4b) with a CasADi (CVODES) integrator;
* :func:`closed_loop_cost` - the cost of (2.9) over a window for any law ``u(t, x)`` applied
  to the linear model (preview-optimal, DOBC truncations, rejection baseline, ...).

All signals are in model (deviation) coordinates; trajectories are time-major.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np
import scipy.integrate
import scipy.linalg
from numpy.typing import ArrayLike

from ._linalg import cost_exponential
from ._validation import as_vector, check_choice, check_finite, check_instance, check_positive
from .errors import ArgumentTypeError, ModelError, OptionError, SolverError
from .feedback import DOBC, Disturbance, Signal, check_reference, dobc, preview_control
from .model import DisturbedModel

__all__ = [
    "BackwardSweep",
    "ClosedLoopCost",
    "PreviewOCPSolution",
    "backward_sweep",
    "closed_loop_cost",
    "solve_preview_ocp",
]

_METHODS = ("collocation", "multiple_shooting")
_TERMINALS = ("are", "none")
_GRIDS = ("uniform", "graded")
_FIT_NODES = 6  # Gauss-Legendre nodes of the per-interval polynomial fit of w (shooting)

_IPOPT_DEFAULTS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "print_time": False,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-10,
    "ipopt.hessian_constant": "yes",
    "ipopt.jac_c_constant": "yes",
    "ipopt.jac_d_constant": "yes",
}


@dataclass(frozen=True, eq=False)
class PreviewOCPSolution:
    """IPOPT solution of the finite-horizon preview problem (3.1).

    Attributes
    ----------
    t : ndarray (N+1,)
        Grid t0 = t[0] < ... < t[N] = t0 + T.
    u : ndarray (N, m)
        Piecewise-constant control, ``u[k]`` on [t[k], t[k+1]); ``u[0]`` is the first control.
    x : ndarray (N+1, n)
        State at the grid points.
    cost : float
        Optimal value of (3.1) (terminal term included when ``terminal="are"``).
    status : str
        IPOPT's return status ("Solve_Succeeded", ...).
    iterations : int
        IPOPT iterations.
    solve_time : float
        Wall time of the IPOPT solve (s).
    method, grid, terminal : str
        The transcription options used.
    """

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    cost: float
    status: str
    iterations: int
    solve_time: float
    method: str
    grid: str
    terminal: str


def _check_model(model: object) -> DisturbedModel:
    return check_instance("model", model, DisturbedModel)


def _check_N(N: object) -> int:
    if isinstance(N, bool) or not isinstance(N, int | np.integer) or N < 2:
        raise ModelError(f"N must be an integer >= 2; got {N!r}")
    return int(N)


def ocp_grid(
    T: float, N: int, *, t0: float = 0.0, grid: str = "uniform", grading: float = 2.0
) -> np.ndarray:
    """Time grid of :func:`solve_preview_ocp`: uniform, or ``t0 + T (k/N)^grading`` (graded)."""
    T_ = check_positive("T", T)
    N_ = _check_N(N)
    check_choice("grid", grid, _GRIDS)
    s = np.arange(N_ + 1) / N_
    if grid == "graded":
        p = check_positive("grading", grading)
        if p < 1.0:
            raise ModelError(f"grading must be >= 1 (1 is uniform); got {grading!r}")
        s = s**p
    return check_finite("t0", t0) + T_ * s


def _collocation(opti: ca.Opti, model: DisturbedModel, gR: np.ndarray, sig: Signal,
                 tg: np.ndarray, x0: np.ndarray, degree: int,
                 track: tuple[Signal, np.ndarray] | None = None) -> tuple[ca.MX, ca.MX, ca.MX]:
    """Legendre collocation of degree d; u piecewise constant; cost by the Gauss weights
    (``track`` = (rho, Sr): z = Cz x - Sr rho(t) at the collocation points)."""
    n, m, N = model.n, model.m, tg.size - 1
    tau = np.concatenate([[0.0], ca.collocation_points(degree, "legendre")])
    d = degree
    C = np.zeros((d + 1, d + 1))  # C[r, j]: derivative of Lagrange basis r at tau_j
    D = np.zeros(d + 1)  # basis values at tau = 1
    B = np.zeros(d + 1)  # integrals over [0, 1]
    for r in range(d + 1):
        coeff = np.array([1.0])
        for s in range(d + 1):
            if s != r:
                coeff = np.convolve(coeff, [1.0, -tau[s]]) / (tau[r] - tau[s])
        poly = np.poly1d(coeff)
        D[r] = poly(1.0)
        dpoly = np.polyder(poly)
        C[r] = [dpoly(tj) for tj in tau]
        B[r] = np.polyint(poly)(1.0)
    h = np.diff(tg)
    hrow = ca.DM(h.reshape(1, -1))
    X = opti.variable(n, N + 1)
    U = opti.variable(m, N)
    Xc = [opti.variable(n, N) for _ in range(d)]
    A, Bu, Bw, Cz = (ca.DM(M) for M in (model.A, model.Bu, model.Bw, model.Cz))
    opti.subject_to(X[:, 0] == ca.DM(x0))
    cost = ca.sum2(ca.sum1(U * ca.mtimes(ca.DM(gR), U)) * hrow)
    end = D[0] * X[:, :N]
    for j in range(1, d + 1):
        Wj = ca.DM(sig.many(tg[:-1] + tau[j] * h).T)  # (q, N)
        xp = C[0, j] * X[:, :N]
        for r in range(1, d + 1):
            xp = xp + C[r, j] * Xc[r - 1]
        rhs = ca.mtimes(A, Xc[j - 1]) + ca.mtimes(Bu, U) + ca.mtimes(Bw, Wj)
        opti.subject_to(xp == ca.repmat(hrow, n, 1) * rhs)
        end = end + D[j] * Xc[j - 1]
        zj = ca.mtimes(Cz, Xc[j - 1])
        if track is not None:
            zj = zj - ca.DM(track[1] @ track[0].many(tg[:-1] + tau[j] * h).T)
        cost = cost + B[j] * ca.sum2(ca.sum1(zj * zj) * hrow)
    opti.subject_to(X[:, 1:] == end)
    return X, U, cost


def _shooting_blocks(model: DisturbedModel, gR: np.ndarray, h: float,
                     Sr: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretization and exact cost of one interval, w a degree-p polynomial.

    Extended state xi = [x; u; b] with w(t_k + s h) = sum_i b_i s^i / i! (b a nilpotent chain
    in the normalized time s); with a reference (selection ``Sr``) b continues with the chain
    of rho, which enters z = Cz x - Sr rho but not the dynamics. Returns Phi = e^{F h} rows of
    x, and W = int xi' Q xi (Van Loan).
    """
    n, m, q = model.n, model.m, model.q
    p1 = _FIT_NODES
    nr = 0 if Sr is None else Sr.shape[1]
    ne = n + m + (q + nr) * p1
    F = np.zeros((ne, ne))
    F[:n, :n] = model.A * h
    F[:n, n : n + m] = model.Bu * h
    F[:n, n + m : n + m + q] = model.Bw * h
    for k, a0 in ((q, n + m), (nr, n + m + q * p1)):
        for i in range(p1 - 1):
            a = a0 + k * i
            F[a : a + k, a + k : a + 2 * k] = np.eye(k)
    Cze = np.zeros((model.Cz.shape[0], ne))
    Cze[:, :n] = model.Cz
    if Sr is not None:
        Cze[:, n + m + q * p1 : n + m + q * p1 + nr] = -Sr
    Qe = Cze.T @ Cze * h
    Qe[n : n + m, n : n + m] = gR * h
    Phi, W = cost_exponential(F, Qe)
    return Phi[:n], W


_FIT_S = 0.5 * (np.polynomial.legendre.leggauss(_FIT_NODES)[0] + 1.0)
_FIT_LU = scipy.linalg.lu_factor(
    np.array([[si**i / math.factorial(i) for i in range(_FIT_NODES)] for si in _FIT_S])
)


def _fit_coefficients(sig: Signal, a: float, h: float) -> np.ndarray:
    """Chain coefficients b (p1 q,) of the interpolating polynomial of w on [a, a + h]."""
    Wn = sig.many(a + _FIT_S * h)  # (p1, q)
    b = scipy.linalg.lu_solve(_FIT_LU, Wn)  # (p1, q): row i = i-th derivative in normalized s
    return b.reshape(-1)


def _shooting(opti: ca.Opti, model: DisturbedModel, gR: np.ndarray, sig: Signal,
              tg: np.ndarray, x0: np.ndarray,
              track: tuple[Signal, np.ndarray] | None = None) -> tuple[ca.MX, ca.MX, ca.MX]:
    n, m, N = model.n, model.m, tg.size - 1
    Sr = None if track is None else track[1]
    h = np.diff(tg)
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    Pxu, Wxu, Wlin, const = [], [], [], 0.0
    D = np.zeros((n, N))
    for k in range(N):
        key = round(float(h[k]), 14)
        if key not in cache:
            cache[key] = _shooting_blocks(model, gR, float(h[k]), Sr)
        Phi, W = cache[key]
        b = _fit_coefficients(sig, float(tg[k]), float(h[k]))
        if track is not None:
            b = np.concatenate([b, _fit_coefficients(track[0], float(tg[k]), float(h[k]))])
        Pxu.append(ca.DM(Phi[:, : n + m]))
        D[:, k] = Phi[:, n + m :] @ b
        Wxu.append(ca.DM(W[: n + m, : n + m]))
        Wlin.append(W[: n + m, n + m :] @ b)
        const += float(b @ W[n + m :, n + m :] @ b)
    X = opti.variable(n, N + 1)
    U = opti.variable(m, N)
    Y = ca.vec(ca.vertcat(X[:, :N], U))  # per interval [x_k; u_k]
    opti.subject_to(X[:, 0] == ca.DM(x0))
    xnext = ca.mtimes(ca.diagcat(*Pxu), Y) + ca.DM(D.T.reshape(-1))
    opti.subject_to(ca.vec(X[:, 1:]) == xnext)
    L = ca.DM(np.concatenate(Wlin))
    cost = ca.bilin(ca.diagcat(*Wxu), Y, Y) + 2 * ca.dot(L, Y) + const
    return X, U, cost


def solve_preview_ocp(
    model: DisturbedModel,
    gamma: float,
    R: ArrayLike,
    x0: ArrayLike,
    w: Disturbance,
    *,
    T: float,
    N: int,
    t0: float = 0.0,
    terminal: Literal["are", "none"] = "are",
    method: Literal["collocation", "multiple_shooting"] = "collocation",
    grid: Literal["uniform", "graded"] = "uniform",
    grading: float = 2.0,
    degree: int = 3,
    ipopt_options: Mapping[str, Any] | None = None,
    reference: Disturbance | None = None,
    reference_selection: ArrayLike | None = None,
) -> PreviewOCPSolution:
    """Solve the finite-horizon preview problem (3.1) for a known w with CasADi Opti + IPOPT.

    ``min x(T)' S_T x(T) + int_t0^{t0+T} [z'z + gamma u'Ru] ds`` s.t. (2.8), x(t0) = x0,
    with S_T the ARE solution (3.2) (``terminal="are"``) or no terminal term (``"none"``).
    The control is piecewise constant on the grid.

    Parameters
    ----------
    model : DisturbedModel
    gamma, R :
        Weights of (2.9); ``R=None`` is the identity.
    x0 : (n,) array_like
    w : callable or (t_samples, w_samples)
        Known disturbance on [t0, t0 + T].
    T : float
        Horizon length (> 0).
    N : int
        Number of intervals (>= 2).
    t0 : float
        Initial time (w is evaluated at absolute times).
    terminal : {"are", "none"}
    method : {"collocation", "multiple_shooting"}
        Legendre direct collocation of ``degree``, or multiple shooting with the exact ZOH
        discretization and exact interval cost (Van Loan), w fitted per interval by a
        degree-5 polynomial.
    grid : {"uniform", "graded"}
        Graded is ``t0 + T (k/N)^grading``: the first interval shrinks like T/N^grading, which
        removes the O(h) bias of a piecewise-constant u[0] against u_gamma(t0).
    grading : float
        Exponent (>= 1) of the graded grid.
    degree : int
        Collocation degree (1..9).
    ipopt_options : mapping, optional
        Options passed to ``Opti.solver("ipopt", ...)`` over the silent defaults
        (``{"ipopt.max_iter": 1}`` ...).
    reference : callable or (t_samples, rho_samples), optional
        The tracking cost: z = Cz x - Sr rho(t) in (2.9) for a reference known on
        [t0, t0 + T] (like w: a callable t -> R^{n_rho} or samples); the terminal weight stays
        x(T)' S_T x(T). This is the problem whose first control ``dobc(..., reference=)``
        gives for a polynomial rho (:mod:`dobsym._dobc_reference`).
    reference_selection : (n_z, n_rho) array_like, optional
        Sr; the identity by default (rho has n_z channels).

    Returns
    -------
    PreviewOCPSolution

    Raises
    ------
    SolverError
        IPOPT did not succeed; ``.status`` carries its return status.

    See Also
    --------
    backward_sweep : The same problem by the Riccati and costate equations (3.4).
    preview_control : The infinite-horizon law (3.9) the solution tends to.
    closed_loop_cost : The cost (2.9) of a law in closed loop.
    """
    model = _check_model(model)
    T_ = check_positive("T", T)
    N_ = _check_N(N)
    t0_ = check_finite("t0", t0)
    check_choice("terminal", terminal, _TERMINALS)
    check_choice("method", method, _METHODS)
    check_choice("grid", grid, _GRIDS)
    if method == "collocation" and (
        isinstance(degree, bool) or not isinstance(degree, int | np.integer)
        or not 1 <= degree <= 9
    ):
        raise ModelError(f"degree must be an integer in 1..9; got {degree!r}")
    x0v = as_vector("x0", x0, size=model.n, error=ModelError)
    design = dobc(model, gamma, R)
    gR = design.gamma * design.R
    sig = Signal(w, model.q)
    tg = ocp_grid(T_, N_, t0=t0_, grid=grid, grading=grading)
    sig.check_covers(float(tg[0]), float(tg[-1]))
    track = _tracking(model, reference, reference_selection, tg)
    opti = ca.Opti()
    if method == "collocation":
        X, U, cost = _collocation(opti, model, gR, sig, tg, x0v, int(degree), track)
    else:
        X, U, cost = _shooting(opti, model, gR, sig, tg, x0v, track)
    if terminal == "are":
        xT = X[:, -1]
        cost = cost + ca.bilin(ca.DM(design.S), xT, xT)
    opti.minimize(cost)
    opts = dict(_IPOPT_DEFAULTS)
    if ipopt_options is not None:
        opts.update(dict(ipopt_options))
    opti.solver("ipopt", opts)
    t_start = time.perf_counter()
    try:
        sol = opti.solve()
    except RuntimeError as exc:
        try:
            stats = opti.stats()
        except RuntimeError:  # IPOPT never ran: the options were refused
            raise OptionError(f"ipopt_options were refused by CasADi/IPOPT: "
                              f"{_last_line(exc)}") from None
        status = str(stats.get("return_status", "unknown"))
        raise SolverError(
            f"IPOPT failed on the preview OCP (3.1): {status} after "
            f"{stats.get('iter_count', '?')} iterations",
            status=status,
        ) from exc
    wall = time.perf_counter() - t_start
    stats = sol.stats()
    status = str(stats.get("return_status", ""))
    if not stats.get("success", False):  # pragma: no cover - solve() raises first
        raise SolverError(f"IPOPT failed on the preview OCP (3.1): {status}", status=status)
    x = np.array(sol.value(X), dtype=float).reshape(model.n, N_ + 1).T
    u = np.array(sol.value(U), dtype=float).reshape(model.m, N_).T
    for a in (tg, x, u):
        a.flags.writeable = False
    return PreviewOCPSolution(
        t=tg,
        u=u,
        x=x,
        cost=float(sol.value(cost)),
        status=status,
        iterations=int(stats.get("iter_count", -1)),
        solve_time=float(stats.get("t_wall_total", wall)),
        method=method,
        grid=grid,
        terminal=terminal,
    )


def _tracking(model: DisturbedModel, reference: Disturbance | None,
              selection: ArrayLike | None, tg: np.ndarray) -> tuple[Signal, np.ndarray] | None:
    """(rho, Sr) of the tracking cost, checked (ModelError naming the argument), or None."""
    if reference is None:
        if selection is not None:
            raise ModelError("reference_selection needs a reference")
        return None
    Sr = check_reference(model, True if selection is None else selection,
                         name="reference_selection")
    if Sr is None:  # reference_selection=False
        raise ModelError("reference_selection must be a selection matrix with the rows of Cz")
    rho = Signal(reference, Sr.shape[1], name="reference")
    rho.check_covers(float(tg[0]), float(tg[-1]))
    return rho, Sr


# --------------------------------------------------------------------------------------------
# (3.4) by backward integration
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BackwardSweep:
    """Backward integration of the Riccati and costate equations (3.4a)-(3.4b).

    Attributes
    ----------
    t : ndarray (K,)
        Increasing instants from t0 to t0 + T.
    S : ndarray (K, n, n)
        S(t_k) of (3.4a).
    v : ndarray (K, n)
        v(t_k) of (3.4b).
    Kv : ndarray (m, n)
        -(gamma R)^{-1} Bu^T.
    terminal : str
        "are" (S(T) = S_T) or "zero" (S(T) = 0).
    """

    t: np.ndarray
    S: np.ndarray
    v: np.ndarray
    Kv: np.ndarray
    terminal: str

    def u(self, x: ArrayLike, index: int = 0) -> np.ndarray:
        """The optimal control (3.3) at t[index]: Kv (S(t) x + v(t)).

        Parameters
        ----------
        x : array_like (n,)
            The state at ``t[index]``.
        index : int
            Which instant of ``t`` (default 0, the start t0).

        Returns
        -------
        ndarray (m,)
        """
        xv = as_vector("x", x, size=self.S.shape[1], error=ModelError)
        return self.Kv @ (self.S[index] @ xv + self.v[index])


def backward_sweep(
    model: DisturbedModel,
    gamma: float,
    R: ArrayLike,
    w: Disturbance,
    *,
    T: float,
    t0: float = 0.0,
    terminal: Literal["are", "zero"] = "are",
    steps: int = 100,
    rtol: float = 1e-12,
) -> BackwardSweep:
    """Integrate (3.4a)-(3.4b) backwards from t0 + T to t0 with CasADi's CVODES.

    ``-S' = A'S + SA - S Bu (gamma R)^{-1} Bu' S + Cz'Cz``, ``-v' = (A + Bu Kv S)' v + S Bw w``,
    ``v(T) = 0`` and ``S(T) = S_T`` (``terminal="are"``, then S(s) = S_T exactly, eq. 3.6) or
    ``S(T) = 0`` (``"zero"``: the finite-horizon problem without terminal weight, whose u(t0)
    tends to (3.9) as T grows). On each of the ``steps`` intervals w is replaced by its
    degree-5 interpolating polynomial at Gauss-Legendre nodes (a parameter of the integrator).

    Parameters
    ----------
    model : DisturbedModel
        The disturbed model (2.8).
    gamma, R :
        Weights of (2.9); ``R=None`` is the identity.
    w : callable or (t_samples, w_samples)
        The known disturbance on [t0, t0 + T].
    T : float
        Horizon length (> 0).
    t0 : float
        Initial time (w is evaluated at absolute times; default 0).
    terminal : {"are", "zero"}
        The terminal condition S(T): S_T of the ARE (3.2) (default) or zero.
    steps : int
        Number of intervals of the output grid (>= 1, default 100).
    rtol : float
        Relative tolerance of CVODES (default 1e-12; the absolute one is 1e-3 rtol).

    Returns
    -------
    BackwardSweep

    See Also
    --------
    solve_preview_ocp : The same problem by direct transcription with IPOPT.
    preview_control : The infinite-horizon law (3.9).
    dobc : The ARE solution S_T (3.2) and the gain Kv.
    """
    model = _check_model(model)
    T_ = check_positive("T", T)
    t0_ = check_finite("t0", t0)
    check_choice("terminal", terminal, ("are", "zero"))
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
        raise ModelError(f"steps must be a positive integer; got {steps!r}")
    design = dobc(model, gamma, R)
    sig = Signal(w, model.q)
    sig.check_covers(t0_, t0_ + T_)
    n, q = model.n, model.q
    p1 = _FIT_NODES
    Sx = ca.SX.sym("S", n, n)
    vx = ca.SX.sym("v", n)
    coef = ca.SX.sym("a", q, p1)  # w(s) = sum_i a_i theta^i on the interval, theta in [0, 1]
    dt = ca.SX.sym("dt")
    theta = ca.SX.sym("theta")
    A, Bu, Bw, Q = (ca.DM(M) for M in (model.A, model.Bu, model.Bw, model.Cz.T @ model.Cz))
    Kv = ca.DM(design.Kv)
    w_t = ca.mtimes(coef, ca.vertcat(*[theta**i for i in range(p1)]))
    dS = ca.mtimes(A.T, Sx) + ca.mtimes(Sx, A) + ca.mtimes([Sx, Bu, Kv, Sx]) + Q
    dv = ca.mtimes((A + ca.mtimes([Bu, Kv, Sx])).T, vx) + ca.mtimes([Sx, Bw, w_t])
    dae = {
        "x": ca.vertcat(ca.vec(Sx), vx),
        "p": ca.vertcat(ca.vec(coef), dt),
        "t": theta,
        "ode": dt * ca.vertcat(ca.vec(dS), dv),
    }
    integ = ca.integrator("riccati_backward", "cvodes", dae, 0.0, 1.0,
                          {"abstol": rtol * 1e-3, "reltol": rtol})
    tg = np.linspace(t0_, t0_ + T_, int(steps) + 1)
    S_T = design.S if terminal == "are" else np.zeros((n, n))
    Ss = np.empty((tg.size, n, n))
    vs = np.empty((tg.size, n))
    Ss[-1], vs[-1] = S_T, 0.0
    xg, _ = np.polynomial.legendre.leggauss(p1)
    th = 0.5 * (xg + 1.0)
    Vdm = np.vander(th, p1, increasing=True)
    state = np.concatenate([S_T.reshape(-1, order="F"), np.zeros(n)])
    for k in range(tg.size - 2, -1, -1):
        h = float(tg[k + 1] - tg[k])
        # backward time theta in [0, 1] maps to s = t_{k+1} - theta h
        a = np.linalg.solve(Vdm, sig.many(tg[k + 1] - th * h)).T  # (q, p1)
        res = integ(x0=state, p=np.concatenate([a.reshape(-1, order="F"), [h]]))
        state = np.array(res["xf"], dtype=float).reshape(-1)
        S_k = state[: n * n].reshape(n, n, order="F")
        Ss[k] = 0.5 * (S_k + S_k.T)
        vs[k] = state[n * n :]
    Kv_ = np.array(design.Kv)
    for arr in (tg, Ss, vs, Kv_):
        arr.flags.writeable = False
    return BackwardSweep(t=tg, S=Ss, v=vs, Kv=Kv_, terminal=terminal)


# --------------------------------------------------------------------------------------------
# cost of a closed loop
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ClosedLoopCost:
    """Cost of (2.9) over a window for a law applied to the linear model (2.8).

    Attributes
    ----------
    t : ndarray (K,)
    x : ndarray (K, n)
    u : ndarray (K, m)
    running_cost : float
        int_t0^{t0+T} [z'z + gamma u'Ru] ds.
    terminal_cost : float
        The terminal term chosen by ``terminal``.
    cost : float
        Their sum.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    running_cost: float
    terminal_cost: float
    cost: float


def closed_loop_cost(
    model: DisturbedModel,
    law: Callable[[float, np.ndarray], Any],
    x0: ArrayLike,
    w: Disturbance,
    *,
    gamma: float,
    R: ArrayLike | None = None,
    T: float,
    t0: float = 0.0,
    terminal: Literal["none", "are", "preview"] = "none",
    n_eval: int = 201,
    rtol: float = 1e-10,
) -> ClosedLoopCost:
    """Cost of (2.9) over [t0, t0 + T] for ``u = law(t, x)`` applied to x' = Ax + Bu u + Bw w.

    The closed loop and the cost integral are integrated together (DOP853).

    Parameters
    ----------
    model : DisturbedModel
    law : callable (t, x) -> u
        E.g. :func:`dobsym.preview_law`, ``lambda t, x: design.u(x, w_r(t))`` for a DOBC with
        exact disturbance derivatives, ``lambda t, x: Kx @ x + Kw @ w(t)`` for (3.24).
    x0 : (n,) array_like
    w : callable or (t_samples, w_samples)
    gamma, R :
        Weights of (2.9).
    T, t0 : float
        The window.
    terminal : {"none", "are", "preview"}
        Terminal term: none; ``x(T)' S_T x(T)``; or the cost-to-go of the preview-optimal
        continuation, ``x(T)' S_T x(T) + 2 v(T)' x(T)`` with v of (3.9), for which the
        preview-optimal law is exactly the minimizer over the window.
    n_eval : int
        Number of output instants.
    rtol : float
        Relative tolerance of the DOP853 integration (default 1e-10; the absolute one is
        1e-2 rtol max(1, ||x0||_inf)).

    Returns
    -------
    ClosedLoopCost

    See Also
    --------
    preview_law : The preview-optimal law (3.9) as a ``law(t, x)``.
    solve_preview_ocp : The open-loop optimum over the window.
    simulate : Sampled-data closed loops on nonlinear plants.
    """
    model = _check_model(model)
    T_ = check_positive("T", T)
    t0_ = check_finite("t0", t0)
    check_choice("terminal", terminal, ("none", "are", "preview"))
    if not callable(law):
        raise ArgumentTypeError(f"law must be a callable (t, x) -> u; got {type(law).__name__}")
    if isinstance(n_eval, bool) or not isinstance(n_eval, int | np.integer) or n_eval < 2:
        raise ModelError(f"n_eval must be an integer >= 2; got {n_eval!r}")
    design: DOBC = dobc(model, gamma, R)
    gR = design.gamma * design.R
    Q = model.Cz.T @ model.Cz
    n, m = model.n, model.m
    x0v = as_vector("x0", x0, size=n, error=ModelError)
    sig = Signal(w, model.q)
    sig.check_covers(t0_, t0_ + T_)

    def control(t: float, x: np.ndarray) -> np.ndarray:
        u = np.asarray(law(t, x), dtype=float).reshape(-1)
        if u.size != m or not np.all(np.isfinite(u)):
            raise ModelError(
                f"law(t, x) must return m = {m} finite values; got {u} at t = {t:g}"
            )
        return u

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        x = y[:n]
        u = control(t, x)
        xdot = model.A @ x + model.Bu @ u + model.Bw @ sig(t)
        return np.concatenate([xdot, [x @ Q @ x + u @ gR @ u]])

    t_eval = np.linspace(t0_, t0_ + T_, int(n_eval))
    scale = max(1.0, float(np.max(np.abs(x0v))))
    sol = scipy.integrate.solve_ivp(
        rhs, (t0_, t0_ + T_), np.concatenate([x0v, [0.0]]), method="DOP853", t_eval=t_eval,
        rtol=rtol, atol=rtol * 1e-2 * scale,
    )
    if not sol.success:  # pragma: no cover - DOP853 fails only on blow-up
        raise SolverError(f"closed-loop integration failed: {sol.message}", status=sol.status)
    X = sol.y[:n].T.copy()
    running = float(sol.y[n, -1])
    xT = X[-1]
    if terminal == "none":
        term = 0.0
    else:
        term = float(xT @ design.S @ xT)
        if terminal == "preview":
            vT = preview_control(design, xT, sig, t0_ + T_).v
            term += 2.0 * float(vT @ xT)
    U = np.array([control(float(t), x) for t, x in zip(sol.t, X, strict=True)])
    for arr in (t_eval, X, U):
        arr.flags.writeable = False
    return ClosedLoopCost(t=t_eval, x=X, u=U, running_cost=running, terminal_cost=term,
                          cost=running + term)


def _last_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    useful = [ln for ln in lines if "Unknown option" in ln or "Error" not in ln]
    return (useful or lines or ["unknown error"])[0]
