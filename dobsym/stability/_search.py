"""Searches over the coupling level of the loop (4.6): Thm 4.2.1 per level, the largest certified
level, and the true instability threshold (thesis Sec. 4.4.2).

:func:`certify_coupling` asks for one solution of (4.8)-(4.9) at one set of bounds,
:func:`max_coupling` bisects on the coupling level with it, and :func:`instability_threshold`
finds where the true loop with ``x' = (A + beta delta_A) x + ...`` loses stability from its
eigenvalues, for comparison with the certified limit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike

from .._validation import as_matrix, check_instance, check_int, check_positive
from ..errors import OptionError
from ..model import DisturbedModel
from ..observer import ESO
from ._certificate import check_common
from ._loop import CoupledLoop, CouplingBounds, check_loop, check_loop_inputs
from ._problem import delta_grid, delta_sup, search_delta
from ._recheck import _MARGIN, EllipsoidSolution

__all__ = ["CouplingCheck", "certify_coupling", "instability_threshold", "max_coupling"]


@dataclass(frozen=True, eq=False)
class CouplingCheck:
    """Whether one coupling level is certified by Thm 4.2.1 (see :func:`certify_coupling`).

    ``certified``: some delta gives a solution of (4.8) (and of (4.9) if ``ball_condition``)
    that passes :func:`check_solution`; ``delta`` and ``solution`` are that delta (nan if none)
    and that :class:`EllipsoidSolution`; ``solver_status`` lists the Clarabel statuses met.
    """

    certified: bool
    delta: float
    solution: EllipsoidSolution | None
    ball_condition: bool
    solver_status: tuple[str, ...]


def certify_coupling(
    loop: CoupledLoop,
    bounds: CouplingBounds,
    *,
    rho: float,
    ball_condition: bool = True,
    deltas: Sequence[float] | None = None,
    margin: float = _MARGIN,
) -> CouplingCheck:
    """Is there one solution of (4.8)-(4.9) (Thm 4.2.1) for these bounds?

    One solution serves as both i = 0 and i = inf. For each delta of the grid, maximise
    ``mu = lambda_min(P_perp)`` (k = 1) under (4.8); certified as soon as a re-checked solution
    has ``radius_x < rho`` (or, with ``ball_condition=False``, as soon as (4.8) alone passes the
    re-check); with (4.9), if the grid finds none, the best delta is refined by golden section.
    Solver failures count as "not certified".

    Parameters
    ----------
    loop : CoupledLoop
        The closed loop (4.6), from :func:`~dobsym.coupled_loop`.
    bounds : CouplingBounds
        The bounds of Assumption 4.1 at this coupling level.
    rho : float
        Radius of the ball B_r of Assumption 4.1 (> 0).
    ball_condition : bool
        Require (4.9) as well as (4.8) (default True); False certifies (4.8) alone.
    deltas : sequence of float, optional
        The grid of decay rates delta tried (default: a log grid on (0, -2 max Re eig
        Phi_c)).
    margin : float
        Relative strictness eps imposed on the LMIs (default 1e-6); solutions are re-checked
        with eps / 10.

    Returns
    -------
    CouplingCheck

    Raises
    ------
    ModelError
        rho not finite and > 0.
    OptionError
        Bad margin or deltas.
    ArgumentTypeError
        ``loop`` not a :class:`CoupledLoop` (:func:`~dobsym.coupled_loop`) or ``bounds`` not a
        :class:`CouplingBounds`.

    See Also
    --------
    max_coupling : Bisects on the coupling level with this test.
    stability_certificate : The optimized ellipsoids E_0 and E_inf of Thm 4.2.1.
    check_solution : The re-check every solution passes.
    """
    rho_, eps = check_common(loop, bounds, rho, margin)
    grid = delta_grid(loop, deltas)
    if delta_sup(loop) <= 0:
        return CouplingCheck(False, math.nan, None, bool(ball_condition), ())

    def accept(sol: EllipsoidSolution) -> bool:
        return sol.certified if ball_condition else sol.lmi_certified

    sol, statuses = search_delta(loop, bounds, objective="ball", rho=rho_, eps=eps, grid=grid,
                                 refine=bool(ball_condition), accept=accept)
    if sol is not None and accept(sol):
        return CouplingCheck(True, sol.delta, sol, bool(ball_condition), tuple(statuses))
    return CouplingCheck(False, math.nan, None, bool(ball_condition), tuple(statuses))


def _check_bracket(bracket: object) -> tuple[float, float]:
    """The (lo, hi) search interval of the ``bracket`` option, finite with lo < hi."""
    try:
        lo, hi = (float(v) for v in cast("Iterable[Any]", bracket))  # TypeError if not
    except (TypeError, ValueError) as exc:
        raise OptionError(f"bracket must be a pair (lo, hi) of numbers; got {bracket!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise OptionError(f"bracket must satisfy lo < hi (finite); got {bracket!r}")
    return lo, hi


def max_coupling(
    loop: CoupledLoop,
    bounds_of: Callable[[float], CouplingBounds],
    *,
    rho: float,
    bracket: tuple[float, float],
    ball_condition: bool = True,
    tol: float = 1e-3,
    deltas: Sequence[float] | None = None,
    margin: float = _MARGIN,
) -> float:
    """Largest coupling level beta certified by Thm 4.2.1, by bisection on ``bounds_of(beta)``.

    ``bounds_of(beta)`` returns the :class:`CouplingBounds` of level beta (Sec. 4.4: beta_w =
    beta + 1, beta_dx = beta). Each level is tested with :func:`certify_coupling`; the returned
    value is the largest level found certified, within ``tol`` of the first uncertified one.
    Use ``certify_coupling(loop, bounds_of(beta_lim), ...)`` for the delta that reaches it.

    Parameters
    ----------
    loop : CoupledLoop
        The closed loop (4.6), from :func:`~dobsym.coupled_loop`.
    bounds_of : callable
        ``bounds_of(beta) -> CouplingBounds``, the bounds of Assumption 4.1 at level beta.
    rho : float
        Radius of the ball B_r of Assumption 4.1 (> 0).
    bracket : (float, float)
        The levels (lo, hi) between which the transition lies: lo certified, hi not.
    ball_condition : bool
        Require (4.9) as well as (4.8) at each level (default True).
    tol : float
        The width of the final bisection interval (> 0, default 1e-3).
    deltas : sequence of float, optional
        The grid of decay rates, as for :func:`certify_coupling`.
    margin : float
        Relative strictness of the LMIs, as for :func:`certify_coupling` (default 1e-6).

    Returns
    -------
    float
        The largest level found certified.

    Raises
    ------
    OptionError
        If the lower end of the bracket is not certified or the upper end is (the bracket does
        not contain the transition), or for a bad bracket / tol (and margin / deltas, see
        :func:`certify_coupling`).
    ArgumentTypeError
        ``loop`` not a :class:`CoupledLoop`, ``bounds_of`` not callable, or ``bounds_of(beta)``
        not a :class:`CouplingBounds`.

    See Also
    --------
    certify_coupling : The test at one level.
    instability_threshold : Where the true loop loses stability, for comparison.
    coupled_loop : The closed loop (4.6).
    """
    check_loop(loop)
    lo, hi = _check_bracket(bracket)
    tol_ = check_positive("tol", tol, error=OptionError)
    check_instance("bounds_of", bounds_of, cast(type, Callable),
                   what="callable beta -> CouplingBounds")

    def certified(beta: float) -> bool:
        b = check_instance(f"bounds_of({beta:g})", bounds_of(beta), CouplingBounds,
                           what="dobsym.CouplingBounds")
        return certify_coupling(loop, b, rho=rho, ball_condition=ball_condition, deltas=deltas,
                                margin=margin).certified

    if not certified(lo):
        raise OptionError(f"the bracket does not contain the transition: beta = {lo:g} (lower "
                          "end) is not certified; lower it")
    if certified(hi):
        raise OptionError(f"the bracket does not contain the transition: beta = {hi:g} (upper "
                          "end) is still certified; raise it")
    while hi - lo > tol_:
        mid = 0.5 * (lo + hi)
        if certified(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _assembled_loop(model: DisturbedModel, Kx: np.ndarray, Kw: np.ndarray, eso: ESO,
                    F: np.ndarray, L: np.ndarray, A_true: np.ndarray) -> np.ndarray:
    """State matrix of [x; eta_hat] for the true plant x' = A_true x + Bu u + Bw w~ (w~ = 0)."""
    Kbar = np.hstack([Kx, Kw])
    return np.block([
        [A_true, model.Bu @ Kbar],
        [L @ model.Cy, F + eso.Bu @ Kbar],
    ])


def instability_threshold(
    model: DisturbedModel,
    Kx: ArrayLike,
    Kw0: ArrayLike,
    eso: ESO,
    L: ArrayLike,
    delta_A: ArrayLike,
    *,
    bracket: tuple[float, float],
    samples: int = 200,
) -> float:
    """Smallest beta at which the true loop with ``x' = (A + beta delta_A) x + Bu u + Bw w~``
    loses stability (Sec. 4.4.2), from the eigenvalues of the assembled loop.

    The loop state is ``[x; eta_hat]`` with the law (4.2) and the ESO (3.17a) (r = 0); its
    spectral abscissa is sampled at ``samples`` points of the bracket and the first sign change
    is refined with Brent's method (a loss of stability shorter than the sampling step could be
    missed).

    Parameters
    ----------
    model : DisturbedModel
        The design model (4.1).
    Kx, Kw0 : array_like
        The gains of (4.2), m x n and m x q.
    eso : ESO
        ``dobsym.ESO(model, 0)``.
    L : array_like
        The ESO gain, (n + q) x p.
    delta_A : array_like (n, n)
        The direction of the state coupling: the true plant has A + beta delta_A.
    bracket : (float, float)
        The levels (lo, hi) searched: the loop must be stable at lo.
    samples : int
        Number of levels sampled on the bracket (>= 2, default 200).

    Returns
    -------
    float
        The smallest level beta with max Re eig >= 0.

    Raises
    ------
    OptionError
        If the loop is already unstable at ``bracket[0]`` or stays stable on the whole bracket,
        for a bad bracket, or samples not an integer >= 2.
    ModelError
        delta_A of the wrong shape (must be n x n), gains of the wrong shape.
    ArgumentTypeError, DesignError
        As for :func:`~dobsym.coupled_loop`.

    See Also
    --------
    max_coupling : The largest coupling level certified by Thm 4.2.1.
    coupled_loop : The closed loop (4.6) with the same arguments.
    """
    Kx_, Kw_, F, L_ = check_loop_inputs(model, Kx, Kw0, eso, L)
    n = model.n
    dA = as_matrix("delta_A", delta_A, rows=n, cols=n, rows_label=f"n = {n}",
                   cols_label=f"n = {n}")
    lo, hi = _check_bracket(bracket)
    samples_ = check_int("samples", samples, minimum=2, error=OptionError)

    def abscissa(beta: float) -> float:
        M = _assembled_loop(model, Kx_, Kw_, eso, F, L_, model.A + beta * dA)
        return float(np.max(np.linalg.eigvals(M).real))

    a_lo = abscissa(lo)
    if a_lo >= 0:
        raise OptionError(f"the bracket does not contain the transition: the loop is already "
                          f"unstable at beta = {lo:g} (max Re eig = {a_lo:.4g})")
    prev = lo
    for b in np.linspace(lo, hi, samples_)[1:]:
        if abscissa(float(b)) >= 0:
            return float(scipy.optimize.brentq(abscissa, prev, float(b), xtol=1e-12))
        prev = float(b)
    raise OptionError(f"the bracket does not contain the transition: the loop is stable on the "
                      f"whole bracket [{lo:g}, {hi:g}]")
