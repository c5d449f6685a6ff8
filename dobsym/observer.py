"""High-order extended state observer (ESO) of thesis Sec. 3.4, eqs. (3.17)-(3.19).

The augmented state eta = [x; w; w'; ...; w^{(r)}] (l = n + (r+1) q) obeys (3.18)

    eta' = A_bar eta + Bu_bar u + Bw_bar w^{(r+1)},   y = C_bar eta,

with A_bar = [[A, Bw Pi], [0, Upsilon]], Pi = [I_q, 0], Upsilon the block shift, and the ESO is
(3.17a): eta_hat' = (A_bar - L C_bar) eta_hat + Bu_bar u + L y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import check_nonneg_int
from .errors import DesignError
from .model import DisturbedModel

__all__ = ["ESO", "DiscreteObserver", "discretize", "observer_matrix"]


class ESO:
    """Augmented matrices of the high-order ESO (3.17)/(3.18) for a disturbed model.

    Parameters
    ----------
    model : DisturbedModel
        The disturbed model (2.8).
    r : int
        Number of disturbance derivatives estimated beyond w itself (w, ..., w^{(r)}).

    Attributes
    ----------
    A : ndarray (l, l)
        A_bar of (3.17).
    Bu : ndarray (l, m)
        Bu_bar = [Bu; 0].
    C : ndarray (p, l)
        C_bar = [Cy, 0].
    Bw : ndarray (l, q)
        Bw_bar = [0; ...; 0; I_q] of (3.18), the entry of w^{(r+1)}.
    l : int
        Augmented size n + (r+1) q.

    Raises
    ------
    DesignError
        If (A_bar, C_bar) is not observable (Assumption 3.3), naming the unobservable mode.
    """

    __slots__ = ("model", "r", "A", "Bu", "C", "Bw", "l", "n", "q", "m", "p")

    def __init__(self, model: DisturbedModel, r: int) -> None:
        if not isinstance(model, DisturbedModel):
            raise TypeError(f"model must be a DisturbedModel; got {type(model).__name__}")
        r_ = check_nonneg_int("r", r)
        n, m, q, p = model.n, model.m, model.q, model.p
        nd = (r_ + 1) * q
        l = n + nd
        Abar = np.zeros((l, l))
        Abar[:n, :n] = model.A
        Abar[:n, n : n + q] = model.Bw  # Bw Pi
        Abar[n : n + r_ * q, n + q :] = np.eye(r_ * q)  # Upsilon: block shift
        Bu = np.vstack([model.Bu, np.zeros((nd, m))])
        C = np.hstack([model.Cy, np.zeros((p, nd))])
        Bw = np.zeros((l, q))
        Bw[l - q :, :] = np.eye(q)
        # Observability of (A_bar, C_bar), Assumption 3.3 (PBH on every mode: all of A_bar's
        # disturbance modes sit at 0, so detectability and observability coincide there).
        _check_observable(Abar, C)
        for name, val in (("A", Abar), ("Bu", Bu), ("C", C), ("Bw", Bw)):
            val.flags.writeable = False
            object.__setattr__(self, name, val)
        for name, val in (("model", model), ("r", r_), ("l", l), ("n", n), ("q", q), ("m", m),
                          ("p", p)):
            object.__setattr__(self, name, val)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"ESO is immutable; cannot set {name!r}")

    def __repr__(self) -> str:
        return f"ESO(n={self.n}, q={self.q}, r={self.r}, l={self.l}, p={self.p})"


def _check_observable(A: np.ndarray, C: np.ndarray) -> None:
    """PBH observability test on every eigenvalue; DesignError names the unobservable mode."""
    l = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(C, 2)))
    for lam in np.unique(np.round(np.linalg.eigvals(A), 12)):
        M = np.vstack([lam * np.eye(l) - A, C.astype(complex)])
        s = np.linalg.svd(M, compute_uv=False)
        if s[-1] <= 1e-9 * scale:
            kind = "disturbance" if abs(lam) < 1e-12 else "state"
            raise DesignError(
                f"(A_bar, C_bar) is not observable (Assumption 3.3): the mode at lambda = "
                f"{lam.real:.6g}{lam.imag:+.6g}j is unobservable from y = Cy x ({kind} mode; "
                "measure more outputs or lower r / q)"
            )




def _check_gain(eso: ESO, L: object) -> np.ndarray:
    from ._validation import as_matrix

    return as_matrix("L", L, rows=eso.l, cols=eso.p, rows_label=f"l = {eso.l}",
                     cols_label=f"p = {eso.p}", error=ValueError)


def observer_matrix(eso: ESO, L: object) -> np.ndarray:
    """The observer error matrix A_bar - L C_bar of (3.19)."""
    return eso.A - _check_gain(eso, L) @ eso.C


@dataclass(frozen=True, eq=False)
class DiscreteObserver:
    """Sampled ESO (3.17a) with u through a ZOH and y through a ZOH or a FOH.

    The exact discretization over one period Ts of eta' = F eta + Bu u + L y (F = A_bar - L C_bar)
    gives, with u held and y held (``"zoh"``) or linearly interpolated (``"foh"``),

        eta_{k+1} = Phi eta_k + Gamma_u u_k + Gamma_1 y_k + Gamma_2 (y_{k+1} - y_k),

    with Gamma_2 = 0 for ``"zoh"``. It is realised causally with the carried state
    ``zeta_k = eta_k - Gamma_u u_{k-1} - Gamma_2 y_k``:

        eta_hat_k = zeta_k + Gamma_u u_{k-1} + Gamma_2 y_k,
        zeta_{k+1} = Phi eta_hat_k + (Gamma_1 - Gamma_2) y_k,

    so that the observer is always fed the input actually applied over the last period.
    """

    eso: ESO
    L: np.ndarray
    Ts: float
    method: str
    Phi: np.ndarray
    Gamma_u: np.ndarray
    Gamma_1: np.ndarray
    Gamma_2: np.ndarray


def discretize(eso: ESO, L: object, Ts: float, method: str = "zoh") -> DiscreteObserver:
    """Exact discretization of the ESO (3.17a) by block-matrix exponentials (Van Loan)."""
    import scipy.linalg

    from ._validation import check_choice, check_positive

    L_ = _check_gain(eso, L)
    T = check_positive("Ts", Ts)
    check_choice("method", method, ("zoh", "foh"))
    F = eso.A - L_ @ eso.C
    B = np.hstack([eso.Bu, L_])
    l, nb = F.shape[0], B.shape[1]
    # expm([[F, B, 0], [0, 0, I/T], [0, 0, 0]] T) = [[Phi, G1, G2], ...]:
    # G1 = int_0^T e^{F s} ds B, G2 = int_0^T e^{F (T - s)} (s / T) ds B.
    M = np.zeros((l + 2 * nb, l + 2 * nb))
    M[:l, :l] = F * T
    M[:l, l : l + nb] = B * T
    M[l : l + nb, l + nb :] = np.eye(nb)
    E = scipy.linalg.expm(M)
    Phi = E[:l, :l]
    G1 = E[:l, l : l + nb]
    G2 = E[:l, l + nb :]
    m = eso.m
    Gu = G1[:, :m]
    Gamma_1 = G1[:, m:]
    Gamma_2 = G2[:, m:] if method == "foh" else np.zeros_like(Gamma_1)
    for a in (L_, Phi, Gu, Gamma_1, Gamma_2):
        a.flags.writeable = False
    return DiscreteObserver(eso, L_, T, method, Phi, Gu, Gamma_1, Gamma_2)
