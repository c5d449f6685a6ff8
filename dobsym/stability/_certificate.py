"""The stability certificate of Thm 4.2.1 for the coupled loop (4.6), eqs. (4.8)-(4.11).

Thm 4.2.1 bounds ``V = xi^T P xi`` by the S-procedure on ``|dw/dx x'| <= beta_dx |x'|`` (the LMI
(4.8), with multiplier tau) and asks the ellipsoid's projection on x to fit in the ball
``|x| <= rho`` where Assumption 4.1 holds ((4.9), with ``beta_f = beta_w``). Here

* (4.9) is read with the true projection of an ellipsoid onto x: ``P_perp`` is the Schur
  complement ``P_xx - P_xe P_ee^{-1} P_ex`` and ``lambda`` is its smallest eigenvalue; (4.9) is
  then the LMI ``P >= (k / rho^2) blkdiag(I_n, 0)``, ``k = (gamma_1 beta_w^2 + gamma_2
  (beta_dw beta_wdot)^2) / delta``.
* Every LMI is normalised as in (4.10)-(4.11), ``gamma_1 beta_w^2 + gamma_2 (beta_dw
  beta_wdot)^2 = delta`` (so k = 1), solved with Clarabel (interior point) in coordinates balanced
  by a diagonal similarity, and made strict by a relative (Jacobi) margin ``eps``: ``Psi <= eps
  diag(Psi)``, ``gamma_1, gamma_2, tau >= eps delta / (beta_w^2 + (beta_dw beta_wdot)^2)``.
* A solution counts as certified only if the matrices rebuilt with numpy from the returned
  values pass :func:`check_solution` with the margin ``eps / 10``; a solver's "optimal" alone is
  never taken on trust.

delta_i, which makes (4.8) bilinear, is found by a 1-D search: a log-spaced grid on
``(0, -2 max Re eig(Phi_c))`` (``Phi_c + delta/2 I`` must be Hurwitz) refined by a bounded
golden-section search around the best grid point.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
from numpy.typing import ArrayLike

from .._validation import as_matrix, as_vector, check_finite, check_instance, check_positive
from ..errors import ModelError, OptionError, SolverError
from ._loop import CoupledLoop, CouplingBounds, check_loop

__all__ = [
    "EllipsoidSolution",
    "StabilityCertificate",
    "check_solution",
    "lmi_matrix",
    "stability_certificate",
]

_MARGIN = 1e-6
_LOOSE = {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7, "tol_ktratio": 1e-5}


def lmi_matrix(
    loop: CoupledLoop,
    bounds: CouplingBounds,
    P: ArrayLike,
    delta: float,
    tau: float,
    gamma_1: float,
    gamma_2: float,
) -> np.ndarray:
    """The matrix Psi_iss of the LMI (4.8), assembled with numpy for given values.

    Block rows/columns: ``xi`` (2n + q), ``w`` (q), ``dw/dx x'`` (q), ``dw/dw~ w~'`` (q).

    Raises
    ------
    ModelError
        If P is not a finite (2n + q) x (2n + q) matrix, or delta, tau, gamma_1, gamma_2 are not
        finite real numbers.
    ArgumentTypeError
        ``loop`` not a :class:`CoupledLoop` or ``bounds`` not a :class:`CouplingBounds`.
    """
    check_loop(loop)
    check_instance("bounds", bounds, CouplingBounds, what="dobsym.CouplingBounds")
    delta, tau, gamma_1, gamma_2 = _lmi_scalars(delta, tau, gamma_1, gamma_2)
    N, q = loop.size, loop.q
    P_ = as_matrix("P", P, rows=N, cols=N, rows_label=f"2n + q = {N}",
                   cols_label=f"2n + q = {N}")
    b2 = bounds.beta_dx**2
    Dx, Dw = loop.Delta_xi, loop.Delta_w
    Iq = np.eye(q)
    Z = np.zeros((q, q))
    psi = P_ @ loop.Phi_c + loop.Phi_c.T @ P_ + delta * P_ + tau * b2 * Dx.T @ Dx
    c12 = P_ @ loop.Gamma_1 + tau * b2 * Dx.T @ Dw
    PG2 = P_ @ loop.Gamma_2
    M = np.block([
        [psi, c12, PG2, PG2],
        [c12.T, -gamma_1 * Iq + tau * b2 * Dw.T @ Dw, Z, Z],
        [PG2.T, Z, -tau * Iq, Z],
        [PG2.T, Z, Z, -gamma_2 * Iq],
    ])
    return 0.5 * (M + M.T)


def _lmi_scalars(delta: object, tau: object, gamma_1: object,
                 gamma_2: object) -> tuple[float, float, float, float]:
    """The scalars of (4.8) as finite floats (any sign: a wrong sign is "not certified")."""
    return (check_finite("delta", delta), check_finite("tau", tau),
            check_finite("gamma_1", gamma_1), check_finite("gamma_2", gamma_2))


def _jacobi_max_eig(M: np.ndarray) -> float:
    """Largest eigenvalue of ``D M D``, ``D = diag(|M_ii|)^{-1/2}``: a scale-free definiteness
    measure (invariant under diagonal changes of coordinates); +inf if a diagonal entry is 0."""
    d = np.abs(np.diag(M))
    if np.any(d <= 0):
        return math.inf
    s = 1.0 / np.sqrt(d)
    return float(np.linalg.eigvalsh(M * s[:, None] * s[None, :])[-1])


def _schur_x(P: np.ndarray, n: int) -> np.ndarray:
    """``P_xx - P_xe P_ee^{-1} P_ex`` (the projection of ``xi^T P xi <= k`` on x), by a solve."""
    Pee = P[n:, n:]
    S = P[:n, :n] - P[:n, n:] @ scipy.linalg.solve(Pee, P[n:, :n], assume_a="pos")
    return 0.5 * (S + S.T)


@dataclass(frozen=True, eq=False)
class EllipsoidSolution:
    """One solution ``{P_i, delta_i, tau_i, gamma_1i, gamma_2i}`` of (4.8)-(4.9) and its checks.

    Attributes
    ----------
    P, delta, tau, gamma_1, gamma_2
        The values returned by the solver (P in the original xi coordinates).
    level : float
        ``k_i = (gamma_1 beta_w^2 + gamma_2 (beta_dw beta_wdot)^2) / delta`` (1 up to rounding).
    shape, shape_x : ndarray
        ``E_i = {xi | xi^T shape xi <= 1}`` (``shape = P / k_i``) and its projection on x,
        ``E_i^perp = {x | x^T shape_x x <= 1}`` (``shape_x = P_perp / k_i``, P_perp the Schur
        complement of P on x).
    radius_x, radius : float
        LHS of (4.9), ``sqrt(k_i / lambda_min(P_perp))`` (radius of the smallest ball containing
        E_i^perp), and ``sqrt(k_i / lambda_min(P))`` of (4.10) (the sphere containing E_i).
    lmi_margin, lmi_max_eig : float
        ``-lambda_max(D Psi D)`` of the rebuilt (4.8), D its Jacobi scaling (> 0: strictly
        feasible), and the unscaled ``lambda_max(Psi)`` for reference.
    lmi_certified, in_ball, certified : bool
        (4.8) passes the re-check with the strict margin; (4.9) holds strictly; both.
    status : str
        Clarabel's status (through cvxpy) of the solve that produced these values.
    """

    P: np.ndarray
    delta: float
    tau: float
    gamma_1: float
    gamma_2: float
    level: float
    shape: np.ndarray
    P_perp: np.ndarray
    shape_x: np.ndarray
    radius_x: float
    radius: float
    lmi_margin: float
    lmi_max_eig: float
    lmi_certified: bool
    in_ball: bool
    certified: bool
    status: str

    def value(self, xi: ArrayLike) -> np.ndarray:
        """``xi^T shape xi`` (<= 1 inside E_i) for one point (2n + q,) or time-major rows."""
        try:
            X = np.atleast_2d(np.asarray(xi, dtype=float))
        except (TypeError, ValueError):
            raise ModelError(f"xi must be a real array of points; got {xi!r:.60}") from None
        if X.ndim != 2 or X.shape[-1] != self.shape.shape[0]:
            raise ModelError(f"xi must have {self.shape.shape[0]} columns (2n + q); got shape "
                             f"{np.shape(xi)}")
        v = np.einsum("ti,ij,tj->t", X, self.shape, X)
        return v if np.ndim(xi) == 2 else v[0]

    def boundary_point(self, direction: ArrayLike) -> np.ndarray:
        """The point of the boundary of E_i along ``direction`` (a nonzero (2n + q,) vector)."""
        N = self.shape.shape[0]
        try:
            d = as_vector("direction", direction, size=N)
        except ModelError:
            d = np.zeros(N)
        if not np.any(d):
            raise ModelError(f"direction must be a finite nonzero vector of length {N} "
                             f"(2n + q); got {direction!r}")
        return d / math.sqrt(float(d @ self.shape @ d))


def check_solution(
    loop: CoupledLoop,
    bounds: CouplingBounds,
    P: ArrayLike,
    delta: float,
    tau: float,
    gamma_1: float,
    gamma_2: float,
    *,
    rho: float,
    margin: float = _MARGIN / 10,
    status: str = "given",
) -> EllipsoidSolution:
    """Numerical re-check of (4.8)-(4.9) for given values (Thm 4.2.1), independent of any solver.

    (4.8) is certified if ``P`` is positive definite and ``Psi`` of :func:`lmi_matrix` is
    negative definite with the relative margin: ``lambda_max(D Psi D) <= -margin`` and
    ``lambda_min(D_P P D_P) >= margin`` (Jacobi scalings), ``delta > 0``, ``tau > 0``,
    ``gamma_1, gamma_2 >= 0``. (4.9) is certified if ``radius_x <= rho (1 - margin)``.

    Raises
    ------
    ModelError
        P of the wrong shape, non-finite values, or rho not finite and > 0.
    OptionError
        margin not finite and >= 0.
    ArgumentTypeError
        ``loop`` not a :class:`CoupledLoop` or ``bounds`` not a :class:`CouplingBounds`.
    """
    check_loop(loop)
    check_instance("bounds", bounds, CouplingBounds, what="dobsym.CouplingBounds")
    rho_ = check_positive("rho", rho)
    margin = check_positive("margin", margin, error=OptionError, allow_zero=True)
    delta, tau, gamma_1, gamma_2 = _lmi_scalars(delta, tau, gamma_1, gamma_2)
    Psi = lmi_matrix(loop, bounds, P, delta, tau, gamma_1, gamma_2)
    P_ = np.asarray(P, dtype=float)
    P_ = 0.5 * (P_ + P_.T)
    n = loop.n
    lmi_max = float(np.linalg.eigvalsh(Psi)[-1])
    jac = _jacobi_max_eig(Psi)
    p_ok = -_jacobi_max_eig(-P_) >= margin
    scalars_ok = delta > 0 and tau > 0 and gamma_1 >= 0 and gamma_2 >= 0
    lmi_ok = bool(p_ok and scalars_ok and jac <= -margin)
    c = gamma_1 * bounds.beta_w**2 + gamma_2 * bounds.alpha_2**2
    level = c / delta if delta > 0 else math.nan
    if p_ok and level > 0:
        Pp = _schur_x(P_, n)
        lam_x = float(np.linalg.eigvalsh(Pp)[0])
        lam = float(np.linalg.eigvalsh(P_)[0])
        radius_x = math.sqrt(level / lam_x) if lam_x > 0 else math.inf
        radius = math.sqrt(level / lam) if lam > 0 else math.inf
        shape, shape_x = P_ / level, Pp / level
    else:
        Pp = np.full((n, n), np.nan)
        radius_x = radius = math.inf
        shape = np.full_like(P_, np.nan)
        shape_x = Pp.copy()
    in_ball = bool(radius_x <= rho_ * (1 - margin))
    for a in (P_, shape, Pp, shape_x):
        a.flags.writeable = False
    return EllipsoidSolution(
        P=P_, delta=float(delta), tau=float(tau), gamma_1=float(gamma_1),
        gamma_2=float(gamma_2), level=float(level), shape=shape, P_perp=Pp, shape_x=shape_x,
        radius_x=radius_x, radius=radius, lmi_margin=-jac, lmi_max_eig=lmi_max,
        lmi_certified=lmi_ok, in_ball=in_ball, certified=bool(lmi_ok and in_ball),
        status=status,
    )


def _balancing(loop: CoupledLoop) -> np.ndarray:
    """Diagonal T (powers of 2) balancing Phi_c; the LMIs are solved for ``T P T``."""
    _, (scale, _) = scipy.linalg.matrix_balance(loop.Phi_c, permute=False, separate=True)
    return np.asarray(scale, dtype=float)


def delta_sup(loop: CoupledLoop) -> float:
    """delta must satisfy delta < -2 max Re eig(Phi_c) for psi_iss < 0 to be possible."""
    return float(-2.0 * np.max(np.linalg.eigvals(loop.Phi_c).real))


class _LMIProblem:
    """(4.8) with an objective as one cvxpy problem, compiled once and re-solved for each delta
    and each set of bounds (cvxpy parameters, DPP).

    objective "attractive": (4.10), max alpha with P >= alpha I.
    objective "initial": (4.11) read convexly, min t with P <= t I and (4.9) imposed as an LMI.
    objective "ball": max mu with P >= mu blkdiag(I_n, 0) (mu = lambda_min(P_perp) for k = 1).
    The variables are ``T P T`` for the balancing T of Phi_c (better conditioned for Clarabel).
    """

    def __init__(self, loop: CoupledLoop, *, objective: str, rho: float, eps: float) -> None:
        import cvxpy as cp

        self.loop, self.objective, self.rho, self.eps = loop, objective, rho, eps
        N, n, q = loop.size, loop.n, loop.q
        s = _balancing(loop)
        self.s = s
        Phi = loop.Phi_c * (1.0 / s)[:, None] * s[None, :]
        G1 = loop.Gamma_1 / s[:, None]
        G2 = loop.Gamma_2 / s[:, None]
        Dx = loop.Delta_xi * s[None, :]
        Dw = loop.Delta_w
        self.delta = cp.Parameter(nonneg=True)
        self.b2 = cp.Parameter(nonneg=True)
        self.c_w = cp.Parameter(nonneg=True)
        self.c_2 = cp.Parameter(nonneg=True)
        self.floor_1 = cp.Parameter(nonneg=True)
        self.floor_2 = cp.Parameter(nonneg=True)
        self.floor_t = cp.Parameter(nonneg=True)
        P = self.P = cp.Variable((N, N), symmetric=True)
        tau = self.tau = cp.Variable(nonneg=True)
        g1 = self.g1 = cp.Variable(nonneg=True)
        g2 = self.g2 = cp.Variable(nonneg=True)
        v = self.v = cp.Variable()
        Iq, Zq = np.eye(q), np.zeros((q, q))
        psi = P @ Phi + Phi.T @ P + self.delta * P + tau * (self.b2 * (Dx.T @ Dx))
        c12 = P @ G1 + tau * (self.b2 * (Dx.T @ Dw))
        PG2 = P @ G2
        Psi = cp.bmat([
            [psi, c12, PG2, PG2],
            [c12.T, -g1 * Iq + tau * (self.b2 * (Dw.T @ Dw)), Zq, Zq],
            [PG2.T, Zq, -tau * Iq, Zq],
            [PG2.T, Zq, Zq, -g2 * Iq],
        ])
        Psi = 0.5 * (Psi + Psi.T)
        S2 = np.diag(s**2)
        Ex = np.zeros((N, N))
        Ex[:n, :n] = np.diag(s[:n] ** 2)
        cons = [
            Psi - eps * cp.diag(cp.diag(Psi)) << 0,
            P - eps * cp.diag(cp.diag(P)) >> 0,
            g1 * self.c_w + g2 * self.c_2 == self.delta,
            tau >= self.floor_t,
            g1 >= self.floor_1,
            g2 >= self.floor_2,
        ]
        if objective == "attractive":
            cons.append(P >> v * S2)
            self.prob = cp.Problem(cp.Maximize(v), cons)
        elif objective == "initial":
            cons += [P << v * S2, P >> (1 + 2 * eps) / rho**2 * Ex]
            self.prob = cp.Problem(cp.Minimize(v), cons)
        else:
            cons.append(P >> v * Ex)
            self.prob = cp.Problem(cp.Maximize(v), cons)

    def solve(
        self, bounds: CouplingBounds, delta: float
    ) -> tuple[EllipsoidSolution | None, float, str]:
        """Solve for a fixed delta; return (re-checked solution, objective value, status)."""
        import cvxpy as cp

        c_w, c_2 = bounds.beta_w**2, bounds.alpha_2**2
        floor = self.eps * delta / (c_w + c_2)
        self.delta.value = delta
        self.b2.value = bounds.beta_dx**2
        self.c_w.value, self.c_2.value = c_w, c_2
        self.floor_t.value = floor
        self.floor_1.value = floor if c_w > 0 else 0.0
        self.floor_2.value = floor if c_2 > 0 else 0.0
        status = "solver_error"
        # Clarabel sometimes stops with NumericalError after converging (the dual residual
        # stalls at ~1e-8 on these badly scaled LMIs); one retry at looser tolerances is then
        # taken, since the re-check below, not the solver's status, decides.
        for opts in ({}, _LOOSE):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    self.prob.solve(solver="CLARABEL", **opts)
                except cp.error.SolverError:
                    continue
            status = str(self.prob.status)
            break
        if self.P.value is None or status not in ("optimal", "optimal_inaccurate"):
            return None, math.nan, status
        s = self.s
        P_orig = self.P.value / s[:, None] / s[None, :]
        # np.asarray: cvxpy types .value as Optional; all are set once the solve is optimal
        sol = check_solution(self.loop, bounds, P_orig, delta, float(np.asarray(self.tau.value)),
                             float(np.asarray(self.g1.value)), float(np.asarray(self.g2.value)),
                             rho=self.rho, margin=self.eps / 10, status=status)
        return sol, float(np.asarray(self.v.value)), status


def delta_grid(loop: CoupledLoop, deltas: Sequence[float] | None) -> np.ndarray:
    """The grid of the delta search: ``deltas`` sorted, or 15 log-spaced points below sup."""
    if deltas is not None:
        msg = f"deltas must be a non-empty sequence of finite values > 0; got {deltas!r}"
        try:
            d = np.asarray(deltas, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise OptionError(msg) from None
        if d.size == 0 or not np.all(np.isfinite(d)) or np.any(d <= 0):
            raise OptionError(msg)
        return np.sort(d)
    sup = delta_sup(loop)
    return sup * np.geomspace(1e-3, 0.98, 15)


def search_delta(
    loop: CoupledLoop,
    bounds: CouplingBounds,
    *,
    objective: str,
    rho: float,
    eps: float,
    grid: np.ndarray,
    refine: bool,
    accept: Callable[[EllipsoidSolution], bool] | None = None,
) -> tuple[EllipsoidSolution | None, list[str]]:
    """1-D search on delta: the grid, then a bounded golden-section refinement (log delta).

    Returns the best re-checked solution (None if none passed) and every solver status met;
    the grid search stops early at the first best solution that ``accept`` takes.
    """
    sign = -1.0 if objective == "initial" else 1.0  # maximise sign * objective
    best: tuple[float, EllipsoidSolution] | None = None
    statuses: list[str] = []
    cache: dict[float, float] = {}
    problem = _LMIProblem(loop, objective=objective, rho=rho, eps=eps)

    def merit(d: float) -> float:
        nonlocal best
        if d in cache:
            return cache[d]
        sol, val, st = problem.solve(bounds, d)
        statuses.append(st)
        ok = sol is not None and sol.lmi_certified and (objective != "initial" or sol.in_ball)
        m = sign * val if ok else -math.inf
        cache[d] = m
        if ok and sol is not None and (best is None or m > best[0]):
            best = (m, sol)
        return m

    values = []
    for d in grid:
        values.append(merit(float(d)))
        if accept is not None and best is not None and accept(best[1]):
            return best[1], statuses
    if refine and best is not None and len(grid) >= 2:
        i = int(np.argmax(values))
        lo = math.log(grid[max(i - 1, 0)])
        hi = math.log(grid[min(i + 1, len(grid) - 1)])
        if hi > lo:
            scipy.optimize.minimize_scalar(
                lambda ld: -merit(math.exp(ld)) if math.isfinite(merit(math.exp(ld))) else 1e300,
                bounds=(lo, hi), method="bounded", options={"xatol": 2e-3, "maxiter": 25},
            )
    return (best[1] if best is not None else None), statuses


@dataclass(frozen=True, eq=False)
class StabilityCertificate:
    """Result of :func:`stability_certificate` (Thm 4.2.1 with the optimisations (4.10)-(4.11)).

    ``attractive`` (i = inf, (4.10)) and ``initial`` (i = 0, (4.11)) are the
    :class:`EllipsoidSolution` found (None if none passed the re-check). ``feasible``: both pass
    the re-check of (4.8) and (4.9), so every trajectory from E_0 keeps x in B_r (radius
    ``rho``) and approaches E_inf^perp with decay rate delta_inf / 2. ``status`` is
    ``"certified"``, ``"ball_violated"`` ((4.8) holds but nothing also satisfies (4.9)) or
    ``"infeasible"``; ``message`` explains it; ``solver_status`` lists every Clarabel status met.
    """

    loop: CoupledLoop
    bounds: CouplingBounds
    rho: float
    attractive: EllipsoidSolution | None
    initial: EllipsoidSolution | None
    feasible: bool
    status: str
    message: str
    solver_status: tuple[str, ...]

    @property
    def P_inf(self) -> np.ndarray | None:
        return None if self.attractive is None else self.attractive.P

    @property
    def P_0(self) -> np.ndarray | None:
        return None if self.initial is None else self.initial.P


def check_common(loop: object, bounds: object, rho: object, margin: object) -> tuple[float, float]:
    """Validate the arguments shared by the certificate and the searches; return (rho, eps)."""
    check_loop(loop)
    check_instance("bounds", bounds, CouplingBounds, what="dobsym.CouplingBounds")
    rho_ = check_positive("rho", rho)
    eps = check_positive("margin", margin, error=OptionError)
    if eps >= 1e-2:
        raise OptionError(f"margin must be in (0, 1e-2); got {margin!r}")
    return rho_, eps


def _fixed_delta(name: str, value: object) -> np.ndarray | None:
    """The one-point grid of a fixed delta_inf / delta_0 option (None: search delta)."""
    if value is None:
        return None
    return np.array([check_positive(name, value, error=OptionError)])


def _verdict(att: EllipsoidSolution | None, ini: EllipsoidSolution | None,
             rho: float) -> tuple[EllipsoidSolution | None, bool, str, str]:
    """(attractive set, feasible, status, message) of Thm 4.2.1 from the two searches."""
    if ini is not None and ini.certified and (att is None or not att.certified):
        # E_0 itself satisfies (4.8)-(4.9): it is also a valid (if larger) attractive set.
        att = ini
    feasible = att is not None and ini is not None and att.certified and ini.certified
    if feasible and att is not None:
        return att, True, "certified", (
            f"(4.8)-(4.9) hold: trajectories from E_0 keep |x| <= {rho:g} and approach "
            f"E_inf^perp (|x| <= {att.radius_x:.4g}) with decay rate {att.delta / 2:.4g}")
    if att is not None and att.lmi_certified and ini is None:
        return att, False, "ball_violated", (
            "(4.8) holds but no solution also satisfies (4.9): the ellipsoids do not fit in "
            f"B_r (rho = {rho:g}); the smallest E_inf^perp found has radius "
            f"{att.radius_x:.4g}")
    return att, False, "infeasible", (
        "no solution of (4.8)-(4.9) passed the numerical re-check: stability cannot be "
        "certified for these bounds")


def stability_certificate(
    loop: CoupledLoop,
    bounds: CouplingBounds,
    *,
    rho: float,
    delta_inf: float | None = None,
    delta_0: float | None = None,
    deltas: Sequence[float] | None = None,
    margin: float = _MARGIN,
) -> StabilityCertificate:
    """Certificate of Thm 4.2.1: solve (4.8)-(4.9) with (4.10) for E_inf and (4.11) for E_0.

    (4.10): maximise alpha with ``P_inf >= alpha I``, ``Psi_iss^inf <= 0`` and ``gamma_1
    beta_w^2 + gamma_2 (beta_dw beta_wdot)^2 = delta`` (E_inf = {xi^T P_inf xi <= 1} lies in the
    sphere of radius 1/sqrt(alpha)). (4.11) is read as its convex core: for the same
    normalisation, minimise ``lambda_max(P_0)`` (the largest ball inside E_0) subject to (4.8)
    and to (4.9) imposed as the LMI ``P_0 >= blkdiag(I_n, 0) / rho^2``; the thesis instead sweeps
    alpha in ``P_0 = alpha P, I < P < gamma I`` until (4.9) is tight. delta_i is fixed if given,
    else searched (grid ``deltas`` or the default log grid on ``(0, -2 max Re eig Phi_c)``, then
    golden-section refinement).

    Parameters
    ----------
    loop : CoupledLoop
        From :func:`~dobsym.coupled_loop`.
    bounds : CouplingBounds
        Assumption 4.1.
    rho : float
        Radius of B_r (> 0).
    delta_inf, delta_0 : float, optional
        Fix delta for (4.10) / (4.11) instead of searching it.
    deltas : sequence of float, optional
        The grid of the delta search.
    margin : float
        Relative strictness eps imposed on the LMIs; solutions are re-checked with eps / 10.

    Returns
    -------
    StabilityCertificate
        Infeasibility is a result (``feasible=False``, ``status``), not an exception.

    Raises
    ------
    SolverError
        If Clarabel failed on every solve (no solve ended optimal or infeasible).
    ModelError
        rho not finite and > 0.
    OptionError
        Bad margin, deltas, delta_inf or delta_0.
    ArgumentTypeError
        ``loop`` not a :class:`CoupledLoop` or ``bounds`` not a :class:`CouplingBounds`.
    """
    rho_, eps = check_common(loop, bounds, rho, margin)
    fixed_inf = _fixed_delta("delta_inf", delta_inf)
    fixed_0 = _fixed_delta("delta_0", delta_0)
    grid = delta_grid(loop, deltas)
    sup = delta_sup(loop)
    if sup <= 0:
        return StabilityCertificate(
            loop, bounds, rho_, None, None, False, "infeasible",
            f"Phi_c is not Hurwitz (max Re eig = {-sup / 2:.6g}): A + Bu Kx and A_bar - L C_bar "
            "must be Hurwitz for (4.8) to have a solution", (),
        )
    att, st1 = search_delta(loop, bounds, objective="attractive", rho=rho_, eps=eps,
                             grid=fixed_inf if fixed_inf is not None else grid,
                             refine=fixed_inf is None)
    ini, st0 = search_delta(loop, bounds, objective="initial", rho=rho_, eps=eps,
                             grid=fixed_0 if fixed_0 is not None else grid,
                             refine=fixed_0 is None)
    statuses = tuple(st1 + st0)
    if att is None and ini is None and not any(
        st in ("optimal", "optimal_inaccurate", "infeasible", "infeasible_inaccurate")
        for st in statuses
    ):
        raise SolverError(
            f"Clarabel failed on every solve of (4.8) (statuses: {sorted(set(statuses))})",
            status=statuses,
        )
    att, feasible, status, msg = _verdict(att, ini, rho_)
    return StabilityCertificate(loop, bounds, rho_, att, ini, feasible, status, msg, statuses)
