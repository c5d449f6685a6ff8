"""The solver side of the LMI designs of Lemma 3.4.1 (continuous and sampled): the candidate
scalings, the 1-D search over the decay rate delta (Remark 3.1) and the failure diagnosis.

Used by :func:`dobsym.lmi_observer_gain` and its discrete-time variant
(:mod:`dobsym._lmi_discrete`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NoReturn, cast

import numpy as np
import scipy.linalg

from ..errors import DesignError, SolverError

if TYPE_CHECKING:
    from ..observer import ESO
    from ._continuous import _Problem, _Solved

__all__ = ["ATTEMPTS", "RECHECK_FACTOR", "_Attempt", "_fail", "_initial_scalings",
           "_negative_definite", "_search_delta", "_solve", "_value"]


@dataclass(frozen=True)
class _Attempt:
    """One solver setting of the fallback chain of :func:`lmi_observer_gain`."""

    label: str
    solver: str
    options: dict
    #: strictness margin of (3.20a), (3.20c) and P > 0 in scaled units: a first-order solver
    #: (SCS) stops with residuals of ~1e-6, so it is asked for a margin that survives them
    strictness: float = 1e-8


#: The solver settings tried, in order, on each LMI solve whose answer fails the re-check:
#: Clarabel with its defaults (a rescaled problem is tried with these first, see
#: :func:`dobsym._lmi_search._attempt_chain`), Clarabel with tighter tolerances, then SCS
#: (the second solver that cvxpy ships).
ATTEMPTS = (
    _Attempt("clarabel", "CLARABEL", {}),
    _Attempt("clarabel, tight tolerances", "CLARABEL",
             {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10,
              "tol_ktratio": 1e-8, "max_iter": 400}),
    _Attempt("scs", "SCS", {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iters": 20_000},
             strictness=1e-4),
)

#: Re-check margin: a symmetric LMI block M is first congruence-scaled by D = |diag M|^-1/2
#: (inertia is invariant under congruence, and the scaled block has a unit diagonal, so its
#: eigenvalues are computed to O(dim eps) absolutely); it is then accepted as negative definite
#: only when its largest scaled eigenvalue is below -RECHECK_FACTOR * dim * eps * ||D M D||_2.
RECHECK_FACTOR = 16.0


def _negative_definite(M: np.ndarray) -> bool:
    """Whether the symmetric block ``M`` is certified negative definite by its Jacobi-scaled
    eigenvalues, with the round-off margin of :data:`RECHECK_FACTOR`."""
    S = 0.5 * (M + M.T)
    d = np.abs(np.diag(S))
    d = 1.0 / np.sqrt(np.where(d > 0, d, 1.0))
    eig = np.linalg.eigvalsh(d[:, None] * S * d[None, :])
    tol = RECHECK_FACTOR * eig.size * float(np.finfo(float).eps) * float(np.max(np.abs(eig)))
    return bool(np.max(eig) < -tol)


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


def _search_delta(prob: _Problem, attempt: Callable[..., _Solved | None],
                  scalings: list[np.ndarray], dmax: float, statuses: list[str]) -> _Solved:
    """The delta search of :func:`lmi_observer_gain` (Remark 3.1): maximize alpha delta over
    delta in (0, dmax) on a geometric grid of 6 points, then by a bounded Brent search on
    log(delta) between the neighbours of the best one; the best solve, refined once.

    ``attempt(delta, full=True)`` solves (3.20) from the current scaling of ``prob`` through
    the fallback chain of :func:`_attempt_chain` (``full=False``: Clarabel at that scaling
    only), recording the try. The probes, the grid and the Brent search use Clarabel alone;
    only when no grid point solves is the grid solved again through the whole chain (the
    rescaled problem, tight Clarabel, SCS). DesignError or SolverError (from the
    ``statuses`` of the failed solves) when none solves.
    """
    grid = dmax * np.array([1e-3, 1e-2, 0.05, 0.15, 0.35, 0.7])
    # probe each candidate scaling at a small delta; keep the one certifying the largest alpha
    probes = []
    for T in scalings:
        prob.set_scaling(T)
        s = attempt(float(grid[1]), full=False)
        if s is not None:
            probes.append(s)
    if probes:
        first = max(probes, key=lambda s: s.alpha)
        prob.set_scaling(first.T)
        sols: list[_Solved | None] = [first if i == 1 else attempt(float(d), full=False)
                                      for i, d in enumerate(grid)]
    else:
        prob.set_scaling(scalings[0])
        sols = [None] * len(grid)
    if all(s is None for s in sols):  # the fallback chain only where Clarabel alone failed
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
        s = attempt(math.exp(x), full=False)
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
    bare = [s.split(": ", 1)[-1] for s in statuses]  # "<attempt>: <status>"
    if bare and all(s.startswith("infeasible") for s in bare):
        raise DesignError(f"the LMIs (3.20a)-(3.20c) of Lemma 3.4.1 are infeasible for {where}"
                          " (try a larger region, a smaller delta or a lower r)")
    if "infeasible" in bare:
        raise DesignError(f"the LMIs (3.20a)-(3.20c) of Lemma 3.4.1 are infeasible for {where};"
                          f" solver statuses: {sorted(set(statuses))}")
    raise SolverError(f"no solver attempt (rescaled problem, tight Clarabel, SCS) found a "
                      f"solution of (3.20a)-(3.20c) that passes the re-check for {where}; "
                      f"attempts: {sorted(set(statuses))}",
                      status=bare[-1] if bare else None)


def _attempt_chain(prob: _Problem, delta: float, scalings: list[np.ndarray],
                   statuses: list[str], *, full: bool = True) -> _Solved | None:
    """One re-checked solve of ``prob`` at ``delta``, or None: Clarabel at the current
    scaling, then under each other candidate scaling (the rescaled problem), then Clarabel
    with tight tolerances and SCS, each from the current scaling on (:data:`ATTEMPTS`). An
    infeasibility certificate ends the chain. Every failed attempt's reason is appended to
    ``statuses``; the scaling of ``prob`` is left as it was. ``full=False``: the first
    attempt only."""
    T0 = prob.T.copy()
    others = [T for T in scalings
              if T.shape != T0.shape or not np.allclose(T, T0, rtol=1e-12, atol=0.0)]
    chain = [(T, att) for att in ATTEMPTS for T in [T0, *others]]
    if not full:
        chain = chain[:1]
    try:
        for T, att in chain:
            prob.set_scaling(T)
            out = prob.solve(delta, att)
            label = att.label if T is T0 or att is not ATTEMPTS[0] else "clarabel, rescaled"
            if not isinstance(out, str):
                out.attempt = label  # solve names the setting; a rescaled Clarabel says so
                return out
            statuses.append(f"{label}: {out}")
            if out.startswith("infeasible") and not out.startswith("infeasible_inaccurate"):
                return None  # a certificate of infeasibility: no other setting can help
        return None
    finally:
        prob.set_scaling(T0)


def _solve(prob: _Problem, scalings: list[np.ndarray], delta: float | None,
           dmax: float) -> tuple[_Solved, tuple[tuple[float, float], ...]]:
    """The best verified solve of ``prob`` and every (delta, alpha) tried: at the given
    ``delta`` (:func:`_attempt_chain` from the first scaling, refined), or the search over
    (0, ``dmax``) of :func:`_search_delta`. DesignError / SolverError (from the statuses)
    when none solves."""
    search: list[tuple[float, float]] = []
    statuses: list[str] = []

    def attempt(d: float, full: bool = True) -> _Solved | None:
        out = _attempt_chain(prob, d, scalings, statuses, full=full)
        search.append((d, 0.0 if out is None else out.alpha))
        return out

    if delta is None:
        return _search_delta(prob, attempt, scalings, dmax, statuses), tuple(search)
    prob.set_scaling(scalings[0])
    sol = attempt(delta)
    if sol is None:
        _fail(statuses, f"delta = {delta:g}")
    return prob.refine(sol), tuple(search)
