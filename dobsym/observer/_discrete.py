"""Discrete-time ESO design on the exactly discretized augmented model (3.18).

The augmented model (3.18) with u held over each period (ZOH) is, exactly,

    eta_{k+1} = Phi_a eta_k + Gamma_a u_k (+ process noise),   y_k = C_bar eta_k (+ noise),

``Phi_a = e^{A_bar Ts}``, ``Gamma_a = int_0^Ts e^{A_bar s} ds Bu_bar``. A discrete ESO is designed
on it directly — not a continuous ESO discretized afterwards, whose gain may be far too fast for
the sample rate — in one of two forms:

* **predictor** form: ``eta_{k+1} = Phi_a eta_k + Gamma_a u_k + Lp (y_k - C eta_k)``; the estimate
  used for u_k is formed before y_k arrives (one sample of delay); error matrix
  ``Phi_a - Lp C``;
* **current-estimator** (predict-correct) form: ``eta_hat_k = eta_pred_k + Lc (y_k - C
  eta_pred_k)``, ``eta_pred_{k+1} = Phi_a eta_hat_k + Gamma_a u_k``; the estimate used for u_k
  already includes y_k; error matrix ``(I - Lc C) Phi_a``, similar to ``Phi_a - Phi_a Lc C``.

Both are realised by :class:`~dobsym.observer.DiscreteObserver`'s causal step
(``eta_hat_k = zeta_k + Gamma_u u_{k-1} + Gamma_2 y_k``, ``zeta_{k+1} = Phi eta_hat_k +
(Gamma_1 - Gamma_2) y_k``): predictor form with ``Phi = Phi_a - Lp C``, ``Gamma_u = Gamma_a``,
``Gamma_1 = Lp``, ``Gamma_2 = 0``; current form with ``Phi = (I - Lc C) Phi_a``, ``Gamma_u =
(I - Lc C) Gamma_a``, ``Gamma_1 = Gamma_2 = Lc``. So the controller step, its C and its
certificate are the same code for every observer.

Gains: pole placement in the z-plane (:func:`place_sampled`) and the steady-state Kalman filter
(:func:`kalman_gain`, continuous or sampled), from the intensity of w^{(r+1)} (and optionally of
the states) and the measurement-noise covariance: the design that trades estimation speed
against sensor noise, defined whenever (A_bar, C_bar) is detectable and the noise reaches the
unstable modes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from .._linalg import expm, zoh
from .._validation import as_matrix, check_choice, check_positive
from ..errors import DesignError, OptionError
from ._placement import _check_placement, _check_poles, _place_mimo, _place_siso

if TYPE_CHECKING:
    from ._eso import ESO

__all__ = ["FORMS", "augmented_zoh", "discrete_realisation", "kalman_gain", "place_sampled"]

Form = Literal["predictor", "current"]
FORMS = ("predictor", "current")


@dataclass(frozen=True, eq=False)
class Realisation:
    """The matrices of the causal step of a discrete ESO (see the module docstring)."""

    Phi: np.ndarray
    Gamma_u: np.ndarray
    Gamma_1: np.ndarray
    Gamma_2: np.ndarray


def augmented_zoh(eso: ESO, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi_a, Gamma_a)``: the augmented model (3.18) with u held over Ts, exactly."""
    return zoh(eso.A, eso.Bu, Ts, what="the sampled augmented model (3.18)")


def error_matrix(Phi_a: np.ndarray, C: np.ndarray, L: np.ndarray, form: str) -> np.ndarray:
    """The estimation-error matrix of the form: ``Phi_a - L C`` or ``(I - L C) Phi_a``."""
    if form == "predictor":
        return Phi_a - L @ C
    return (np.eye(Phi_a.shape[0]) - L @ C) @ Phi_a


def discrete_realisation(eso: ESO, L: np.ndarray, Ts: float, form: str) -> Realisation:
    """The causal step of the discrete ESO of gain ``L`` (Lp or Lc) in ``form``."""
    Phi_a, Gamma_a = augmented_zoh(eso, Ts)
    if form == "predictor":
        return Realisation(Phi=Phi_a - L @ eso.C, Gamma_u=Gamma_a, Gamma_1=L,
                           Gamma_2=np.zeros_like(L))
    IKC = np.eye(eso.l) - L @ eso.C
    return Realisation(Phi=IKC @ Phi_a, Gamma_u=IKC @ Gamma_a, Gamma_1=L, Gamma_2=L)


def place_sampled(eso: ESO, poles: ArrayLike, Ts: float, *, domain: str = "s",
                  form: str = "current") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gain placing the eigenvalues of the discrete error matrix at ``poles``.

    ``domain="s"``: s-plane poles, mapped by z = exp(lambda Ts); ``"z"``: z-plane poles
    (inside the unit disk for a convergent observer; not enforced). Returns ``(L, achieved,
    requested_z)`` with the achieved eigenvalues matched to the requested ones (DesignError
    names a missed pole).
    """
    T = check_positive("Ts", Ts)
    check_choice("domain", domain, ("s", "z"))
    check_choice("form", form, FORMS)
    lam = _check_poles("poles", poles, eso.l)
    z = np.exp(lam * T) if domain == "s" else lam
    if np.any(np.abs(z) < 1e-300):
        raise DesignError("poles: a z-plane pole at 0 is not placeable by this construction "
                          "(use a small nonzero modulus for a deadbeat-like design)")
    Phi_a, _ = augmented_zoh(eso, T)
    C = eso.C
    # predictor form: eig(Phi_a - Lp C) = z; current form: Lp = Phi_a Lc has the same spectrum
    Lp = _place_siso(Phi_a, C, z) if eso.p == 1 else _place_mimo(Phi_a, C, z)
    how = f"the z-plane placement ({form} form)"
    if form == "predictor":
        return _check_placement(Phi_a, C, Lp, z, how)
    # (I - Lc C) Phi_a = Phi_a - Lc (C Phi_a)
    return _check_placement(Phi_a, C @ Phi_a, np.linalg.solve(Phi_a, Lp), z, how)


def _noise_inputs(eso: ESO, Q_w: ArrayLike, Q_x: ArrayLike | None) -> np.ndarray:
    """G Q G': the intensity of w^{(r+1)} entering the chain's end (Bw_bar), plus Q_x on the
    states."""
    Qw = as_matrix("Q_w", Q_w, rows=eso.q, cols=eso.q, rows_label=f"q = {eso.q}")
    W = eso.Bw @ Qw @ eso.Bw.T
    if Q_x is not None:
        Qx = as_matrix("Q_x", Q_x, rows=eso.n, cols=eso.n, rows_label=f"n = {eso.n}")
        W[: eso.n, : eso.n] += Qx
    for name, M in (("Q_w", W),):
        if np.min(np.linalg.eigvalsh(0.5 * (M + M.T))) < -1e-12 * max(1.0, np.abs(M).max()):
            raise DesignError(f"{name} (and Q_x) must be positive semidefinite")
    return 0.5 * (W + W.T)


def _check_R(eso: ESO, R_v: ArrayLike) -> np.ndarray:
    R = as_matrix("R_v", R_v, rows=eso.p, cols=eso.p, rows_label=f"p = {eso.p}")
    R = 0.5 * (R + R.T)
    if np.min(np.linalg.eigvalsh(R)) <= 0:
        raise DesignError("R_v must be positive definite (the covariance of the measurement "
                          "noise; a noise-free output makes the filter singular)")
    return R


def kalman_gain(eso: ESO, Q_w: ArrayLike, R_v: ArrayLike, *, Ts: float | None = None,
                Q_x: ArrayLike | None = None, form: str = "current"
                ) -> tuple[np.ndarray, np.ndarray]:
    """The steady-state Kalman gain of the ESO and the eigenvalues of its error matrix.

    Continuous (``Ts=None``): ``A P + P A' - P C' R_v^{-1} C P + G Q G' = 0``,
    ``L = P C' R_v^{-1}`` (R_v the intensity of the measurement noise). Sampled: the noise
    intensity discretized exactly, ``Q_d = int_0^Ts e^{A s} G Q G' e^{A' s} ds`` (Van Loan),
    ``R_v`` the covariance of the sampled noise; ``P`` the a-priori covariance of the DARE on
    (Phi_a, C); ``Lc = P C' (C P C' + R_v)^{-1}`` (current form) or ``Lp = Phi_a Lc``
    (predictor form).
    """
    W = _noise_inputs(eso, Q_w, Q_x)
    R = _check_R(eso, R_v)
    A, C = eso.A, eso.C
    try:
        if Ts is None:
            P = scipy.linalg.solve_continuous_are(A.T, C.T, W, R)
        else:
            T = check_positive("Ts", Ts)
            check_choice("form", form, FORMS)
            Phi_a, _ = augmented_zoh(eso, T)
            l = eso.l
            M = np.zeros((2 * l, 2 * l))
            M[:l, :l], M[:l, l:], M[l:, l:] = -A * T, W * T, A.T * T
            E = expm(M, what="the sampled noise covariance")
            Qd = E[l:, l:].T @ E[:l, l:]
            P = scipy.linalg.solve_discrete_are(Phi_a.T, C.T, 0.5 * (Qd + Qd.T), R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f"the Kalman ESO's Riccati equation has no stabilizing solution "
                          f"({exc}): the noise of Q_w does not reach every unstable or marginal "
                          "mode of A_bar (add Q_x on the states)") from None
    P = 0.5 * (P + P.T)
    if Ts is None:
        L = np.linalg.solve(R, C @ P).T
        eig = np.linalg.eigvals(A - L @ C)
    else:
        Lc = np.linalg.solve(C @ P @ C.T + R, C @ P).T
        L = Lc if form == "current" else Phi_a @ Lc
        eig = np.linalg.eigvals(error_matrix(Phi_a, C, L, form))
    if not np.all(np.isfinite(L)):
        raise DesignError("the Kalman ESO gain L is not finite")
    return L, eig


def check_form(form: object) -> str:
    if form not in FORMS:
        raise OptionError(f"form must be one of 'predictor', 'current'; got {form!r}")
    return str(form)
