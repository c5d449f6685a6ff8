"""The CasADi Functions of the sampled ESO + DOBP controller (Sec. 5.3-5.4), for
:func:`dobsym.predictor_controller` (:class:`dobsym.PredictorController` documents the step)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._linalg import expm
from ..errors import ModelError
from ..observer import ESO, DiscreteObserver
from ..predictor import DOBP
from ._base import clamp
from ._io import limit_rate

__all__ = ["_check_same_model", "_predictor_functions"]


def _check_same_model(predictor: DOBP, eso: ESO) -> None:
    pm, em = predictor.model, eso.model
    if (predictor.r != eso.r or pm.n != em.n or pm.q != em.q or pm.m != em.m
            or not all(np.array_equal(getattr(pm, a), getattr(em, a))
                       for a in ("A", "Bu", "Bw"))):
        raise ModelError(
            f"the DOBP (r = {predictor.r}, n = {pm.n}, q = {pm.q}) does not match the ESO "
            f"(r = {eso.r}, n = {em.n}, q = {em.q}): build both from the same model and r"
        )


def _predictor_functions(predictor: DOBP, eso: ESO, disc: DiscreteObserver, K: np.ndarray,
                         T: float, N: int, d: int, lo: np.ndarray | None,
                         hi: np.ndarray | None,
                         rate: np.ndarray | None = None) -> dict[str, ca.Function]:
    """The SX Functions step, estimate, predict and law of the ESO + DOBP controller."""
    l, m, p, n = eso.l, eso.m, eso.p, eso.n
    obs = disc.step_function()
    pred = predictor.function(T)
    eta = ca.SX.sym("eta", l + d * m)
    y = ca.SX.sym("y", p)
    u_prev = ca.SX.sym("u_prev", m)
    window = ca.horzcat(ca.reshape(eta[l:], m, d), u_prev)  # column j: u_{k-1-d+j}
    zeta_next, eta_hat = obs(eta[:l], y, window[:, 0])
    x_pred = pred(eta_hat, window[:, 1 : N + 1].T)
    if K.shape[1] == n:
        z = x_pred
    else:
        ahead = expm(eso.A[n:, n:] * predictor.horizon, what="e^{Upsilon Dt} of the predictor")
        z = ca.vertcat(x_pred, ca.mtimes(ca.DM(ahead), eta_hat[n:]))
    u_raw = ca.mtimes(ca.DM(K), z)
    eta_next = ca.vertcat(zeta_next, ca.vec(window[:, 1:]))
    args, names = [eta, y, u_prev], ["eta", "y", "u_prev"]
    return {
        "step": ca.Function("dobp_step", args,
                            [eta_next, clamp(limit_rate(u_raw, u_prev, rate, T), lo, hi)], names,
                            ["eta_next", "u"]),
        "estimate": ca.Function("dobp_estimate", args, [eta_hat], names, ["eta_hat"]),
        "predict": ca.Function("dobp_prediction", args, [x_pred], names, ["x_pred"]),
        "law": ca.Function("dobp_law", args, [u_raw], names, ["u_raw"]),
    }
