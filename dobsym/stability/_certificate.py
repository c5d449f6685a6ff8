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
  values pass :func:`check_solution` (``_recheck``) with the margin ``eps / 10``; a solver's
  "optimal" alone is never taken on trust.
* E_0 solves (4.11) as printed by default: ``P_0 = alpha P``, ``I <= P <= gamma I``, minimise
  gamma with (4.9) held, alpha optimised (exactly convex with ``z = 1 / alpha``, see
  ``_problem``); the former convex reading, minimise ``lambda_max(P_0)``, is
  ``objective_0="lambda_max"``.

delta_i, which makes (4.8) bilinear, is found by a 1-D search (``_problem.search_delta``): a
log-spaced grid on ``(0, -2 max Re eig(Phi_c))`` (``Phi_c + delta/2 I`` must be Hurwitz) refined
by a bounded golden-section search around the best grid point.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .._validation import check_choice, check_instance, check_positive
from ..errors import OptionError, SolverError
from ._loop import CoupledLoop, CouplingBounds, check_loop
from ._problem import _E0_OBJECTIVES, delta_grid, delta_sup, search_delta
from ._recheck import _MARGIN, EllipsoidSolution, check_solution, lmi_matrix

__all__ = [
    "EllipsoidSolution",
    "StabilityCertificate",
    "check_solution",
    "lmi_matrix",
    "stability_certificate",
]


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
    objective_0: Literal["condition", "lambda_max"] = "condition",
    alpha_0: float | None = None,
) -> StabilityCertificate:
    """Certificate of Thm 4.2.1: solve (4.8)-(4.9) with (4.10) for E_inf and (4.11) for E_0.

    (4.10): maximise alpha with ``P_inf >= alpha I``, ``Psi_iss^inf <= 0`` and ``gamma_1
    beta_w^2 + gamma_2 (beta_dw beta_wdot)^2 = delta`` (E_inf = {xi^T P_inf xi <= 1} lies in the
    sphere of radius 1/sqrt(alpha)). (4.11), ``objective_0="condition"``: with the same
    normalisation, minimise gamma subject to (4.8), ``P_0 = alpha P``, ``I <= P <= gamma I`` and
    (4.9) (``P_0 >= blkdiag(I_n, 0) / rho^2``), over alpha too (the thesis' sweep of decreasing
    alpha until (4.9) is an equality; one SDP in ``z = 1 / alpha``), then, among the solutions
    of that gamma, the one with the smallest ``trace(P_0,xx)`` (the optimum pins only the extreme
    eigen-directions of P_0); ``initial.alpha`` and ``initial.gamma`` report alpha and gamma.
    ``objective_0="lambda_max"``: the convex variant, minimise ``lambda_max(P_0)`` (the largest
    ball inside E_0) subject to (4.8) and (4.9). delta_i is fixed if given, else searched (grid
    ``deltas`` or the default log grid on ``(0, -2 max Re eig Phi_c)``, then golden-section
    refinement).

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
    objective_0 : {"condition", "lambda_max"}
        The E_0 problem: (4.11) as printed (min gamma, ``P_0 = alpha P``), or min
        ``lambda_max(P_0)``.
    alpha_0 : float, optional
        Fix alpha of (4.11) (``objective_0="condition"`` only; the thesis solves (4.11) "for
        different fixed values of alpha") instead of optimising it.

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
        Bad margin, deltas, delta_inf, delta_0, objective_0 or alpha_0.
    ArgumentTypeError
        ``loop`` not a :class:`CoupledLoop` or ``bounds`` not a :class:`CouplingBounds`.

    See Also
    --------
    coupled_loop : The closed loop (4.6) that is certified.
    certify_coupling : Whether one solution of (4.8)-(4.9) exists, without optimizing.
    check_solution : The solver-independent re-check of a solution.
    max_coupling : The largest coupling level that is certified.
    """
    rho_, eps = check_common(loop, bounds, rho, margin)
    fixed_inf = _fixed_delta("delta_inf", delta_inf)
    fixed_0 = _fixed_delta("delta_0", delta_0)
    obj_0 = check_choice("objective_0", objective_0, _E0_OBJECTIVES)
    alpha = None if alpha_0 is None else check_positive("alpha_0", alpha_0, error=OptionError)
    if alpha is not None and obj_0 != "condition":
        raise OptionError(f"alpha_0 applies to objective_0='condition' only; got objective_0="
                          f"{objective_0!r} with alpha_0={alpha_0!r}")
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
    ini, st0 = search_delta(loop, bounds, objective=obj_0, rho=rho_, eps=eps,
                             grid=fixed_0 if fixed_0 is not None else grid,
                             refine=fixed_0 is None, alpha=alpha)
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
