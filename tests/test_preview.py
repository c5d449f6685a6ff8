"""Tests of the preview-optimal law (3.9) and of the truncation behind Thm 3.3.1."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.integrate
from _signals import mimo_model, multisine

import dobsym
from dobsym import ModelError

SQ2 = math.sqrt(2.0)


# ------------------------------------------------------------------------------------------
# plants and disturbances
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scalar():
    # x' = x + u + w, gamma = R = 1: S = 1 + sqrt 2, Kx = -(1 + sqrt 2), Acl = -sqrt 2
    # (2 S - S^2 + 1 = 0), Kv = -1; the example for the divergent regime.
    return dobsym.DisturbedModel(A=1.0, Bu=1.0, Bw=1.0)




# ------------------------------------------------------------------------------------------
# (3.9) against closed forms
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("omega", [0.5, 2.0])
def test_scalar_sinusoid_closed_form(scalar, omega):
    # For w = sin(omega t): v(t) = S Im(e^{j omega t} / (sqrt2 - j omega)) (integral of (3.9)
    # with Acl = -sqrt 2), so u_gamma = -S x - v.
    d = dobsym.dobc(scalar, 1.0)
    S = 1 + SQ2
    for t, x in [(0.0, 0.0), (0.3, 0.2), (2.7, -1.5)]:
        p = dobsym.preview_control(d, [x], lambda s: [np.sin(omega * s)], t)
        v = S * np.imag(np.exp(1j * omega * t) / (SQ2 - 1j * omega))
        assert p.u.shape == (1,)
        assert p.u[0] == pytest.approx(-S * x - v, rel=1e-10, abs=1e-12)
        assert p.feedback[0] == pytest.approx(-S * x, abs=1e-12)
        assert p.tail_bound < 1e-10
        assert p.quadrature_error < 1e-9


def test_constant_disturbance_closed_form(scalar):
    # w = 1: v = S / sqrt 2 and u = -S x - S / sqrt 2.
    d = dobsym.dobc(scalar, 1.0)
    p = dobsym.preview_control(d, [0.4], lambda s: 1.0)
    S = 1 + SQ2
    assert p.u[0] == pytest.approx(-S * 0.4 - S / SQ2, rel=1e-11)


def test_zero_disturbance_is_lqr(maglev_design):
    # Sec. 3.2: without disturbance (3.9) reduces to the LQR u = Kx x (2.11).
    x = np.array([0.3, -0.01, 2e-3])
    p = dobsym.preview_control(maglev_design, x, lambda t: np.zeros(3))
    np.testing.assert_allclose(p.u, maglev_design.Kx @ x, rtol=1e-14)
    np.testing.assert_array_equal(p.feedforward, 0.0)


def test_samples_equal_callable(scalar):
    # Samples are read as the linear interpolant: O(h^2) from the smooth callable.
    d = dobsym.dobc(scalar, 1.0)
    w = lambda s: [np.sin(0.7 * s)]  # noqa: E731
    ref = dobsym.preview_control(d, [0.1], w, 0.25).u[0]
    errs = []
    for n in (200, 800):
        ts = np.linspace(0.0, 40.0, n + 1)
        p = dobsym.preview_control(d, [0.1], (ts, np.sin(0.7 * ts)), 0.25)
        errs.append(abs(p.u[0] - ref))
        # interpolation error <= h^2/8 max|w''| = h^2 0.49/8, times |Kv| mu = S/sqrt2
        assert errs[-1] <= (40.0 / n) ** 2 * 0.49 / 8 * (1 + SQ2) / SQ2
    assert errs[1] < errs[0] / 10  # second order: 16x in theory


def test_short_samples_tail_bound(scalar):
    # Samples ending early truncate the horizon; tail_bound must cover what is lost.
    d = dobsym.dobc(scalar, 1.0)
    ts = np.linspace(0.0, 2.0, 2001)
    p = dobsym.preview_control(d, [0.0], (ts, np.ones_like(ts)), 0.5)
    S = 1 + SQ2
    exact = -S / SQ2
    assert p.horizon == pytest.approx(1.5)
    lost = abs(p.u[0] - exact)
    assert lost > 1e-3  # the truncation is visible ...
    assert lost <= p.tail_bound  # ... and bounded


def test_finite_horizon_is_3_8(scalar):
    # horizon = T - t gives v of (3.8) over [t, T]: S (1 - e^{-sqrt2 H}) / sqrt 2 for w = 1.
    d = dobsym.dobc(scalar, 1.0)
    S = 1 + SQ2
    p = dobsym.preview_control(d, [0.0], lambda s: 1.0, horizon=0.5)
    assert p.v[0] == pytest.approx(S * (1 - math.exp(-SQ2 * 0.5)) / SQ2, rel=1e-11)


# ------------------------------------------------------------------------------------------
# Thm 3.3.1: exact for polynomials of degree <= r
# ------------------------------------------------------------------------------------------
def poly_w(coeffs: np.ndarray):
    """w(t) = sum_i coeffs[i] t^i (coeffs: (deg+1, q)) and its exact derivatives."""
    c = np.asarray(coeffs, dtype=float)
    deg = c.shape[0] - 1

    def deriv(t: float, k: int) -> np.ndarray:
        out = np.zeros(c.shape[1])
        for i in range(k, deg + 1):
            out += c[i] * math.factorial(i) / math.factorial(i - k) * t ** (i - k)
        return out

    return (lambda t: deriv(t, 0)), deriv


@pytest.mark.parametrize("case", ["maglev", "mimo"])
@pytest.mark.parametrize("r", [0, 1, 2, 3])
def test_truncation_exact_for_polynomials(case, r, maglev_case):
    model = maglev_case.model if case == "maglev" else mimo_model()
    gamma = 0.1 if case == "maglev" else 1.0
    d = dobsym.dobc(model, gamma, r=r)
    rng = np.random.default_rng(r)
    q = model.q
    scale = np.array([1.0, 0.1, 1e-3]) if case == "maglev" else np.ones(q)
    coeffs = rng.normal(size=(r + 2, q)) * scale * 0.5 ** np.arange(r + 2)[:, None]
    x = rng.normal(size=model.n) * (scale if case == "maglev" else 1.0)
    t = 0.4
    # degree r: the DOBC (3.10) with exact derivatives is exact (O_r = 0)
    w, deriv = poly_w(coeffs[: r + 1])
    p = dobsym.preview_control(d, x, w, t)
    u_r = d.u(x, np.array([deriv(t, k) for k in range(r + 1)]))
    np.testing.assert_allclose(u_r, p.u, rtol=1e-9, atol=1e-9 * np.abs(p.u).max())
    # degree r + 1: the error is exactly the next term of (3.15), Kv Phi_{r+1} w^{(r+1)}
    w1, deriv1 = poly_w(coeffs)
    p1 = dobsym.preview_control(d, x, w1, t)
    u1 = d.u(x, np.array([deriv1(t, k) for k in range(r + 1)]))
    next_term = dobsym.dobc(model, gamma, r=r + 1).Kw[r + 1] @ deriv1(t, r + 1)
    assert np.abs(next_term).max() > 1e-6 * np.abs(p1.u).max()
    np.testing.assert_allclose(p1.u - u1, next_term, rtol=1e-7,
                               atol=1e-9 * np.abs(p1.u).max())


# ------------------------------------------------------------------------------------------
# convergence of the truncation (item 5)
# ------------------------------------------------------------------------------------------
def test_convergence_bandwidth_scalar(scalar):
    # Acl = -sqrt 2 (closed form above) so the bandwidth min|eig(Acl)| is sqrt 2.
    d = dobsym.dobc(scalar, 1.0)
    assert d.convergence_bandwidth == pytest.approx(SQ2, rel=1e-12)


def test_convergence_bandwidth_maglev(maglev_design):
    # MAGLEV, gamma = 0.1 (Sec. 3.5.2): eig(Acl) ~ -19.30, -7.154 +- 16.95j -> 18.40
    # (rounded values of our own design; the thesis does not list eig(Acl)).
    assert maglev_design.convergence_bandwidth == pytest.approx(
        abs(complex(-7.15397, 16.94901)), rel=1e-5
    )


def _max_truncation_errors(d_factory, model, gamma, w, w_r, t_grid, x_of_t, r_max=4):
    errs = []
    for r in range(r_max + 1):
        d = d_factory(model, gamma, r)
        e = 0.0
        for t in t_grid:
            x = x_of_t(t)
            p = dobsym.preview_control(d, x, w, t)
            e = max(e, float(np.linalg.norm(d.u(x, w_r(t, r)) - p.u)))
        errs.append(e)
    return errs


def test_slow_sinusoid_converges_within_bound_scalar(scalar):
    # omega = 0.5 < sqrt 2: |O_r| = (omega / sqrt2)^{r+1} S / |sqrt2 - j omega| decreases in r
    # and the bound (3.16) reads S omega^{r+1} / sqrt2^{r+2} (mu = S / sqrt2).
    omega = 0.5
    w, w_r = multisine([[1.0]], [[omega]], [[0.0]])
    t_grid = np.linspace(0.0, 2 * np.pi / omega, 17)
    errs = _max_truncation_errors(
        lambda m, g, r: dobsym.dobc(m, g, r=r), scalar, 1.0, w, w_r, t_grid, lambda t: [0.3]
    )
    S = 1 + SQ2
    for r, e in enumerate(errs):
        amplitude = S * (omega / SQ2) ** (r + 1) / abs(SQ2 - 1j * omega)
        # 16 samples per period: the nearest one is within pi/16 of the peak
        assert amplitude * math.cos(math.pi / 16) <= e <= amplitude * (1 + 1e-8)
        bound = dobsym.dobc(scalar, 1.0, r=r).truncation_bound(omega ** (r + 1))
        assert bound == pytest.approx(S * omega ** (r + 1) / SQ2 ** (r + 2), rel=1e-6)
        assert e <= bound
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False))


def test_slow_multisine_converges_within_bound_mimo():
    model = mimo_model()
    d0 = dobsym.dobc(model, 1.0)
    bw = d0.convergence_bandwidth
    freqs = np.array([[0.2, 0.35], [0.25, 0.3]]) * bw
    amps = np.array([[1.0, 0.5], [0.7, 0.4]])
    w, w_r = multisine(amps, freqs, [[0.0, 1.0], [0.5, 2.0]])
    t_grid = np.linspace(0.0, 10.0 / bw, 7)
    designs = {r: dobsym.dobc(model, 1.0, r=r) for r in range(5)}
    errs = _max_truncation_errors(
        lambda m, g, r: designs[r], model, 1.0, w, w_r, t_grid, lambda t: np.ones(4)
    )
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False)), errs
    mu = d0.mu()
    for r, e in enumerate(errs):
        # eps_{r+1} >= sup ||w^{(r+1)}||_2 (triangle inequality over the sines)
        eps = float(np.linalg.norm(np.sum(amps * freqs ** (r + 1), axis=1)))
        d = designs[r]
        # (3.16) with mu of (3.16) computed once (DOBC.mu is the slow adaptive reference)
        P = np.linalg.matrix_power(-d.Acl.T, r + 1)
        KvG = np.linalg.solve(P.T, d.Kv.T).T  # Kv (-Acl^T)^{-(r+1)}
        bound = mu * np.linalg.norm(KvG, 2) * eps
        assert e <= bound


def test_fast_sinusoid_diverges_and_warns(scalar):
    # omega = 2 > sqrt 2 (the example): the error grows with r ...
    omega = 2.0
    w, w_r = multisine([[1.0]], [[omega]], [[0.0]])
    t_grid = np.linspace(0.0, np.pi, 9)
    errs = _max_truncation_errors(
        lambda m, g, r: dobsym.dobc(m, g, r=r), scalar, 1.0, w, w_r, t_grid, lambda t: [0.0]
    )
    assert all(b > a for a, b in zip(errs, errs[1:], strict=False)), errs
    S = 1 + SQ2
    amplitude = S * (omega / SQ2) ** 5 / abs(SQ2 - 1j * omega)
    assert amplitude * math.cos(math.pi / 8) <= errs[4] <= amplitude * (1 + 1e-8)
    # ... and dobc warns when told the disturbance bandwidth
    with pytest.warns(RuntimeWarning, match="exceeds the DOBC's convergence bandwidth"):
        dobsym.dobc(scalar, 1.0, r=2, disturbance_bandwidth=omega)


def test_no_warning_below_bandwidth(scalar):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = dobsym.dobc(scalar, 1.0, r=2, disturbance_bandwidth=0.5)
    assert d.r == 2


def test_bandwidth_warning_points_at_caller(scalar):
    with pytest.warns(RuntimeWarning) as rec:
        dobsym.dobc(scalar, 1.0, disturbance_bandwidth=3.0)
    assert rec[0].filename == __file__  # stacklevel=2


def test_bad_disturbance_bandwidth(scalar):
    with pytest.raises(ValueError, match="disturbance_bandwidth must be finite and >= 0"):
        dobsym.dobc(scalar, 1.0, disturbance_bandwidth=-1.0)
    with pytest.raises(ValueError, match="disturbance_bandwidth must be finite"):
        dobsym.dobc(scalar, 1.0, disturbance_bandwidth=float("nan"))


# ------------------------------------------------------------------------------------------
# closed loop of (3.9)
# ------------------------------------------------------------------------------------------
def test_trajectory_scalar_closed_form(scalar):
    # Independent reference: x' = x + u + w with u = -S x - v(t), v in closed form.
    d = dobsym.dobc(scalar, 1.0)
    omega, S = 0.8, 1 + SQ2
    w = lambda s: [np.sin(omega * s)]  # noqa: E731

    def v(t):
        return S * np.imag(np.exp(1j * omega * t) / (SQ2 - 1j * omega))

    t = np.linspace(0.0, 6.0, 121)
    ref = scipy.integrate.solve_ivp(
        lambda t, x: [x[0] + (-S * x[0] - v(t)) + np.sin(omega * t)], (0, 6), [1.0],
        t_eval=t, rtol=1e-12, atol=1e-14,
    )
    tr = dobsym.preview_control_trajectory(d, [1.0], w, t)
    assert tr.x.shape == (121, 1) and tr.u.shape == (121, 1) and tr.v.shape == (121, 1)
    np.testing.assert_allclose(tr.x[:, 0], ref.y[0], atol=1e-10)
    np.testing.assert_allclose(tr.u[:, 0], -S * ref.y[0] - v(t), atol=1e-9)


def test_trajectory_is_receding_horizon(maglev_design, maglev_case):
    # At every instant, u equals (3.9) evaluated afresh from the current state.
    w, _ = multisine([[1.0, 0.3], [0.1, 0.0], [1e-3, 0.0]],
                     [[1.0, 2.3], [1.7, 1.0], [0.9, 1.0]], np.zeros((3, 2)))
    t = np.linspace(0.0, 1.0, 101)
    tr = dobsym.preview_control_trajectory(maglev_design, [0.1, 0.0, 1e-3], w, t)
    for k in (0, 37, 100):
        p = dobsym.preview_control(maglev_design, tr.x[k], w, t[k])
        np.testing.assert_allclose(tr.u[k], p.u, rtol=1e-9)
    assert not tr.x.flags.writeable


def test_trajectory_with_samples_ending_at_window(scalar):
    # Samples that end with the window: the tail beyond is unknown and bounded, not an error.
    d = dobsym.dobc(scalar, 1.0)
    ts = np.linspace(0.0, 10.0, 2001)
    tr = dobsym.preview_control_trajectory(d, [0.0], (ts, np.ones_like(ts)), ts[::100])
    S = 1 + SQ2
    assert tr.v[-1, 0] == 0.0
    assert tr.v[0, 0] == pytest.approx(S * (1 - math.exp(-SQ2 * 10.0)) / SQ2, rel=1e-9)
    # |Kv| mu sup|w| = S / sqrt2, plus the documented 1e-6 safety margin on mu
    assert S / SQ2 <= tr.tail_bound <= S / SQ2 * (1 + 2e-6)


def test_preview_law_between_grid_points(maglev_design):
    w, _ = multisine([[1.0], [0.1], [1e-3]], [[1.3], [0.7], [2.0]], np.zeros((3, 1)))
    law = dobsym.preview_law(maglev_design, w, (0.0, 1.0), steps=10)
    x = np.array([0.05, 0.01, -1e-3])
    for t in (0.0, 0.033, 0.5, 0.91, 1.0):
        np.testing.assert_allclose(
            law(t, x), dobsym.preview_control(maglev_design, x, w, t).u, rtol=1e-9
        )
    with pytest.raises(ValueError, match="outside the law's window"):
        law(1.5, x)


# ------------------------------------------------------------------------------------------
# bad input
# ------------------------------------------------------------------------------------------
def test_bad_w_dimension(maglev_design):
    with pytest.raises(ModelError, match="must return q = 3 values; got shape \\(2,\\)"):
        dobsym.preview_control(maglev_design, np.zeros(3), lambda t: [0.0, 1.0])


def test_bad_w_nonfinite(maglev_design):
    with pytest.raises(ModelError, match="w\\(t\\) must be finite"):
        dobsym.preview_control(
            maglev_design, np.zeros(3), lambda t: [0.0, 0.0, np.nan if t > 0.1 else 0.0]
        )


def test_bad_w_samples(maglev_design):
    ts = np.linspace(0, 1, 11)
    with pytest.raises(ModelError, match="samples must have shape \\(len\\(t_samples\\), q\\)"):
        dobsym.preview_control(maglev_design, np.zeros(3), (ts, np.zeros((11, 2))))
    with pytest.raises(ModelError, match="samples must be finite"):
        dobsym.preview_control(maglev_design, np.zeros(3), (ts, np.full((11, 3), np.inf)))
    with pytest.raises(ModelError, match="strictly increasing"):
        dobsym.preview_control(maglev_design, np.zeros(3), (ts[::-1], np.zeros((11, 3))))
    with pytest.raises(ModelError, match="sampled on \\[0, 1\\]"):
        dobsym.preview_control(maglev_design, np.zeros(3), (ts, np.zeros((11, 3))), 2.0)
    with pytest.raises(ModelError, match="pair \\(t_samples, w_samples\\)"):
        dobsym.preview_control(maglev_design, np.zeros(3), (ts,))
    with pytest.raises(ModelError, match="must be a callable"):
        dobsym.preview_control(maglev_design, np.zeros(3), np.zeros(3))


def test_bad_state_horizon_design(maglev_design):
    w = lambda t: np.zeros(3)  # noqa: E731
    with pytest.raises(ModelError, match="x must have 3 entries"):
        dobsym.preview_control(maglev_design, np.zeros(2), w)
    with pytest.raises(ValueError, match="horizon must be finite and > 0"):
        dobsym.preview_control(maglev_design, np.zeros(3), w, horizon=0.0)
    with pytest.raises(TypeError, match="design must be a DOBC"):
        dobsym.preview_control(maglev_design.model, np.zeros(3), w)
    with pytest.raises(ValueError, match="strictly increasing"):
        dobsym.preview_control_trajectory(maglev_design, np.zeros(3), w, [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        dobsym.preview_law(maglev_design, w, (0.0, 1.0), steps=0)
