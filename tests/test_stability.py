"""Closed loop with state-coupled disturbances, thesis Ch. 4 (eq. 4.6, Thm 4.2.1, Sec. 4.4)."""

from __future__ import annotations

import importlib
import json
import math
import re
from decimal import Decimal

import numpy as np
import pytest
import scipy.integrate
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import dobsym
from dobsym import CouplingBounds, DesignError, ModelError, SolverError
from dobsym import stability as stab
from dobsym.errors import ArgumentTypeError, OptionError
from dobsym.stability import _problem

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics

cs = importlib.import_module("dobsym.examples.coupled_scalar_study")

L_SEC44 = [[41.0], [400.0]]  # thesis Sec. 4.4.1
THRESHOLD = 10.17  # thesis Sec. 4.4.2: unstable for beta >= 10.17


def bounds_of(beta: float) -> CouplingBounds:
    # thesis (4.15), rho = 1
    return CouplingBounds(beta_w=beta + 1.0, beta_wdot=1.0, beta_dx=beta, beta_dw=1.0)


@pytest.fixture(scope="module")
def model():
    return dobsym.examples.coupled_scalar().model


@pytest.fixture(scope="module")
def eso(model):
    return dobsym.ESO(model, 0)


@pytest.fixture(scope="module")
def loop(model, eso):
    return dobsym.coupled_loop(model, -2.0, -1.0, eso, L_SEC44)


@pytest.fixture(scope="module")
def cert2(loop):
    return dobsym.stability_certificate(loop, bounds_of(2.0), rho=1.0)


@pytest.fixture(scope="module")
def table_cert(loop):
    return dobsym.stability_certificate(loop, bounds_of(2.0), rho=1.0, delta_inf=1.33,
                                        delta_0=0.5)


# thesis Table 4.1, P_0 as printed
P0_PRINTED = [["1", "0.14", "-0.052"], ["0.14", "13.4", "-0.70"], ["-0.052", "-0.70", "0.15"]]
# alpha of (4.11) in Table 4.1: P_0 = alpha P with lambda_min(P) = 1 at the optimum, so alpha is
# lambda_min of the printed P_0 (0.1109; test_alpha_and_condition_of_the_printed_P0)
ALPHA_TABLE = 0.111


@pytest.fixture(scope="module")
def thesis_e0(loop):
    # (4.11) at Table 4.1's delta_0 = 0.5 and alpha
    return dobsym.stability_certificate(loop, bounds_of(2.0), rho=1.0, delta_inf=1.33,
                                        delta_0=0.5, alpha_0=ALPHA_TABLE)


# --- independent re-check, written from (4.8) in the test itself ------------------------------

def psi_48(Phi, G1, G2, Dxi, Df, bdx, P, delta, tau, g1, g2):
    """Psi_iss of (4.8), assembled from the thesis' formula (q = 1)."""
    b2 = bdx**2
    top = P @ Phi + Phi.T @ P + delta * P + tau * b2 * Dxi.T @ Dxi
    c12 = P @ G1 + tau * b2 * Dxi.T @ Df
    PG2 = P @ G2
    z = np.zeros((1, 1))
    return np.block([
        [top, c12, PG2, PG2],
        [c12.T, -g1 + tau * b2 * Df.T @ Df, z, z],
        [PG2.T, z, -tau * np.eye(1), z],
        [PG2.T, z, z, -g2 * np.eye(1)],
    ])


SEC44_PHI = np.array([[-1.0, 2.0, 1.0], [0.0, -40.0, 1.0], [0.0, -400.0, 0.0]])
SEC44_G1 = np.zeros((3, 1))
SEC44_G2 = np.array([[0.0], [0.0], [1.0]])
SEC44_DXI = np.array([[-1.0, 2.0, 1.0]])
SEC44_DF = np.zeros((1, 1))


def assert_lmi_holds(sol, beta, rho=1.0, ball=True):
    """Eigenvalues of (4.8) rebuilt by hand with the returned values: negative definite (after
    Jacobi scaling, which a diagonal change of coordinates cannot change); P > 0; (4.9)."""
    M = psi_48(SEC44_PHI, SEC44_G1, SEC44_G2, SEC44_DXI, SEC44_DF, beta, sol.P, sol.delta,
               sol.tau, sol.gamma_1, sol.gamma_2)
    M = 0.5 * (M + M.T)
    d = 1.0 / np.sqrt(np.abs(np.diag(M)))
    assert np.all(np.diag(M) < 0)
    assert np.linalg.eigvalsh(M * d[:, None] * d[None, :])[-1] < -1e-8
    assert np.linalg.eigvalsh(sol.P)[0] > 0
    assert sol.delta > 0 and sol.tau > 0 and sol.gamma_1 >= 0 and sol.gamma_2 >= 0
    if ball:
        bw, a2 = beta + 1.0, 1.0
        k = (sol.gamma_1 * bw**2 + sol.gamma_2 * a2**2) / sol.delta
        Pee = sol.P[1:, 1:]
        Pperp = sol.P[0, 0] - sol.P[0, 1:] @ np.linalg.solve(Pee, sol.P[1:, 0])
        assert np.sqrt(k / Pperp) < rho  # (4.9), projection of the ellipsoid on x


def half_ulp(printed: str) -> float:
    return 0.5 * 10.0 ** Decimal(printed).as_tuple().exponent


# --- the closed loop (4.6) ----------------------------------------------------------------------

def test_coupled_loop_matrices_of_sec44(loop):
    # to 1e-12, not bit for bit: the round-off harness perturbs the model's entries by 1e-14
    # (4.6) by hand for A = Bu = Bw = Cy = 1, Kx = -2, K_w0 = -1, L = [41, 400]:
    # E_eta = [2, 1], A_bar - L C_bar = [[-40, 1], [-400, 0]], Gamma_1 = Bu K_w0 + Bw = 0
    np.testing.assert_allclose(loop.Phi_c, SEC44_PHI, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(loop.Gamma_1, SEC44_G1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(loop.Gamma_2, SEC44_G2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(loop.Delta_xi, SEC44_DXI, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(loop.Delta_w, SEC44_DF, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(loop.E_eta, [[2.0, 1.0]])
    np.testing.assert_allclose(np.sort(loop.eigenvalues.real), [-20, -20, -1], atol=1e-6)
    with pytest.raises(ValueError):
        loop.Phi_c[0, 0] = 0.0


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 3), m=st.integers(1, 2),
       q=st.integers(1, 2))
def test_coupled_loop_is_the_assembled_loop(seed, n, m, q):
    # Property: xi' = Phi_c xi + Gamma_1 w + Gamma_2 w' (4.6) equals the derivative of
    # xi = [x; eta - eta_hat] computed from the plant (4.1), the ESO (3.17a) and the law (4.2).
    assume(q <= n)  # (A_bar, C_bar) observable with y = x needs q <= n (Assumption 3.3)
    rng = np.random.default_rng(seed)
    A, Bu, Bw = rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=(n, q))
    mdl = dobsym.DisturbedModel(A, Bu, Bw, Cy=np.eye(n))
    eso = dobsym.ESO(mdl, 0)
    Kx, Kw, L = rng.normal(size=(m, n)), rng.normal(size=(m, q)), rng.normal(size=(n + q, n))
    lp = dobsym.coupled_loop(mdl, Kx, Kw, eso, L)
    x, eh, w, wd = (rng.normal(size=n), rng.normal(size=n + q), rng.normal(size=q),
                    rng.normal(size=q))
    u = Kx @ eh[:n] + Kw @ eh[n:]
    xdot = A @ x + Bu @ u + Bw @ w
    ehdot = eso.A @ eh + eso.Bu @ u + L @ (x - eso.C @ eh)
    xi = np.concatenate([x, np.concatenate([x, w]) - eh])
    xidot = np.concatenate([xdot, np.concatenate([xdot, wd]) - ehdot])
    np.testing.assert_allclose(lp.Phi_c @ xi + lp.Gamma_1 @ w + lp.Gamma_2 @ wd, xidot,
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(lp.Delta_xi @ xi + lp.Delta_w @ w, xdot, rtol=1e-10, atol=1e-10)


def test_dobc_gains_pass_straight_in(model, eso):
    design = dobsym.dobc(model, gamma=1.0, r=0)
    lp = dobsym.coupled_loop(model, design.Kx, design.Kw[0], eso, L_SEC44)
    np.testing.assert_allclose(lp.Kx, design.Kx)
    np.testing.assert_allclose(lp.Kw0, design.Kw[0])


def test_closed_loop_is_a_deprecated_alias(model, eso, loop):
    # the old names stay for one release: closed_loop warns and builds the same loop (4.6)
    with pytest.warns(DeprecationWarning, match="coupled_loop"):
        old = dobsym.closed_loop(model, -2.0, -1.0, eso, L_SEC44)
    assert isinstance(old, dobsym.CoupledLoop)
    for name in ("L", "Kx", "Kw0", "E_eta", "Phi_c", "Gamma_1", "Gamma_2", "Delta_xi",
                 "Delta_w"):
        np.testing.assert_array_equal(getattr(old, name), getattr(loop, name))
    assert (old.model, old.eso, old.n, old.q, old.size) == (loop.model, loop.eso, loop.n,
                                                             loop.q, loop.size)
    assert dobsym.ClosedLoop is dobsym.CoupledLoop
    assert stab.closed_loop is dobsym.closed_loop and stab.ClosedLoop is stab.CoupledLoop


# --- bad input ---------------------------------------------------------------------------------

def test_coupled_loop_bad_input(model, eso):
    with pytest.raises(ModelError, match="Kx must have 1 columns"):
        dobsym.coupled_loop(model, [[-2.0, 1.0]], -1.0, eso, L_SEC44)
    with pytest.raises(ModelError, match="Kw0 must have 1 columns"):
        dobsym.coupled_loop(model, -2.0, [[-1.0, 0.0]], eso, L_SEC44)
    with pytest.raises(ValueError, match="L must have 2 rows"):
        dobsym.coupled_loop(model, -2.0, -1.0, eso, [[41.0]])
    with pytest.raises(DesignError, match="r = 0"):
        dobsym.coupled_loop(model, -2.0, -1.0, dobsym.ESO(model, 1), [[1.0], [2.0], [3.0]])
    other = model.replace(A=[[2.0]])
    with pytest.raises(ModelError, match="another model"):
        dobsym.coupled_loop(other, -2.0, -1.0, eso, L_SEC44)
    with pytest.raises(TypeError, match="DisturbedModel"):
        dobsym.coupled_loop("model", -2.0, -1.0, eso, L_SEC44)
    with pytest.raises(TypeError, match="ESO"):
        dobsym.coupled_loop(model, -2.0, -1.0, None, L_SEC44)


@pytest.mark.parametrize("field", ["beta_w", "beta_wdot", "beta_dx", "beta_dw"])
@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf")])
def test_bounds_must_be_finite_nonnegative(field, value):
    kw = dict(beta_w=3.0, beta_wdot=1.0, beta_dx=2.0, beta_dw=1.0)
    kw[field] = value
    with pytest.raises(ValueError, match=f"{field} must be finite and >= 0"):
        CouplingBounds(**kw)


def test_bounds_all_zero_refused():
    with pytest.raises(ValueError, match="disturbance is zero"):
        CouplingBounds(beta_w=0.0, beta_wdot=1.0, beta_dx=0.0, beta_dw=0.0)


@pytest.mark.parametrize("rho", [0.0, -1.0, float("nan")])
def test_rho_must_be_positive(loop, rho):
    with pytest.raises(ValueError, match="rho must be finite and > 0"):
        dobsym.stability_certificate(loop, bounds_of(2.0), rho=rho)
    with pytest.raises(ValueError, match="rho must be finite and > 0"):
        dobsym.certify_coupling(loop, bounds_of(2.0), rho=rho)


def test_certificate_bad_input(loop):
    with pytest.raises(TypeError, match="CouplingBounds"):
        dobsym.stability_certificate(loop, (3.0, 1.0, 2.0, 1.0), rho=1.0)
    with pytest.raises(TypeError, match="CoupledLoop"):
        dobsym.stability_certificate("loop", bounds_of(2.0), rho=1.0)
    with pytest.raises(ValueError, match="margin must be"):
        dobsym.stability_certificate(loop, bounds_of(2.0), rho=1.0, margin=0.5)
    with pytest.raises(ValueError, match="deltas must be"):
        dobsym.stability_certificate(loop, bounds_of(2.0), rho=1.0, deltas=[1.0, -1.0])
    with pytest.raises(ValueError, match="delta_inf must be finite and > 0"):
        dobsym.stability_certificate(loop, bounds_of(2.0), rho=1.0, delta_inf=0.0)


def test_lmi_shapes_must_match_the_loop(loop):
    with pytest.raises(ModelError, match=r"P must have 3 rows \(2n \+ q = 3\)"):
        stab.lmi_matrix(loop, bounds_of(2.0), np.eye(2), 1.0, 1.0, 0.0, 1.0)
    with pytest.raises(ModelError, match="P must have 3 rows"):
        dobsym.check_solution(loop, bounds_of(2.0), np.eye(4), 1.0, 1.0, 0.0, 1.0, rho=1.0)


def test_threshold_and_bisection_bad_input(model, eso, loop):
    with pytest.raises(ModelError, match="delta_A must have 1 columns"):
        dobsym.instability_threshold(model, -2.0, -1.0, eso, L_SEC44, [[1.0, 0.0]],
                                     bracket=(0, 20))
    with pytest.raises(ValueError, match="bracket must satisfy lo < hi"):
        dobsym.instability_threshold(model, -2.0, -1.0, eso, L_SEC44, 1.0, bracket=(5, 1))
    with pytest.raises(ValueError, match="stable on the whole bracket"):
        dobsym.instability_threshold(model, -2.0, -1.0, eso, L_SEC44, 1.0, bracket=(0, 10))
    with pytest.raises(ValueError, match="already unstable"):
        dobsym.instability_threshold(model, -2.0, -1.0, eso, L_SEC44, 1.0, bracket=(11, 20))
    with pytest.raises(ValueError, match="lower end"):
        dobsym.max_coupling(loop, bounds_of, rho=1.0, bracket=(10.5, 12.0))
    with pytest.raises(ValueError, match="upper end"):
        dobsym.max_coupling(loop, bounds_of, rho=1.0, bracket=(0.5, 2.0))
    with pytest.raises(ValueError, match="bracket must be a pair"):
        dobsym.max_coupling(loop, bounds_of, rho=1.0, bracket=3.0)


def test_error_kinds_follow_the_policy(model, eso, loop, cert2):
    # dobsym/errors.py: bad options -> OptionError, wrong kinds -> ArgumentTypeError, bad data ->
    # ModelError; each message names the argument
    with pytest.raises(OptionError, match="margin must be"):
        dobsym.stability_certificate(loop, bounds_of(2.0), rho=1.0, margin=0.5)
    with pytest.raises(OptionError, match="deltas must be"):
        dobsym.certify_coupling(loop, bounds_of(2.0), rho=1.0, deltas=["a"])
    with pytest.raises(OptionError, match="samples must be an integer >= 2"):
        dobsym.instability_threshold(model, -2.0, -1.0, eso, L_SEC44, 1.0, bracket=(0, 20),
                                     samples=1)
    with pytest.raises(OptionError, match="tol must be finite and > 0"):
        dobsym.max_coupling(loop, bounds_of, rho=1.0, bracket=(0.5, 2.0), tol=0.0)
    with pytest.raises(ArgumentTypeError, match="bounds_of must be a callable"):
        dobsym.max_coupling(loop, 3.0, rho=1.0, bracket=(0.5, 2.0))
    with pytest.raises(ArgumentTypeError, match=r"bounds_of\(0.5\) must be a dobsym.Coupling"):
        dobsym.max_coupling(loop, lambda b: (b + 1, 1, b, 1), rho=1.0, bracket=(0.5, 2.0))
    with pytest.raises(ArgumentTypeError, match="loop must be a CoupledLoop"):
        dobsym.max_coupling("loop", bounds_of, rho=1.0, bracket=(0.5, 2.0))
    with pytest.raises(ArgumentTypeError, match="loop must be a CoupledLoop"):
        stab.lmi_matrix("loop", bounds_of(2.0), np.eye(3), 1.0, 1.0, 0.0, 1.0)
    with pytest.raises(ArgumentTypeError, match="bounds must be a dobsym.CouplingBounds"):
        stab.lmi_matrix(loop, None, np.eye(3), 1.0, 1.0, 0.0, 1.0)
    with pytest.raises(ModelError, match="tau must be a real number"):
        dobsym.check_solution(loop, bounds_of(2.0), np.eye(3), 1.0, "x", 0.0, 1.0, rho=1.0)
    with pytest.raises(OptionError, match="margin must be finite and >= 0"):
        dobsym.check_solution(loop, bounds_of(2.0), np.eye(3), 1.0, 1.0, 0.0, 1.0, rho=1.0,
                              margin=-1.0)
    # delta = 0 violates Thm 4.2.1 (delta > 0): a result that is not certified, not a crash
    sol = dobsym.check_solution(loop, bounds_of(2.0), np.eye(3), 0.0, 1.0, 0.0, 1.0, rho=1.0)
    assert not sol.lmi_certified and not sol.certified
    with pytest.raises(ModelError, match="direction must be a finite nonzero vector"):
        cert2.attractive.boundary_point([np.nan, 0.0, 0.0])
    with pytest.raises(ModelError, match="xi must"):
        cert2.attractive.value("xi")


# --- Thm 4.2.1 at beta = 2 (Sec. 4.4.2, Table 4.1) ----------------------------------------------

def test_table_4_1_attractive_ellipsoid_at_delta_1_33(table_cert):
    # thesis Table 4.1: P_inf, delta_inf = 1.33, tau_inf = 5.57, gamma_1 = 0, gamma_2 = 1.33
    sol = table_cert.attractive
    assert sol.certified and sol.delta == 1.33
    assert_lmi_holds(sol, 2.0)
    printed = [["45.4", "-248", "2.95"], ["-248", "151e3", "-3.17e3"],
               ["2.95", "-3.17e3", "81.7"]]
    for i in range(3):
        for j in range(3):
            p = printed[i][j]
            # P_12 = -248.6 and P_22 = 151.55e3 agree with the printed -248 and 151e3 to within one
            # unit of the last printed digit, not half a unit: the thesis shows them truncated
            # (its other entries are rounded: 45.385 -> 45.4, 81.67 -> 81.7) or from a nearby
            # point of the nearly flat optimum (P moves by ~3 in P_12 for delta 1.32 -> 1.34).
            slack = 2.0 if p in ("-248", "151e3") else 1.0
            assert abs(sol.P[i, j] - float(p)) <= slack * half_ulp(p), (i, j, sol.P[i, j], p)
    assert abs(sol.tau - 5.57) <= half_ulp("5.57")
    assert abs(sol.gamma_2 - 1.33) <= half_ulp("1.33")
    assert 0.0 <= sol.gamma_1 < 1e-5  # printed 0 (our strict margin keeps it at ~1e-7)
    # (4.10): alpha = lambda_min(P_inf) is the radius of the sphere containing E_inf
    assert sol.level == pytest.approx(1.0, rel=1e-5)  # the normalisation of (4.10)
    assert sol.radius == pytest.approx(np.sqrt(sol.level / np.linalg.eigvalsh(sol.P)[0]), rel=1e-9)


def test_alpha_and_condition_of_the_printed_P0():
    # thesis Table 4.1, numbers from the printed P_0 only: lambda_min = 0.1109 (= alpha, since
    # I <= P is active at the optimum of (4.11)), condition number 121.19
    P = np.array([[float(v) for v in row] for row in P0_PRINTED])
    ev = np.linalg.eigvalsh(P)
    assert abs(ev[0] - ALPHA_TABLE) <= half_ulp("0.111")
    assert ev[-1] / ev[0] == pytest.approx(121.19, abs=0.01)


def test_table_4_1_initial_ellipsoid_is_4_11_as_printed(thesis_e0):
    # thesis Table 4.1: P_0, delta_0 = 0.5, tau_0 = 0.1, gamma_1 = 0, gamma_2 = 0.5, from (4.11)
    # (min gamma, P_0 = alpha P, I <= P <= gamma I) with (4.9) an equality, at alpha = 0.111
    sol = thesis_e0.initial
    assert thesis_e0.feasible and sol.certified and sol.delta == 0.5
    assert sol.alpha == pytest.approx(ALPHA_TABLE, rel=1e-9)
    assert_lmi_holds(sol, 2.0)
    # Every entry to its printed digits. The minimal gamma pins only the extreme eigen-directions
    # of P_0 (the e-block: 13.4, -0.70, 0.15); the x-row (P_00, P_01, P_02) lies in the middle
    # direction, which the optimum leaves free (at alpha = 0.111, P_00 anywhere in ~[0.3, 1.7]);
    # our tie-break (smallest P_0,xx with (4.9) held, i.e. (4.9) as an equality) lands on the
    # printed digits there too: P_00 = 1.019 (printed 1), P_01 = 0.1378 (0.14; it tends to
    # ~0.141 as the face slack 1e-6 goes to 0), P_02 = -0.0521 (-0.052).
    for i in range(3):
        for j in range(3):
            p = P0_PRINTED[i][j]
            assert abs(sol.P[i, j] - float(p)) <= half_ulp(p), (i, j, sol.P[i, j], p)
    assert sol.radius_x == pytest.approx(1.0, abs=1e-5)  # (4.9) as an equality (Sec. 4.3)
    assert abs(sol.tau - 0.1) <= half_ulp("0.1")  # ours 0.0995
    assert abs(sol.gamma_2 - 0.5) <= half_ulp("0.5")
    assert 0.0 <= sol.gamma_1 < 1e-5  # printed 0 (our strict margin keeps it at ~1e-7)
    # condition number: ours 121.08 (= gamma); the printed entries give 121.19
    # (test_alpha_and_condition_of_the_printed_P0), which their rounding leaves uncertain by
    # several units (P_22 = 0.15 +- 0.005 alone moves lambda_min by 3 %)
    cond = np.linalg.cond(sol.P)
    assert round(cond) == 121
    ev = np.linalg.eigvalsh(sol.P / sol.alpha)  # I <= P <= gamma I, P = P_0 / alpha
    assert ev[0] >= 1 - 1e-6 and ev[-1] <= sol.gamma * (1 + 1e-6)
    assert cond == pytest.approx(sol.gamma, rel=1e-4)


def test_4_11_over_alpha_and_the_4_9_recheck_at_the_returned_alpha(loop, thesis_e0):
    # (4.11) with alpha optimised (the default) at the thesis' delta_0 = 0.5. Measured: alpha =
    # 0.0631, gamma = 120.30, tau_0 = 0.0566, P_0 = [1.03, 0.027, -0.045; 0.027, 7.57, -0.399;
    # -0.045, -0.399, 0.0863]: Table 4.1's alpha = 0.111 (gamma 121.08) is not the optimum over
    # alpha; the thesis' sweep of decreasing alpha stopped early, (4.9) being an equality there
    # too (test_table_4_1_initial_ellipsoid_is_4_11_as_printed).
    b = bounds_of(2.0)
    sol = dobsym.stability_certificate(loop, b, rho=1.0, delta_inf=1.33, delta_0=0.5).initial
    assert sol.certified and 0 < sol.alpha < ALPHA_TABLE
    assert sol.gamma < thesis_e0.initial.gamma
    # (4.9) re-checked at the returned alpha: P_0 = alpha P rebuilt from P = P_0 / alpha, by hand
    # (assert_lmi_holds: Schur complement on x) and by check_solution
    P = sol.P / sol.alpha
    ev = np.linalg.eigvalsh(P)
    assert ev[0] >= 1 - 1e-6 and ev[-1] <= sol.gamma * (1 + 1e-6)
    again = dobsym.check_solution(loop, b, sol.alpha * P, sol.delta, sol.tau, sol.gamma_1,
                                  sol.gamma_2, rho=1.0)
    assert again.certified and again.radius_x == pytest.approx(1.0, abs=1e-5)
    assert_lmi_holds(again, 2.0)
    # the one SDP in z = 1 / alpha is the minimum of the 1-D problem in alpha
    for a in (0.8 * sol.alpha, 1.25 * sol.alpha):
        fixed = dobsym.stability_certificate(loop, b, rho=1.0, delta_inf=1.33, delta_0=0.5,
                                             alpha_0=a).initial
        assert fixed.certified and fixed.gamma >= sol.gamma * (1 - 1e-6)


def test_objective_lambda_max_is_the_former_reading(loop, thesis_e0):
    # the convex variant, min lambda_max(P_0) with (4.9) imposed (the default before (4.11) was
    # solved as printed). Its numbers are the pre-change output of `dobsym reproduce stability`
    # (cond(P_0) 413, tau_0 0.0334), pinned here as the option's regression, not thesis values.
    c = dobsym.stability_certificate(loop, bounds_of(2.0), rho=1.0, delta_inf=1.33, delta_0=0.5,
                                     objective_0="lambda_max")
    sol = c.initial
    assert c.feasible and sol.certified and sol.delta == 0.5
    assert_lmi_holds(sol, 2.0)
    assert round(np.linalg.cond(sol.P)) == 413
    assert abs(sol.tau - 0.0334) <= half_ulp("0.0334")
    assert sol.radius_x == pytest.approx(1.0, abs=1e-5)
    assert math.isnan(sol.alpha) and math.isnan(sol.gamma)
    # what it minimises: lambda_max(P_0) below that of (4.11)'s P_0
    assert np.linalg.eigvalsh(sol.P)[-1] < np.linalg.eigvalsh(thesis_e0.initial.P)[-1]


def test_objective_0_and_alpha_0_options(loop):
    b = bounds_of(2.0)
    with pytest.raises(OptionError, match="objective_0 must be one of 'condition', "
                                          "'lambda_max'; got 'cond'"):
        dobsym.stability_certificate(loop, b, rho=1.0, objective_0="cond")
    with pytest.raises(OptionError, match="objective_0 must be one of 'condition', "
                                          "'lambda_max'; got None"):
        dobsym.stability_certificate(loop, b, rho=1.0, objective_0=None)
    with pytest.raises(OptionError, match="alpha_0 must be finite and > 0"):
        dobsym.stability_certificate(loop, b, rho=1.0, alpha_0=0.0)
    with pytest.raises(OptionError, match="alpha_0 applies to objective_0='condition' only"):
        dobsym.stability_certificate(loop, b, rho=1.0, alpha_0=0.1, objective_0="lambda_max")


def test_delta_search_is_flat_around_1_33(cert2, table_cert):
    # thesis Table 4.1 reports delta_inf = 1.33; our 1-D search lands next to it and gains < 0.1 %
    found, fixed = cert2.attractive, table_cert.attractive
    assert 1.25 < found.delta < 1.40
    lam = lambda s: np.linalg.eigvalsh(s.P)[0]  # noqa: E731 - alpha of (4.10)
    assert lam(fixed) <= lam(found) * (1 + 1e-6)
    assert lam(found) <= lam(fixed) * 1.001


def test_beta2_certified_and_lmis_rechecked(cert2, table_cert):
    for c in (cert2, table_cert):
        assert c.feasible and c.status == "certified"
        for sol in (c.attractive, c.initial):
            assert_lmi_holds(sol, 2.0)
    # (4.11): E_0 is the largest initial set whose projection fits B_r: (4.9) is tight
    assert cert2.initial.radius_x == pytest.approx(1.0, abs=1e-5)
    assert cert2.attractive.radius_x < 0.2


def test_trajectories_from_the_boundary_of_E0(cert2):
    # Sec. 4.4.2 / Fig. 4.3: from xi(0) on the boundary of E_0 the true plant (4.12), beta = 2,
    # keeps |x| < 1, stays in E_0 (invariant) and V_inf - 1 decays at least like e^{-delta t}.
    e0, einf = cert2.initial, cert2.attractive
    beta = 2.0
    rng = np.random.default_rng(7)
    dirs = [np.linalg.solve(e0.shape, [1.0, 0, 0]), -np.linalg.solve(e0.shape, [1.0, 0, 0]),
            np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]), *rng.normal(size=(4, 3))]
    t = np.linspace(0.0, 12.0, 3001)

    def rhs(tt, z):  # plant (4.12) + ESO (3.17a) + law (4.14), written from the thesis
        x, xh, wh = z
        u = -2.0 * xh - 1.0 * wh
        return [(1 + beta) * x + u + np.sin(tt), xh + wh + u + 41.0 * (x - xh),
                400.0 * (x - xh)]

    for d in dirs:
        xi0 = e0.boundary_point(d)
        assert e0.value(xi0) == pytest.approx(1.0, rel=1e-12)
        z0 = [xi0[0], xi0[0] - xi0[1], beta * xi0[0] - xi0[2]]
        sol = scipy.integrate.solve_ivp(rhs, (0, t[-1]), z0, t_eval=t, rtol=1e-10, atol=1e-12,
                                        method="LSODA")
        x, xh, wh = sol.y
        xi = np.column_stack([x, x - xh, beta * x + np.sin(t) - wh])
        assert np.max(np.abs(x)) < 1.0 + 1e-9
        assert np.max(e0.value(xi)) <= 1.0 + 1e-6
        v = einf.value(xi)
        bound = 1.0 + max(v[0] - 1.0, 0.0) * np.exp(-einf.delta * t)
        assert np.all(v <= bound * (1 + 1e-6) + 1e-9)
        late = t > 8.0
        assert np.all(x[late] ** 2 * einf.shape_x[0, 0] <= 1.0 + 1e-6)  # inside E_inf^perp
        # the example's simulator gives the same trajectory
        tr = cs.simulate_coupled(beta, xi0, t)
        np.testing.assert_allclose(tr.xi, xi, atol=1e-6)


# --- limits of Sec. 4.4.2 ----------------------------------------------------------------------

def test_instability_threshold_10_17(model, eso):
    b = dobsym.instability_threshold(model, -2.0, -1.0, eso, L_SEC44, 1.0, bracket=(0.0, 20.0))
    assert abs(b - THRESHOLD) <= 0.01

    def hand(beta):  # [x, x_hat, w_hat] with u = -2 x_hat - w_hat on x' = (1 + beta) x + u
        return np.array([[1 + beta, -2, -1], [41, -42, 0], [400, -400, 0]])

    assert np.max(np.linalg.eigvals(hand(b - 1e-3)).real) < 0
    assert np.max(np.linalg.eigvals(hand(b + 1e-3)).real) > 0


def test_without_compensation_stable_only_for_beta_below_1(model, eso):
    # thesis Sec. 4.4.2: u = -2 x stabilises (4.12) only for beta < 1
    b = dobsym.instability_threshold(model, -2.0, 0.0, eso, L_SEC44, 1.0, bracket=(0.0, 20.0))
    assert b == pytest.approx(1.0, abs=1e-9)
    assert (1 + 0.999) - 2 < 0 < (1 + 1.001) - 2  # eigenvalue of x' = (1 + beta - 2) x


def test_lmi_certified_limit_close_to_10_04(loop):
    # thesis Sec. 4.4.2: not certified for beta > 10.04, unstable for beta >= 10.17.
    # Ours: 9.773 with (4.9) (delta ~ 0.27) and 10.16 with (4.8) alone (delta at the bottom of
    # the grid): (4.8) alone certifies up to the true threshold as delta -> 0; the thesis'
    # 10.04 is what (4.8) alone gives at delta ~ 0.15 (see test_limit_of_48_alone_vs_delta).
    lim = dobsym.max_coupling(loop, bounds_of, rho=1.0, bracket=(9.0, 10.3), tol=2e-3)
    lim_nb = dobsym.max_coupling(loop, bounds_of, rho=1.0, bracket=(9.0, 10.3), tol=2e-3,
                                 ball_condition=False)
    b_true = 10.1673  # test_instability_threshold_10_17
    for value in (lim, lim_nb):
        assert value < b_true
        assert abs(value - 10.04) <= 0.3
    assert lim < lim_nb
    chk = dobsym.certify_coupling(loop, bounds_of(lim), rho=1.0)
    assert chk.certified and 0.1 < chk.delta < 0.5
    assert_lmi_holds(chk.solution, lim)
    chk_nb = dobsym.certify_coupling(loop, bounds_of(lim_nb), rho=1.0, ball_condition=False)
    assert chk_nb.certified
    assert_lmi_holds(chk_nb.solution, lim_nb, ball=False)
    assert not dobsym.certify_coupling(loop, bounds_of(lim + 4e-3), rho=1.0).certified


@pytest.mark.parametrize("delta, expected", [(0.1, 10.091), (0.2, 10.019)])
def test_limit_of_48_alone_vs_delta(loop, delta, expected):
    # (4.8) alone at a fixed delta: the certified limit falls as delta grows; it crosses the
    # thesis' 10.04 for delta between 0.1 and 0.2. Expected values from a separate bisection
    # of the raw LMI (exploratory script, Clarabel, 1e-3 resolution).
    lim = dobsym.max_coupling(loop, bounds_of, rho=1.0, bracket=(9.0, 10.3), tol=2e-3,
                              ball_condition=False, deltas=[delta])
    assert abs(lim - expected) < 0.01


def test_solver_optimal_is_not_taken_on_trust(loop):
    # Beyond the instability threshold no P can satisfy (4.8) (a solution would prove
    # stability). At small delta Clarabel still reports "optimal" here; the re-check must reject
    # every such answer (a positive Jacobi-scaled eigenvalue), and the certificate says
    # "infeasible" instead of raising.
    seen_optimal = 0
    for beta in (10.3, 11.0, 12.0):
        prob = _problem._LMIProblem(loop, objective="ball", rho=1.0, eps=1e-6)
        for delta in (1e-5, 1e-4, 1e-3, 0.1):
            sol, _, status = prob.solve(bounds_of(beta), delta)
            if sol is not None:
                seen_optimal += status == "optimal"
                assert not sol.lmi_certified
                M = psi_48(SEC44_PHI, SEC44_G1, SEC44_G2, SEC44_DXI, SEC44_DF, beta, sol.P,
                           sol.delta, sol.tau, sol.gamma_1, sol.gamma_2)
                dm = np.abs(np.diag(M))  # Jacobi scaling; a zero diagonal entry is left unscaled
                d = 1.0 / np.sqrt(np.where(dm > 0, dm, 1.0))
                assert np.linalg.eigvalsh(M * d[:, None] * d[None, :])[-1] > 0
    assert seen_optimal > 0  # the case the re-check exists for (Clarabel 0.x, default tol)
    c = dobsym.stability_certificate(loop, bounds_of(11.0), rho=1.0)
    assert not c.feasible and c.status == "infeasible" and c.initial is None


def test_recheck_rejects_a_certificate_used_beyond_its_bounds(cert2, loop):
    sol = cert2.attractive
    good = dobsym.check_solution(loop, bounds_of(2.0), sol.P, sol.delta, sol.tau, sol.gamma_1,
                                 sol.gamma_2, rho=1.0)
    assert good.lmi_certified
    bad = dobsym.check_solution(loop, bounds_of(10.5), sol.P, sol.delta, sol.tau, sol.gamma_1,
                                sol.gamma_2, rho=1.0)
    assert not bad.lmi_certified and bad.lmi_margin < 0


def test_ball_violated_when_rho_too_small(loop):
    c = dobsym.stability_certificate(loop, bounds_of(2.0), rho=0.05)
    assert not c.feasible and c.status == "ball_violated"
    assert c.attractive.lmi_certified and c.attractive.radius_x > 0.05


def test_uncoupled_disturbance_always_certified(loop):
    # Corollary 4.1 with beta_dx = 0: Phi_c Hurwitz suffices (for a large enough ball)
    b = CouplingBounds(beta_w=1.0, beta_wdot=1.0, beta_dx=0.0, beta_dw=1.0)
    assert dobsym.stability_certificate(loop, b, rho=1.0).feasible


def test_solver_failure_raises(loop, monkeypatch):
    monkeypatch.setattr(_problem._LMIProblem, "solve",
                        lambda self, bounds, delta: (None, float("nan"), "solver_error"))
    with pytest.raises(SolverError, match="Clarabel failed") as exc:
        dobsym.stability_certificate(loop, bounds_of(2.0), rho=1.0, delta_inf=1.0, delta_0=1.0)
    assert "solver_error" in exc.value.status


def test_unstable_phi_c_is_infeasible_result(model, eso):
    lp = dobsym.coupled_loop(model, 0.0, -1.0, eso, L_SEC44)  # A + Bu Kx = 1: not Hurwitz
    c = dobsym.stability_certificate(lp, bounds_of(2.0), rho=1.0)
    assert not c.feasible and "Hurwitz" in c.message


def test_reproduce_writes_figure_and_table(tmp_path):
    text = cs.reproduce(tmp_path, progress=lambda f, m="": None)
    assert (tmp_path / "fig_4_3.png").stat().st_size > 10_000
    md = (tmp_path / "stability_table.md").read_text()
    # Markdown tables, not a fenced text block: every table row has the header's cell count
    assert "```" not in md and md.startswith("# Sec. 4.4.2")
    tables = [t for t in md.split("\n\n") if t.startswith("| ")]
    assert len(tables) == 3
    for t in tables:
        rows = [[c.strip() for c in r.strip().strip("|").split("|")] for r in t.splitlines()]
        assert rows[1] == ["---"] * len(rows[0])
        assert all(len(r) == len(rows[0]) for r in rows)
    # ours to the 2 decimals the thesis prints, beside its 10.17
    assert re.search(r"\| instability threshold \(eigenvalues of the loop\) \| 10\.1[67]\d* "
                     r"\| 10\.17 \|", md)
    assert "| P_0 | " in md and "| [1, 0.14, -0.052; 0.14, 13.4, -0.7; -0.052, -0.7, 0.15] |" in md
    assert "10.17" in text and "10.04" in text
    # E_0 of Table 4.1 from (4.11) as printed, beside the thesis' P_0, tau_0 and cond(P_0)
    assert "cond(P_0)" in text and "alpha 0.111" in text
    assert "thesis [1, 0.14, -0.052; 0.14, 13.4, -0.7; -0.052, -0.7, 0.15]" in text
    data = json.loads((tmp_path / "stability.json").read_text())
    assert data["table_4_1"]["0"]["alpha"] == pytest.approx(ALPHA_TABLE, rel=1e-9)


def test_fig_4_3_starts_on_the_boundary_of_the_table_E0(thesis_e0):
    # Sec. 4.4.2 / Fig. 4.3: the study's trajectories start on the boundary of Table 4.1's E_0
    # ((4.11) at delta_0 = 0.5, alpha = 0.111); (4.9) being an equality, the x-extreme points of
    # E_0 are x(0) = +-1 (rho)
    st_ = cs.stability_study()
    e0 = st_.table_certificate.initial
    np.testing.assert_allclose(e0.P, thesis_e0.initial.P, rtol=1e-6, atol=1e-9)
    assert len(st_.trajectories) == 3
    for tr in st_.trajectories:
        assert e0.value(tr.xi[0]) == pytest.approx(1.0, rel=1e-9)
        assert np.max(np.abs(tr.x)) < 1.0 + 1e-6
    x0 = sorted(tr.x[0, 0] for tr in st_.trajectories[:2])
    np.testing.assert_allclose(x0, [-1.0, 1.0], atol=1e-5)
