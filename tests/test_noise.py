"""Sensor and process noise in dobsym.simulate: the noise models' statistics against their
parameters (tolerances from the standard errors), reproducibility by seed, the noise the
controller sees, quantization, process noise on d, and a plant that is not in the thesis
(a DC motor at 1 ms)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym import ModelError, simulate
from dobsym.noise import AR1, Quantized, Sequence, White
from dobsym.observer import ESO

N_STAT = 20000
Z = 4.0  # standard errors allowed (two-sided tail ~6e-5 per check)

# a DC motor (position, speed, current): not a thesis example
A = np.array([[0.0, 1.0, 0.0], [0.0, -10.0, 1.0], [0.0, -0.02, -2.0]])
BU = np.array([[0.0], [0.0], [2.0]])
BW = np.array([[0.0, 0.0], [-100.0, 0.0], [0.0, 2.0]])
CY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
CZ = np.array([[1.0, 0.0, 0.0]])
TS = 1e-3


def _lag1(v: np.ndarray) -> float:
    c = v - v.mean()
    return float(np.dot(c[1:], c[:-1]) / np.dot(c, c))


def test_white_statistics():
    std = 0.3
    v = White(std, seed=1).samples(N_STAT, 1)[:, 0]
    assert abs(v.mean()) < Z * std / np.sqrt(N_STAT)
    assert abs(v.std(ddof=1) - std) < Z * std / np.sqrt(2 * N_STAT)
    assert abs(_lag1(v)) < Z / np.sqrt(N_STAT)


@pytest.mark.parametrize("corr", [0.9, -0.5])
def test_ar1_statistics(corr):
    std = 0.2
    v = AR1(std, corr, seed=2).samples(N_STAT, 1)[:, 0]
    # standard errors of an AR(1): mean sigma sqrt((1+c)/((1-c)N)); std
    # sigma sqrt((1+c^2)/(2N(1-c^2))); lag-1 autocorrelation sqrt((1-c^2)/N) (Bartlett)
    assert abs(v.mean()) < Z * std * np.sqrt((1 + corr) / ((1 - corr) * N_STAT))
    assert abs(v.std(ddof=1) - std) < Z * std * np.sqrt(
        (1 + corr**2) / (2 * N_STAT * (1 - corr**2)))
    assert abs(_lag1(v) - corr) < Z * np.sqrt((1 - corr**2) / N_STAT)


def test_ar1_is_its_defining_recursion():
    """v_0 = std e_0, v_k = corr v_(k-1) + std sqrt(1 - corr^2) e_k on the seeded normals e
    (the filter that computes it gives the recursion's numbers; same products, same sums)."""
    std, corr, n, p = 5.0, 0.7, 3000, 3
    e = np.random.default_rng(11).standard_normal((n, p))
    want = np.empty((n, p))
    want[0] = std * e[0]
    for k in range(1, n):
        want[k] = corr * want[k - 1] + std * np.sqrt(1 - corr**2) * e[k]
    got = AR1(std, corr, seed=11).samples(n, p)
    assert np.allclose(got, want, rtol=1e-14, atol=0)
    assert AR1(std, corr, seed=11).samples(1, 2).shape == (1, 2)


def test_ar1_is_stationary_from_the_first_sample():
    # across many independent columns, v_0 already has the marginal std
    std, corr = 0.5, 0.95
    v0 = AR1(std, corr, seed=3).samples(2, N_STAT)[0]
    assert abs(v0.std(ddof=1) - std) < Z * std / np.sqrt(2 * N_STAT)


def test_one_model_for_several_outputs_gives_independent_columns():
    v = White(1.0, seed=4).samples(N_STAT, 2)
    r = np.corrcoef(v.T)[0, 1]
    assert abs(r) < Z / np.sqrt(N_STAT)


def _motor():
    x, u, d = ca.SX.sym("x", 3), ca.SX.sym("u", 1), ca.SX.sym("d", 2)
    rhs = ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(BU), u) + ca.mtimes(ca.DM(BW), d)
    f = ca.Function("dc_motor", [x, u, d], [rhs], ["x", "u", "d"], ["xdot"])
    model = dobsym.DisturbedModel(A, BU, BW, CY, CZ)
    design = dobsym.dobc(model, gamma=1.0, r=0)
    eso = ESO(model, 0)
    L = eso.place([-40.0, -45.0, -50.0, -55.0, -60.0]).L
    ctl = dobsym.controller(design, eso, L, Ts=TS, certify=False)
    return f, ctl


@pytest.fixture(scope="module")
def motor():
    return _motor()


def _run(motor, **kw):
    f, ctl = motor
    return simulate(f, ctl, t_final=0.2, x0=[0.01, 0.0, 0.0], integrator="rk", substeps=4,
                    **kw)


def test_no_noise_is_the_run_without_the_keyword(motor):
    a = _run(motor)
    b = _run(motor, noise=None, process_noise=None)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.u, b.u)


def test_same_seed_same_run_other_seed_other_run(motor):
    a = _run(motor, noise=White(1e-3, seed=7))
    b = _run(motor, noise=White(1e-3, seed=7))
    c = _run(motor, noise=White(1e-3, seed=8))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    assert np.max(np.abs(a.u - c.u)) > 1e-6
    assert np.max(np.abs(a.x - _run(motor).x)) > 0


def test_the_controller_sees_the_noisy_measurement(motor):
    # y = Cy x + v, with v drawn independently here from the same generator and seeds
    res = _run(motor, noise=[White(1e-3, seed=11), AR1(2e-3, 0.8, seed=12)])
    n = res.t.size
    v0 = 1e-3 * np.random.default_rng(11).standard_normal(n)
    e = np.random.default_rng(12).standard_normal(n)
    v1 = np.empty(n)
    v1[0] = 2e-3 * e[0]
    for k in range(1, n):
        v1[k] = 0.8 * v1[k - 1] + 2e-3 * np.sqrt(1 - 0.64) * e[k]
    np.testing.assert_allclose(res.y - res.x @ CY.T, np.column_stack([v0, v1]), atol=1e-15)
    np.testing.assert_allclose(res.y_true, res.x @ CY.T, atol=1e-15)
    clean = _run(motor)
    assert clean.y_true is clean.y


def test_quantized_measurement_is_on_the_grid(motor):
    step = 1e-4
    res = _run(motor, noise=Quantized(step, inner=White(1e-4, seed=5)))
    k = res.y / step
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)
    # and it is the quantization of Cy x + v, not of Cy x alone
    v = 1e-4 * np.random.default_rng(5).standard_normal((res.t.size, 2))
    want = step * np.floor((res.x @ CY.T + v) / step + 0.5)
    np.testing.assert_allclose(res.y, want, atol=1e-12)


def test_sequence_noise_and_a_short_sequence_is_refused(motor):
    n = 201  # t_final 0.2 at 1 ms: 201 instants
    rng = np.random.default_rng(9)
    seq = 1e-3 * rng.standard_normal((n, 2))
    res = _run(motor, noise=Sequence(seq))
    np.testing.assert_allclose(res.y - res.x @ CY.T, seq, atol=1e-15)
    with pytest.raises(ModelError, match="noise"):
        _run(motor, noise=Sequence(seq[:-1]))


def test_process_noise_is_added_to_d(motor):
    # a constant "noise" sequence on d is the same run as that constant exogenous input
    n = 201
    c = np.array([0.002, -0.01])
    a = _run(motor, process_noise=Sequence(np.tile(c, (n, 1))))
    b = _run(motor, exogenous=c)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a.d, b.d, rtol=1e-12)
    w = _run(motor, process_noise=White(0.01, seed=3))
    np.testing.assert_allclose(w.d, 0.01 * np.random.default_rng(3).standard_normal((n, 2)),
                               atol=1e-15)


def test_noise_with_cvodes_and_a_continuous_controller(motor):
    f, ctl = motor
    seq = Sequence(np.full((201, 2), 1e-3))
    # a constant measurement offset v is the same as measuring Cy x + v
    a = simulate(f, ctl, t_final=0.2, x0=[0.01, 0.0, 0.0], noise=seq)
    b = simulate(f, ctl, t_final=0.2, x0=[0.01, 0.0, 0.0],
                 measure=lambda x: ca.mtimes(ca.DM(CY), x) + 1e-3)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-10, atol=1e-14)
    model = ctl.model
    cont = dobsym.controller(dobsym.dobc(model, gamma=1.0, r=0), ctl.eso, ctl.L)
    c = simulate(f, cont, t_final=0.2, dt=1e-3, x0=[0.01, 0.0, 0.0], noise=seq)
    d = simulate(f, cont, t_final=0.2, dt=1e-3, x0=[0.01, 0.0, 0.0],
                 measure=lambda x: ca.mtimes(ca.DM(CY), x) + 1e-3)
    np.testing.assert_allclose(c.x, d.x, rtol=1e-8, atol=1e-12)
    # process noise in the continuous loop: a constant sequence is a constant exogenous d
    w = np.array([0.002, -0.01])
    e = simulate(f, cont, t_final=0.2, dt=1e-3, x0=[0.01, 0.0, 0.0],
                 process_noise=Sequence(np.tile(w, (201, 1))))
    g = simulate(f, cont, t_final=0.2, dt=1e-3, x0=[0.01, 0.0, 0.0], exogenous=w)
    np.testing.assert_allclose(e.x, g.x, rtol=1e-8, atol=1e-12)


def test_quantized_process_noise_is_refused(motor):
    with pytest.raises(ModelError, match="process_noise"):
        _run(motor, process_noise=Quantized(0.1))
