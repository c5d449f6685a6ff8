"""The LMI problems of Thm 4.2.1 on cvxpy + Clarabel, and the 1-D search on delta.

One :class:`_LMIProblem` per objective is compiled once (cvxpy parameters, DPP) and re-solved for
each delta and each set of bounds; each answer goes through :func:`check_solution` before it
counts. delta_i, which makes (4.8) bilinear, is found by :func:`search_delta`: a log-spaced grid on
``(0, -2 max Re eig(Phi_c))`` refined by a bounded golden-section search around the best point.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize

from ..errors import OptionError
from ._loop import CoupledLoop, CouplingBounds
from ._recheck import EllipsoidSolution, check_solution

__all__ = ["delta_grid", "delta_sup", "search_delta"]

_LOOSE = {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7, "tol_ktratio": 1e-5}


def _balancing(loop: CoupledLoop) -> np.ndarray:
    """Diagonal T (powers of 2) balancing Phi_c; the LMIs are solved for ``T P T``."""
    _, (scale, _) = scipy.linalg.matrix_balance(loop.Phi_c, permute=False, separate=True)
    return np.asarray(scale, dtype=float)


def delta_sup(loop: CoupledLoop) -> float:
    """delta must satisfy delta < -2 max Re eig(Phi_c) for psi_iss < 0 to be possible."""
    return float(-2.0 * np.max(np.linalg.eigvals(loop.Phi_c).real))


#: the objectives of :class:`_LMIProblem`; "condition" and "lambda_max" are the E_0 readings
#: of (4.11) offered by ``stability_certificate(objective_0=...)``
_OBJECTIVES = ("attractive", "condition", "lambda_max", "ball")
_E0_OBJECTIVES = ("condition", "lambda_max")
#: relative slack on gamma that defines the optimal face of (4.11) for the tie-break stage
_FACE = 1e-6


#: the solver settings tried in turn when a solve raises: Clarabel, Clarabel at looser
#: tolerances, then SCS (the second solver cvxpy ships)
_TRIES: tuple[tuple[str, dict[str, float]], ...] = (
    ("CLARABEL", {}),
    ("CLARABEL", _LOOSE),
    ("SCS", {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 20_000}),
)


def _solve_sdp(prob: Any) -> str:
    """Solve a cvxpy problem with Clarabel (then the fallbacks of ``_TRIES``); return its
    status ("solver_error" if every try fails).

    Clarabel sometimes stops with NumericalError after converging (the dual residual stalls at
    ~1e-8 on these badly scaled LMIs); a retry at looser tolerances, then SCS, is then taken,
    since the re-check, not the solver's status, decides.
    """
    import cvxpy as cp

    for solver, opts in _TRIES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                prob.solve(solver=solver, **opts)
            except cp.error.SolverError:
                continue
        return str(prob.status)
    return "solver_error"


class _LMIProblem:
    """(4.8) with an objective as one cvxpy problem, compiled once and re-solved for each delta
    and each set of bounds (cvxpy parameters, DPP).

    objective "attractive": (4.10), max alpha with P >= alpha I.
    objective "condition": (4.11) as printed, min gamma with ``P_0 = alpha P``,
    ``I <= P <= gamma I``, and (4.9) held, alpha searched (or fixed by ``alpha``); see below.
    objective "lambda_max": (4.11) read convexly, min t with P <= t I and (4.9) imposed as an LMI.
    objective "ball": max mu with P >= mu blkdiag(I_n, 0) (mu = lambda_min(P_perp) for k = 1).
    The variables are ``T P T`` for the balancing T of Phi_c (better conditioned for Clarabel).

    "condition": ``P_0 = alpha P`` makes (4.11) bilinear in (alpha, P); with ``z = 1 / alpha``
    and the other unknowns divided by alpha (``P = P_0 / alpha``, ``tau / alpha``, ``gamma_i /
    alpha``) the LMI (4.8) is homogeneous and stays linear, the normalisation becomes
    ``gamma_1 beta_w^2 + gamma_2 (..)^2 = delta z`` and (4.9) ``P >= z blkdiag(I_n, 0) / rho^2``:
    the minimisation over alpha of (4.11) is then one SDP in (P, tau, gamma_i, z, gamma), whose
    optimum is the thesis' sweep "decreasing alpha until (4.9) holds as an equality" carried to
    its end. The optimal gamma pins only the extreme eigen-directions of P; a second solve at the
    optimal alpha picks, on the face ``gamma <= gamma* (1 + 1e-6)``, the P_0 with the smallest
    ``trace(P_0,xx)``, so that (4.9) holds as an equality wherever the face allows.
    """

    def __init__(self, loop: CoupledLoop, *, objective: str, rho: float, eps: float,
                 alpha: float | None = None) -> None:
        import cvxpy as cp

        self.loop, self.objective, self.rho, self.eps = loop, objective, rho, eps
        self.alpha = alpha
        N, n = loop.size, loop.n
        s = self.s = _balancing(loop)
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
        # "condition" is homogenised by z = 1 / alpha; the other objectives have z = 1
        z = self.z = cp.Variable(nonneg=True) if objective == "condition" else None
        one = z if z is not None else 1.0
        Psi = self._psi(P, tau, g1, g2)
        S2 = np.diag(s**2)
        Ex = np.zeros((N, N))
        Ex[:n, :n] = np.diag(s[:n] ** 2)
        cons = [
            Psi - eps * cp.diag(cp.diag(Psi)) << 0,
            P - eps * cp.diag(cp.diag(P)) >> 0,
            g1 * self.c_w + g2 * self.c_2 == self.delta * one,
            tau >= self.floor_t * one,
            g1 >= self.floor_1 * one,
            g2 >= self.floor_2 * one,
        ]
        if objective == "attractive":
            cons.append(P >> v * S2)
            self.prob = cp.Problem(cp.Maximize(v), cons)
        elif objective == "lambda_max":
            cons += [P << v * S2, P >> (1 + 2 * eps) / rho**2 * Ex]
            self.prob = cp.Problem(cp.Minimize(v), cons)
        elif z is not None:
            cons += [P >> S2, P << v * S2, P >> (1 + 2 * eps) / rho**2 * z * Ex]
            self.z_fix = cp.Parameter(pos=True)
            self.v_cap = cp.Parameter()
            fixed = [z == self.z_fix]
            self.prob = cp.Problem(cp.Minimize(v), cons + (fixed if alpha is not None else []))
            trace_x = sum(P[i, i] / s[i] ** 2 for i in range(n))
            self.face = cp.Problem(cp.Minimize(trace_x), cons + fixed + [v <= self.v_cap])
        else:
            cons.append(P >> v * Ex)
            self.prob = cp.Problem(cp.Maximize(v), cons)

    def _psi(self, P: Any, tau: Any, g1: Any, g2: Any) -> Any:
        """Psi_iss of (4.8) in the balanced coordinates, affine in the cvxpy variables."""
        import cvxpy as cp

        loop, s, q = self.loop, self.s, self.loop.q
        Phi = loop.Phi_c * (1.0 / s)[:, None] * s[None, :]
        G1 = loop.Gamma_1 / s[:, None]
        G2 = loop.Gamma_2 / s[:, None]
        Dx = loop.Delta_xi * s[None, :]
        Dw = loop.Delta_w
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
        return 0.5 * (Psi + Psi.T)

    def _values(self) -> tuple[np.ndarray, float, float, float, float, float] | None:
        """(P, tau, gamma_1, gamma_2, objective, z) of the last solve, in the original
        coordinates and scale (z = 1 / alpha, 1 outside "condition"); None if unset."""
        if self.P.value is None or self.v.value is None:
            return None
        z = 1.0 if self.z is None else float(np.asarray(self.z.value))
        if not (math.isfinite(z) and z > 0):
            return None
        s = self.s
        # np.asarray: cvxpy types .value as Optional; all are set once the solve is optimal
        return (self.P.value / s[:, None] / s[None, :] / z, float(np.asarray(self.tau.value)) / z,
                float(np.asarray(self.g1.value)) / z, float(np.asarray(self.g2.value)) / z,
                float(np.asarray(self.v.value)), z)

    def solve(
        self, bounds: CouplingBounds, delta: float
    ) -> tuple[EllipsoidSolution | None, float, str]:
        """Solve for a fixed delta; return (re-checked solution, objective value, status)."""
        c_w, c_2 = bounds.beta_w**2, bounds.alpha_2**2
        floor = self.eps * delta / (c_w + c_2)
        self.delta.value = delta
        self.b2.value = bounds.beta_dx**2
        self.c_w.value, self.c_2.value = c_w, c_2
        self.floor_t.value = floor
        self.floor_1.value = floor if c_w > 0 else 0.0
        self.floor_2.value = floor if c_2 > 0 else 0.0
        if self.alpha is not None:
            self.z_fix.value = 1.0 / self.alpha
        status = _solve_sdp(self.prob)
        # any status with values goes to the re-check (check_solution), which decides
        vals = None if status.startswith("infeasible") or status == "solver_error" \
            else self._values()
        if vals is None:
            return None, math.nan, status
        v = vals[4]  # the objective (gamma* for "condition") is the merit of the delta search
        if self.z is not None:
            vals = self._tie_break(vals)
        P0, tau, g1, g2, gamma, z = vals
        sol = check_solution(self.loop, bounds, P0, delta, tau, g1, g2, rho=self.rho,
                             margin=self.eps / 10, status=status)
        if self.z is not None:
            sol = dataclasses.replace(sol, alpha=1.0 / z, gamma=gamma)
        return sol, v, status

    def _tie_break(
        self, vals: tuple[np.ndarray, float, float, float, float, float]
    ) -> tuple[np.ndarray, float, float, float, float, float]:
        """(4.11) at its optimal alpha: the point of the optimal face with the smallest
        ``trace(P_0,xx)``, with its own gamma (<= gamma* (1 + 1e-6)); the stage-1 point if that
        solve fails."""
        v, z = vals[4], vals[5]
        self.z_fix.value = z
        self.v_cap.value = v * (1 + _FACE)
        if _solve_sdp(self.face) not in ("optimal", "optimal_inaccurate"):
            return vals
        face = self._values()
        return vals if face is None else (*face[:5], z)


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
    alpha: float | None = None,
) -> tuple[EllipsoidSolution | None, list[str]]:
    """1-D search on delta: the grid, then a bounded golden-section refinement (log delta).

    Returns the best re-checked solution (None if none passed) and every solver status met;
    the grid search stops early at the first best solution that ``accept`` takes. ``alpha``
    fixes the alpha of the "condition" objective (4.11) (None: alpha is optimised too).
    """
    minimise = objective in _E0_OBJECTIVES
    sign = -1.0 if minimise else 1.0  # maximise sign * objective
    best: tuple[float, EllipsoidSolution] | None = None
    statuses: list[str] = []
    cache: dict[float, float] = {}
    problem = _LMIProblem(loop, objective=objective, rho=rho, eps=eps, alpha=alpha)

    def merit(d: float) -> float:
        nonlocal best
        if d in cache:
            return cache[d]
        sol, val, st = problem.solve(bounds, d)
        statuses.append(st)
        ok = sol is not None and sol.lmi_certified and (not minimise or sol.in_ball)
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
