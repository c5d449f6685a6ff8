"""Tests of the DOBP-based sampled controller (thesis Sec. 5.3-5.4) and its generated C."""

from __future__ import annotations

import math
import shutil
import subprocess

import numpy as np
import pytest
import scipy.linalg

import dobsym
from dobsym.deploy import _codegen as codegen
from dobsym.deploy import _verify as verify
from dobsym.examples.delayed_oscillator_study import SEC54_L
from dobsym.observer import ESO

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics

TS = 0.05  # thesis Sec. 5.4: ZOH of period 0.05 s
H = 0.5  # Dt = h = 0.5 (Table 5.2)
R = 3  # ESO order of Sec. 5.4
K_FSA = np.array([[-45.0, -18.0]])  # (5.19): u = -[45, 18] x_hat(t + Dt)
OMEGA, AMP = 0.5, 3.0  # w = 3 sin(0.5 t), first row of Table 5.2
THESIS_DOBP_ERROR = 1.7e-4  # thesis Table 5.2, Omega = 0.5, Dt = h = 0.5

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                               reason="needs gcc and make")


@pytest.fixture(scope="module")
def case():
    return dobsym.examples.delayed_oscillator(delay=H, Omega=OMEGA)


@pytest.fixture(scope="module")
def pred(case):
    return dobsym.dobp(case.model, H, r=R)


@pytest.fixture(scope="module")
def eso(case):
    return ESO(case.model, R)


@pytest.fixture(scope="module", params=["zoh", "foh"])
def ctrl(request, pred, eso):
    # the printed continuous-time L of Sec. 5.4 diverges when sampled (see
    # test_printed_continuous_gain_diverges_when_sampled): certify=False, the opt-out of the
    # sampled-loop certificate (issue 13), lets these structural tests build it
    return dobsym.predictor_controller(pred, eso, SEC54_L, K_FSA, Ts=TS, method=request.param,
                                       certify=False)


@pytest.fixture(scope="module")
def sampled_ctrl(pred, eso):
    # an ESO gain for the sampled observer: every pole at -3 (|lambda| Ts = 0.15), FOH on y
    return dobsym.predictor_controller(pred, eso, eso.bandwidth(3.0), K_FSA, Ts=TS,
                                       method="foh")


def _w_r0():
    # [w, w', w'', w'''](0) of w = 3 sin(Omega t): the thesis starts eta_hat(0) = eta(0)
    return AMP * np.array([0.0, OMEGA, 0.0, -OMEGA**3])


def _true_delayed_plant(model, Ts, d):
    """Exact ZOH discretization of (5.18) with the sinusoid generator of w inside the LTI
    system (w is not held), and the input delay h = d Ts as a shift register."""
    n = model.n
    Az = np.zeros((n + 2, n + 2))
    Az[:n, :n] = model.A
    Az[:n, n : n + 1] = model.Bw
    Az[n:, n:] = [[0.0, 1.0], [-OMEGA**2, 0.0]]
    Bz = np.vstack([model.Bu, np.zeros((2, model.m))])
    M = np.zeros((n + 2 + model.m, n + 2 + model.m))
    M[: n + 2, : n + 2] = Az * Ts
    M[: n + 2, n + 2 :] = Bz * Ts
    E = scipy.linalg.expm(M)
    Ed, Gd = E[: n + 2, : n + 2], E[: n + 2, n + 2 :]
    z = np.zeros(n + 2)
    z[n:] = [0.0, AMP * OMEGA]  # w(0) = 0, w'(0) = 3 Omega
    register = [np.zeros(model.m) for _ in range(d)]  # u = 0 before t = 0

    def advance(u):
        nonlocal z
        register.append(np.asarray(u, dtype=float).copy())
        v = register.pop(0)  # the input issued d samples ago reaches the plant now
        z = Ed @ z + Gd @ v

    return (lambda: z[:n].copy()), advance


# ----------------------------------------------------------------------------- layout and law


def test_sizes_and_names(ctrl, eso):
    d = int(round(H / TS))
    assert ctrl.delay_samples == d == 10 and ctrl.horizon_samples == 10
    assert ctrl.state_size == eso.l + d * eso.m == 16
    assert ctrl.step.name_in() == ["eta", "y", "u_prev"]
    assert ctrl.step.name_out() == ["eta_next", "u"]
    assert ctrl.step.is_a("SXFunction")
    assert ctrl.step.numel_in(0) == ctrl.state_size


def test_step_feeds_the_delayed_input_to_the_eso_and_shifts_the_buffer(ctrl, eso):
    # (5.14a): the observer is fed u(t - h); the buffer of the carried state holds
    # u_{k-1-d}, ..., u_{k-2} (oldest first) and u_prev = u_{k-1}
    rng = np.random.default_rng(3)
    d, l, m = ctrl.delay_samples, eso.l, eso.m
    eta = rng.normal(size=ctrl.state_size)
    y = rng.normal(size=eso.p)
    u_prev = rng.normal(size=m)
    eta_next, _ = (np.asarray(v).ravel() for v in ctrl.step(eta, y, u_prev))
    buf = eta[l:].reshape(d, m)
    obs = eso.discretize(SEC54_L, TS, method=ctrl.method).step_function()
    zeta_next, eta_hat = (np.asarray(v).ravel() for v in obs(eta[:l], y, buf[0]))
    np.testing.assert_allclose(eta_next[:l], zeta_next, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(eta_next[l:].reshape(d, m), np.vstack([buf[1:], u_prev]))
    np.testing.assert_allclose(np.asarray(ctrl.estimate(eta, y, u_prev)).ravel(), eta_hat,
                               rtol=1e-13, atol=1e-13)


def test_prediction_equals_dobp_on_the_same_data(ctrl, pred, eso):
    # the step's x_hat(t_k + Dt) is (5.16) of the DOBP, evaluated on the same estimate and
    # the same inputs, by the ControlHistory route (predict_eso) and the sampled Function
    rng = np.random.default_rng(4)
    d, l, m = ctrl.delay_samples, eso.l, eso.m
    f = pred.function(TS)
    for k in range(5):
        eta = rng.normal(size=ctrl.state_size) * 10.0 ** rng.integers(-2, 3)
        y = rng.normal(size=eso.p)
        u_prev = rng.normal(size=m)
        eta_hat = np.asarray(ctrl.estimate(eta, y, u_prev)).ravel()
        x_step = np.asarray(ctrl.predict(eta, y, u_prev)).ravel()
        window = np.vstack([eta[l:].reshape(d, m), u_prev])  # u_{k-1-d}, ..., u_{k-1}
        t_k = 3.0 + k * TS
        hist = dobsym.ControlHistory.sampled(window, TS, t0=t_k - (d + 1) * TS)
        x_ref = pred.predict_eso(eta_hat, hist, t_k)
        x_fun = np.asarray(f(eta_hat, window[1:])).ravel()
        scale = 1.0 + np.abs(x_ref).max()
        assert np.abs(x_step - x_ref).max() <= 1e-12 * scale
        assert np.abs(x_step - x_fun).max() <= 1e-12 * scale
        u = np.asarray(ctrl.step(eta, y, u_prev)[1]).ravel()
        np.testing.assert_allclose(u, K_FSA @ x_ref, rtol=1e-12, atol=1e-12 * scale)


def test_limits_clamp_the_fsa_law(pred, eso):
    c = dobsym.predictor_controller(pred, eso, SEC54_L, K_FSA, Ts=TS, u_min=-0.2, u_max=0.3,
                                    certify=False)
    rng = np.random.default_rng(5)
    for _ in range(20):
        eta = rng.normal(size=c.state_size)
        y, u_prev = rng.normal(size=2), rng.normal(size=1)
        raw = K_FSA @ np.asarray(c.predict(eta, y, u_prev)).ravel()
        u = np.asarray(c.step(eta, y, u_prev)[1]).ravel()
        np.testing.assert_allclose(u, np.clip(raw, -0.2, 0.3), rtol=1e-14, atol=1e-14)


def test_disturbance_feedforward_on_the_predicted_estimate(pred, eso):
    # K with l columns acts on [x_hat(t + Dt); w_hat_r(t + Dt)], the disturbance estimate
    # carried Dt ahead by the ESO's own model (3.18): w^(i)(t + Dt) = sum_j Dt^j/j! w^(i+j)(t)
    Kw = np.array([[-1.0, -0.5, 0.1, 0.0]])
    c = dobsym.predictor_controller(pred, eso, SEC54_L, np.hstack([K_FSA, Kw]), Ts=TS,
                                    certify=False)
    rng = np.random.default_rng(6)
    eta = rng.normal(size=c.state_size)
    y, u_prev = rng.normal(size=2), rng.normal(size=1)
    eta_hat = np.asarray(c.estimate(eta, y, u_prev)).ravel()
    w = eta_hat[2:]
    w_ahead = np.array([sum(H**j / math.factorial(j) * w[i + j] for j in range(R + 1 - i))
                        for i in range(R + 1)])
    x_pred = np.asarray(c.predict(eta, y, u_prev)).ravel()
    u = np.asarray(c.step(eta, y, u_prev)[1]).ravel()
    np.testing.assert_allclose(u, K_FSA @ x_pred + Kw @ w_ahead, rtol=1e-12, atol=1e-12)


def test_initial_state(ctrl, eso):
    d, l, m = ctrl.delay_samples, eso.l, eso.m
    e0 = np.arange(1.0, l + 1)
    s = ctrl.initial_state(e0)
    assert s.shape == (ctrl.state_size,)
    np.testing.assert_allclose(np.asarray(ctrl.estimate(s, np.zeros(2), 0.0)).ravel(), e0,
                               rtol=1e-13)
    hist = np.linspace(-1.0, 1.0, d + 1).reshape(d + 1, m)
    y0 = np.array([0.3, -0.2])
    s = ctrl.initial_state(e0, u_history=hist, y0=y0)
    np.testing.assert_array_equal(s[l:].reshape(d, m), hist[:-1])
    np.testing.assert_allclose(np.asarray(ctrl.estimate(s, y0, hist[-1])).ravel(), e0,
                               rtol=1e-13)


# ----------------------------------------------------------------------------- closed loop


def _closed_loop(ctrl, case, T=15.0):
    model = case.model
    d, N = ctrl.delay_samples, ctrl.horizon_samples
    K = int(round(T / TS))
    state, advance = _true_delayed_plant(model, TS, d)
    eta = ctrl.initial_state(np.concatenate([np.zeros(model.n), _w_r0()]))
    u_prev = np.zeros(model.m)
    xs, preds, us = [], [], []
    for _ in range(K + 1):
        x = state()
        y = model.Cy @ x
        preds.append(np.asarray(ctrl.predict(eta, y, u_prev)).ravel())
        eta, u = (np.asarray(v).ravel() for v in ctrl.step(eta, y, u_prev))
        xs.append(x)
        us.append(u)
        advance(u)
        u_prev = u
    xs, preds = np.array(xs), np.array(preds)
    # x_hat(t_k + Dt) against x(t_k + Dt), t_k + Dt in [Dt, T]
    err = np.linalg.norm(xs[N:] - preds[: K + 1 - N], axis=1)
    return xs, np.array(us), err


def _check_bounded(xs):
    # the FSA loop x' = (A - Bu [45, 18]) x + Bw w has |x1| -> 3 / |54 - 0.25 + 7.5j| = 0.0553
    # in steady state (w = 3 sin(0.5 t)); a good prediction keeps the loop near it
    late = TS * np.arange(len(xs)) >= 10.0
    assert np.all(np.isfinite(xs))
    assert 0.04 < np.abs(xs[late, 0]).max() < 0.07


def test_printed_continuous_gain_diverges_when_sampled(ctrl, case):
    # Finding (reported in the issue note): the L printed in Sec. 5.4 is the gain of a
    # continuous-time ESO fed y(t) (poles up to |lambda| = 38.3, |lambda| Ts = 1.9, entries up to
    # 1.4e7). Realised as a sampled observer with y sampled at Ts = 0.05 (exact ZOH or FOH
    # discretization) it mis-estimates the disturbance derivatives by orders of magnitude and
    # the predicted FSA loop diverges; Table 5.2's 1.7e-4 is a continuous-ESO figure
    # (reproduced in tests/test_predictor.py). Measured: max prediction error 1.45e87 (ZOH),
    # 4.09e43 (FOH) over 15 s.
    xs, us, err = _closed_loop(ctrl, case)
    assert not np.all(np.isfinite(xs)) or np.abs(xs).max() > 1e6
    assert not np.all(np.isfinite(err)) or err.max() > 1e6


def test_closed_loop_bounded_with_an_eso_slow_enough_for_sampling(sampled_ctrl, case):
    # the same loop with the ESO poles all at -3 (ESO.bandwidth) and FOH on y
    xs, us, err = _closed_loop(sampled_ctrl, case)
    print(f"\nbandwidth 3, foh: max ||x(t+Dt) - x_hat(t+Dt)|| over [Dt, 15] = {err.max():.3g}"
          f" (thesis Table 5.2: DOBP {THESIS_DOBP_ERROR:g}, Lechappe 0.60)")
    _check_bounded(xs)
    # better than the Lechappe et al. predictor of Table 5.2 (0.60), far from its DOBP figure
    assert err.max() < 0.60


# ----------------------------------------------------------------------------- generated C


@needs_gcc
@pytest.mark.parametrize("which", ["sampled_foh", "sec54_zoh", "sec54_foh"])
def test_generated_c_agrees_with_python_over_1000_steps(which, pred, eso, sampled_ctrl, tmp_path):
    # "sec54_*": the printed L (its closed loop diverges on the design model too; the C must
    # still follow the Python step); "sampled_foh": the bounded loop of ESO.bandwidth(3), FOH
    if which == "sampled_foh":
        ctrl = sampled_ctrl
    else:
        ctrl = dobsym.predictor_controller(pred, eso, SEC54_L, K_FSA, Ts=TS,
                                           method=which.split("_")[1], certify=False)
    # issue 12: the C never stores a state beyond STATE_MAX (4.3e302 for this step, the bound
    # under which its update cannot overflow); the diverging ZOH loop passes it after ~980
    # samples (1.9e305 at 1000), so that trace stops at 960
    steps = 960 if which == "sec54_zoh" else 1000
    v = dobsym.verify_c(ctrl, tmp_path, steps=steps, name="dobp_osc")
    assert v.cflags == "-std=c99 -Wall -Wextra -pedantic -Werror -O2"
    assert "-Werror" in v.build_log and "warning" not in v.build_log.lower()
    assert v.package.nx == ctrl.state_size == 16
    assert v.package.function == ctrl.step.name()
    header = (tmp_path / "dobp_osc.h").read_text()
    assert "#define DOBP_OSC_NX 16" in header
    print(f"\n{ctrl.method}: C vs Python max abs {v.max_abs_diff:.3g}, max rel "
          f"{v.max_rel_diff:.3g}")
    assert v.passed and v.max_rel_diff <= v.tolerance_rel < 1e-6  # the trace's round-off bound
    # the trace drives the plant with u delayed by h: the input that acts on it at sample k
    d = ctrl.delay_samples
    tr = v.trace
    assert np.abs(tr.u).max() > 0 and d == 10
    x_next = _replay_delayed(ctrl, tr)
    np.testing.assert_allclose(tr.x[1:], x_next[:-1], rtol=1e-12, atol=1e-14)


def _replay_delayed(ctrl, tr):
    """x_{k+1} of the trace's model with held w_k and the input u_{k-d} (delay h = d Ts)."""
    model = ctrl.eso.model
    n, m = model.n, model.m
    B = np.hstack([model.Bu, model.Bw])
    M = np.zeros((n + B.shape[1], n + B.shape[1]))
    M[:n, :n] = model.A * TS
    M[:n, n:] = B * TS
    E = scipy.linalg.expm(M)
    d = ctrl.delay_samples
    out = []
    for k in range(len(tr.t)):
        v = tr.u[k - d] if k >= d else np.zeros(m)
        out.append(E[:n, :n] @ tr.x[k] + E[:n, n:] @ np.concatenate([v, tr.w[k]]))
    return np.array(out)


@needs_gcc
def test_float_build_within_reported_bound(sampled_ctrl, tmp_path):
    c = sampled_ctrl
    v = dobsym.verify_c(c, tmp_path, steps=300, name="dobp_f", precision="float")
    print(f"\nfloat: max rel {v.max_rel_diff:.3g}, bound rel {v.bound_rel:.3g}")
    assert v.passed
    assert np.all(np.abs(v.c.u - v.trace.u) <= v.bound_u)
    assert np.all(np.abs(v.c.eta - v.trace.eta_next) <= v.bound_eta)


@needs_gcc
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="needs valgrind")
def test_generated_c_under_valgrind(sampled_ctrl, tmp_path):
    c = sampled_ctrl
    tr = verify.record_trace(c, 1000)
    pkg = dobsym.generate_c(c, tmp_path, name="dobp_vg")
    y = np.array(tr.y)
    y[400] = np.nan  # the error path runs too
    run = verify.run_c(pkg, y, u_applied=tr.u_prev, eta0=tr.eta[0], u_prev0=tr.u_prev[0],
                        cflags="-std=c99 -Wall -Wextra -pedantic -Werror -O0 -g",
                        wrapper=("valgrind", "--error-exitcode=99", "--leak-check=full",
                                 "--errors-for-leak-kinds=all"))
    assert run.rc[400] == 1 and np.count_nonzero(run.rc) == 1
    # the state is kept at the faulty sample: the buffer does not shift either
    np.testing.assert_array_equal(run.eta[400], run.eta[399])
    np.testing.assert_allclose(run.u[:400], tr.u[:400], rtol=1e-12, atol=1e-15)
    verify._make(pkg, "all", cflags=codegen.STRICT_CFLAGS, cc="gcc", make="make")
    proc = subprocess.run(["valgrind", "--error-exitcode=99", "--leak-check=full",
                           str(pkg.out_dir / "dobp_vg_example")], input="0 0\n0.1 0.2\nnan 0\n",
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "ERROR SUMMARY: 0 errors" in proc.stderr


# ----------------------------------------------------------------------------- bad input


def test_delay_not_a_multiple_of_ts(case, eso):
    with pytest.raises(ValueError, match="inconsistent delay: the horizon Dt = 0.52"):
        dobsym.predictor_controller(dobsym.dobp(case.model, 0.52, r=R), eso, SEC54_L, K_FSA,
                                    Ts=TS, certify=False)
    odd = dobsym.examples.delayed_oscillator(delay=0.53).model
    with pytest.raises(ValueError, match="inconsistent delay: the input delay h = 0.53"):
        dobsym.predictor_controller(dobsym.dobp(odd, 0.5, r=R), ESO(odd, R), SEC54_L, K_FSA,
                                    Ts=TS, certify=False)


def test_horizon_beyond_the_delay_needs_planned_inputs(case, eso):
    with pytest.raises(ValueError, match="planned inputs"):
        dobsym.predictor_controller(dobsym.dobp(case.model, 1.0, r=R), eso, SEC54_L, K_FSA,
                                    Ts=TS, certify=False)


def test_bad_gains_and_options(pred, eso, case):
    with pytest.raises(ValueError, match=r"K must have n = 2 columns .* or l = 6 columns"):
        dobsym.predictor_controller(pred, eso, SEC54_L, np.ones((1, 3)), Ts=TS, certify=False)
    with pytest.raises(ValueError, match="K must have 1 rows"):
        dobsym.predictor_controller(pred, eso, SEC54_L, np.ones((2, 2)), Ts=TS, certify=False)
    with pytest.raises(ValueError, match="L must have 6 rows"):
        dobsym.predictor_controller(pred, eso, SEC54_L.T, K_FSA, Ts=TS, certify=False)
    with pytest.raises(ValueError, match="method must be one of 'zoh', 'foh'"):
        dobsym.predictor_controller(pred, eso, SEC54_L, K_FSA, Ts=TS, method="tustin",
                                    certify=False)
    with pytest.raises(ValueError, match="Ts must be finite and > 0"):
        dobsym.predictor_controller(pred, eso, SEC54_L, K_FSA, Ts=0.0, certify=False)
    with pytest.raises(ValueError, match="u_min must not exceed u_max"):
        dobsym.predictor_controller(pred, eso, SEC54_L, K_FSA, Ts=TS, u_min=1.0, u_max=0.0,
                                    certify=False)
    with pytest.raises(ValueError, match=r"the DOBP \(r = 2.*does not match the ESO \(r = 3"):
        dobsym.predictor_controller(dobsym.dobp(case.model, H, r=2), eso, SEC54_L, K_FSA, Ts=TS,
                                    certify=False)
    with pytest.raises(TypeError, match="predictor must be a DOBP"):
        dobsym.predictor_controller(eso, eso, SEC54_L, K_FSA, Ts=TS, certify=False)
    c = dobsym.predictor_controller(pred, eso, SEC54_L, K_FSA, Ts=TS, certify=False)
    with pytest.raises(ValueError, match="u_history must have 11 rows"):
        c.initial_state(u_history=np.zeros((3, 1)))
    with pytest.raises(ValueError, match="either u_prev or u_history"):
        c.initial_state(u_prev=[0.0], u_history=np.zeros((11, 1)))
