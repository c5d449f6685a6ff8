"""ESO + DOBC controller (3.17) as CasADi Functions: step, estimate, rhs, output, limits."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import dobsym
from dobsym import ESO, DisturbedModel, controller


def _v(x) -> np.ndarray:
    return np.asarray(x, dtype=float).ravel()


@pytest.fixture(scope="module")
def scalar():
    # x' = -x + u + w, y = x; ESO r = 0 with both poles at -4
    G = DisturbedModel(A=[[-1.0]], Bu=[1.0], Bw=[1.0])
    eso = ESO(G, 0)
    return G, eso, eso.bandwidth(4.0)


def test_step_signature_and_law(maglev_case, maglev_design):
    eso = ESO(maglev_case.model, 2)
    L = eso.bandwidth(20.0)
    c = controller(maglev_design, eso, L, Ts=1e-3)
    assert isinstance(c.step, ca.Function) and c.step.name() == "dobc_step"
    assert c.step.name_in() == ["eta", "y", "u_prev"]
    assert c.step.name_out() == ["eta_next", "u"]
    assert c.estimate.name_out() == ["eta_hat"]
    assert c.state_size == 12
    np.testing.assert_array_equal(c.K, maglev_design.K)
    rng = np.random.default_rng(0)
    eta, y, up = rng.normal(size=12), rng.normal(size=3), rng.normal(size=1)
    eta_next, u = (_v(v) for v in c.step(eta, y, up))
    d = eso.discretize(L, 1e-3)
    eta_hat = eta + d.Gamma_u @ up + d.Gamma_2 @ y
    np.testing.assert_allclose(_v(c.estimate(eta, y, up)), eta_hat, rtol=1e-14)
    np.testing.assert_allclose(u, maglev_design.K @ eta_hat, rtol=1e-12)  # (3.17b)
    np.testing.assert_allclose(eta_next, d.Phi @ eta_hat + (d.Gamma_1 - d.Gamma_2) @ y,
                               rtol=1e-12, atol=1e-12)


def test_initial_state_forms_the_given_estimate(glucose_case, glucose_design):
    eso = ESO(glucose_case.model, 2)
    c = controller(glucose_design, eso, eso.bandwidth(0.05), Ts=5.0, method="foh")
    e0 = np.arange(7.0)
    z0 = c.initial_state(e0, u_prev=[2.0], y0=[3.0])
    np.testing.assert_allclose(_v(c.estimate(z0, [3.0], [2.0])), e0, rtol=1e-13, atol=1e-13)


def test_sampled_closed_loop_estimates_constant_disturbance(scalar):
    # A constant disturbance: at the closed-loop equilibrium y is constant, so the held
    # measurement is exact and the estimate must equal [x_ss; w].
    G, eso, L = scalar
    Kx, Kw = -2.0, -1.0
    c = controller([[Kx, Kw]], eso, L, Ts=0.05)
    Ts, w = 0.05, 0.7
    Ad = scipy.linalg.expm(np.array([[-1.0, 1.0], [0.0, 0.0]]) * Ts)  # plant with held u
    x, eta, u = 0.0, c.initial_state(), 0.0
    for _ in range(2000):
        eta_hat = _v(c.estimate(eta, [x], [u]))
        eta, u_new = (_v(v) for v in c.step(eta, [x], [u]))
        u = float(u_new[0])
        x = float(Ad[0, 0] * x + Ad[0, 1] * u + (Ad[0, 1]) * w)
    # equilibrium of x' = -x + Kx x + Kw w + w: x_ss = (1 + Kw) w / (1 - Kx) = 0
    np.testing.assert_allclose(eta_hat, [x, w], atol=1e-9)
    assert abs(x) < 1e-9


def test_limits_clamp_and_feed_the_applied_input(scalar):
    G, eso, L = scalar
    w, umax = 5.0, 1.0
    c = controller([[-2.0, -1.0]], eso, L, Ts=0.05, u_max=umax, u_min=-umax)
    Ts = 0.05
    Ad = scipy.linalg.expm(np.array([[-1.0, 1.0], [0.0, 0.0]]) * Ts)
    x, eta, u = 0.0, c.initial_state(), 0.0
    us = []
    for _ in range(2000):
        eta_hat = _v(c.estimate(eta, [x], [u]))
        eta, u_new = (_v(v) for v in c.step(eta, [x], [u]))
        u = float(u_new[0])
        us.append(u)
        x = float(Ad[0, 0] * x + Ad[0, 1] * (u + w))
    assert max(us) <= umax and min(us) >= -umax
    # saturated at -1 (K eta_hat = -2 x - w < -1): x_ss = w - 1 = 4, and since the observer is
    # fed the clamped input it still estimates the true state and disturbance
    assert us[-1] == -umax
    np.testing.assert_allclose(eta_hat, [w - umax, w], atol=1e-8)
    np.testing.assert_allclose(_v(c.output(eta_hat)), [-umax])


def test_continuous_controller(maglev_case, maglev_design):
    eso = ESO(maglev_case.model, 2)
    L = eso.bandwidth(20.0).L
    c = controller(maglev_design, eso, L, u_min=-50, u_max=50)
    assert c.step is None and c.discrete is None and c.Ts is None
    rng = np.random.default_rng(1)
    eh, y, u = rng.normal(size=12), rng.normal(size=3), rng.normal(size=1)
    want = (eso.A - L @ eso.C) @ eh + eso.Bu @ u + L @ y  # (3.17a)
    np.testing.assert_allclose(_v(c.rhs(eh, y, u)), want, rtol=1e-13)
    np.testing.assert_allclose(_v(c.rhs(eh, y, u)), _v(eso.rhs_function(L)(eh, y, u)),
                               rtol=1e-13)
    big = 1e3 * np.ones(12)
    assert abs(float(_v(c.output(big))[0])) == 50.0


def test_bad_inputs(maglev_case, maglev_design, glucose_design):
    eso = ESO(maglev_case.model, 2)
    L = eso.bandwidth(20.0).L
    with pytest.raises(ValueError, match="Ts must be finite and > 0; got 0"):
        controller(maglev_design, eso, L, Ts=0)
    with pytest.raises(ValueError, match="method must be one of 'zoh', 'foh'; got 'tustin'"):
        controller(maglev_design, eso, L, Ts=1e-3, method="tustin")
    with pytest.raises(ValueError, match="u_min must not exceed u_max"):
        controller(maglev_design, eso, L, u_min=1.0, u_max=-1.0)
    with pytest.raises(ValueError, match=r"K must have 12 columns \(l = 12\); got shape \(1, 11\)"):
        controller(np.ones((1, 11)), eso, L)
    with pytest.raises(ValueError, match=r"L must have 12 rows \(l = 12\)"):
        controller(maglev_design, eso, L[:-1])
    with pytest.raises(ValueError, match="does not match the ESO"):
        controller(dobsym.dobc(maglev_case.model, 0.1, 1.0, r=1), eso, L)
    with pytest.raises(TypeError, match="eso must be an ESO"):
        controller(maglev_design, "eso", L)
