"""The runtime object (issue 15, item 3): ``ctrl.runtime()`` in absolute units, mirroring the C
API, against the generated C and the CasADi step; a bumpless start at rest at a measured steady
state.

Plants: the DC motor of codegen/dc_motor.toml (not in the thesis) with a tracking design,
reference filter, rate and magnitude limits and an operating point; MAGLEV (Table 3.1) at its
real operating point (x_op, u_op of the case study) with voltage limits. The references are the
CasADi step, the compiled C and the steady state worked out by hand (tests/test_tracking_loop.py
docstring: current 100 w_0, u = 100 w_0 - w_1).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import scipy.linalg
from _signals import MOTOR
from _signals import motor_tracking_controller as motor_controller

import dobsym
from dobsym import ESO, ModelError
from dobsym.job._schema import load_design_file

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                               reason="needs gcc and make")


def motor_tracking():
    # operating point: angle 1 rad (the angle is integrated: A x_op = 0 with u_op = 0)
    return motor_controller(reference=dobsym.reference_filter(1, 20.0, 1e-3), rate_limit=40.0,
                            u_min=-6.0, u_max=6.0, x_op=[1.0, 0.0, 0.0])


def maglev_controller():
    from dobsym.examples.maglev_study import controllers

    case = dobsym.examples.maglev()
    c = controllers(case)["dobc_r2"]
    u_op = float(case.u_op[0])
    return dobsym.controller(c.design, c.eso, c.gain(), Ts=c.Ts, u_min=-0.2 * abs(u_op),
                             u_max=0.2 * abs(u_op), rate_limit=50.0 * abs(u_op),
                             x_op=case.x_op, u_op=case.u_op)


def delayed_motor_controller():
    # the motor with a 5 ms input delay (5 samples): ESO + DOBP + the DOBC gain on the
    # prediction, rate and magnitude limits, an operating input of 0.5 V
    spec = load_design_file(MOTOR)
    delayed = spec.model.replace(delay=0.005)
    design = dobsym.dobc(spec.model, spec.gamma, spec.R, r=1, Ts=spec.Ts)
    eso = ESO(delayed, 1)
    gain = eso.place(spec.observer["poles"], Ts=spec.Ts, form="current")
    return dobsym.predictor_controller(dobsym.dobp(delayed, 0.005, r=1), eso, gain, design.K,
                                       Ts=spec.Ts, rate_limit=400.0, u_min=-3.0, u_max=3.0,
                                       u_op=[0.5], y_op=[1.0, 0.0])


def held(model, Ts):
    """Exact ZOH discretization of x' = A x + [Bu, Bw] [u; w] (computed here)."""
    n, k = model.n, model.m + model.q
    M = np.zeros((n + k, n + k))
    M[:n, :n], M[:n, n:] = model.A, np.hstack([model.Bu, model.Bw])
    E = scipy.linalg.expm(M * Ts)
    return E[:n, :n], E[:n, n:]


def closed_loop(ctrl, rt, steps, x0_dev, w, ref=None):
    """The runtime on the design model in absolute units: y = y_op + Cy (x - x_op)."""
    model, op = ctrl.model, ctrl.operating_point
    Ad, Bd = held(model, ctrl.Ts)
    x = np.array(x0_dev, dtype=float)
    Y, U, R = [], [], []
    for k in range(steps):
        y = op.y_op + model.Cy @ x
        r = None if ref is None else ref(k)
        u = rt.step(list(y), r)
        Y.append(y)
        U.append(u)
        R.append(rt.ref)
        x = Ad @ x + Bd @ np.concatenate([np.array(u) - op.u_op, w])
    return np.array(Y), np.array(U), np.array(R), x


def roundoff(ctrl, Y, U, R, eta_next):
    """The a priori round-off bound (dobsym.roundoff_bound, double) of the step along a run in
    absolute units: a bound on the difference between any two double evaluations of the step
    (the runtime's numpy.dot sums in another order than CasADi or the C; numpy's BLAS kernel,
    and so the last bits, differ between CPUs)."""
    op = ctrl.operating_point
    N = len(Y)
    eta = np.vstack([np.zeros(ctrl.state_size), eta_next[:-1]])
    u_prev = np.vstack([op.u_op, U[:-1]]) - op.u_op
    tr = dobsym.deploy._verify.ClosedLoopTrace(
        t=np.arange(N) * ctrl.Ts, x=np.zeros((N, ctrl.model.n)), w=np.zeros((N, ctrl.model.q)),
        y=Y - op.y_op, u_prev=u_prev, eta=eta, u=U - op.u_op, eta_next=eta_next,
        saturated=np.zeros(N, bool), ref=None if not ctrl.reference_size else R - op.ref_op)
    return dobsym.roundoff_bound(ctrl, tr, "double")


def raw_beyond_limit(ctrl, Y, U, R, eta_next, margin=0.01):
    """Samples whose unclamped law exceeds the magnitude limit by more than ``margin`` of it:
    saturation that no round-off can undo."""
    op = ctrl.operating_point
    eta = np.vstack([np.zeros(ctrl.state_size), eta_next[:-1]])
    u_prev = np.vstack([op.u_op, U[:-1]]) - op.u_op
    n = 0
    for k in range(len(Y)):
        args = (eta[k], Y[k] - op.y_op, u_prev[k]) + (
            (R[k] - op.ref_op,) if ctrl.reference_size else ())
        raw = np.array(ctrl.law(*args), dtype=float).reshape(-1)
        n += bool(np.any(np.abs(raw) > (1 + margin) * ctrl.u_max))
    return n


CASES = {
    "dc_motor": (motor_tracking, [0.0, 0.0, 0.0], [0.02, 0.5],
                 lambda k: [1.0 + 0.5 * (k >= 100)]),  # absolute: the op, then +0.5 rad
    "maglev": (maglev_controller, [0.5, 0.0, 2e-3], [0.0, 0.05, 0.0], None),
    "dc_motor_delayed": (delayed_motor_controller, [0.2, 0.0, 0.0], [0.02, 0.5], None),
}


@pytest.mark.parametrize("case", list(CASES))
def test_runtime_steps_are_the_casadi_steps(case):
    make, x0, w, ref = CASES[case]
    ctrl = make()
    rt = ctrl.runtime()
    Y, U, R, _ = closed_loop(ctrl, rt, 300, x0, w, ref)
    f = ctrl.boundary_step()
    op = ctrl.operating_point
    eta, u_prev = np.zeros(ctrl.state_size), op.u_op
    Uc, Ec = [], []
    for k in range(len(Y)):
        args = (eta, Y[k], u_prev) + ((R[k],) if ctrl.reference_size else ())
        e, u = (np.array(v, dtype=float).reshape(-1) for v in f(*args))
        Uc.append(u)
        Ec.append(e)
        eta, u_prev = e, U[k]  # replay: the CasADi step fed the runtime's applied input
    bu, be = roundoff(ctrl, Y, U, R, np.array(Ec))
    # the runtime is the CasADi step to round-off: within 2 x the a priori bound of the run
    assert np.all(np.abs(np.array(Uc) - U) <= 2 * bu)
    assert np.all(np.abs(rt.eta - eta) <= 2 * be)
    assert bu.max() < 1e-6 * np.abs(U).max()  # an informative bound


@needs_gcc
@pytest.mark.parametrize("case", list(CASES))
def test_runtime_and_generated_c_agree_over_1000_steps_in_absolute_units(case, tmp_path):
    make, x0, w, ref = CASES[case]
    ctrl = make()
    rt = ctrl.runtime()
    Y, U, R, _ = closed_loop(ctrl, rt, 1000, x0, w, ref)
    op = ctrl.operating_point
    pkg = dobsym.generate_c(ctrl, tmp_path, name="ctl")
    # the C step feeding back its own output, started like the runtime (eta = 0, u_op)
    run = dobsym.run_c(pkg, Y, ref=R if ctrl.reference_size else None, u_prev0=op.u_op)
    sat = np.sum(np.isclose(np.abs(U - op.u_op), ctrl.u_max[0], rtol=0, atol=1e-12))
    beyond = raw_beyond_limit(ctrl, Y, U, R, run.eta)
    rel = np.abs(run.u - U).max() / np.abs(U).max()
    bu, be = roundoff(ctrl, Y, U, R, run.eta)
    print(f"{case}: C vs runtime over 1000 steps, max relative difference of u {rel:.3g} "
          f"(bound {bu.max() / np.abs(U).max():.3g}), {sat} samples at the magnitude limit "
          f"({beyond} with the law > 1.01 x the limit), u_op = {op.u_op}")
    assert np.all(run.rc == 0)
    assert np.all(np.abs(run.u - U) <= 2 * bu)  # the a priori round-off bound, not a constant
    assert np.all(np.abs(run.eta[-1] - rt.eta) <= 2 * be)
    # a limit was active in absolute units, in both, by a margin no round-off can undo
    assert beyond >= 5 and sat >= 5
    if case == "maglev":
        assert abs(op.u_op[0]) > 1.0  # a real operating point: absolute units matter


@needs_gcc
def test_set_applied_input_is_the_c_replay(tmp_path):
    ctrl = motor_tracking()
    rt = ctrl.runtime()
    rng = np.random.default_rng(4)
    N = 200
    Y = np.array([1.0, 0.0]) + 0.01 * rng.normal(size=(N, 2))
    UA = 0.5 * rng.normal(size=(N, 1))  # what the actuator "really" applied
    R = np.full((N, 1), 1.2)
    U = []
    for k in range(N):
        rt.set_applied_input(UA[k])
        U.append(rt.step(Y[k], R[k]))
    pkg = dobsym.generate_c(ctrl, tmp_path, name="ctl")
    run = dobsym.run_c(pkg, Y, u_applied=UA, ref=R)
    assert np.allclose(run.u, U, rtol=1e-12, atol=1e-12)


def test_start_at_rest_away_from_the_setpoint_has_no_transient():
    """The motor rests at 0.3 rad under a constant disturbance (current 100 w_0 = 5 A, u = 4 V:
    by hand), away from the operating point/setpoint 1 rad. Reset at rest there, stepping with
    the reference held leaves u and x where they are; a reset at the operating point instead
    kicks the motor. Then the setpoint is tracked without steady error."""
    ctrl = motor_tracking()
    model = ctrl.model
    w = np.array([0.05, 1.0])
    x_rest = np.array([0.3, 0.0, 5.0])  # absolute (x_op = [1, 0, 0]: deviation [-0.7, 0, 5])
    u_rest = 4.0
    assert np.allclose(model.A @ x_rest + model.Bu @ [u_rest] + model.Bw @ w, 0.0)  # at rest
    y_rest = model.Cy @ x_rest
    rt = ctrl.runtime()
    rt.reset(at_rest=(y_rest, [u_rest]))
    assert rt.ref == pytest.approx([0.3])  # the tracked output at rest, held
    x0 = x_rest - ctrl.operating_point.x_op
    Y, U, _, x = closed_loop(ctrl, rt, 2000, x0, w)
    dev_u, dev_y = np.abs(U[:, 0] - u_rest).max(), np.abs(Y - y_rest).max()
    print(f"at rest: max |u - u_rest| {dev_u:.3g}, max |y - y_rest| {dev_y:.3g} over 2 s")
    # no transient: round-off level, five decades below the cold start's 0.1 (measured 9.4e-9
    # with the model matrices perturbed by 1e-14: the rest state solves a stiff system)
    assert dev_u <= 1e-6 and dev_y <= 1e-6
    cold = ctrl.runtime()  # started at the operating point instead: a bump
    _, U_cold, _, _ = closed_loop(ctrl, cold, 50, x0, w, lambda k: [0.3])
    assert np.abs(U_cold[:, 0] - u_rest).max() > 0.1
    # then to the setpoint (absolute 1 rad): no steady error
    _, U2, _, x = closed_loop(ctrl, rt, 20000, x - 0.0, w, lambda k: [1.0])
    assert abs(x[0] - 0.0) <= 1e-8  # deviation from x_op: at 1 rad
    assert abs(U2[-1, 0] - u_rest) <= 1e-6


def test_runtime_errors_keep_the_state():
    rt = motor_tracking().runtime()
    rt.step([1.0, 0.0], [1.0])
    eta, up = rt.eta, rt.u_prev
    for y, r, what in (([np.nan, 0.0], None, "y"), ([1.0], None, "y"), ("ab", None, "y"),
                       ([1.0, 0.0], [np.inf], "ref"), ([1.0, 0.0], [1.0, 2.0], "ref")):
        with pytest.raises(ModelError, match=what):
            rt.step(y, r)
        assert np.array_equal(rt.eta, eta) and np.array_equal(rt.u_prev, up)
    with pytest.raises(ModelError, match="at_rest"):
        rt.reset(at_rest=[1.0, 0.0])
    with pytest.raises(ModelError, match="u"):
        rt.set_applied_input([np.nan])
    plain = motor_controller().runtime()
    with pytest.raises(ModelError, match="ref must be None"):
        plain.step([0.0, 0.0], [1.0])


def test_a_scalar_reference_is_one_number():
    """One reference channel: ``step(y, 1.2)`` is ``step(y, [1.2])`` (as simulate's
    ``reference=1.2``); a scalar y for a two-output plant is refused."""
    a, b = motor_tracking().runtime(), motor_tracking().runtime()
    for k in range(5):
        y = [1.0 + 0.01 * k, 0.1]
        assert a.step(y, 1.2) == b.step(y, [1.2])
    with pytest.raises(ModelError, match="y must be 2 finite numbers"):
        a.step(1.0, 1.2)
    with pytest.raises(ModelError, match="ref must be 1 finite number "):
        a.step(y, [1.0, 2.0])


def test_a_tracking_controller_pickles_with_its_reference_limits_and_operating_point():
    import pickle

    ctrl = motor_tracking()
    ctrl.runtime()  # caches the boundary step (not pickled)
    back = pickle.loads(pickle.dumps(ctrl))
    args = (np.full(ctrl.state_size, 0.1), [1.2, 0.3], [0.4], [1.5])
    for a, b in zip(ctrl.boundary_step()(*args), back.boundary_step()(*args), strict=True):
        assert np.array_equal(np.array(a), np.array(b))
    assert back.reference.kind == "samples" and back.rate_limit.tolist() == [40.0]
