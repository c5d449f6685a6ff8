"""ESO + DOBC controllers (3.17) as CasADi Functions: the object simulated and shipped as C.

All signals are in the design model's coordinates (deviations from the operating point).
A sampled controller's ``step`` is the ``casadi.Function``

    step: (eta[ns], y[p], u_prev[m]) -> (eta_next[ns], u[m])

where ``eta`` is the carried observer state (see :class:`dobsym.observer.DiscreteObserver`),
``y`` the sample y_k and ``u_prev`` the input actually applied over the last period. The step
forms the estimate eta_hat_k, computes u_k = clamp(K eta_hat_k, u_min, u_max) (3.17b) and
propagates the observer. A continuous controller (``Ts=None``) exposes ``rhs`` and ``output``
instead, for integration together with the plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ._validation import as_matrix, as_vector, check_choice, check_positive
from .dobc import DOBC
from .observer import ESO, DiscreteObserver, _check_gain, discretize

__all__ = ["Controller", "controller"]


def _clamp(u: ca.SX, lo: np.ndarray | None, hi: np.ndarray | None) -> ca.SX:
    if lo is not None:
        u = ca.fmax(u, ca.DM(lo))
    if hi is not None:
        u = ca.fmin(u, ca.DM(hi))
    return u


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
        self, eta_hat0: object = None, *, u_prev: object = None, y0: object = None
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
    L: object,
    *,
    Ts: float | None = None,
    method: str = "zoh",
    u_min: object = None,
    u_max: object = None,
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
    if not isinstance(eso, ESO):
        raise TypeError(f"eso must be an ESO; got {type(eso).__name__}")
    l, m, p = eso.l, eso.m, eso.p
    if isinstance(design, DOBC):
        if design.r != eso.r or design.model.n != eso.n or design.model.q != eso.q:
            raise ValueError(
                f"the DOBC (r = {design.r}, n = {design.model.n}, q = {design.model.q}) does "
                f"not match the ESO (r = {eso.r}, n = {eso.n}, q = {eso.q})"
            )
        K = np.array(design.K)
        dob = design
    else:
        K = as_matrix("K", design, rows=m, cols=l, rows_label=f"m = {m}",
                      cols_label=f"l = {l}", vector="row", error=ValueError)
        dob = None
    L_ = _check_gain(eso, L)
    check_choice("method", method, ("zoh", "foh"))
    lo = None if u_min is None else as_vector("u_min", np.broadcast_to(u_min, (m,)), size=m,
                                              error=ValueError)
    hi = None if u_max is None else as_vector("u_max", np.broadcast_to(u_max, (m,)), size=m,
                                              error=ValueError)
    if lo is not None and hi is not None and np.any(lo > hi):
        raise ValueError(f"u_min must not exceed u_max; got u_min = {lo}, u_max = {hi}")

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
