"""Optimal DOBC of Thm 3.3.1 (eqs. 3.2, 3.10, 3.12) and the rejection baseline (3.24)/(3.29)."""

from __future__ import annotations

import warnings
from decimal import Decimal

import casadi as ca
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import dobsym
from dobsym import DesignError, DisturbedModel

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics


def half_ulp(printed: str) -> float:
    """Half a unit in the last printed digit of a number as printed in the thesis."""
    exp = Decimal(printed).as_tuple().exponent
    return 0.5 * 10.0 ** int(exp)


def assert_printed(values, printed: list[str], slack: float = 1.0) -> None:
    values = np.asarray(values, dtype=float).reshape(-1)
    assert values.size == len(printed)
    for v, p in zip(values, printed, strict=True):
        tol = slack * half_ulp(p) * (1 + 1e-9)
        assert abs(v - float(p)) <= tol, f"{v!r} does not round to the printed {p}"


# --- thesis Sec. 3.5.2 (MAGLEV, gamma = 0.1, R = 1, C1 = I3, r = 2) ---------------------------

def test_maglev_gains_to_printed_digits(maglev_case, maglev_design):
    d = maglev_design
    assert_printed(d.Kx, ["-60.58", "591.18", "40061"])
    assert_printed(d.Kw[0], ["-0.098", "30.63", "-529.13"])
    assert_printed(d.Kw[1], ["0.17", "-0.4", "-137.5"])
    assert_printed(d.Kw[2], ["0.007", "-0.105", "-4.08"])
    rej = dobsym.rejection_gain(maglev_case.model, d.Kx, [0, 0, 1])
    assert_printed(rej, ["-2.1", "35.97", "742.16"])
    assert d.are_residual < 1e-12


# --- thesis Sec. 3.6.1 (glucose, gamma = 1e-4, R = 1, r = 2) ----------------------------------

def test_glucose_gains_to_printed_digits(glucose_case, glucose_design):
    d = glucose_design
    assert_printed(d.Kx, ["-23.255", "-22.434", "-31920", "3.0263"])
    assert_printed(d.Kw[0], ["1945.3"])
    assert_printed(d.Kw[2], ["4.438e7"])
    # K_w,1: dobsym gives 3.49447e5, which rounds to 3.494e5, not to the printed 3.495e5; the
    # printed value is the double rounding 3.49447 -> 3.4945 -> 3.495 (the other gains, computed
    # from the same S and Acl, all match). Checked to one unit in the last printed digit.
    assert_printed(d.Kw[1], ["3.495e5"], slack=2.0)
    assert abs(float(d.Kw[1][0, 0]) - 3.49447e5) < 1.0
    rej = dobsym.rejection_gain(glucose_case.model, d.Kx, glucose_case.model.Cz)
    assert_printed(rej, ["25790"])


def test_shapes_and_casadi_function(maglev_design):
    d = maglev_design
    n, q, m = 3, 3, 1
    assert d.Kx.shape == (m, n) and d.Kv.shape == (m, n)
    assert d.Phi.shape == (n, 3 * q) and d.K.shape == (m, n + 3 * q)
    assert len(d.Kw) == 3 and all(k.shape == (m, q) for k in d.Kw)
    np.testing.assert_allclose(d.K[:, n:], np.hstack(d.Kw))
    f = d.function()
    assert f.name() == "dobc" and f.name_in() == ["x_hat", "w_r"] and f.name_out() == ["u"]
    assert isinstance(f, ca.Function) and f.is_a("SXFunction")
    rng = np.random.default_rng(0)
    x, w = rng.normal(size=n), rng.normal(size=3 * q)
    np.testing.assert_allclose(np.array(f(x, w)).ravel(), d.u(x, w), rtol=1e-13)
    np.testing.assert_allclose(d.u(x, w.reshape(3, q)), d.Kx @ x + sum(
        d.Kw[i] @ w[i * q:(i + 1) * q] for i in range(3)), rtol=1e-12)


def test_lqr_when_bw_is_zero():
    # With Bw = 0 the design is the LQR (2.11).
    A = np.array([[0.0, 1.0], [2.0, -1.0]])
    B = np.array([[0.0], [1.0]])
    G = DisturbedModel(A, B, np.zeros((2, 1)), Cz=[[1.0, 0.0]])
    d = dobsym.dobc(G, gamma=0.5, R=2.0, r=3)
    S = scipy.linalg.solve_continuous_are(A, B, np.array([[1.0, 0], [0, 0]]), np.array([[1.0]]))
    np.testing.assert_allclose(d.S, S, rtol=1e-12)
    np.testing.assert_allclose(d.Kx, -(B.T @ S) / 1.0, rtol=1e-12)
    np.testing.assert_array_equal(d.Phi, 0)
    assert all(np.all(k == 0) for k in d.Kw)


# --- property tests on random MIMO systems -----------------------------------------------------

@st.composite
def systems(draw):
    n = draw(st.integers(1, 8))
    m = draw(st.integers(1, 3))
    q = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    Bu = rng.normal(size=(n, m))
    Bw = rng.normal(size=(n, q))
    Cz = rng.normal(size=(draw(st.integers(1, n)), n))
    ctrb = np.hstack([np.linalg.matrix_power(A, k) @ Bu for k in range(n)])
    obsv = np.vstack([Cz @ np.linalg.matrix_power(A, k) for k in range(n)])
    assume(np.linalg.svd(ctrb, compute_uv=False)[-1] > 1e-3)
    assume(np.linalg.svd(obsv, compute_uv=False)[-1] > 1e-3)
    gamma = draw(st.floats(1e-2, 10.0))
    r = draw(st.integers(0, 4))
    return DisturbedModel(A, Bu, Bw, Cz=Cz), gamma, r


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(systems())
def test_property_are_residual_and_phi_chain(sys_):
    G, gamma, r = sys_
    d = dobsym.dobc(G, gamma, r=r)
    assert d.are_residual < 1e-8
    assert np.max(np.linalg.eigvals(d.Acl).real) < 0
    q = G.q
    blocks = [d.Phi[:, i * q:(i + 1) * q] for i in range(r + 1)]
    scale = np.linalg.norm(d.S @ G.Bw) + 1e-300
    # (-Acl^T) Phi_0 = S Bw and (-Acl^T) Phi_{i+1} = Phi_i   (3.12)
    np.testing.assert_allclose(-d.Acl.T @ blocks[0], d.S @ G.Bw, atol=1e-8 * scale)
    for i in range(r):
        bscale = np.linalg.norm(blocks[i]) + 1e-300
        np.testing.assert_allclose(-d.Acl.T @ blocks[i + 1], blocks[i], atol=1e-8 * bscale)


def preview_by_quadrature(d, x, w_of_s):
    """(3.9) at t = 0, evaluated independently by composite Gauss-Legendre quadrature of
    int_0^inf e^{Acl^T s} S Bw w(s) ds over geometric panels (the exponential by an
    eigendecomposition, vectorized over the nodes)."""
    SB = d.S @ d.model.Bw
    lam, V = np.linalg.eig(d.Acl.T)
    Vinv_SB = np.linalg.solve(V, SB)
    decay, fastest = np.min(-lam.real), np.max(np.abs(lam))
    # panels no longer than 2 / max|eig| (so e^{lambda s} is smooth on each) out to 80 of the
    # slowest time constants, refined geometrically near s = 0
    t_end = 80.0 / decay
    edges = np.unique(np.concatenate([
        np.geomspace(1e-3 / fastest, 2.0 / fastest, 12),
        np.arange(0.0, t_end + 2.0 / fastest, 2.0 / fastest),
    ]))
    xg, wg = np.polynomial.legendre.leggauss(16)
    a, b = edges[:-1, None], edges[1:, None]
    s = (0.5 * (b - a) * xg + 0.5 * (b + a)).ravel()
    weights = (0.5 * (b - a) * wg).ravel()
    W = np.array([w_of_s(si) for si in s])  # (nodes, q)
    Y = np.exp(np.outer(s, lam)) * (W @ Vinv_SB.T)  # (nodes, n): e^{Lambda s} V^-1 S Bw w(s)
    v = V @ (weights @ Y)
    return d.Kx @ x + d.Kv @ v.real


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(systems(), st.integers(0, 2**32 - 1))
def test_property_polynomial_disturbance_is_exact(sys_, seed):
    # For w a polynomial of degree <= r, O_r = 0 and the truncated law (3.10) equals (3.9).
    G, gamma, r = sys_
    d = dobsym.dobc(G, gamma, r=r)
    assume(np.min(-np.linalg.eigvals(d.Acl).real) > 1e-2)
    rng = np.random.default_rng(seed)
    coeffs = rng.normal(size=(r + 1, G.q))  # w(s) = sum_k c_k s^k / k!
    fact = np.array([float(np.prod(np.arange(1, k + 1))) for k in range(r + 1)])

    def w_of_s(s):
        return sum(coeffs[k] * np.power(s, k) / fact[k] for k in range(r + 1))

    # derivatives at 0: w^{(i)}(0) = c_i
    x = rng.normal(size=G.n)
    u_trunc = d.u(x, coeffs.reshape(-1))
    u_exact = preview_by_quadrature(d, x, w_of_s)
    scale = np.linalg.norm(d.Kx @ x) + np.linalg.norm(u_exact) + 1e-12
    np.testing.assert_allclose(u_trunc, u_exact, atol=1e-7 * scale)


def test_polynomial_disturbance_maglev_r2(maglev_design):
    # The same property on the thesis' MAGLEV design: quadratic w in all three channels.
    d = maglev_design
    c = np.array([[0.1, -0.2, 0.05], [0.3, 0.1, -0.1], [-0.5, 0.2, 0.4]])
    x = np.array([0.01, -0.002, 0.001])
    u_exact = preview_by_quadrature(d, x, lambda s: c[0] + c[1] * s + c[2] * s**2 / 2)
    np.testing.assert_allclose(d.u(x, c.reshape(-1)), u_exact, rtol=1e-8)


def test_truncation_bound_3_16(maglev_design):
    d = maglev_design
    # mu = int_0^inf ||e^{Acl^T s} S Bw|| ds by an independent fine trapezoidal sum
    # (stepping e^{Acl^T ds} by repeated multiplication, Simpson's rule on 40001 points)
    s = np.linspace(0, 40.0 / np.min(-np.linalg.eigvals(d.Acl).real), 40001)
    E = scipy.linalg.expm(d.Acl.T * (s[1] - s[0]))
    X = d.S @ d.model.Bw
    norms = np.empty(s.size)
    for k in range(s.size):
        norms[k] = np.linalg.norm(X, 2)
        X = E @ X
    mu_ref = scipy.integrate.simpson(norms, x=s)
    assert d.mu() == pytest.approx(mu_ref, rel=1e-5)
    G = d.Kv @ np.linalg.matrix_power(np.linalg.inv(-d.Acl.T), 3)  # test-side reference only
    assert d.truncation_bound(2.0) == pytest.approx(mu_ref * np.linalg.norm(G, 2) * 2.0,
                                                    rel=1e-5)
    assert d.truncation_bound(0.0) == 0.0
    with pytest.raises(ValueError, match="eps must be finite and >= 0"):
        d.truncation_bound(-1.0)


# --- bad inputs ---------------------------------------------------------------------------------

def test_bad_gamma_R_r(maglev_case):
    G = maglev_case.model
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="gamma must be finite and > 0"):
            dobsym.dobc(G, bad)
    with pytest.raises(ValueError, match="gamma must be a positive real number"):
        dobsym.dobc(G, "x")
    for bad_r in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="r must be a non-negative integer"):
            dobsym.dobc(G, 0.1, r=bad_r)
    G2 = DisturbedModel(np.eye(2), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="R must be symmetric"):
        dobsym.dobc(G2, 1.0, R=[[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ValueError, match="R must be positive definite"):
        dobsym.dobc(G2, 1.0, R=[[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(ValueError, match=r"R must have 2 rows \(m = 2\)"):
        dobsym.dobc(G2, 1.0, R=np.eye(3))
    with pytest.raises(ValueError, match="a scalar R needs m = 1"):
        dobsym.dobc(G2, 1.0, R=2.0)
    with pytest.raises(TypeError, match="model must be a DisturbedModel"):
        dobsym.dobc("maglev", 1.0)


def test_not_stabilizable_names_the_mode():
    # mode at +2 is not reachable from u
    G = DisturbedModel(np.diag([-1.0, 2.0]), [[1.0], [0.0]], [[0.0], [1.0]])
    with pytest.raises(DesignError, match=r"\(A, Bu\) is not stabilizable.*lambda = 2"):
        dobsym.dobc(G, 1.0)


def test_not_detectable_names_the_mode():
    # mode at +0.5 is invisible in z = Cz x
    G = DisturbedModel(np.diag([-1.0, 0.5]), np.eye(2), [[0.0], [1.0]], Cz=[[1.0, 0.0]])
    with pytest.raises(DesignError, match=r"\(A, Cz\) is not detectable.*lambda = 0.5"):
        dobsym.dobc(G, 1.0)


def test_stable_unobservable_mode_is_fine():
    G = DisturbedModel(np.diag([-1.0, 0.5]), np.eye(2), [[0.0], [1.0]], Cz=[[0.0, 1.0]])
    dobsym.dobc(G, 1.0)  # the unobservable mode at -1 is stable: detectable


def test_rejection_gain_bad_theta(maglev_case, maglev_design):
    with pytest.raises(dobsym.ModelError, match=r"Theta must have 3 columns \(n = 3\)"):
        dobsym.rejection_gain(maglev_case.model, maglev_design.Kx, [0, 1])
    with pytest.raises(dobsym.ModelError, match=r"Kx must have 1 rows \(m = 1\)"):
        dobsym.rejection_gain(maglev_case.model, np.zeros((2, 3)), [0, 0, 1])
    with pytest.raises(DesignError, match="Hurwitz"):
        dobsym.rejection_gain(maglev_case.model, np.zeros((1, 3)), [0, 0, 1])


def test_no_warning_without_bandwidth(maglev_case):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dobsym.dobc(maglev_case.model, 0.1, r=2)


def test_not_stabilizable_complex_pair_among_stable_modes():
    # an unstable oscillatory pair (0.3 +- 2j) that u cannot reach, beside reachable stable modes
    A = scipy.linalg.block_diag([[-1.0, 4.0], [-4.0, -1.0]], [[0.3, 2.0], [-2.0, 0.3]], -5.0)
    Bu = np.array([[1.0], [0.0], [0.0], [0.0], [1.0]])
    G = DisturbedModel(A, Bu, np.ones((5, 1)))
    with pytest.raises(DesignError, match=r"not stabilizable.*lambda = 0\.3[+-]2j"):
        dobsym.dobc(G, 1.0)
