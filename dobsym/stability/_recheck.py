"""The solver-independent re-check of Thm 4.2.1: the matrix of (4.8), (4.9), and the result type.

:func:`lmi_matrix` assembles Psi_iss of (4.8) with numpy for given values; :func:`check_solution`
decides with eigenvalues whether (4.8) and (4.9) hold (strict relative margin, Jacobi scaling), and
returns an :class:`EllipsoidSolution`. Every solution the LMI problems return passes through it; a
solver's "optimal" alone is never taken on trust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from .._validation import as_matrix, as_vector, check_finite, check_instance, check_positive
from ..errors import ModelError, OptionError
from ._loop import CoupledLoop, CouplingBounds, check_loop

__all__ = ["EllipsoidSolution", "check_solution", "lmi_matrix"]

_MARGIN = 1e-6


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
    alpha, gamma : float
        For E_0 from (4.11) as printed (``objective_0="condition"``): ``P = alpha P_n`` with
        ``I <= P_n <= gamma I`` as the solver returned them (gamma bounds the condition number
        of P); nan otherwise.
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
    alpha: float = math.nan
    gamma: float = math.nan

    def value(self, xi: ArrayLike) -> np.ndarray:
        """``xi^T shape xi`` (<= 1 inside E_i) for one point (2n + q,) or time-major rows.

        Parameters
        ----------
        xi : array_like (2n + q,) or (N, 2n + q)
            A point [x; e_eta] of the loop state, or one per row.

        Returns
        -------
        float or ndarray (N,)
        """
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
        """The point of the boundary of E_i along ``direction`` (a nonzero (2n + q,) vector).

        Parameters
        ----------
        direction : array_like (2n + q,)
            A finite nonzero direction in the loop state [x; e_eta].

        Returns
        -------
        ndarray (2n + q,)
        """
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

    Parameters
    ----------
    loop : CoupledLoop
        The closed loop (4.6), from :func:`~dobsym.coupled_loop`.
    bounds : CouplingBounds
        The bounds of Assumption 4.1.
    P : array_like (2n + q, 2n + q)
        The Lyapunov matrix P_i of (4.8) (symmetrized).
    delta : float
        The decay rate delta_i > 0 of (4.7).
    tau : float
        The S-procedure multiplier tau_i > 0 of (4.8).
    gamma_1, gamma_2 : float
        The gains gamma_1i, gamma_2i >= 0 of (4.7) on ||g_1||^2 and ||g_2||^2.
    rho : float
        Radius of the ball B_r of Assumption 4.1 (> 0), for (4.9).
    margin : float
        Relative strictness of the eigenvalue tests (>= 0; default 1e-7).
    status : str
        The status recorded in the result (default ``"given"``; the searches pass the
        solver's).

    Returns
    -------
    EllipsoidSolution
        The ellipsoid E_i and the verdicts ``lmi_certified``, ``in_ball`` and ``certified``.

    Raises
    ------
    ModelError
        P of the wrong shape, non-finite values, or rho not finite and > 0.
    OptionError
        margin not finite and >= 0.
    ArgumentTypeError
        ``loop`` not a :class:`CoupledLoop` or ``bounds`` not a :class:`CouplingBounds`.

    See Also
    --------
    stability_certificate : The optimized certificate of Thm 4.2.1, re-checked by this.
    certify_coupling : Searches one solution for given bounds.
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
