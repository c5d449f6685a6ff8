"""The one private home of dobsym's matrix exponentials: ZOH/FOH holds, Van Loan blocks, chains.

Every exact discretization in dobsym is a block of one matrix exponential (Van Loan, "Computing
integrals involving the matrix exponential", IEEE TAC 1978):

* :func:`zoh` — ``expm([[A, B], [0, 0]] T)``: ``Ad = e^{A T}``, ``Bd = int_0^T e^{A s} ds B``
  (input held over the period); batched over several T;
* :func:`hold_integrals` — ``expm([[F, B, 0], [0, 0, I/T], [0, 0, 0]] T)``: e^{F T} and the
  integrals of the zero- and first-order holds, int_0^T e^{F s} ds B and
  int_0^T e^{F (T - s)} (s / T) ds B;
* :func:`chain_exponential` — the integrator chain ``[[A, B, 0, ..], [0, 0, I, ..], ..]``:
  ``[e^{A tau}, G_0, ..., G_r]`` with ``G_i = int_0^tau e^{A (tau - s)} B s^i / i! ds``;
* :func:`cost_exponential` — ``expm([[-F^T, Q], [0, F]])``: the exact cost integral
  ``int_0^1 e^{F^T s} Q e^{F s} ds`` of a held segment.

:func:`expm` wraps :func:`scipy.linalg.expm` and refuses a non-finite result (an overflow of
an unstable matrix over a long time) with a :class:`DesignError` naming the quantity.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .errors import DesignError

__all__ = ["chain_exponential", "cost_exponential", "expm", "hold_integrals", "zoh"]


def expm(M: np.ndarray, *, what: str = "the matrix exponential") -> np.ndarray:
    """``scipy.linalg.expm(M)`` (batched over leading axes), checked finite."""
    with np.errstate(over="ignore", invalid="ignore"):
        E = scipy.linalg.expm(M)
    if not np.all(np.isfinite(E)):
        raise DesignError(f"{what} is not finite (overflow: an unstable matrix over a long "
                          f"time, norm {float(np.max(np.abs(M[np.isfinite(M)]), initial=0)):.3g}"
                          "); shorten the horizon or the sample time")
    return np.asarray(E)


def zoh(A: np.ndarray, B: np.ndarray, T: float | np.ndarray, *,
        what: str = "the ZOH discretization") -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)`` of x' = A x + B u with u held over T (T scalar, or an array of durations:
    then arrays of shape (len(T), n, n) and (len(T), n, k))."""
    n, k = B.shape
    M = np.zeros((n + k, n + k))
    M[:n, :n] = A
    M[:n, n:] = B
    if np.ndim(T) == 0:
        E = expm(M * float(T), what=what)
        return E[:n, :n], E[:n, n:]
    Ts = np.asarray(T, dtype=float)
    E = expm(M[None] * Ts[:, None, None], what=what)
    return E[:, :n, :n], E[:, :n, n:]


def hold_integrals(F: np.ndarray, B: np.ndarray, T: float, *,
                   what: str = "the sampled observer") -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray]:
    """``(Phi, G0, G1)``: ``Phi = e^{F T}``, ``G0 = int_0^T e^{F s} ds B`` (zero-order hold)
    and ``G1 = int_0^T e^{F (T - s)} (s / T) ds B`` (the ramp of a first-order hold)."""
    l, nb = F.shape[0], B.shape[1]
    M = np.zeros((l + 2 * nb, l + 2 * nb))
    M[:l, :l] = F * T
    M[:l, l : l + nb] = B * T
    M[l : l + nb, l + nb :] = np.eye(nb)
    E = expm(M, what=what)
    return E[:l, :l], E[:l, l : l + nb], E[:l, l + nb :]


def chain_exponential(A: np.ndarray, B: np.ndarray, r: int, tau: float) -> np.ndarray:
    """First n rows of ``expm`` of the chain [[A, B, 0, ..], [0, 0, I, ..], .., [0, .., 0]] tau.

    They are [e^{A tau}, G_0, ..., G_r] with G_i = sum_j tau^{i+1+j}/(i+1+j)! A^j B
    = int_0^tau e^{A (tau - s)} B s^i / i! ds (Lemma 5.2.1, Van Loan).
    """
    n, q = B.shape
    l = n + (r + 1) * q
    M = np.zeros((l, l))
    M[:n, :n] = A
    M[:n, n : n + q] = B
    M[n : n + r * q, n + q :] = np.eye(r * q)
    return expm(M * tau, what="the prediction matrices (5.8)")[:n]


def cost_exponential(F: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, W)``: ``Phi = e^{F}`` and ``W = int_0^1 e^{F^T s} Q e^{F s} ds`` (symmetrized).

    F and Q already carry the segment length (time normalized to [0, 1]).
    """
    ne = F.shape[0]
    Z = np.zeros((2 * ne, 2 * ne))
    Z[:ne, :ne] = -F.T
    Z[:ne, ne:] = Q
    Z[ne:, ne:] = F
    E = expm(Z, what="the exact cost of a held segment")
    Phi = E[ne:, ne:]
    W = Phi.T @ E[:ne, ne:]
    return Phi, 0.5 * (W + W.T)
