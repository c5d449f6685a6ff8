"""Actuator realism (issue 15, item 2): rate limits inside the controller step, beside the
magnitude limits; the generated C agrees with the Python step bit for bit while both are active.

Plant: the DC motor of codegen/dc_motor.toml (not in the thesis), sampled chain at 1 kHz, with
a reference filter (tracking DOBC) and an operating point (absolute units at the C boundary).
The references are the limits themselves and the CasADi step; no number produced by the code
under test is used as an expected value.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from _signals import MOTOR
from _signals import motor_tracking_controller as motor_controller

import dobsym
from dobsym import ESO, ModelError
from dobsym.job._schema import load_design_file

RATE, U_MAX = 40.0, 3.0  # V/s, V: both active on the default trace below
U_OP, Y_OP = 1.5, [0.25, 0.0]  # an operating point: angle 0.25 rad, 1.5 V

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                               reason="needs gcc and make")


@pytest.fixture(scope="module")
def limited():
    ctrl = motor_controller(reference=dobsym.reference_filter(1, 20.0, 1e-3), rate_limit=RATE,
                            u_min=-U_MAX, u_max=U_MAX, u_op=U_OP, y_op=Y_OP)
    return ctrl, dobsym.record_trace(ctrl, 3000)


def test_rate_and_magnitude_limits_never_exceeded_in_simulation(limited):
    ctrl, tr = limited
    du = np.abs(np.diff(np.vstack([tr.u_prev[:1], tr.u]), axis=0))
    step = RATE * ctrl.Ts
    assert np.all(du <= step * (1 + 1e-12))
    assert np.all(np.abs(tr.u) <= U_MAX)
    at_rate = int(np.sum(np.abs(du - step) <= 1e-12 * step))
    at_max = int(np.sum(np.abs(np.abs(tr.u) - U_MAX) <= 1e-15))
    print(f"samples at the rate limit {at_rate}, at the magnitude limit {at_max} of 3000")
    assert at_rate >= 50 and at_max >= 100  # both limits were active


def test_rate_limit_is_a_clamp_around_the_applied_input():
    # u_prev far from the law's value: the step moves by exactly rate Ts towards it
    ctrl = motor_controller(rate_limit=[10.0])
    eta = np.zeros(ctrl.state_size)
    y = np.array([0.5, 0.0])  # 0.5 rad away from the setpoint: the law asks for a large u
    raw = float(ctrl.law(eta, y, 0.0))
    for u_prev in (-2.0, 0.0, 2.0):
        u = float(ctrl.step(eta, y, u_prev)[1])
        assert abs(raw - u_prev) > 10.0 * ctrl.Ts  # the limit binds
        assert u == u_prev + np.sign(raw - u_prev) * 10.0 * ctrl.Ts


def test_rate_limit_leaves_the_certificate_unchanged():
    plain, limited = motor_controller(), motor_controller(rate_limit=1.0)
    assert np.array_equal(plain.sampled_loop().matrix, limited.sampled_loop().matrix)


@needs_gcc
def test_c_agrees_bit_for_bit_under_active_rate_and_magnitude_limits(limited, tmp_path):
    """The C step (absolute units, reference argument, rate state in u_prev) against the
    Python boundary step evaluated on the same absolute inputs, every sample, bit for bit."""
    ctrl, tr = limited
    op = ctrl.operating_point
    y, u_prev, ref = tr.y + op.y_op, tr.u_prev + op.u_op, tr.ref + op.ref_op
    pkg = dobsym.generate_c(ctrl, tmp_path, name="motor")
    run = dobsym.run_c(pkg, y, u_applied=u_prev, eta0=tr.eta[0], u_prev0=u_prev[0], ref=ref)
    f = ctrl.boundary_step()
    eta_py, u_py = [], []
    e = tr.eta[0]
    for k in range(len(tr.t)):  # the Python chain on the same inputs, its own state
        e, u = (np.array(v).reshape(-1) for v in f(e, y[k], u_prev[k], ref[k]))
        eta_py.append(e)
        u_py.append(u)
    assert np.all(run.rc == 0)
    assert np.array_equal(run.u, np.array(u_py)), np.abs(run.u - np.array(u_py)).max()
    assert np.array_equal(run.eta, np.array(eta_py))
    # and the limits hold in C, in absolute units
    du = np.abs(np.diff(np.vstack([u_prev[:1], run.u]), axis=0))
    assert np.all(du <= RATE * ctrl.Ts * (1 + 1e-12))
    assert np.all(np.abs(run.u - U_OP) <= U_MAX * (1 + 1e-15))


@needs_gcc
@pytest.mark.parametrize("kind", ["filter", "derivatives"])
def test_float_c_of_a_tracking_controller_within_the_roundoff_bound(kind, tmp_path):
    # the bound covers the reference path (filter state, feedforward) and the rate clamp
    ref = dobsym.reference_filter(1, 20.0, 1e-3) if kind == "filter" else "derivatives"
    ctrl = motor_controller(reference=ref, rate_limit=RATE, u_min=-U_MAX, u_max=U_MAX,
                            u_op=U_OP, y_op=Y_OP)
    res = dobsym.verify_c(ctrl, tmp_path, name="motor", precision="float")
    print(f"{kind}: float C vs Python {res.max_rel_diff:.3g} relative, bound {res.bound_rel:.3g}")
    assert res.passed and res.saturated_steps > 0
    assert res.bound_eta.size == ctrl.state_size  # the filter state too (2 for "filter")
    assert np.all(res.bound_eta > 0)


@needs_gcc
def test_c_rate_limit_in_own_mode_never_exceeded(tmp_path):
    # the C step feeding back its own output: the rate limit is carried by its u_prev
    ctrl = motor_controller(rate_limit=RATE, u_max=U_MAX, u_min=-U_MAX)
    pkg = dobsym.generate_c(ctrl, tmp_path, name="motor")
    y = np.tile([0.5, 0.0], (400, 1))  # a constant angle error: the law asks for much more
    run = dobsym.run_c(pkg, y)
    du = np.abs(np.diff(np.vstack([[0.0], run.u]), axis=0))
    assert np.all(du <= RATE * ctrl.Ts * (1 + 1e-12))
    assert np.sum(np.abs(du - RATE * ctrl.Ts) <= 1e-12) >= 50


def test_the_predictor_controller_is_rate_limited_too():
    # the motor with a 5 ms input delay: ESO + DOBP, the rate limit inside its step
    spec = load_design_file(MOTOR)
    delayed = spec.model.replace(delay=0.005)
    design = dobsym.dobc(spec.model, spec.gamma, spec.R, r=1, Ts=spec.Ts)
    eso = ESO(delayed, 1)
    gain = eso.place(spec.observer["poles"], Ts=spec.Ts, form="current")
    ctrl = dobsym.predictor_controller(dobsym.dobp(delayed, 0.005, r=1), eso, gain, design.K,
                                       Ts=spec.Ts, rate_limit=RATE, u_min=-U_MAX, u_max=U_MAX)
    tr = dobsym.record_trace(ctrl, 2000)
    du = np.abs(np.diff(np.vstack([tr.u_prev[:1], tr.u]), axis=0))
    assert np.all(du <= RATE * ctrl.Ts * (1 + 1e-12))
    assert np.sum(du >= RATE * ctrl.Ts * (1 - 1e-12)) >= 50
    plain = dobsym.predictor_controller(dobsym.dobp(delayed, 0.005, r=1), eso, gain, design.K,
                                        Ts=spec.Ts)
    assert np.array_equal(plain.sampled_loop().matrix, ctrl.sampled_loop().matrix)


@pytest.mark.parametrize("bad", [-1.0, 0.0, [1.0, 2.0], "fast", np.inf])
def test_bad_rate_limit(bad):
    with pytest.raises(ModelError, match="rate_limit"):
        motor_controller(rate_limit=bad)


# --- the model file of `dobsym design` ----------------------------------------------------------

def _motor_file(**extra) -> dict:
    import tomllib

    data = tomllib.loads(MOTOR.read_text())
    for sec, vals in extra.items():
        data.setdefault(sec, {}).update(vals)
    return data


def test_model_file_rate_limit_and_operating_point_reach_the_controller(tmp_path):
    from dobsym.job._job import run_design
    from dobsym.job._schema import parse_design

    spec = parse_design(_motor_file(saturation={"rate_limit": 40.0, "u_max": 3.0},
                                    operating_point={"x_op": [1.0, 0.0, 0.0]}))
    assert spec.rate_limit.tolist() == [40.0]
    assert spec.operating_point["x_op"].tolist() == [1.0, 0.0, 0.0]
    ctrl = run_design(spec, tmp_path / "job").controller
    assert ctrl.rate_limit.tolist() == [40.0]
    assert ctrl.operating_point.y_op.tolist() == [1.0, 0.0]  # Cy x_op


@pytest.mark.parametrize("extra, key", [
    ({"saturation": {"rate_limit": -1.0}}, "saturation.rate_limit"),
    ({"saturation": {"rate_limit": [1.0, 2.0]}}, "saturation.rate_limit"),
    ({"operating_point": {"x_op": [1.0]}}, "operating_point.x_op"),
    ({"operating_point": {"speed": 1.0}}, "operating_point"),
])
def test_model_file_bad_rate_limit_or_operating_point(extra, key):
    from dobsym.job._schema import ModelFileError, parse_design

    with pytest.raises(ModelFileError, match=key.replace(".", r"\.")):
        parse_design(_motor_file(**extra))


def test_model_file_rate_limit_reaches_the_delayed_models_predictor_controller(tmp_path):
    from dobsym.job._job import run_design
    from dobsym.job._schema import parse_design

    spec = parse_design(_motor_file(model={"delay": 0.005}, saturation={"rate_limit": 40.0},
                                    operating_point={"u_op": [0.5]}))
    ctrl = run_design(spec, tmp_path / "job").controller
    assert isinstance(ctrl, dobsym.PredictorController)
    assert ctrl.rate_limit.tolist() == [40.0] and ctrl.operating_point.u_op.tolist() == [0.5]
