"""The predictor part of ``dobsym design MODEL.toml``: models with an input delay h > 0.

A model file with ``model.delay = h > 0`` (a whole number of sample times) is designed as the
sampled ESO + DOBP controller of thesis Sec. 5.3-5.4 (:func:`dobsym.predictor_controller`):

- the DOBC of Thm 3.3.1 for the delay-free model (2.8) gives Kx, Kv Phi (3.10), (3.12);
- the DOBP of Thm 5.2.1 with horizon Dt = h predicts x_hat(t_k + h) by (5.14b)/(5.16) from
  the high-order ESO (5.14a), which is fed the delayed input u(t - h);
- ``design.law = "dobc"`` (default) applies K = [Kx, Kv Phi] to [x_hat; w_hat_r](t_k + h),
  the disturbance estimate carried h ahead by the ESO's model (3.18): the DOBC law acting
  where the input arrives, since u(t_k) reaches the plant at t_k + h. ``design.law =
  "state"`` applies Kx only, u_k = Kx x_hat(t_k + h) (the FSA form (5.19));
- an ``observer.region`` is the LMI of Lemma 3.4.1 with (3.20b) replaced by
  P - alpha Psi(Dt)^T Psi(Dt) >= 0 (Sec. 5.3), i.e. K = Psi(Dt) = [Phi(Dt), Gamma_w(Dt)].

Stability certificate (:func:`predictor_closed_loop`): the eigenvalues of the sampled loop of
the linear delayed design model (5.1) (exact ZOH of u, the delay as a shift register of the
plant's own) with the controller step, limits inactive; the design is refused when the
spectral radius is >= 1.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ._controller import PredictorController, predictor_controller
from ._dobc import DOBC
from .codegen import _zoh
from .errors import DesignError, ModelError
from .observer import ESO
from .predictor import DOBP, dobp

__all__ = ["LAWS", "delay_samples", "make_predictor", "predictor_closed_loop", "predictor_design",
           "predictor_json", "predictor_report"]

LAWS = ("dobc", "state")


def delay_samples(h: float, Ts: float) -> int:
    """d = h / Ts when h is a whole number of samples; ValueError otherwise."""
    d = int(round(h / Ts))
    if abs(d * Ts - h) > 1e-9 * max(Ts, h):
        raise ModelError(f"the input delay h = {h:g} is not a whole number of sample times "
                         f"sampling.Ts = {Ts:g} ({h / Ts:.6g} samples); the sampled DOBP "
                         "(Sec. 5.3) needs h on the sample grid")
    return d


def _linear_maps(f: ca.Function, sizes: tuple[int, ...]) -> list[list[np.ndarray]]:
    """Jacobians of every output of ``f`` with respect to every input (f is linear)."""
    args = [ca.SX.sym(f"a{i}", s) for i, s in enumerate(sizes)]
    res = f(*args)
    outs = list(res) if isinstance(res, (list, tuple)) else [res]
    return [[np.array(ca.evalf(ca.jacobian(o, a)), dtype=float) for a in args] for o in outs]


def predictor_closed_loop(ctrl: PredictorController) -> np.ndarray:
    """Matrix of the sampled loop of the delayed design model (5.1) with the DOBP controller.

    State ``[x_k; eta_k; u_{k-d}; ...; u_{k-1}]`` with ``eta_k`` the controller's carried state
    (ESO (5.14a) and its input window) and the last d inputs the plant's own shift register
    (x_{k+1} = Ad x_k + Bd u_{k-d}, exact ZOH); y_k = Cy x_k, w = 0, limits inactive (the step
    before the clamp, ``ctrl.law``). Its eigenvalues certify the loop of ESO (5.14a), DOBP
    (5.16) and the law on the prediction with the plant (5.1).
    """
    model = ctrl.eso.model
    n, m, p, d, ns = model.n, model.m, model.p, ctrl.delay_samples, ctrl.state_size
    sizes = (ns, p, m)
    (Fe, Fy, Fu), = _linear_maps(ctrl.step, sizes)[:1]
    (Ge, Gy, Gu), = _linear_maps(ctrl.law, sizes)
    Ad, Bd = _zoh(model.A, model.Bu, ctrl.Ts)
    Cy = model.Cy
    N = n + ns + d * m
    r0 = n + ns  # first row of the register
    last = np.zeros((m, d * m))  # picks u_{k-1} = u_prev out of the register
    last[:, (d - 1) * m :] = np.eye(m)
    M = np.zeros((N, N))
    M[:n, :n], M[:n, r0 : r0 + m] = Ad, Bd
    M[n:r0, :n], M[n:r0, n:r0], M[n:r0, r0:] = Fy @ Cy, Fe, Fu @ last
    M[r0 : N - m, r0 + m :] = np.eye((d - 1) * m)  # the register shifts ...
    M[N - m :, :n], M[N - m :, n:r0], M[N - m :, r0:] = Gy @ Cy, Ge, Gu @ last  # ... takes u_k
    return M


def predictor_design(spec: Any, design: DOBC, eso: ESO, L: np.ndarray,
                     predictor: DOBP) -> tuple[PredictorController, np.ndarray]:
    """The ESO + DOBP controller of a delayed model file and its closed-loop eigenvalues.

    Raises :class:`DesignError` when the sampled loop (:func:`predictor_closed_loop`) is not
    stable.
    """
    K = design.K if spec.law == "dobc" else design.Kx
    ctrl = predictor_controller(predictor, eso, L, K, Ts=spec.Ts, method=spec.method,
                                u_min=spec.u_min, u_max=spec.u_max)
    eigs = np.linalg.eigvals(predictor_closed_loop(ctrl))
    rho = float(np.max(np.abs(eigs)))
    if rho >= 1:
        raise DesignError(
            f"the sampled closed loop of the delayed design model with the DOBP controller is "
            f"unstable (spectral radius {rho:.6g} >= 1; h = {predictor.delay:g} = "
            f"{ctrl.delay_samples} samples, {spec.method.upper()}); retune the observer (a "
            "slower ESO, FOH on y) or lower Ts")
    return ctrl, eigs


def make_predictor(spec: Any) -> DOBP:
    """The DOBP of Thm 5.2.1 for the file's model with the horizon Dt = h."""
    return dobp(spec.model, spec.model.delay, r=spec.r)


def predictor_json(res: Any) -> dict[str, Any]:
    """The ``predictor`` section of design.json."""
    c = res.controller
    P = c.predictor
    return {"reference": "Thm 5.2.1; ESO (5.14a), DOBP (5.14b)/(5.16), law on the prediction",
            "delay": P.delay, "horizon": P.horizon, "delay_samples": c.delay_samples,
            "horizon_samples": c.horizon_samples, "law": res.spec.law, "K": c.K,
            "Psi": P.Psi, "mu": P.mu, "state_size": c.state_size,
            "closed_loop": "delayed design model (5.1), exact ZOH of u, shift register of d "
                           "inputs; state [x; eta; u_(k-d) .. u_(k-1)]"}


def predictor_report(res: Any) -> list[str]:
    """The predictor section of report.md."""
    c, spec = res.controller, res.spec
    P = c.predictor
    law = ("u_k = [Kx, Kv Phi] [x_hat; w_hat_r](t_k + Dt): the DOBC gain of Thm 3.3.1 on the "
           "prediction, the disturbance estimate carried Dt ahead by the ESO model (3.18)"
           if spec.law == "dobc" else
           "u_k = Kx x_hat(t_k + Dt): state feedback on the prediction (FSA form, 5.19)")
    return [
        "## Predictor (Thm 5.2.1)",
        "",
        f"Input delay h = {P.delay:g} ({c.delay_samples} samples of Ts = {spec.Ts:g}); DOBP "
        f"(5.14b)/(5.16) with horizon Dt = h = {P.horizon:g}; the ESO (5.14a) is fed u(t - h).",
        f"Law (`design.law = \"{spec.law}\"`): {law}; applied gain K = {_fmt(c.K)}.",
        f"Psi(Dt) = [Phi(Dt), Gamma_w(Dt)] = {_fmt(P.Psi)}; mu of (5.13) = {P.mu:.6g}.",
        "The spectral radius under Certificates is that of the sampled loop of the delayed "
        "design model (5.1) (exact ZOH of u, the delay as a shift register of the plant's own) "
        "with this controller step (limits inactive): `dobsym.design_delay."
        "predictor_closed_loop`.",
        "",
    ]


def _fmt(a: np.ndarray) -> str:
    return "[" + "; ".join(", ".join(f"{v:.6g}" for v in row) for row in np.atleast_2d(a)) + "]"
