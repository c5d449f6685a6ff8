"""Disturbance-observer-based predictor (DOBP) of Thm 5.2.1 and the baselines of Table 5.1.

The solution (5.2) of the input-delay disturbed model (5.1) over a horizon Dt is

    x(t + Dt) = Phi x(t) + int_t^{t+Dt} e^{A(t+Dt-s)} Bu u(s - h) ds
                         + int_t^{t+Dt} e^{A(t+Dt-s)} Bw w(s) ds,

and Thm 5.2.1 replaces the disturbance integral by sum_i Gamma_{w,i}(Dt) w^{(i)}(t) (Lemma 5.2.1)
and the control integral by sum_k Gamma_u(t~_k, t~_{k+1}) u_k over the switching instants of the
piecewise-constant input (Def. 5.1, eq. 5.3):

    x_hat(t + Dt) = Phi x_hat(t) + Gamma_w w_hat_r(t) + Gamma_u u_{0-N}           (5.11)

All the matrices are computed exactly by block-matrix exponentials (Van Loan), never by the
truncated power series of Annex 2: with the ESO augmentation A_bar = [[A, Bw Pi], [0, Upsilon]]
of (3.18), ``expm(A_bar Dt) = [[Phi, Gamma_w], [0, e^{Upsilon Dt}]]``, so that
Psi(Dt) = [Phi, Gamma_w] of (5.14b) is the first n rows of that exponential.

Times inside the window are measured from the prediction instant: ``Gamma_u(a, b)`` with
0 <= a <= b <= Dt is the integral of e^{A(Dt - s)} Bu over s in [a, b].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike

from ._linalg import chain_exponential, expm, zoh
from ._validation import (
    as_array,
    as_estimates,
    as_matrix,
    as_vector,
    check_all_finite,
    check_finite,
    check_instance,
    check_int,
    check_positive,
    samples_of,
)
from .errors import ModelError
from .model import DisturbedModel

if TYPE_CHECKING:
    from .lmi import LMIRegion, ObserverLMI

__all__ = [
    "ControlHistory",
    "DOBP",
    "LechappePredictor",
    "SanzPredictor",
    "dobp",
    "dobp_observer_gain",
    "lechappe_predictor",
    "sanz_predictor",
]

# Relative tolerance (to the horizon or to the time scale) used when comparing instants.
_TIME_RTOL = 1e-9
_CACHE_MAX = 8192
_SHARED: dict = {}


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.flags.writeable = False
    return a


def _check_model(model: object) -> DisturbedModel:
    return check_instance("model", model, DisturbedModel)


def _check_horizon(horizon: object) -> float:
    try:
        Dt = check_positive("horizon", horizon, allow_zero=True)
    except ModelError as exc:
        if "real number" in str(exc):  # a string, complex number or array
            raise ModelError(f"horizon must be a real number >= 0; got {horizon!r:.60}") \
                from None
        Dt = -1.0
    if Dt < 0:
        raise ModelError(f"horizon must be finite and >= 0 (Thm 5.2.1: Dt >= 0); got {horizon!r}")
    return Dt


# --- control history (Def. 5.1) ----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ControlHistory:
    """Record of a piecewise-constant (ZOH) control input with its switching instants (Def. 5.1).

    ``values[k]`` is applied on ``[times[k], times[k+1])`` and the last value on
    ``[times[-1], end]``; the record covers ``[times[0], end]``. A prediction of
    ``x(t + Dt)`` for the model (5.1) with input delay h needs the input on
    ``[t - h, t + Dt - h]``; when Dt > h this includes *planned* inputs beyond t (footnote 1 of
    Thm 5.2.1), which are simply recorded ahead of time.

    Parameters
    ----------
    times : (N+1,) array_like
        Strictly increasing switching instants t_0 < t_1 < ... < t_N.
    values : (N+1, m) array_like
        The inputs u_0, ..., u_N (time-major: one row per switching instant). A 1-D array is read
        as a single input (m = 1).
    end : float
        The instant up to which ``values[-1]`` is known to hold (>= ``times[-1]``).

    Examples
    --------
    >>> from dobsym import ControlHistory
    >>> H = ControlHistory.sampled([[0.0], [1.0], [2.0]], Ts=0.1)
    >>> H.value(0.15)
    array([1.])
    """

    times: np.ndarray
    values: np.ndarray
    end: float

    def __post_init__(self) -> None:
        t = as_vector("times", self.times)
        if t.size == 0:
            raise ModelError("times must hold at least one switching instant; got none")
        if np.any(np.diff(t) <= 0):
            raise ModelError("times must be strictly increasing (Def. 5.1: t_k < t_{k+1})")
        vals = as_array("values", self.values)
        if vals.ndim == 1:
            vals = vals.reshape(-1, 1)
        U = as_matrix("values", vals, rows=t.size, rows_label=f"one per switching instant, "
                      f"{t.size}")
        if U.shape[1] == 0:
            raise ModelError(f"values must have at least one column (input); got {U.shape}")
        e = check_finite("end", self.end)
        if e < t[-1]:
            raise ModelError(
                f"end must not precede the last switching instant {t[-1]:g}; got end = {e:g}"
            )
        object.__setattr__(self, "times", _frozen(t))
        object.__setattr__(self, "values", _frozen(U))
        object.__setattr__(self, "end", e)

    @property
    def m(self) -> int:
        """Number of inputs."""
        return int(self.values.shape[1])

    @property
    def start(self) -> float:
        """First instant covered by the record (``times[0]``)."""
        return float(self.times[0])

    @classmethod
    def sampled(cls, values: Any, Ts: float, *, t0: float = 0.0) -> ControlHistory:
        """The ZOH record of samples ``values[k]`` issued at ``t0 + k Ts`` (covers one more Ts).

        Parameters
        ----------
        values : array_like (K,) or (K, m)
            The input samples, one row per sample (a 1-D array for m = 1).
        Ts : float
            The sample time (> 0).
        t0 : float
            The instant of the first sample (default 0).
        """
        T = check_positive("Ts", Ts)
        vals = as_array("values", values)
        if vals.ndim == 1:
            vals = vals.reshape(-1, 1)
        k = vals.shape[0]
        t0_ = check_finite("t0", t0)
        return cls(t0_ + T * np.arange(k), vals, end=t0_ + T * k)

    def append(self, t: float, u: Any, *, end: float | None = None) -> ControlHistory:
        """A new record with the switch ``u`` at ``t`` (>= the last switch), held until ``end``.

        ``end`` defaults to ``t``; a switch at exactly the last instant replaces its value.

        Parameters
        ----------
        t : float
            The switching instant, not before the last one.
        u : array_like (m,)
            The input applied from ``t`` on.
        end : float, optional
            The end of the new record (default ``t``).
        """
        t_ = check_finite("t", t)
        u_ = as_vector("u", u, size=self.m)
        e = t_ if end is None else check_finite("end", end)
        if t_ < self.times[-1]:
            raise ModelError(
                f"a new switch must not precede the last one at {self.times[-1]:g}; got t = {t_:g}"
            )
        if t_ == self.times[-1]:
            vals = self.values.copy()
            vals[-1] = u_
            return ControlHistory(self.times, vals, end=max(e, t_))
        return ControlHistory(np.append(self.times, t_), np.vstack([self.values, u_]), end=e)

    def since(self, t: float) -> ControlHistory:
        """The record restricted to ``[t, end]`` (older pieces dropped): a sliding window for
        long simulations, where :meth:`append` on an ever-growing record would cost O(N).

        Parameters
        ----------
        t : float
            The new start, inside the record.
        """
        t_ = check_finite("t", t)
        self._check_covers(t_, t_)
        k = max(int(np.searchsorted(self.times, t_, side="right")) - 1, 0)
        times = self.times[k:].copy()
        times[0] = max(times[0], t_)
        return ControlHistory(times, self.values[k:], end=self.end)

    def value(self, t: float) -> np.ndarray:
        """u(t) of the record (right-continuous ZOH).

        Parameters
        ----------
        t : float
            An instant inside ``[start, end]``.

        Returns
        -------
        ndarray (m,)
        """
        t_ = check_finite("t", t)
        self._check_covers(t_, t_)
        k = int(np.searchsorted(self.times, t_, side="right")) - 1
        return self.values[max(k, 0)].copy()

    def _check_covers(self, a: float, b: float) -> None:
        scale = max(1.0, abs(a), abs(b), abs(self.end), abs(self.start))
        tol = _TIME_RTOL * scale
        if a < self.start - tol or b > self.end + tol:
            raise ModelError(
                f"the control history covers [{self.start:g}, {self.end:g}] but the prediction "
                f"needs u on [{a:g}, {b:g}] (Def. 5.1: [t - h, t + Dt - h]); record the past "
                "inputs and, when Dt > h, the planned ones"
            )

    def segments(self, a: float, b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The constant pieces of u on ``[a, b]``: arrays ``(starts, stops, values)``.

        Raises ValueError when the record does not cover ``[a, b]``.

        Parameters
        ----------
        a, b : float
            The interval, a <= b, inside the record.
        """
        a_ = check_finite("a", a)
        b_ = check_finite("b", b)
        if b_ < a_:
            raise ModelError(f"the interval [a, b] must have a <= b; got [{a_:g}, {b_:g}]")
        self._check_covers(a_, b_)
        t = self.times
        i0 = max(int(np.searchsorted(t, a_, side="right")) - 1, 0)
        i1 = max(int(np.searchsorted(t, b_, side="left")), i0 + 1)
        starts = np.maximum(t[i0:i1], a_)
        stops = np.minimum(np.append(t[i0 + 1 : i1], b_), b_)
        starts[0] = a_
        return starts, stops, self.values[i0:i1]


# --- shared propagation of the control integral (5.3)/(5.4) -------------------------------------


@dataclass(frozen=True, eq=False)
class _ControlIntegral:
    """Phi = e^{A Dt} and the exact Gamma_u(a, b) of (5.4), with a small memo of pieces."""

    A: np.ndarray
    Bu: np.ndarray
    delay: float
    horizon: float
    Phi: np.ndarray
    _memo: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def build(cls, model: DisturbedModel, horizon: float) -> _ControlIntegral:
        """The shared instance for (A, Bu, h, Dt): predictors of one model share its memo."""
        key = (model.A.tobytes(), model.A.shape, model.Bu.tobytes(), model.Bu.shape,
               model.delay, horizon)
        hit = _SHARED.get(key)
        if hit is None:
            Phi = expm(model.A * horizon, what="Phi = e^{A Dt} of the predictor (5.2)")
            hit = cls(model.A, model.Bu, model.delay, horizon, _frozen(Phi))
            if len(_SHARED) >= 16:
                _SHARED.clear()
            _SHARED[key] = hit
        return hit

    def gamma_u(self, a: float, b: float) -> np.ndarray:
        Dt = self.horizon
        tol = _TIME_RTOL * max(1.0, Dt)
        if not (-tol <= a <= b + tol and b <= Dt + tol):
            raise ModelError(
                f"Gamma_u(a, b) needs 0 <= a <= b <= Dt = {Dt:g} (times from the prediction "
                f"instant); got a = {a:g}, b = {b:g}"
            )
        a = min(max(a, 0.0), Dt)
        b = min(max(b, a), Dt)
        # e^{A (Dt - b)} int_0^{b-a} e^{A s} ds Bu: one product of exact exponentials (no
        # difference of two large integrals, which would cancel for unstable A).
        e, g = self._exp(np.array([Dt - b])), self._integral(np.array([b - a]))
        return e[0] @ g[0]

    def _lookup(self, tag: str, taus: np.ndarray, make) -> list[np.ndarray]:
        """Memoised matrices for the durations ``taus``; the missing ones in one batched expm.

        Keys quantise the duration to 2^-40 of the horizon: a memo hit is off by < 1e-12 Dt.
        """
        memo = self._memo
        keys = [(tag, int(k)) for k in np.rint(taus * (2.0**40 / max(self.horizon, 1e-300)))]
        missing = {k: tau for k, tau in zip(keys, taus, strict=True) if k not in memo}
        if missing:
            n = self.A.shape[0]
            cap = int(min(_CACHE_MAX, max(256, 1e6 / (n * max(n, self.Bu.shape[1])))))
            if len(memo) + len(missing) > cap:  # about 8 MB at most
                memo.clear()
            vals = make(np.fromiter(missing.values(), float, len(missing)))
            for k, v in zip(missing, vals, strict=True):
                v.flags.writeable = False
                memo[k] = v
        return [memo[k] for k in keys]

    def _exp(self, taus: np.ndarray) -> list[np.ndarray]:
        """e^{A tau} for each tau."""
        return self._lookup("e", taus, lambda t: list(
            expm(self.A[None] * t[:, None, None], what="e^{A tau} of the control integrals (5.3)")))

    def _integral(self, taus: np.ndarray) -> list[np.ndarray]:
        """int_0^tau e^{A s} ds Bu for each tau, by Van Loan (:func:`dobsym._linalg.zoh`)."""
        return self._lookup("g", taus, lambda t: [
            G.copy() for G in zoh(self.A, self.Bu, t, what="the control integrals (5.3)")[1]])

    def term(self, history: ControlHistory, t: float) -> np.ndarray:
        """int_t^{t+Dt} e^{A(t+Dt-s)} Bu u(s - h) ds (5.3), exactly, from the record."""
        check_instance("history", history, ControlHistory)
        n, m = self.Bu.shape
        if history.m != m:
            raise ModelError(f"the control history has {history.m} inputs; the model has m = {m}")
        t_ = check_finite("t", t)
        h, Dt = self.delay, self.horizon
        starts, stops, vals = history.segments(t_ - h, t_ + Dt - h)
        # times from the prediction instant, clipped to [0, Dt] against rounding
        a = np.clip(starts + (h - t_), 0.0, Dt)
        b = np.clip(stops + (h - t_), a, Dt)
        keep = np.flatnonzero((b > a) & vals.any(axis=1))
        if keep.size == 0:
            return np.zeros(n)
        # Gamma_u(a, b) u = e^{A (Dt - b)} (int_0^{b-a} e^{A s} ds Bu) u
        E = np.array(self._exp(Dt - b[keep]))
        G = np.array(self._integral(b[keep] - a[keep]))
        return np.einsum("kij,kj->i", E, np.einsum("kjl,kl->kj", G, vals[keep]))


# --- the DOBP of Thm 5.2.1 ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class DOBP:
    """Disturbance-observer-based predictor of Thm 5.2.1 (eqs. 5.4, 5.5, 5.11, 5.14b, 5.16).

    Attributes
    ----------
    model : DisturbedModel
        The disturbed model (5.1); ``model.delay`` is the input delay h.
    horizon : float
        The prediction horizon Dt >= 0.
    r : int
        Number of disturbance derivatives used beyond w (w, ..., w^{(r)}).
    Phi : ndarray (n, n)
        e^{A Dt}.
    Gamma_w : tuple of ndarray (n, q)
        Gamma_{w,i}(Dt) = sum_j Dt^{i+1+j}/(i+1+j)! A^j Bw, i = 0..r (Lemma 5.2.1), exactly.
    Psi : ndarray (n, n + (r+1) q)
        [Phi, Gamma_{w,0}, ..., Gamma_{w,r}] of (5.14b): the gain on the ESO state.
    mu : float
        max over tau in [0, Dt] of ||(r+1)!/tau^{r+1} Gamma_{w,r}(tau)||_2 (the mu of (5.13)).
    """

    model: DisturbedModel
    horizon: float
    r: int
    Phi: np.ndarray
    Gamma_w: tuple[np.ndarray, ...]
    Psi: np.ndarray
    mu: float
    _ctrl: _ControlIntegral = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    @property
    def delay(self) -> float:
        """The input delay h of the model."""
        return self.model.delay

    @property
    def Gamma_w_stacked(self) -> np.ndarray:
        """[Gamma_{w,0}, ..., Gamma_{w,r}], the (n, (r+1) q) gain on w_hat_r in (5.11)."""
        return self.Psi[:, self.model.n :]

    def Gamma_u(self, a: float, b: float) -> np.ndarray:
        """Gamma_u of (5.4): the integral of e^{A (Dt - s)} Bu over s in [a, b] (n x m).

        ``a`` and ``b`` are measured from the prediction instant (0 <= a <= b <= Dt); the
        thesis' Gamma_u(t~_k, t~_{k+1}) is ``Gamma_u(t~_k - t, t~_{k+1} - t)``. Exact (Van Loan).

        Parameters
        ----------
        a, b : float
            The interval, in time from the prediction instant (0 <= a <= b <= Dt).

        Returns
        -------
        ndarray (n, m)
        """
        return np.array(self._ctrl.gamma_u(check_finite("a", a), check_finite("b", b)))

    def control_term(self, history: ControlHistory, t: float) -> np.ndarray:
        """The control integral of (5.2) as the sum (5.3) over the record's pieces on
        ``[t - h, t + Dt - h]`` (Def. 5.1), exactly. Returns an (n,) array.

        Parameters
        ----------
        history : ControlHistory
            The record of the inputs, covering [t - h, t + Dt - h] (Def. 5.1).
        t : float
            The prediction instant.
        """
        return self._ctrl.term(history, t)

    def xi(self, eta_hat: ArrayLike) -> np.ndarray:
        """xi = Psi(Dt) eta_hat, the ESO output (5.14b). Returns an (n,) array.

        Parameters
        ----------
        eta_hat : array_like (n + (r+1) q,)
            The ESO estimate [x_hat; w_hat_r] at the prediction instant.
        """
        e = as_vector("eta_hat", eta_hat, size=self.Psi.shape[1])
        return self.Psi @ e

    def predict(
        self, x_hat: ArrayLike, w_hat_r: ArrayLike, history: ControlHistory, t: float
    ) -> np.ndarray:
        """x_hat(t + Dt) by (5.11) from estimates of x(t) and w_r(t) and the control record.

        ``w_hat_r`` stacks [w, w', ..., w^{(r)}] ((r+1) q entries) or is an (r+1, q) array whose
        row i is the i-th derivative. ``history`` must cover [t - h, t + Dt - h].

        Parameters
        ----------
        x_hat : array_like (n,)
            The estimate of x(t).
        w_hat_r : array_like ((r+1) q,) or (r+1, q)
            The estimates of w(t) and its first r derivatives.
        history : ControlHistory
            The record of the inputs, covering [t - h, t + Dt - h] (Def. 5.1).
        t : float
            The prediction instant.

        Returns
        -------
        ndarray (n,)
        """
        x, w = as_estimates(x_hat, w_hat_r, n=self.model.n, q=self.model.q, r=self.r)
        return self.Phi @ x + self.Gamma_w_stacked @ w + self.control_term(history, t)

    def predict_eso(self, eta_hat: ArrayLike, history: ControlHistory, t: float) -> np.ndarray:
        """x_hat(t + Dt) = Psi(Dt) eta_hat(t) + Gamma_u u_{0-N}, the ESO-based predictor (5.16).

        Parameters
        ----------
        eta_hat : array_like (n + (r+1) q,)
            The ESO estimate [x_hat; w_hat_r] at t.
        history : ControlHistory
            The record of the inputs, covering [t - h, t + Dt - h] (Def. 5.1).
        t : float
            The prediction instant.

        Returns
        -------
        ndarray (n,)
        """
        return self.xi(eta_hat) + self.control_term(history, t)

    def input_gains(self, Ts: float) -> np.ndarray:
        """The (N, n, m) gains Gamma_u(j Ts, (j+1) Ts), j = 0..N-1, N = Dt / Ts, of (5.16) for a
        sampled controller (see :meth:`function`).

        Parameters
        ----------
        Ts : float
            The sample time; Dt and h must be whole numbers of samples (ModelError otherwise).
        """
        N, _ = self._samples(Ts)
        T = float(Ts)
        with np.errstate(over="ignore", invalid="ignore"):
            G = np.stack([self.Gamma_u(j * T, min((j + 1) * T, self.horizon))
                          for j in range(N)]) if N else np.zeros((0, self.model.n, self.model.m))
        check_all_finite("the sampled DOBP (5.16)", **{"input gains Gamma_u": G})
        return G

    def _samples(self, Ts: float) -> tuple[int, int]:
        T = check_positive("Ts", Ts)
        Dt, h = self.horizon, self.delay

        def whole(name: str, v: float) -> int:
            k = samples_of(v, T)
            if k is None:
                raise ModelError(
                    f"inconsistent delay: {name} = {v:g} is not a whole number of samples "
                    f"Ts = {T:g} ({v / T:.6g} samples); the sampled predictor needs both Dt and "
                    "h on the sample grid"
                )
            return k

        return whole("the horizon Dt", Dt), whole("the input delay h", h)

    def function(self, Ts: float) -> ca.Function:
        """The ESO-based predictor (5.14b)/(5.16) of a sampled controller as an SX casadi.Function

        ``dobp_predict: (eta_hat[l], u_buf[N, m]) -> x_pred[n]``,

        where ``eta_hat`` is the ESO estimate [x_hat; w_hat_r] at the sample t_k, and row j of
        ``u_buf`` (time-major, oldest first) is the input that acts on the plant over
        [t_k + j Ts, t_k + (j+1) Ts], i.e. the sample u_{k-d+j} issued at t_{k-d+j} with
        d = h / Ts (the first min(d, N) rows are past inputs, the rest are planned ones when
        Dt > h). N = Dt / Ts. Both Dt and h must be whole numbers of samples (ValueError
        otherwise). SX-based, so that it can be generated as C.

        Parameters
        ----------
        Ts : float
            The sample time of the controller.
        """
        N, _ = self._samples(Ts)
        m = self.model.m
        l = self.Psi.shape[1]
        eta = ca.SX.sym("eta_hat", l)
        ubuf = ca.SX.sym("u_buf", N, m)
        x = ca.mtimes(ca.DM(self.Psi), eta)
        G = self.input_gains(Ts)
        for j in range(N):
            x = x + ca.mtimes(ca.DM(G[j]), ubuf[j, :].T)
        return ca.Function("dobp_predict", [eta, ubuf], [x], ["eta_hat", "u_buf"], ["x_pred"])

    def truncation_bound(self, eps: float) -> float:
        """Bound (5.13) on ||R_r(t)|| when ||w^{(r+1)}|| <= eps: Dt^{r+2}/(r+2)! mu eps.

        R_r = int_0^Dt Gamma_{w,r}(tau) w^{(r+1)}(t + Dt - tau) d tau and Gamma_{w,r}(tau) =
        tau^{r+1}/(r+1)! Gamma~(tau) with Gamma~(0) = Bw; mu = max ||Gamma~(tau)|| (the
        normalised matrix that the thesis writes as Gamma_{w,r}(t + Dt - s) B1 in (5.13)).

        Parameters
        ----------
        eps : float
            The bound >= 0 on ||w^{(r+1)}(t)|| (Asm. 5.1).

        Returns
        -------
        float
            The bound on ||R_r(t)||, in units of x.
        """
        e = check_positive("eps", eps, allow_zero=True)
        r, Dt = self.r, self.horizon
        return Dt ** (r + 2) / math.factorial(r + 2) * self.mu * e


def _normalised_gamma_norm(A: np.ndarray, Bw: np.ndarray, r: int, tau: float) -> float:
    # Gamma_{w,r}(tau) (r+1)!/tau^{r+1} = (r+1)! int_0^1 e^{A tau (1-v)} Bw v^r/r! dv: the same
    # chain exponential with A tau and unit horizon (well scaled for small tau).
    n, q = Bw.shape
    G = chain_exponential(A * tau, Bw, r, 1.0)[:, n + r * q :]
    return float(np.linalg.norm(G, 2)) * math.factorial(r + 1)


def _mu(A: np.ndarray, Bw: np.ndarray, r: int, Dt: float) -> float:
    if Dt == 0:
        return float(np.linalg.norm(Bw, 2))
    taus = np.linspace(0.0, Dt, 65)
    vals = np.array([_normalised_gamma_norm(A, Bw, r, t) for t in taus])
    k = int(np.argmax(vals))
    best = float(vals[k])
    lo, hi = taus[max(k - 1, 0)], taus[min(k + 1, taus.size - 1)]
    if hi > lo:
        res = scipy.optimize.minimize_scalar(
            lambda t: -_normalised_gamma_norm(A, Bw, r, float(t)), bounds=(lo, hi),
            method="bounded", options={"xatol": 1e-10 * max(Dt, 1.0)},
        )
        best = max(best, float(-res.fun))
    return best


def dobp(model: DisturbedModel, horizon: float, *, r: int) -> DOBP:
    """Build the DOBP of Thm 5.2.1 (eq. 5.11) for the prediction horizon Dt = ``horizon``.

    Parameters
    ----------
    model : DisturbedModel
        The disturbed model (5.1) (its ``delay`` is the input delay h).
    horizon : float
        Dt >= 0.
    r : int
        Disturbance derivatives used: w, w', ..., w^{(r)} (r >= 0).

    Returns
    -------
    DOBP
        With Phi, Gamma_w, Psi computed exactly as blocks of expm(A_bar Dt) (Van Loan).

    Raises
    ------
    ValueError
        Negative or non-finite horizon, r not a non-negative integer.

    Examples
    --------
    >>> import dobsym
    >>> G = dobsym.examples.delayed_oscillator(delay=0.5).model
    >>> P = dobsym.dobp(G, 0.5, r=3)
    >>> P.Psi.shape
    (2, 6)

    See Also
    --------
    dobp_observer_gain : An ESO gain for the predictor (Sec. 5.3).
    predictor_controller : The sampled ESO + DOBP controller with an FSA law (5.19).
    lechappe_predictor : A baseline predictor of Table 5.1.
    sanz_predictor : The other baseline of Table 5.1.
    """
    model = _check_model(model)
    Dt = _check_horizon(horizon)
    r_ = check_int("r", r)
    n, q = model.n, model.q
    E = chain_exponential(model.A, model.Bw, r_, Dt)
    Psi = _frozen(E)
    Phi = _frozen(E[:, :n])
    Gw = tuple(_frozen(E[:, n + i * q : n + (i + 1) * q]) for i in range(r_ + 1))
    ctrl = _ControlIntegral.build(model, Dt)
    with np.errstate(over="ignore", invalid="ignore"):
        mu = _mu(model.A, model.Bw, r_, Dt)
    check_all_finite("dobp", Psi=Psi, mu=mu)
    return DOBP(model=model, horizon=Dt, r=r_, Phi=Phi, Gamma_w=Gw, Psi=Psi, mu=mu, _ctrl=ctrl)


def dobp_observer_gain(predictor: DOBP, region: LMIRegion, *,
                       delta: float | None = None) -> ObserverLMI:
    """ESO gain L for the predictor (Sec. 5.3): Lemma 3.4.1 with (3.20b) replaced by
    P - alpha Psi(Dt)^T Psi(Dt) >= 0, i.e. :func:`dobsym.lmi_observer_gain` with K = Psi(Dt).

    Parameters
    ----------
    predictor : DOBP
        The predictor; the ESO is that of its model and order r.
    region : LMIRegion
        Where the observer eigenvalues must lie (:class:`~dobsym.Disk`, ...).
    delta : float, optional
        The decay rate of (3.20a); None: searched, as for :func:`dobsym.lmi_observer_gain`.

    Returns
    -------
    ObserverLMI
        What :func:`dobsym.lmi_observer_gain` returns: an :class:`~dobsym.ObserverGain`
        (its ``L``, ``eigenvalues``, ``method="lmi"``) with alpha, delta and the margins.

    See Also
    --------
    lmi_observer_gain : Lemma 3.4.1 for any output K of the error system.
    dobp : The predictor whose Psi(Dt) is the bounded output.
    predictor_controller : Combines the gain with the predictor into a controller.
    """
    from .lmi import (
        lmi_observer_gain,  # design-time dependency on cvxpy, imported lazily
    )
    from .observer import ESO

    check_instance("predictor", predictor, DOBP)
    eso = ESO(predictor.model, predictor.r)
    return lmi_observer_gain(eso, predictor.Psi, region, delta=delta)


# --- baselines (Table 5.1) ---------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LechappePredictor:
    """The predictor of Léchappé et al. 2015 (Table 5.1):

    x_hat(t + Dt) = x_p(t) + x(t) - x_p(t - Dt),
    x_p(t) = e^{A Dt} x(t) + int_t^{t+Dt} e^{A(t+Dt-s)} Bu u(s - h) ds.

    It needs the measured state now and Dt ago, and the inputs on [t - Dt - h, t + Dt - h].
    Null prediction error for constant disturbances.
    """

    model: DisturbedModel
    horizon: float
    Phi: np.ndarray
    _ctrl: _ControlIntegral = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    def x_p(self, x: ArrayLike, history: ControlHistory, t: float) -> np.ndarray:
        """The disturbance-free prediction x_p(t) of Table 5.1.

        Parameters
        ----------
        x : array_like (n,)
            The measured state x(t).
        history : ControlHistory
            The record of the inputs, covering [t - h, t + Dt - h] (Def. 5.1).
        t : float
            The prediction instant.
        """
        xv = as_vector("x", x, size=self.model.n)
        return self.Phi @ xv + self._ctrl.term(history, t)

    def predict(
        self, x: ArrayLike, x_past: ArrayLike, history: ControlHistory, t: float
    ) -> np.ndarray:
        """x_hat(t + Dt) from x(t), x_past = x(t - Dt) and the control record.

        Parameters
        ----------
        x : array_like (n,)
            The measured state x(t).
        x_past : array_like (n,)
            The measured state x(t - Dt).
        history : ControlHistory
            The record of the inputs, covering [t - Dt - h, t + Dt - h].
        t : float
            The prediction instant.
        """
        xv = as_vector("x", x, size=self.model.n)
        t_ = check_finite("t", t)
        return self.x_p(xv, history, t_) + xv - self.x_p(x_past, history, t_ - self.horizon)


def lechappe_predictor(model: DisturbedModel, horizon: float) -> LechappePredictor:
    """The baseline predictor of Léchappé et al. 2015 (Table 5.1) for horizon Dt.

    Parameters
    ----------
    model : DisturbedModel
        The disturbed model (5.1) (its ``delay`` is the input delay h).
    horizon : float
        Dt >= 0.

    Returns
    -------
    LechappePredictor

    See Also
    --------
    dobp : The DOBP of Thm 5.2.1 it is compared with (Sec. 5.4).
    sanz_predictor : The other baseline of Table 5.1.
    """
    model = _check_model(model)
    Dt = _check_horizon(horizon)
    ctrl = _ControlIntegral.build(model, Dt)
    return LechappePredictor(model, Dt, ctrl.Phi, ctrl)


@dataclass(frozen=True, eq=False)
class SanzPredictor:
    """The predictor of Sanz et al. 2016 (Table 5.1):

    x_hat(t + Dt) = x_p(t) + int_{t-Dt}^{t} e^{A(t-s)} Bw w_bar(s) ds,

    with w_bar(s) ~ w(s + Dt) by Taylor from the ESO estimates,
    w_bar = sum_i Dt^i/i! w_hat^{(i)} (Sec. 5.4), and the integral by the trapezoidal rule on
    ``intervals`` equal intervals (100 in Sec. 5.4).

    Attributes
    ----------
    nodes : ndarray (intervals + 1,)
        Offsets s - t of the trapezoid nodes, from -Dt to 0 (oldest first).
    weights : ndarray (intervals + 1, n, q)
        The trapezoid weights times e^{A (t - s_j)} Bw, so that the integral is
        ``sum_j weights[j] @ w_bar(t + nodes[j])``.
    """

    model: DisturbedModel
    horizon: float
    r: int
    intervals: int
    Phi: np.ndarray
    nodes: np.ndarray
    weights: np.ndarray
    _ctrl: _ControlIntegral = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    def w_bar(self, w_hat_r: ArrayLike) -> np.ndarray:
        """Taylor prediction w(t + Dt) ~ sum_i Dt^i/i! w_hat^{(i)}(t).

        ``w_hat_r`` is one stacked estimate ((r+1) q,) or a time-major array of them
        (k, (r+1) q); returns (q,) or (k, q).

        Parameters
        ----------
        w_hat_r : array_like ((r+1) q,) or (k, (r+1) q)
            The stacked ESO estimates [w; w'; ...; w^{(r)}] at t, or one row per instant.
        """
        q, r, Dt = self.model.q, self.r, self.horizon
        W = as_array("w_hat_r", w_hat_r)
        single = W.ndim == 1
        W2 = np.atleast_2d(W)
        if W2.shape[1] != (r + 1) * q:
            raise ModelError(
                f"w_hat_r must have (r+1) q = {(r + 1) * q} entries per row; got shape {W.shape}"
            )
        c = np.array([Dt**i / math.factorial(i) for i in range(r + 1)])
        out = np.einsum("i,kiq->kq", c, W2.reshape(-1, r + 1, q))
        return out[0] if single else out

    def integral(self, w_bar_window: ArrayLike) -> np.ndarray:
        """Trapezoidal int_{t-Dt}^{t} e^{A(t-s)} Bw w_bar(s) ds from the samples of w_bar at
        ``t + nodes`` (array (intervals + 1, q), oldest first).

        Parameters
        ----------
        w_bar_window : array_like (intervals + 1, q)
            w_bar at the instants ``t + nodes``, oldest first (a 1-D array for q = 1).

        Returns
        -------
        ndarray (n,)
        """
        q = self.model.q
        W = as_array("w_bar_window", w_bar_window)
        if W.ndim == 1 and q == 1:
            W = W.reshape(-1, 1)
        W = as_matrix("w_bar_window", W, rows=self.intervals + 1, cols=q,
                      rows_label=f"intervals + 1 = {self.intervals + 1}", cols_label=f"q = {q}")
        return np.einsum("jnq,jq->n", self.weights, W)

    def x_p(self, x: ArrayLike, history: ControlHistory, t: float) -> np.ndarray:
        """The disturbance-free prediction x_p(t) of Table 5.1.

        Parameters
        ----------
        x : array_like (n,)
            The measured state x(t).
        history : ControlHistory
            The record of the inputs, covering [t - h, t + Dt - h] (Def. 5.1).
        t : float
            The prediction instant.
        """
        xv = as_vector("x", x, size=self.model.n)
        return self.Phi @ xv + self._ctrl.term(history, t)

    def predict(
        self, x: ArrayLike, w_bar_window: ArrayLike, history: ControlHistory, t: float
    ) -> np.ndarray:
        """x_hat(t + Dt) from x(t), the w_bar samples on [t - Dt, t] and the control record.

        Parameters
        ----------
        x : array_like (n,)
            The measured state x(t).
        w_bar_window : array_like (intervals + 1, q)
            w_bar at the instants ``t + nodes`` (see :meth:`integral`).
        history : ControlHistory
            The record of the inputs, covering [t - h, t + Dt - h] (Def. 5.1).
        t : float
            The prediction instant.
        """
        return self.x_p(x, history, t) + self.integral(w_bar_window)


def sanz_predictor(
    model: DisturbedModel, horizon: float, *, r: int, intervals: int = 100
) -> SanzPredictor:
    """The baseline predictor of Sanz et al. 2016 (Table 5.1) for horizon Dt, with the
    Taylor future-disturbance estimate of order r and the trapezoidal rule on ``intervals``.

    Parameters
    ----------
    model : DisturbedModel
        The disturbed model (5.1) (its ``delay`` is the input delay h).
    horizon : float
        Dt >= 0.
    r : int
        Order of the Taylor estimate w_bar (derivatives w, ..., w^{(r)} of the ESO).
    intervals : int
        Number of trapezoid intervals on [t - Dt, t] (>= 1; default 100, as in Sec. 5.4).

    Returns
    -------
    SanzPredictor

    See Also
    --------
    dobp : The DOBP of Thm 5.2.1 it is compared with (Sec. 5.4).
    lechappe_predictor : The other baseline of Table 5.1.
    """
    model = _check_model(model)
    Dt = _check_horizon(horizon)
    r_ = check_int("r", r)
    N = check_int("intervals", intervals)
    if N < 1:
        raise ModelError(f"intervals must be >= 1; got {intervals!r}")
    ctrl = _ControlIntegral.build(model, Dt)
    nodes = np.linspace(-Dt, 0.0, N + 1)
    hs = Dt / N
    c = np.full(N + 1, hs)
    c[0] = c[-1] = hs / 2
    with np.errstate(over="ignore", invalid="ignore"):
        W = c[:, None, None] * (expm(model.A[None] * (-nodes)[:, None, None],
                                     what="the trapezoid weights e^{A (t - s)} Bw") @ model.Bw)
    check_all_finite("sanz_predictor", weights=W)
    return SanzPredictor(model, Dt, r_, N, ctrl.Phi, _frozen(nodes), _frozen(W), ctrl)
