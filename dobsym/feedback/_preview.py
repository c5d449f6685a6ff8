"""The preview-optimal control (3.9): the (unrealizable) optimal law that the DOBC approximates.

This module is the (3.9) part of the DOBC concept of ``dobc.py`` (kept apart so that the
synthesis module stays small). For a disturbance ``w`` known over the future, the optimal
control of (2.8) for the cost (2.9) is

    u_gamma(t) = Kx x(t) + Kv v(t),   v(t) = int_t^inf e^{Acl^T (s - t)} S Bw w(s) ds   (3.9)

with ``v`` the costate offset of (3.4b)/(3.7): ``-v' = Acl^T v + S Bw w``. The integral is
taken over a finite horizon ``H`` where ``||e^{Acl^T H}||`` is negligible; the neglected tail
is bounded by ``||Kv e^{Acl^T H}||_2 * mu * w_sup`` (``mu`` of (3.16), ``w_sup`` the largest
||w|| seen inside the horizon, assumed to bound it beyond).

A disturbance is given either as a callable ``t -> R^q`` or as samples ``(t_samples, w_samples)``
with ``w_samples`` time-major, shape ``(len(t_samples), q)``; samples are read as the linear
interpolant, which is integrated exactly with block-matrix exponentials (Van Loan).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import scipy.integrate
import scipy.linalg
from numpy.typing import ArrayLike

from .._linalg import hold_integrals
from .._validation import as_vector, check_instance
from ..errors import DesignError, ModelError
from ._dobc import DOBC

__all__ = [
    "PreviewControl",
    "PreviewLaw",
    "PreviewTrajectory",
    "default_horizon",
    "preview_control",
    "preview_control_trajectory",
    "preview_law",
]

#: A disturbance: a callable ``t -> R^q`` or a pair ``(t_samples, w_samples)``.
Disturbance = Callable[[float], Any] | tuple[Any, Any]

_HORIZON_TOL = 1e-13
_GL_ORDER = 8
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GL_ORDER)


# --------------------------------------------------------------------------------------------
# disturbance signals
# --------------------------------------------------------------------------------------------
class Signal:
    """A validated disturbance signal ``t -> R^q`` (callable or linearly interpolated samples).

    Every evaluation checks the dimension and finiteness and raises :class:`dobsym.ModelError`
    naming the time of the offending value.
    """

    fun: Callable[[float], Any] | None
    samples: tuple[np.ndarray, np.ndarray] | None
    t_lo: float
    t_hi: float

    def __init__(self, w: Disturbance, q: int, *, name: str = "w") -> None:
        self.q = q
        self.name = name
        if isinstance(w, Signal):
            if w.q != q:
                raise ModelError(f"{name} must have q = {q} channels; got a signal with {w.q}")
            self.fun, self.samples, self.t_lo, self.t_hi = w.fun, w.samples, w.t_lo, w.t_hi
            return
        if isinstance(w, tuple):
            if len(w) != 2:
                raise ModelError(
                    f"{name} given as samples must be a pair (t_samples, w_samples); "
                    f"got a tuple of length {len(w)}"
                )
            ts = np.asarray(w[0], dtype=float).reshape(-1)
            ws = np.asarray(w[1], dtype=float)
            if ws.ndim == 1 and q == 1:
                ws = ws.reshape(-1, 1)
            if ts.size < 2:
                raise ModelError(f"{name} samples need at least 2 time points; got {ts.size}")
            if ws.ndim != 2 or ws.shape != (ts.size, q):
                raise ModelError(
                    f"{name} samples must have shape (len(t_samples), q) = ({ts.size}, {q}) "
                    f"(time-major); got shape {ws.shape}"
                )
            if not (np.all(np.isfinite(ts)) and np.all(np.diff(ts) > 0)):
                raise ModelError(f"{name} sample times must be finite and strictly increasing")
            if not np.all(np.isfinite(ws)):
                raise ModelError(f"{name} samples must be finite; got NaN or Inf entries")
            self.fun = None
            self.samples = (ts, ws)
            self.t_lo, self.t_hi = float(ts[0]), float(ts[-1])
            return
        if callable(w):
            self.fun = w
            self.samples = None
            self.t_lo, self.t_hi = -np.inf, np.inf
            return
        raise ModelError(
            f"{name} must be a callable t -> R^{q} or a pair (t_samples, w_samples); "
            f"got {type(w).__name__}"
        )

    def __call__(self, t: float) -> np.ndarray:
        if self.samples is not None:
            ts, ws = self.samples
            if t < self.t_lo - 1e-12 * max(1.0, abs(self.t_lo)) or t > self.t_hi + 1e-12 * max(
                1.0, abs(self.t_hi)
            ):
                raise ModelError(
                    f"{self.name} is sampled on [{self.t_lo:g}, {self.t_hi:g}]; "
                    f"it was needed at t = {t:g}"
                )
            return np.array([np.interp(t, ts, ws[:, j]) for j in range(self.q)])
        try:
            fun = cast("Callable[[float], Any]", self.fun)  # samples is None: fun is set
            val = np.asarray(fun(float(t)), dtype=float)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{self.name}(t) must return {self.q} real numbers ({exc})") from exc
        if val.size != self.q or val.ndim > 2 or (val.ndim == 2 and 1 not in val.shape):
            raise ModelError(
                f"{self.name}(t) must return q = {self.q} values; got shape {val.shape} "
                f"at t = {t:g}"
            )
        val = val.reshape(-1)
        if not np.all(np.isfinite(val)):
            raise ModelError(f"{self.name}(t) must be finite; got {val} at t = {t:g}")
        return val

    def many(self, ts: np.ndarray) -> np.ndarray:
        """Values at the times ``ts``, time-major (len(ts), q)."""
        return np.array([self(float(t)) for t in np.ravel(ts)]).reshape(-1, self.q)

    def check_covers(self, a: float, b: float) -> None:
        """Raise ModelError unless the samples (if any) cover [a, b]."""
        tol = 1e-12 * max(1.0, abs(a), abs(b))
        if a < self.t_lo - tol or b > self.t_hi + tol:
            raise ModelError(
                f"{self.name} is sampled on [{self.t_lo:g}, {self.t_hi:g}]; "
                f"[{a:g}, {b:g}] is needed"
            )


# --------------------------------------------------------------------------------------------
# the kernel e^{Acl^T s} S Bw
# --------------------------------------------------------------------------------------------
class _Kernel:
    """Evaluates K(s) = e^{F s} M with F = Acl^T, M = S Bw, at many s (eigen path when safe)."""

    def __init__(self, design: DOBC) -> None:
        self.F = np.asarray(design.Acl.T, dtype=float)
        self.M = np.asarray(design.S @ design.model.Bw, dtype=float)
        lam, V = np.linalg.eig(self.F)
        self.lam = lam
        self.decay = float(np.min(-lam.real))
        self.lam_max = float(np.max(np.abs(lam)))
        self._eig = None
        self._luV = None
        if np.linalg.cond(V) < 1e7:
            Y = np.linalg.solve(V, self.M.astype(complex))
            probe = 1.0 / self.decay
            ref = scipy.linalg.expm(self.F * probe) @ self.M
            got = ((V * np.exp(lam * probe)) @ Y).real
            scale = max(np.linalg.norm(self.M), np.finfo(float).tiny)
            if np.linalg.norm(got - ref) <= 1e-11 * scale:
                self._eig = (V, Y)
                self._luV = scipy.linalg.lu_factor(V)

    def at(self, s: np.ndarray) -> np.ndarray:
        """K(s) for a 1-D array s: shape (len(s), n, q)."""
        s = np.ravel(np.asarray(s, dtype=float))
        if self._eig is not None:
            V, Y = self._eig
            ex = np.exp(np.outer(s, self.lam))  # (k, n)
            return np.einsum("ij,kj,jl->kil", V, ex, Y).real
        return np.stack([scipy.linalg.expm(self.F * si) @ self.M for si in s])

    def expF(self, h: float) -> np.ndarray:
        return scipy.linalg.expm(self.F * h)

    def expF_apply(self, h: float, x: np.ndarray) -> np.ndarray:
        """e^{F h} x (eigen path when safe: scipy's expm is slow for tiny h on small F)."""
        if self._luV is None:
            return self.expF(h) @ x
        V = self._eig[0]  # type: ignore[index]
        return (V @ (np.exp(self.lam * h) * scipy.linalg.lu_solve(self._luV,
                                                                   x.astype(complex)))).real


def default_horizon(design: DOBC, *, tol: float = _HORIZON_TOL) -> float:
    """Horizon H of (3.9) beyond which ``||e^{Acl^T H}||_2 <= tol`` (Sec. 3.2, footnote)."""
    _check_design(design)
    F = design.Acl.T
    decay = float(np.min(-np.real(np.linalg.eigvals(F))))
    H = 10.0 / decay
    for _ in range(200):
        if np.linalg.norm(scipy.linalg.expm(F * H), 2) <= tol:
            return H
        H *= 1.25
    return H  # pragma: no cover - only for absurdly non-normal Acl


def _linear_piece(F: np.ndarray, M: np.ndarray, h: float) -> tuple[np.ndarray, ...]:
    """Van Loan: e^{F h}, P1 = int_0^h e^{F s} M ds, P2 = int_0^h e^{F s} M s ds.

    With G1 = int_0^h e^{F (h - s)} (s / h) ds M of :func:`dobsym._linalg.hold_integrals`,
    int_0^h e^{F s} M (h - s) ds = h G1, so P2 = h (P1 - G1).
    """
    eF, P1, G1 = hold_integrals(F, M, h, what="the preview integrals (3.9)")
    return eF, P1, h * (P1 - G1)


# --------------------------------------------------------------------------------------------
# (3.9) at one instant
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PreviewControl:
    """The preview-optimal control (3.9) at one instant.

    Attributes
    ----------
    u : ndarray (m,)
        u_gamma(t) = Kx x + Kv v.
    feedback, feedforward : ndarray (m,)
        Kx x and Kv v.
    v : ndarray (n,)
        The integral of (3.9), int_t^{t+H} e^{Acl^T (s - t)} S Bw w(s) ds (eq. 3.8).
    t, horizon : float
        The instant and the horizon actually integrated (shorter than requested when sampled
        w ends earlier).
    tail_bound : float
        Bound on ||Kv int_{t+H}^inf ...||, assuming ||w|| beyond the horizon does not exceed
        its largest value inside it.
    quadrature_error : float
        Error estimate of the adaptive quadrature on Kv v (0 for sampled w: the linear
        interpolant is integrated exactly).
    """

    u: np.ndarray
    feedback: np.ndarray
    feedforward: np.ndarray
    v: np.ndarray
    t: float
    horizon: float
    tail_bound: float
    quadrature_error: float


def _v_callable(kernel: _Kernel, sig: Signal, t: float, H: float) -> tuple[np.ndarray, float,
                                                                          float]:
    w_sup = [0.0]

    def integrand(s: float) -> np.ndarray:
        wv = sig(t + s)
        w_sup[0] = max(w_sup[0], float(np.linalg.norm(wv)))
        return kernel.at(np.array([s]))[0] @ wv

    h_min = min(1e-3 / kernel.lam_max, H / 1e4)
    pts = np.geomspace(h_min, H, 30)[:-1]
    # absolute floor: 1e-14 of the integral's size for the largest ||w|| seen on a probe grid
    # (a unit w when w vanishes there), so that w = 0 does not chase a relative tolerance
    probe = sig.many(t + np.linspace(0.0, H, 17))
    w_scale = float(np.max(np.linalg.norm(probe, axis=1))) or 1.0
    k_scale = float(np.max(np.abs(kernel.M))) / max(kernel.decay, 1e-300)
    val, err = scipy.integrate.quad_vec(
        integrand, 0.0, H, epsabs=1e-14 * k_scale * w_scale, epsrel=1e-12, norm="max",
        points=pts, limit=20000,
    )
    return np.asarray(val, dtype=float), float(err), w_sup[0]


def _v_samples(kernel: _Kernel, sig: Signal, t: float, H: float) -> tuple[np.ndarray, float]:
    ts, ws = cast("tuple[np.ndarray, np.ndarray]", sig.samples)  # only for sampled signals
    inner = ts[(ts > t) & (ts < t + H)]
    bps = np.concatenate([[t], inner, [t + H]])
    wb = sig.many(bps)
    cache: dict[float, tuple[np.ndarray, ...]] = {}
    acc = np.zeros(kernel.F.shape[0])
    for i in range(len(bps) - 2, -1, -1):
        h = float(bps[i + 1] - bps[i])
        key = round(h, 14)
        if key not in cache:
            cache[key] = _linear_piece(kernel.F, kernel.M, h)
        eF, P1, P2 = cache[key]
        slope = (wb[i + 1] - wb[i]) / h
        acc = eF @ acc + P1 @ wb[i] + P2 @ slope
    return acc, float(np.max(np.linalg.norm(wb, axis=1)))


def _check_design(design: object) -> DOBC:
    d: DOBC = check_instance("design", design, DOBC, what="DOBC (from dobsym.dobc)")
    if d.Ts is not None:
        raise DesignError(f"design is a sampled-data DOBC (Ts = {d.Ts:g}); the preview law "
                          "(3.9) is the continuous-time optimum: design with Ts=None")
    return d


def _check_horizon(design: DOBC, horizon: float | None) -> float:
    if horizon is None:
        return default_horizon(design)
    try:
        H = float(horizon)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"horizon must be a positive real number; got {horizon!r}") from exc
    if not np.isfinite(H) or H <= 0:
        raise ModelError(f"horizon must be finite and > 0; got {horizon!r}")
    return H


def _tail(design: DOBC, kernel: _Kernel, H: float, mu: float, w_sup: float) -> float:
    return float(np.linalg.norm(design.Kv @ kernel.expF(H), 2) * mu * w_sup)


def preview_control(
    design: DOBC,
    x: ArrayLike,
    w: Disturbance,
    t: float = 0.0,
    *,
    horizon: float | None = None,
) -> PreviewControl:
    """Preview-optimal control u_gamma(t) of (3.9) for a known disturbance.

    ``u = Kx x + Kv int_t^{t+H} e^{Acl^T (s - t)} S Bw w(s) ds`` by adaptive quadrature
    (``scipy.integrate.quad_vec``, relative tolerance 1e-12) for a callable ``w``, or exactly
    (block exponentials) for the linear interpolant of samples.

    Parameters
    ----------
    design : DOBC
        Supplies S = S_T (3.2), Kx, Kv and Acl.
    x : (n,) array_like
        State at time t.
    w : callable or (t_samples, w_samples)
        The disturbance, known over [t, t + H].
    t : float
        The instant.
    horizon : float, optional
        H; by default the time where ``||e^{Acl^T H}||_2 <= 1e-13`` (:func:`default_horizon`).
        With ``horizon = T - t`` this is the exact solution of the finite-horizon problem (3.1)
        with terminal weight S_T (eqs. 3.5-3.8).

    Returns
    -------
    PreviewControl

    Examples
    --------
    >>> import numpy as np, dobsym
    >>> G = dobsym.DisturbedModel(A=1.0, Bu=1.0, Bw=1.0)
    >>> d = dobsym.dobc(G, gamma=1.0)
    >>> p = dobsym.preview_control(d, [0.0], lambda t: [1.0])
    >>> bool(np.isclose(p.u[0], -(1 + np.sqrt(2)) / np.sqrt(2)))  # Kv S Bw / (-Acl) w
    True

    See Also
    --------
    preview_control_trajectory : The law (3.9) applied in closed loop over a window.
    preview_law : The law (3.9) as a callable ``(t, x) -> u``.
    dobc : The DOBC of Thm 3.3.1, which approximates (3.9) from estimates of w.
    solve_preview_ocp : The preview OCP (3.1) by direct transcription.
    """
    design = _check_design(design)
    n = design.model.n
    xv = as_vector("x", x, size=n, error=ModelError)
    try:
        t_ = float(t)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"t must be a real number; got {t!r}") from exc
    if not np.isfinite(t_):
        raise ModelError(f"t must be finite; got {t!r}")
    H = _check_horizon(design, horizon)
    sig = Signal(w, design.model.q)
    kernel = _Kernel(design)
    if sig.samples is not None:
        if t_ < sig.t_lo or t_ >= sig.t_hi:
            raise ModelError(
                f"w is sampled on [{sig.t_lo:g}, {sig.t_hi:g}]; (3.9) was asked at t = {t_:g}"
            )
        H = min(H, sig.t_hi - t_)
        v, w_sup = _v_samples(kernel, sig, t_, H)
        qerr = 0.0
    else:
        v, err, w_sup = _v_callable(kernel, sig, t_, H)
        qerr = float(np.max(np.abs(design.Kv)) * err * n)
    mu = design.mu() * (1.0 + 1e-6)  # margin for the quadrature of mu at the norm's kinks
    fb = design.Kx @ xv
    ff = design.Kv @ v
    for a in (fb, ff, v):
        a.flags.writeable = False
    u = fb + ff
    u.flags.writeable = False
    return PreviewControl(
        u=u,
        feedback=fb,
        feedforward=ff,
        v=v,
        t=t_,
        horizon=H,
        tail_bound=_tail(design, kernel, H, mu, w_sup),
        quadrature_error=qerr,
    )


# --------------------------------------------------------------------------------------------
# (3.9) along a time grid
# --------------------------------------------------------------------------------------------
def _gl_unit() -> tuple[np.ndarray, np.ndarray]:
    return 0.5 * (_GL_X + 1.0), 0.5 * _GL_W


def _v_on_grid(design: DOBC, kernel: _Kernel, sig: Signal, tg: np.ndarray,
               H: float) -> tuple[np.ndarray, float]:
    """v(t_k) on a grid by the backward recursion of (3.7), started by (3.9) at t_K."""
    V = np.empty((tg.size, design.model.n))
    if sig.samples is not None and tg[-1] >= sig.t_hi:
        # samples end at t_K: v(t_K) = 0 and the whole integral beyond is the tail
        w_sup = float(np.max(np.linalg.norm(sig.samples[1], axis=1)))
        V[-1] = 0.0
        tail = _tail(design, kernel, 0.0, design.mu() * (1.0 + 1e-6), w_sup)
    else:
        last = preview_control(design, np.zeros(design.model.n), sig, float(tg[-1]),
                               horizon=H)
        V[-1] = last.v
        tail = last.tail_bound
    s_unit, w_unit = _gl_unit()
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    for k in range(tg.size - 2, -1, -1):
        h = float(tg[k + 1] - tg[k])
        key = round(h, 14)
        if key not in cache:
            cache[key] = (kernel.expF(h), kernel.at(s_unit * h) * (w_unit * h)[:, None, None])
        eF, Kw = cache[key]
        wv = sig.many(tg[k] + s_unit * h)
        V[k] = eF @ V[k + 1] + np.einsum("kij,kj->i", Kw, wv)
    return V, tail


@dataclass(frozen=True, eq=False)
class PreviewTrajectory:
    """Closed loop of (2.8) under the preview-optimal law (3.9), applied at every instant.

    Attributes
    ----------
    t : ndarray (K,)
    x : ndarray (K, n)
        State trajectory (time-major).
    u : ndarray (K, m)
        u_gamma(t_k) = Kx x_k + Kv v_k.
    v : ndarray (K, n)
        The integral of (3.9) at each t_k.
    horizon : float
        Horizon used beyond the last instant.
    tail_bound : float
        Tail bound of (3.9) at the last instant (earlier instants see a longer horizon).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    v: np.ndarray
    horizon: float
    tail_bound: float


def _time_grid(t: ArrayLike, name: str = "t") -> np.ndarray:
    tg = np.asarray(t, dtype=float).reshape(-1)
    if tg.size < 2:
        raise ModelError(f"{name} must have at least 2 instants; got {tg.size}")
    if not (np.all(np.isfinite(tg)) and np.all(np.diff(tg) > 0)):
        raise ModelError(f"{name} must be finite and strictly increasing")
    return tg


def preview_control_trajectory(
    design: DOBC,
    x0: ArrayLike,
    w: Disturbance,
    t: ArrayLike,
    *,
    horizon: float | None = None,
) -> PreviewTrajectory:
    """Apply the preview-optimal law (3.9) in closed loop over the window ``t`` (receding horizon).

    At every instant the law is re-evaluated from the current state, so the closed loop is
    ``x' = Acl x + Bu Kv v(t) + Bw w(t)`` with v of (3.7)/(3.8). v is propagated backwards
    from (3.9) at the last instant, and the pair (x, v) forwards, interval by interval, with
    exact matrix exponentials and 8-point Gauss-Legendre quadrature of the w-terms (the grid
    must resolve w: the step times the highest frequency of w should stay below ~1).

    Parameters
    ----------
    design : DOBC
    x0 : (n,) array_like
        State at t[0].
    w : callable or (t_samples, w_samples)
        Known over [t[0], t[-1] + horizon].
    t : (K,) array_like
        Strictly increasing output instants.
    horizon : float, optional
        Horizon of (3.9) beyond t[-1] (:func:`default_horizon` by default).

    Returns
    -------
    PreviewTrajectory

    See Also
    --------
    preview_control : The law (3.9) at one instant.
    preview_law : The law (3.9) as a callable for any simulator.
    closed_loop_cost : The cost (2.9) of a law in closed loop.
    """
    design = _check_design(design)
    model = design.model
    n = model.n
    xv = as_vector("x0", x0, size=n, error=ModelError)
    tg = _time_grid(t)
    H = _check_horizon(design, horizon)
    sig = Signal(w, model.q)
    sig.check_covers(float(tg[0]), float(tg[-1]))
    kernel = _Kernel(design)
    V, tail = _v_on_grid(design, kernel, sig, tg, H)
    G = np.zeros((2 * n, 2 * n))
    G[:n, :n] = design.Acl
    G[:n, n:] = model.Bu @ design.Kv
    G[n:, n:] = -kernel.F
    Bext = np.vstack([model.Bw, -kernel.M])
    s_unit, w_unit = _gl_unit()
    X = np.empty((tg.size, n))
    X[0] = xv
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    for k in range(tg.size - 1):
        h = float(tg[k + 1] - tg[k])
        key = round(h, 14)
        if key not in cache:
            eG = scipy.linalg.expm(G * h)[:n]
            Ws = np.stack(
                [scipy.linalg.expm(G * (h - s * h))[:n] @ Bext * (wj * h)
                 for s, wj in zip(s_unit, w_unit, strict=True)]
            )
            cache[key] = (eG, Ws)
        eG, Ws = cache[key]
        wv = sig.many(tg[k] + s_unit * h)
        X[k + 1] = eG @ np.concatenate([X[k], V[k]]) + np.einsum("kij,kj->i", Ws, wv)
    U = X @ design.Kx.T + V @ design.Kv.T
    for a in (tg, X, U, V):
        a.flags.writeable = False
    return PreviewTrajectory(t=tg, x=X, u=U, v=V, horizon=H, tail_bound=tail)


# --------------------------------------------------------------------------------------------
# (3.9) as a state-feedback law u(t, x)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PreviewLaw:
    """The preview-optimal law (3.9) as a callable ``law(t, x) -> u`` on a time window.

    ``v(t)`` is stored on a grid and completed exactly between grid points:
    ``v(t) = e^{Acl^T (t_{k+1} - t)} v_{k+1} + int_t^{t_{k+1}} e^{Acl^T (s - t)} S Bw w(s) ds``.
    Use it with :func:`dobsym.closed_loop_cost` or any simulator.
    """

    design: DOBC
    t: np.ndarray
    v: np.ndarray
    horizon: float
    tail_bound: float
    _signal: Signal
    _kernel: _Kernel

    def v_at(self, t: float) -> np.ndarray:
        """The integral of (3.9) at time t (inside the window).

        Parameters
        ----------
        t : float
            The instant, inside the window ``[self.t[0], self.t[-1]]`` (ModelError outside).

        Returns
        -------
        ndarray (n,)
            v(t), so that u = Kx x + Kv v(t).
        """
        tg = self.t
        t = float(t)
        if t < tg[0] - 1e-12 * max(1.0, abs(tg[0])) or t > tg[-1] + 1e-12 * max(1.0,
                                                                                abs(tg[-1])):
            raise ModelError(f"t = {t:g} is outside the law's window [{tg[0]:g}, {tg[-1]:g}]")
        k = int(np.clip(np.searchsorted(tg, t, side="right"), 1, tg.size - 1))
        h = float(tg[k] - t)
        if h <= 0.0:
            return self.v[k].copy()
        s_unit, w_unit = _gl_unit()
        Kw = self._kernel.at(s_unit * h) * (w_unit * h)[:, None, None]
        wv = self._signal.many(t + s_unit * h)
        return self._kernel.expF_apply(h, self.v[k]) + np.einsum("kij,kj->i", Kw, wv)

    def __call__(self, t: float, x: ArrayLike) -> np.ndarray:
        xv = np.asarray(x, dtype=float).reshape(-1)
        return self.design.Kx @ xv + self.design.Kv @ self.v_at(t)


def preview_law(
    design: DOBC,
    w: Disturbance,
    t_span: tuple[float, float],
    *,
    steps: int = 1000,
    horizon: float | None = None,
) -> PreviewLaw:
    """The preview-optimal law (3.9) on the window ``t_span`` as a callable ``(t, x) -> u``.

    Parameters
    ----------
    design : DOBC
    w : callable or (t_samples, w_samples)
        Known over [t_span[0], t_span[1] + horizon].
    t_span : (float, float)
        The window.
    steps : int
        Number of grid intervals storing v (the law is exact between them).
    horizon : float, optional
        Horizon of (3.9) beyond the window.

    Returns
    -------
    PreviewLaw

    See Also
    --------
    preview_control : The law (3.9) at one instant and state.
    preview_control_trajectory : The law (3.9) applied in closed loop over a window.
    closed_loop_cost : The cost (2.9) of the law in closed loop.
    """
    design = _check_design(design)
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
        raise ModelError(f"steps must be a positive integer; got {steps!r}")
    try:
        a, b = (float(v) for v in t_span)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"t_span must be a pair of times; got {t_span!r}") from exc
    tg = _time_grid(np.linspace(a, b, int(steps) + 1), "t_span")
    H = _check_horizon(design, horizon)
    sig = Signal(w, design.model.q)
    sig.check_covers(a, b)
    kernel = _Kernel(design)
    V, tail = _v_on_grid(design, kernel, sig, tg, H)
    for arr in (tg, V):
        arr.flags.writeable = False
    return PreviewLaw(design=design, t=tg, v=V, horizon=H, tail_bound=tail, _signal=sig,
                      _kernel=kernel)
