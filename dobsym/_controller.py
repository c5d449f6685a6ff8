"""ESO + DOBC controllers (3.17) as CasADi Functions: the object simulated and shipped as C.

All signals are in the design model's coordinates (deviations from the operating point).
A sampled controller's ``step`` is the ``casadi.Function``

    step: (eta[ns], y[p], u_prev[m]) -> (eta_next[ns], u[m])

where ``eta`` is the carried observer state (see :class:`dobsym.observer.DiscreteObserver`),
``y`` the sample y_k and ``u_prev`` the input actually applied over the last period. The step
forms the estimate eta_hat_k, computes u_k = clamp(K eta_hat_k, u_min, u_max) (3.17b) and
propagates the observer. A continuous controller (``Ts=None``) exposes ``rhs`` and ``output``
instead, for integration together with the plant.

:func:`predictor_controller` builds the sampled controller of an input-delay model (Sec. 5.3-5.4):
the ESO (5.14a) fed u(t - h), the DOBP prediction (5.14b)/(5.16) and the FSA law (5.19), with the
same ``step`` signature; its carried state also holds the d = h / Ts past inputs (see
:class:`PredictorController`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ._dobc import DOBC
from ._validation import as_matrix, as_vector, check_choice, check_instance, check_positive
from .errors import ModelError
from .observer import ESO, DiscreteObserver, _check_gain, discretize
from .predictor import DOBP

__all__ = ["Controller", "PredictorController", "controller", "predictor_controller"]


def _clamp(u: ca.SX, lo: np.ndarray | None, hi: np.ndarray | None) -> ca.SX:
    if lo is not None:
        u = ca.fmax(u, ca.DM(lo))
    if hi is not None:
        u = ca.fmin(u, ca.DM(hi))
    return u


def _limits(
    u_min: ArrayLike | None, u_max: ArrayLike | None, m: int
) -> tuple[np.ndarray | None, np.ndarray | None]:
    lo = None if u_min is None else as_vector("u_min", np.broadcast_to(u_min, (m,)), size=m)
    hi = None if u_max is None else as_vector("u_max", np.broadcast_to(u_max, (m,)), size=m)
    if lo is not None and hi is not None and np.any(lo > hi):
        raise ModelError(f"u_min must not exceed u_max; got u_min = {lo}, u_max = {hi}")
    return lo, hi


@dataclass(frozen=True, eq=False)
class Controller:
    """A high-order ESO-based controller (3.17): observer gain L and feedback gain K.

    Attributes
    ----------
    design : DOBC or None
        The DOBC whose gain ``K = [Kx, Kv Phi]`` is used (None when K was given directly).
    eso : ESO
    L : ndarray (l, p)
    K : ndarray (m, l)
    Ts : float or None
        Sample time; None for a continuous-time controller.
    method : str
        ``"zoh"`` or ``"foh"`` hold on the measurements (sampled controllers).
    u_min, u_max : ndarray (m,) or None
        Actuator limits (model coordinates); u is clamped and the clamped value fed back.
    discrete : DiscreteObserver or None
    step : casadi.Function or None
        ``(eta, y, u_prev) -> (eta_next, u)`` (sampled controllers).
    estimate : casadi.Function or None
        ``(eta, y, u_prev) -> eta_hat``: the estimate [x_hat; w_hat_r] formed inside ``step``.
    rhs : casadi.Function
        ``(eta_hat, y, u) -> eta_hat_dot`` of (3.17a) (continuous observer).
    output : casadi.Function
        ``(eta_hat) -> u``, the clamped law (3.17b).
    """

    design: DOBC | None
    eso: ESO
    L: np.ndarray
    K: np.ndarray
    Ts: float | None
    method: str
    u_min: np.ndarray | None
    u_max: np.ndarray | None
    discrete: DiscreteObserver | None
    step: ca.Function | None
    estimate: ca.Function | None
    rhs: ca.Function
    output: ca.Function

    @property
    def state_size(self) -> int:
        """Size of the carried state ``eta`` of ``step`` (= l)."""
        return self.eso.l

    def initial_state(
        self,
        eta_hat0: ArrayLike | None = None,
        *,
        u_prev: ArrayLike | None = None,
        y0: ArrayLike | None = None,
    ) -> np.ndarray:
        """Carried state ``eta`` such that ``step`` forms the estimate ``eta_hat0`` at k = 0.

        ``u_prev`` is the input applied before t = 0 (zero by default) and ``y0`` the first
        sample (needed by the FOH realisation; zero by default).
        """
        l, m, p = self.eso.l, self.eso.m, self.eso.p
        e0 = np.zeros(l) if eta_hat0 is None else as_vector("eta_hat0", eta_hat0, size=l)
        if self.discrete is None:
            return e0
        u0 = np.zeros(m) if u_prev is None else as_vector("u_prev", u_prev, size=m)
        yv = np.zeros(p) if y0 is None else as_vector("y0", y0, size=p)
        d = self.discrete
        return e0 - d.Gamma_u @ u0 - d.Gamma_2 @ yv


def controller(
    design: DOBC | object,
    eso: ESO,
    L: ArrayLike,
    *,
    Ts: float | None = None,
    method: str = "zoh",
    u_min: ArrayLike | None = None,
    u_max: ArrayLike | None = None,
) -> Controller:
    """Combine the ESO (3.17a) with gain ``L`` and the DOBC law (3.17b) into one controller.

    Parameters
    ----------
    design : DOBC or array_like (m, l)
        A :class:`DOBC` with ``design.r == eso.r`` (its ``K = [Kx, Kv Phi]`` is used), or the
        gain K itself.
    eso : ESO
    L : array_like (l, p)
        Observer gain.
    Ts : float, optional
        Sample time of a sampled-data controller; None for continuous time.
    method : {"zoh", "foh"}
        Hold assumed on the measurements between samples (u is always held, ZOH).
    u_min, u_max : array_like (m,), optional
        Actuator limits in model coordinates. The law is clamped and the observer is fed the
        clamped (applied) input.
    """
    check_instance("eso", eso, ESO)
    l, m, p = eso.l, eso.m, eso.p
    if isinstance(design, DOBC):
        if design.r != eso.r or design.model.n != eso.n or design.model.q != eso.q:
            raise ModelError(
                f"the DOBC (r = {design.r}, n = {design.model.n}, q = {design.model.q}) does "
                f"not match the ESO (r = {eso.r}, n = {eso.n}, q = {eso.q})"
            )
        K = np.array(design.K)
        dob = design
    else:
        K = as_matrix("K", design, rows=m, cols=l, rows_label=f"m = {m}",
                      cols_label=f"l = {l}", vector="row")
        dob = None
    L_ = _check_gain(eso, L)
    check_choice("method", method, ("zoh", "foh"))
    lo, hi = _limits(u_min, u_max, m)

    eta = ca.SX.sym("eta", l)
    y = ca.SX.sym("y", p)
    u_in = ca.SX.sym("u", m)
    F = eso.A - L_ @ eso.C
    rhs = ca.Function(
        "eso_rhs",
        [eta, y, u_in],
        [ca.mtimes(ca.DM(F), eta) + ca.mtimes(ca.DM(eso.Bu), u_in) + ca.mtimes(ca.DM(L_), y)],
        ["eta_hat", "y", "u"],
        ["eta_hat_dot"],
    )
    output = ca.Function("dobc_output", [eta], [_clamp(ca.mtimes(ca.DM(K), eta), lo, hi)],
                         ["eta_hat"], ["u"])
    disc = step = estimate = None
    T = None
    if Ts is not None:
        T = check_positive("Ts", Ts)
        disc = discretize(eso, L_, T, method)
        u_prev = ca.SX.sym("u_prev", m)
        eta_hat = (eta + ca.mtimes(ca.DM(disc.Gamma_u), u_prev)
                   + ca.mtimes(ca.DM(disc.Gamma_2), y))
        u = _clamp(ca.mtimes(ca.DM(K), eta_hat), lo, hi)
        eta_next = ca.mtimes(ca.DM(disc.Phi), eta_hat) + ca.mtimes(
            ca.DM(disc.Gamma_1 - disc.Gamma_2), y)
        step = ca.Function("dobc_step", [eta, y, u_prev], [eta_next, u],
                           ["eta", "y", "u_prev"], ["eta_next", "u"])
        estimate = ca.Function("dobc_estimate", [eta, y, u_prev], [eta_hat],
                               ["eta", "y", "u_prev"], ["eta_hat"])
    for a in (K, L_):
        a.flags.writeable = False
    return Controller(
        design=dob, eso=eso, L=L_, K=K, Ts=T, method=method, u_min=lo, u_max=hi,
        discrete=disc, step=step, estimate=estimate, rhs=rhs, output=output,
    )


# --- DOBP-based sampled controller for input-delay models (Sec. 5.3-5.4) -----------------------


@dataclass(frozen=True, eq=False)
class PredictorController:
    """A sampled ESO + DOBP controller for the input-delay model (5.1) (thesis Sec. 5.3-5.4).

    Every sample t_k it forms the ESO estimate eta_hat_k of (5.14a), fed the delayed input
    u(t - h), predicts x_hat(t_k + Dt) = Psi(Dt) eta_hat_k + Gamma_u u_{0-N} (5.14b)/(5.16) and
    applies u_k = clamp(K z_k, u_min, u_max) with z_k = x_hat(t_k + Dt) (the FSA law (5.19)) or,
    when K has l columns, z_k = [x_hat(t_k + Dt); w_hat_r(t_k + Dt)] with the disturbance
    estimate carried Dt ahead by the ESO's own model (3.18), w_hat_r(t + Dt) =
    e^{Upsilon Dt} w_hat_r(t) (a disturbance feedforward).

    ``step`` is ``(eta[ns], y[p], u_prev[m]) -> (eta_next[ns], u[m])`` with ``u_prev`` the
    command u_{k-1} issued at the previous sample and the carried state (``ns = state_size``)

        eta = [zeta (l); u_{k-1-d}; u_{k-d}; ...; u_{k-2}]      (d = h / Ts inputs of m),

    i.e. ``eta[:l]`` is the causal ESO state zeta of :class:`dobsym.observer.DiscreteObserver`
    and ``eta[l + j m + i]`` is input i of u_{k-1-d+j} (time-major, oldest first). The window
    u_{k-1-d}, ..., u_{k-1} gives the observer its input over the last period, u_{k-1-d} (the
    input the plant saw then), and the prediction its inputs on [t_k, t_k + Dt], u_{k-d}, ...,
    u_{k-d+N-1} (N = Dt / Ts <= d). The next buffer drops u_{k-1-d} and appends u_prev.

    Attributes
    ----------
    predictor : DOBP
    eso : ESO
    L : ndarray (l, p)
    K : ndarray (m, n) or (m, l)
    Ts : float
    method : str
        ``"zoh"`` or ``"foh"`` hold on the measurements.
    u_min, u_max : ndarray (m,) or None
    delay_samples : int
        d = h / Ts.
    horizon_samples : int
        N = Dt / Ts.
    discrete : DiscreteObserver
        The sampled ESO (5.14a).
    step : casadi.Function
        ``dobp_step: (eta, y, u_prev) -> (eta_next, u)``.
    estimate : casadi.Function
        ``(eta, y, u_prev) -> eta_hat``: the ESO estimate formed inside ``step``.
    predict : casadi.Function
        ``(eta, y, u_prev) -> x_pred``: x_hat(t_k + Dt) formed inside ``step``.
    law : casadi.Function
        ``(eta, y, u_prev) -> u_raw``: K z_k before the limits.
    """

    predictor: DOBP
    eso: ESO
    L: np.ndarray
    K: np.ndarray
    Ts: float
    method: str
    u_min: np.ndarray | None
    u_max: np.ndarray | None
    delay_samples: int
    horizon_samples: int
    discrete: DiscreteObserver
    step: ca.Function
    estimate: ca.Function
    predict: ca.Function
    law: ca.Function

    @property
    def state_size(self) -> int:
        """Size of the carried state ``eta`` of ``step`` (= l + d m)."""
        return self.eso.l + self.delay_samples * self.eso.m

    def initial_state(
        self,
        eta_hat0: ArrayLike | None = None,
        *,
        u_prev: ArrayLike | None = None,
        y0: ArrayLike | None = None,
        u_history: ArrayLike | None = None,
    ) -> np.ndarray:
        """Carried state ``eta`` such that ``step`` forms the estimate ``eta_hat0`` at k = 0.

        The inputs before t = 0 are ``u_history`` ((d + 1, m), rows u_{-1-d}, ..., u_{-1},
        oldest first) or, by default, ``u_prev`` (zero by default) held since t = -(d + 1) Ts.
        The first step must be given ``u_prev = u_{-1}`` (the last row). ``y0`` is the first
        sample (needed by the FOH realisation; zero by default).
        """
        l, m, p, d = self.eso.l, self.eso.m, self.eso.p, self.delay_samples
        e0 = np.zeros(l) if eta_hat0 is None else as_vector("eta_hat0", eta_hat0, size=l)
        if u_history is not None:
            if u_prev is not None:
                raise ModelError("give either u_prev or u_history, not both")
            hist = as_matrix("u_history", np.asarray(u_history, dtype=float).reshape(-1, m)
                             if np.ndim(u_history) == 1 and m == 1 else u_history,
                             rows=d + 1, cols=m, rows_label=f"d + 1 = {d + 1}",
                             cols_label=f"m = {m}")
        else:
            u0 = np.zeros(m) if u_prev is None else as_vector("u_prev", u_prev, size=m)
            hist = np.tile(u0, (d + 1, 1))
        yv = np.zeros(p) if y0 is None else as_vector("y0", y0, size=p)
        dd = self.discrete
        zeta = e0 - dd.Gamma_u @ hist[0] - dd.Gamma_2 @ yv
        return np.concatenate([zeta, hist[:d].reshape(-1)])


def predictor_controller(
    predictor: DOBP,
    eso: ESO,
    L: ArrayLike,
    K: ArrayLike,
    *,
    Ts: float,
    method: str = "zoh",
    u_min: ArrayLike | None = None,
    u_max: ArrayLike | None = None,
) -> PredictorController:
    """Sampled ESO (5.14a) + DOBP (5.14b)/(5.16) + FSA law (5.19) for an input-delay model.

    Parameters
    ----------
    predictor : DOBP
        The DOBP of Thm 5.2.1 (:func:`dobsym.dobp`) for the model (5.1) and horizon Dt;
        ``predictor.r`` must equal ``eso.r``.
    eso : ESO
        The high-order ESO of the same model.
    L : array_like (l, p)
        Observer gain (e.g. :data:`dobsym.examples.delayed_oscillator.SEC54_L`).
    K : array_like (m, n) or (m, l)
        Feedback on x_hat(t + Dt) (FSA, 5.19: ``-[[45, 18]]`` in Sec. 5.4), or [Kx, Kw] on
        [x_hat(t + Dt); w_hat_r(t + Dt)] (a disturbance feedforward, see
        :class:`PredictorController`).
    Ts : float
        Sample time; the input delay h and the horizon Dt must be whole numbers of samples,
        with Dt <= h (Dt > h would need planned inputs, footnote 1 of Thm 5.2.1).
    method : {"zoh", "foh"}
        Hold assumed on the measurements between samples (u is held, ZOH).
    u_min, u_max : array_like (m,), optional
        Actuator limits; the law is clamped and the clamped command enters the buffer.

    Returns
    -------
    PredictorController

    Raises
    ------
    ValueError
        Dt or h not a whole number of samples ("inconsistent delay"), Dt > h, gains of the
        wrong shape, a DOBP that does not match the ESO, bad options.
    """
    check_instance("predictor", predictor, DOBP)
    check_instance("eso", eso, ESO)
    pm = predictor.model
    em = eso.model
    if (predictor.r != eso.r or pm.n != em.n or pm.q != em.q or pm.m != em.m
            or not all(np.array_equal(getattr(pm, a), getattr(em, a))
                       for a in ("A", "Bu", "Bw"))):
        raise ModelError(
            f"the DOBP (r = {predictor.r}, n = {pm.n}, q = {pm.q}) does not match the ESO "
            f"(r = {eso.r}, n = {em.n}, q = {em.q}): build both from the same model and r"
        )
    l, m, p, n = eso.l, eso.m, eso.p, eso.n
    L_ = _check_gain(eso, L)
    check_choice("method", method, ("zoh", "foh"))
    T = check_positive("Ts", Ts)
    N, d = predictor._samples(T)  # the "inconsistent delay" check
    if N > d:
        raise ModelError(
            f"the horizon Dt = {predictor.horizon:g} exceeds the input delay h = "
            f"{predictor.delay:g}: the prediction would need planned inputs beyond t "
            "(footnote 1 of Thm 5.2.1); use Dt <= h (Dt = h compensates the delay, 5.19)"
        )
    K_ = as_matrix("K", K, rows=m, rows_label=f"m = {m}", vector="row")
    if K_.shape[1] not in (n, l):
        raise ModelError(
            f"K must have n = {n} columns (u = K x_hat(t + Dt), 5.19) or l = {l} columns "
            f"([Kx, Kw] on [x_hat; w_hat_r](t + Dt)); got shape {K_.shape}"
        )
    lo, hi = _limits(u_min, u_max, m)
    disc = discretize(eso, L_, T, method)
    obs = disc.step_function()
    pred = predictor.function(T)

    eta = ca.SX.sym("eta", l + d * m)
    y = ca.SX.sym("y", p)
    u_prev = ca.SX.sym("u_prev", m)
    window = ca.horzcat(ca.reshape(eta[l:], m, d), u_prev)  # column j: u_{k-1-d+j}
    zeta_next, eta_hat = obs(eta[:l], y, window[:, 0])
    x_pred = pred(eta_hat, window[:, 1 : N + 1].T)
    if K_.shape[1] == n:
        z = x_pred
    else:
        import scipy.linalg

        ahead = scipy.linalg.expm(eso.A[n:, n:] * predictor.horizon)  # e^{Upsilon Dt}
        z = ca.vertcat(x_pred, ca.mtimes(ca.DM(ahead), eta_hat[n:]))
    u_raw = ca.mtimes(ca.DM(K_), z)
    u = _clamp(u_raw, lo, hi)
    eta_next = ca.vertcat(zeta_next, ca.vec(window[:, 1:]))
    args, names = [eta, y, u_prev], ["eta", "y", "u_prev"]
    step = ca.Function("dobp_step", args, [eta_next, u], names, ["eta_next", "u"])
    estimate = ca.Function("dobp_estimate", args, [eta_hat], names, ["eta_hat"])
    predict = ca.Function("dobp_prediction", args, [x_pred], names, ["x_pred"])
    law = ca.Function("dobp_law", args, [u_raw], names, ["u_raw"])
    for a in (K_, L_):
        a.flags.writeable = False
    return PredictorController(
        predictor=predictor, eso=eso, L=L_, K=K_, Ts=T, method=method, u_min=lo, u_max=hi,
        delay_samples=d, horizon_samples=N, discrete=disc, step=step, estimate=estimate,
        predict=predict, law=law,
    )
