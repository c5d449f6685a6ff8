"""A reference filter for references given as samples only: the discrete linear tracking
differentiator (Han's linear TD) that supplies rho, rho', ..., rho^(r) to the feedforward
``sum Kr[i] rho^(i)`` of the tracking DOBC (:mod:`dobsym._dobc_reference`).

The continuous filter is a chain of order + 1 integrators with all poles placed at -bandwidth:

    xi_i' = xi_{i+1} (i < k),   xi_k' = -sum_{i=0}^{k} c_i wb^{k+1-i} (xi_i - delta_{i0} rho),

c_i = binom(k + 1, i), so that rho -> xi_0 is wb^{k+1} / (s + wb)^{k+1} and xi_i is the same
low-pass of rho^(i). It is discretized exactly for the samples joined by straight lines (the
triangle, or first-order, hold: rho on [t_k, t_{k+1}] is the line through rho_k and rho_{k+1}):
with ``Phi = e^{Ac Ts}``, ``G0 = int_0^Ts e^{Ac s} ds Bc`` and ``G1 = int_0^Ts e^{Ac (Ts - s)}
(s / Ts) ds Bc`` (:func:`dobsym._linalg.hold_integrals`),

    xi_{k+1} = Phi xi_k + (G0 - G1) rho_k + G1 rho_{k+1},

a state space with direct feedthrough in the state ``zeta_k = xi_k - G1 rho_k``: ``A = Phi``,
``B = Phi G1 + G0 - G1``, ``C = I``, ``D = G1``. A sampled ramp is then the ramp itself: the
estimates are those of the continuous filter, exactly, whatever Ts (a ZOH of the samples would
add Ts / 2 of lag and bias the derivatives by O((bandwidth Ts)^2)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._linalg import hold_integrals
from .._validation import as_array, as_vector, check_int, check_positive
from ..errors import ModelError

__all__ = ["ReferenceFilter", "reference_filter"]


@dataclass(frozen=True, eq=False)
class ReferenceFilter:
    """The discrete reference filter ``zeta_{k+1} = A zeta_k + B rho_k``,
    ``rho_r_hat_k = C zeta_k + D rho_k`` (module docstring).

    Attributes
    ----------
    A : ndarray ((order+1) c, (order+1) c)
        e^{Ac Ts} of the placed chain, one block per channel (c = ``channels``).
    B : ndarray ((order+1) c, c)
    C : ndarray ((order+1) c, (order+1) c)
        The identity.
    D : ndarray ((order+1) c, c)
        The ramp integral G1 of the triangle hold: the estimate at t_k uses rho_k.
    Ts, bandwidth : float
    order, channels : int
    lag : float
        The steady-state lag of rho_hat behind a ramp, ``Ts e_0'(I - A)^{-2} B e_0``,
        computed from the discrete filter: ``(order + 1) / bandwidth`` (the chain's group
        delay at DC), and the ramp's slope is estimated without error (rho^(i) of a ramp is
        exact in steady state for i >= 1). For a polynomial of degree d <= order the estimate
        of rho^(i) is the same low-pass of rho^(i), which settles without error for i = d and
        lags by ``lag`` for i = d - 1 (the straight-line hold errs by O(Ts^2 rho'') for d >= 2).

    Estimates are stacked derivative-major ([rho; rho'; ...], c entries each): the stacking of
    ``DOBC.Kr_stacked``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Ts: float
    bandwidth: float
    order: int
    channels: int
    lag: float

    def run(self, samples: ArrayLike, xi0: ArrayLike | None = None) -> np.ndarray:
        """Filter the samples rho_0, rho_1, ... ((K,) or (K, channels), time-major): row k of
        the (K, (order+1) channels) result is the estimate at t_k (from rho_0..rho_k). The
        estimate at t_0 is ``xi0``, by default [rho_0; 0; ...; 0] (at rest on the first sample).

        Parameters
        ----------
        samples : array_like (K,) or (K, channels)
            The reference samples rho_0, ..., rho_{K-1}, one row per sample (a 1-D array for
            one channel).
        xi0 : array_like ((order+1) channels,), optional
            The estimate [rho; rho'; ...] at t_0, derivative-major.

        Returns
        -------
        ndarray (K, (order+1) channels)
        """
        c, l = self.channels, self.A.shape[0]
        rho = as_array("samples", samples, what="array")
        if rho.ndim == 1 and c == 1:
            rho = rho.reshape(-1, 1)
        if rho.ndim != 2 or rho.shape[1] != c or rho.shape[0] < 1:
            raise ModelError(f"samples must have shape (K, channels = {c}) (time-major); "
                             f"got shape {rho.shape}")
        if not np.all(np.isfinite(rho)):
            raise ModelError("samples must be finite; got NaN or Inf entries")
        if xi0 is None:
            xi = np.concatenate([rho[0], np.zeros(l - c)])
        else:
            xi = as_vector("xi0", xi0, size=l)
        zeta = xi - self.D @ rho[0]
        out = np.empty((rho.shape[0], l))
        for k in range(rho.shape[0]):
            out[k] = zeta + self.D @ rho[k]
            zeta = self.A @ zeta + self.B @ rho[k]
        return out


def reference_filter(order: int, bandwidth: float, Ts: float, *,
                     channels: int = 1) -> ReferenceFilter:
    """The discrete linear tracking differentiator of a sampled reference (module docstring).

    Produces rho, rho', ..., rho^(order) from samples of rho, for the reference feedforward
    ``sum Kr[i] rho^(i)`` of ``dobc(..., reference=)`` (take ``order = r``): each estimate is
    rho^(i) through the low-pass ``bandwidth^(order+1) / (s + bandwidth)^(order+1)``, so a
    ramp's slope is exact in steady state and rho lags it by :attr:`ReferenceFilter.lag`
    = ``(order + 1) / bandwidth``; noise is attenuated like ``(bandwidth / omega)^(order+1-i)``
    on rho^(i) above the bandwidth.

    Parameters
    ----------
    order : int
        The highest derivative estimated (>= 0; the chain has order + 1 integrators).
    bandwidth : float
        The placed pole -bandwidth (rad per time unit), repeated order + 1 times; keep it
        well below pi / Ts.
    Ts : float
        Sample time of the reference samples (joined by straight lines).
    channels : int
        Number of reference channels (n_rho), each filtered alike.

    Returns
    -------
    ReferenceFilter

    Examples
    --------
    The slope of a sampled ramp 0.7 t, and its lag 2 / 20:

    >>> import numpy as np, dobsym
    >>> f = dobsym.reference_filter(1, 20.0, 1e-2)
    >>> est = f.run(0.7 * np.arange(300) * 1e-2)
    >>> print(round(est[-1, 1], 9), round(f.lag, 9))
    0.7 0.1

    See Also
    --------
    dobc : A tracking design (``reference=``) whose ``Kr`` the estimates feed.
    controller : Takes the filter as its ``reference=`` input.
    ReferenceFilter : The filter and its ``run`` method.
    """
    k = check_int("order", order)
    wb = check_positive("bandwidth", bandwidth)
    T = check_positive("Ts", Ts)
    c = check_int("channels", channels, minimum=1)
    l1 = k + 1
    Ac = np.zeros((l1, l1))
    Ac[:-1, 1:] = np.eye(k)
    Ac[-1] = [-math.comb(l1, i) * wb ** (l1 - i) for i in range(l1)]
    Bc = np.zeros((l1, 1))
    Bc[-1, 0] = wb**l1
    Phi, G0, G1 = hold_integrals(Ac, Bc, T, what="the reference filter")
    Bd = Phi @ G1 + G0 - G1
    I_A = np.eye(l1) - Phi
    lag = T * float(np.linalg.solve(I_A, np.linalg.solve(I_A, Bd[:, 0]))[0])
    eye = np.eye(c)
    A, B = np.kron(Phi, eye), np.kron(Bd, eye)
    C, D = np.eye(l1 * c), np.kron(G1, eye)
    for a in (A, B, C, D):
        a.flags.writeable = False
    return ReferenceFilter(A=A, B=B, C=C, D=D, Ts=T, bandwidth=wb, order=k, channels=c,
                           lag=lag)
