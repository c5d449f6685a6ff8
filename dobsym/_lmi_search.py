"""The solver side of the LMI designs of Lemma 3.4.1 (continuous and sampled): the candidate
scalings, the 1-D search over the decay rate delta (Remark 3.1) and the failure diagnosis.

Used by :func:`dobsym.lmi_observer_gain` and its discrete-time variant
(:mod:`dobsym._lmi_discrete`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NoReturn, cast

import numpy as np
import scipy.linalg

from .errors import DesignError, SolverError

if TYPE_CHECKING:
    from .lmi import _Problem, _Solved
    from .observer import ESO

__all__ = ["_fail", "_initial_scalings", "_search_delta", "_solve", "_value"]


def _initial_scalings(eso: ESO, K: np.ndarray, omega0: float) -> list[np.ndarray]:
    """Candidate diagonal similarities: equilibrate the Lyapunov matrix of a reference
    observer (all poles at -omega0, :meth:`ESO.bandwidth`, unchecked: only a reference)
    weighted by K^T K; then balancing of A_bar; then none."""
    out = []
    try:
        F0 = eso.error_matrix(eso._bandwidth_gain(omega0)[0])
        G = K.T @ K / np.linalg.norm(K, 2) ** 2 + 1e-6 * np.eye(eso.l)
        P0 = scipy.linalg.solve_continuous_lyapunov(F0.T, -G)
        d = np.diag(P0)
        if np.all(np.isfinite(d)) and np.all(d > 0):
            out.append(1.0 / np.sqrt(d))
    except (DesignError, ValueError, np.linalg.LinAlgError):
        pass
    _, (s, _) = scipy.linalg.matrix_balance(eso.A, permute=False, separate=True)
    out += [np.asarray(s, dtype=float), np.ones(eso.l)]
    return [t / math.exp(float(np.mean(np.log(t)))) for t in out]


def _search_delta(prob: _Problem, attempt: Callable[[float], _Solved | None],
                  scalings: list[np.ndarray], dmax: float, statuses: list[str]) -> _Solved:
    """The delta search of :func:`lmi_observer_gain` (Remark 3.1): maximize alpha delta over
    delta in (0, dmax) on a geometric grid of 6 points, then by a bounded Brent search on
    log(delta) between the neighbours of the best one; the best solve, refined once.

    ``attempt(delta)`` solves (3.20) at the current scaling of ``prob`` (recording the try);
    DesignError or SolverError (from the ``statuses`` of the failed solves) when none solves.
    """
    grid = dmax * np.array([1e-3, 1e-2, 0.05, 0.15, 0.35, 0.7])
    # probe each candidate scaling at a small delta; keep the one certifying the largest alpha
    probes = []
    for T in scalings:
        prob.set_scaling(T)
        s = attempt(float(grid[1]))
        if s is not None:
            probes.append(s)
    if probes:
        first = max(probes, key=lambda s: s.alpha)
        prob.set_scaling(first.T)
        sols: list[_Solved | None] = [first if i == 1 else attempt(float(d))
                                      for i, d in enumerate(grid)]
    else:
        prob.set_scaling(scalings[0])
        sols = [attempt(float(d)) for d in grid]
    good = [(s.alpha * s.delta, i) for i, s in enumerate(sols) if s is not None]
    if not good:
        _fail(statuses, f"every delta tried in [{grid[0]:g}, {grid[-1]:g}]")
    _, ib = max(good)
    best = cast("_Solved", sols[ib])  # ib indexes a solved point (good lists only those)
    # bounded Brent search on log(delta) between the neighbouring grid points
    lo_x = math.log(grid[ib - 1]) if ib > 0 else math.log(grid[0] / 10)
    hi_x = math.log(grid[ib + 1]) if ib + 1 < len(grid) else math.log(0.999 * dmax)

    def value(x: float) -> float:
        nonlocal best
        s = attempt(math.exp(x))
        if s is None:
            return 0.0
        if s.alpha * s.delta > best.alpha * best.delta:
            best = s
        return -s.alpha * s.delta / (best.alpha * best.delta)

    import scipy.optimize

    scipy.optimize.minimize_scalar(value, bounds=(lo_x, hi_x), method="bounded",
                                   options={"xatol": 0.03, "maxiter": 12})
    return prob.refine(best, passes=1)


def _value(x: Any) -> np.ndarray:
    """``x.value`` of a solved cvxpy Variable / set Parameter (cvxpy types it Optional)."""
    v = x.value
    if v is None:
        raise RuntimeError(f"internal: cvxpy {x.name()} has no value after an optimal solve")
    return v


def _fail(statuses: list[str], where: str) -> NoReturn:
    if statuses and all(s.startswith("infeasible") for s in statuses):
        raise DesignError(f"the LMIs (3.20a)-(3.20c) of Lemma 3.4.1 are infeasible for {where}"
                          " (try a larger region, a smaller delta or a lower r)")
    if "infeasible" in statuses:
        raise DesignError(f"the LMIs (3.20a)-(3.20c) of Lemma 3.4.1 are infeasible for {where};"
                          f" solver statuses: {sorted(set(statuses))}")
    raise SolverError(f"Clarabel found no verified solution of (3.20a)-(3.20c) for {where}; "
                      f"statuses: {sorted(set(statuses))}", status=statuses[-1] if statuses
                      else None)


def _solve(prob: _Problem, scalings: list[np.ndarray], delta: float | None,
           dmax: float) -> tuple[_Solved, tuple[tuple[float, float], ...]]:
    """The best verified solve of ``prob`` and every (delta, alpha) tried: at the given
    ``delta`` (the first scaling that solves, refined), or the search over (0, ``dmax``) of
    :func:`_search_delta`. DesignError / SolverError (from the statuses) when none solves."""
    search: list[tuple[float, float]] = []
    statuses: list[str] = []

    def attempt(d: float) -> _Solved | None:
        out = prob.solve(d)
        if isinstance(out, str):
            statuses.append(out)
            search.append((d, 0.0))
            return None
        search.append((d, out.alpha))
        return out

    if delta is None:
        return _search_delta(prob, attempt, scalings, dmax, statuses), tuple(search)
    sol = None
    for T in scalings:
        prob.set_scaling(T)
        sol = attempt(delta)
        if sol is not None:
            break
    if sol is None:
        _fail(statuses, f"delta = {delta:g}")
    return prob.refine(sol), tuple(search)
