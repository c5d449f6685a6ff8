"""dobsym.simulate runs the ESO + DOBP predictor controller (Sec. 5.3-5.4) like any other
sampled controller: checked against an exact LTI recursion of the delayed loop."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import dobsym
from dobsym import ESO

OMEGA, AMP, TS, H, R = 0.5, 3.0, 0.05, 0.5, 3  # thesis Sec. 5.4: w = 3 sin(Omega t), h = 0.5
K_FSA = -np.array([[45.0, 18.0]])  # (5.19)


def _controller(method: str = "foh", law: str = "fsa"):
    case = dobsym.examples.delayed_oscillator(delay=H, Omega=OMEGA)
    eso = ESO(case.model, R)
    if law == "fsa":
        K = K_FSA
    else:
        K = dobsym.dobc(case.model, 0.1, 1.0, r=R).K
    # all ESO poles at -3: slow enough for Ts = 0.05 (the printed continuous L diverges when
    # sampled, tests/test_predictor_controller.py)
    ctrl = dobsym.predictor_controller(dobsym.dobp(case.model, H, r=R), eso, eso.bandwidth(3.0),
                                       K, Ts=TS, method=method)
    return case, ctrl


def _exact_loop(ctrl, steps: int):
    """The delayed oscillator (5.18) with w = 3 sin(Omega t), exactly: plant and disturbance
    generator ws = (w, w') are one LTI system, discretized with the input held over each
    period; the plant sees u_{k-d} (zero before t = 0); y_k = x_k; the controller's step."""
    A = np.array([[0.0, 1.0], [-9.0, 3.0]])
    B = np.array([[0.0], [1.0]])
    Az = np.zeros((4, 4))
    Az[:2, :2], Az[:2, 2:3] = A, B
    Az[2:, 2:] = [[0.0, 1.0], [-OMEGA**2, 0.0]]
    M = np.zeros((5, 5))
    M[:4, :4], M[:2, 4:] = Az * TS, B * TS
    E = scipy.linalg.expm(M)
    Ed, Gd = E[:4, :4], E[:4, 4:]
    z = np.array([0.0, 0.0, 0.0, AMP * OMEGA])
    d = ctrl.delay_samples
    register = [np.zeros(1) for _ in range(d)]
    eta, u_prev = ctrl.initial_state(), np.zeros(1)
    xs, us = [], []
    for _ in range(steps):
        xs.append(z[:2].copy())
        eta, u = (np.asarray(v, dtype=float).ravel() for v in ctrl.step(eta, z[:2], u_prev))
        us.append(u)
        register.append(u)
        z = Ed @ z + Gd @ register.pop(0)
        u_prev = u
    xs.append(z[:2].copy())
    return np.array(xs), np.array(us)


@pytest.mark.parametrize(("method", "law"), [("foh", "fsa"), ("foh", "dobc")])
def test_simulate_runs_the_predictor_controller_like_the_exact_loop(method, law):
    case, ctrl = _controller(method, law)
    steps = 200  # 10 s
    res = dobsym.simulate(case, ctrl, t_final=steps * TS,
                          exogenous=lambda t: AMP * ca.sin(OMEGA * t),
                          integrator="cvodes", rtol=1e-13, atol=1e-15)
    x_ref, u_ref = _exact_loop(ctrl, steps)
    scale_x, scale_u = np.abs(x_ref).max(), np.abs(u_ref).max()
    err_x = np.abs(res.x - x_ref).max() / scale_x
    err_u = np.abs(res.u_command[:-1] - u_ref).max() / scale_u
    print(f"\n{method}/{law}: relative error x {err_x:.2e}, u {err_u:.2e}")
    assert err_x < 1e-9 and err_u < 1e-9
    # the plant saw u delayed by h = d Ts (zero before t = 0)
    d = ctrl.delay_samples
    np.testing.assert_array_equal(res.u[:d], 0.0)
    np.testing.assert_allclose(res.u[d:-1], res.u_command[: steps - d], rtol=0, atol=0)
    # the recorded estimate is the ESO's [x_hat; w_hat_r]: w_hat follows 3 sin(Omega t)
    w = AMP * np.sin(OMEGA * res.t)
    assert np.abs(res.w_hat[-40:, 0, 0] - w[-40:]).max() < 0.05 * AMP


def test_simulate_refuses_nothing_of_the_predictor_interface():
    # the same keywords as for a plain controller: initial estimate, applied input before 0
    case, ctrl = _controller()
    res = dobsym.simulate(case, ctrl, t_final=1.0, exogenous=0.0, u_prev=[0.5],
                          eta_hat0=np.zeros(ctrl.eso.l))
    assert res.u.shape == (21, 1) and res.eta_hat.shape == (21, ctrl.eso.l)
    # u_prev held since before t = 0 reaches the plant until the first command arrives
    np.testing.assert_allclose(res.u[: ctrl.delay_samples], 0.5)
