"""python-control interop (issue 15, item 4): models, nonlinear plants and controllers.

The references are python-control's own objects and simulations (its ZOH sampling
``control.sample_system``, ``input_output_response`` with solve_ivp) and dobsym's simulator,
never numbers produced by the interop functions under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import dobsym
from dobsym import ESO, DisturbedModel

control = pytest.importorskip("control")

TS = 1e-3  # 1 kHz, both case studies


def dc_motor() -> DisturbedModel:
    # codegen/dc_motor.toml: x = [angle, speed, current], u = voltage, w = [load torque,
    # supply disturbance]; angle and current measured, angle regulated
    J, b, K, R, L = 0.01, 0.1, 0.01, 1.0, 0.5
    A = np.array([[0, 1, 0], [0, -b / J, K / J], [0, -K / L, -R / L]])
    Bw = np.array([[0, 0], [-1 / J, 0], [0, 1 / L]])
    return DisturbedModel(A, [[0], [0], [1 / L]], Bw, Cy=[[1, 0, 0], [0, 0, 1]], Cz=[[1, 0, 0]])


def dc_motor_controller(limit: float | None = None) -> dobsym.Controller:
    # the sampled chain of codegen/dc_motor.toml: sampled-data DOBC, discrete ESO at the
    # s-plane poles -40 ... -80 mapped by z = exp(lambda Ts)
    model = dc_motor()
    design = dobsym.dobc(model, 1e-3, 1.0, r=1, Ts=TS)
    eso = ESO(model, 1)
    gain = eso.place(np.linspace(-40.0, -80.0, 7), Ts=TS)
    lo = None if limit is None else -limit
    return dobsym.controller(design, eso, gain, u_min=lo, u_max=limit)


def linear_plant(model: DisturbedModel) -> dobsym.NonlinearPlant:
    """x' = A x + Bu u + Bw d: the design model as the plant, d the disturbance."""
    return dobsym.NonlinearPlant.from_model(model)


def random_statespace(seed: int = 3):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(4, 4)) - 2 * np.eye(4)
    B, C = rng.normal(size=(4, 4)), rng.normal(size=(3, 4))
    D = np.zeros((3, 4))
    D[2, 3] = 1.5  # feedthrough only from the unused input to the unused output
    return control.ss(A, B, C, D, inputs=["V", "T_load", "V_supply", "spare"],
                      outputs=["angle", "current", "other"],
                      states=["th", "om", "i", "flux"], name="motor")


# --- models -------------------------------------------------------------------------------------

def test_from_statespace_keeps_the_matrices_and_to_statespace_the_names():
    sys = random_statespace()
    model = dobsym.from_statespace(sys, control_inputs="V",
                                   disturbance_inputs=["T_load", 2],
                                   measured_outputs=["angle", "current"],
                                   performance_outputs=0)
    A, B, C = np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)
    assert np.array_equal(model.A, A)
    assert np.array_equal(model.Bu, B[:, [0]])
    assert np.array_equal(model.Bw, B[:, [1, 2]])
    assert np.array_equal(model.Cy, C[[0, 1]])
    assert np.array_equal(model.Cz, C[[0]])
    back = dobsym.to_statespace(model, inputs=["V", "T_load", "V_supply"],
                                outputs=["angle", "current", "z_angle"],
                                states=sys.state_labels, name="motor")
    assert back.input_labels == ["V", "T_load", "V_supply"]
    assert back.output_labels == ["angle", "current", "z_angle"]
    assert back.state_labels == sys.state_labels and back.name == "motor"
    assert np.array_equal(back.A, A)
    assert np.array_equal(back.B, B[:, :3])
    assert np.array_equal(back.C, C[[0, 1, 0]])
    assert np.array_equal(back.D, np.zeros((3, 3))) and back.isctime(strict=True)


def test_to_statespace_then_from_statespace_is_the_model():
    model = dc_motor()
    sys = dobsym.to_statespace(model)
    assert sys.input_labels == ["u[0]", "d[0]", "d[1]"]
    assert sys.output_labels == ["y[0]", "y[1]", "z[0]"]
    # the python-control base names select u[0], ..., d[0], d[1], ...
    again = dobsym.from_statespace(sys, control_inputs="u", disturbance_inputs="d",
                                   measured_outputs="y", performance_outputs="z")
    assert again == model


# --- controllers: the linear realisation --------------------------------------------------------

def _step_recursion(ctrl, Y: np.ndarray, eta0: np.ndarray) -> np.ndarray:
    """u_k of ctrl.step run on the samples Y (N, p) from eta0, u_prev = 0."""
    eta, u_prev, out = eta0, np.zeros(ctrl.eso.m), []
    for y in Y:
        eta_next, u = ctrl.step(eta, y, u_prev)
        eta, u_prev = np.array(eta_next).ravel(), np.array(u).ravel()
        out.append(u_prev)
    return np.array(out)


def _delayed_controller() -> dobsym.PredictorController:
    model = DisturbedModel([[0.0, 1.0], [2.0, -1.0]], [[0.0], [1.0]], [[0.0], [1.0]],
                           Cy=[[1.0, 0.0]], delay=3 * 0.05)
    eso = ESO(model, 1)
    pred = dobsym.dobp(model, model.delay, r=1)
    return dobsym.predictor_controller(pred, eso, eso.bandwidth(6.0), [[-8.0, -4.0]], Ts=0.05)


@pytest.mark.parametrize("kind", ["dc_motor", "predictor"])
def test_controller_statespace_equals_the_step_recursion(kind):
    ctrl = dc_motor_controller() if kind == "dc_motor" else _delayed_controller()
    K = dobsym.controller_statespace(ctrl, name="K")
    assert K.dt == ctrl.Ts and K.name == "K"
    assert K.nstates == ctrl.state_size + ctrl.eso.m
    rng = np.random.default_rng(7)
    N = 200
    Y = rng.normal(size=(N, ctrl.eso.p))
    eta0 = rng.normal(size=ctrl.state_size)
    u_ref = _step_recursion(ctrl, Y, eta0)
    resp = control.forced_response(K, TS * np.arange(N) if kind == "dc_motor"
                                   else ctrl.Ts * np.arange(N), Y.T,
                                   np.concatenate([eta0, np.zeros(ctrl.eso.m)]))
    u_ss = np.atleast_2d(resp.outputs).T
    err = np.abs(u_ss - u_ref).max() / np.abs(u_ref).max()
    print(f"{kind}: StateSpace vs step recursion, relative {err:.1e}")
    assert err <= 1e-10


@pytest.mark.parametrize("case", ["dc_motor", "maglev"])
def test_feedback_with_the_controller_statespace_has_the_certified_spectrum(case):
    # control.feedback of the ZOH-sampled plant (u -> y) and the linear realisation: its
    # eigenvalues are those of dobsym's sampled-loop certificate (SampledController.
    # sampled_loop, built from the exact discretization, not from python-control)
    model, ctrl = (dc_motor(), dc_motor_controller()) if case == "dc_motor" else maglev_case()
    P = control.sample_system(dobsym.to_statespace(model), ctrl.Ts, method="zoh")
    Pyu = P[[f"y[{i}]" for i in range(model.p)], [f"u[{i}]" for i in range(model.m)]]
    loop = control.feedback(Pyu, dobsym.controller_statespace(ctrl), sign=1)
    got = np.linalg.eigvals(loop.A)
    want = ctrl.sampled_loop().eigenvalues
    assert got.size == want.size
    gap = max(np.abs(want - g).min() for g in got)  # each eigenvalue found in the other set
    gap = max(gap, max(np.abs(got - w).min() for w in want))
    print(f"{case}: spectral radius {ctrl.spectral_radius:.6f}, eigenvalue gap {gap:.1e}")
    assert gap <= 1e-8


def test_continuous_controller_statespace_is_the_eso_with_its_law():
    model = dc_motor()
    eso = ESO(model, 1)
    L = eso.place(np.linspace(-40.0, -80.0, 7)).L
    design = dobsym.dobc(model, 1e-3, 1.0, r=1)
    ctrl = dobsym.controller(design, eso, L)
    K = dobsym.controller_statespace(ctrl, continuous=True)
    # (3.17): eta_hat' = A_bar eta_hat + B_bar u + L (y - C_bar eta_hat), u = K eta_hat
    assert K.isctime(strict=True)
    assert np.allclose(K.A, eso.A - L @ eso.C + eso.Bu @ design.K, rtol=1e-14, atol=1e-9)
    assert np.allclose(K.B, L, rtol=1e-14, atol=0)
    assert np.array_equal(K.C, design.K) and not np.any(K.D)


# --- controllers in a python-control loop reproduce dobsym.simulate -----------------------------

def maglev_case():
    from dobsym.examples.maglev_study import controllers

    case = dobsym.examples.maglev()
    return case.model, controllers(case)["dobc_r2"]


LOOPS = {
    # name: (model and controller, x0 (deviation), constant disturbance d)
    "dc_motor": (lambda: (dc_motor(), dc_motor_controller()), [0.1, 0.0, 0.0], [0.002, 0.5]),
    "dc_motor_limited": (lambda: (dc_motor(), dc_motor_controller(limit=2.0)),
                         [0.1, 0.0, 0.0], [0.002, 0.5]),
    "maglev": (maglev_case, [0.5, 0.0, 2e-3], [0.0, 0.05, 0.0]),
}


@pytest.mark.parametrize("case", list(LOOPS))
def test_interconnect_with_the_controller_iosystem_reproduces_simulate(case):
    make, x0, dval = LOOPS[case]
    model, ctrl = make()
    x0, dval, N = np.array(x0), np.array(dval), 1000
    # dobsym: the plant integrated between samples by RK4 with 20 steps per period (its error,
    # (lambda h)^5 for h = 50 us, is far below 1e-9 on these plants)
    ref = dobsym.simulate(linear_plant(model), ctrl, t_final=N * TS, x0=x0, exogenous=dval,
                          integrator="rk", substeps=20)
    # python-control: the plant sampled exactly with its input held (python-control does not
    # interconnect a continuous plant with a discrete controller), and the controller system
    plant = control.sample_system(dobsym.to_statespace(model), TS, method="zoh")
    loop = control.interconnect([plant, dobsym.controller_iosystem(ctrl)],
                                inputs=[f"d[{i}]" for i in range(model.q)],
                                outputs=["y", "z", "u"])
    xc0 = np.concatenate([ctrl.initial_state(y0=model.Cy @ x0), np.zeros(model.m)])
    resp = control.input_output_response(loop, TS * np.arange(N + 1),
                                         np.tile(dval[:, None], (1, N + 1)),
                                         np.concatenate([x0, xc0]), return_states=True)
    p, pz = model.p, model.p + model.nz
    pairs = {"x": (resp.states[:model.n].T, ref.x), "y": (resp.outputs[:p].T, ref.y),
             "z": (resp.outputs[p:pz].T, ref.z), "u": (resp.outputs[pz:].T, ref.u_command)}
    for name, (got, want) in pairs.items():
        err = np.abs(got - want).max() / np.abs(want).max()
        print(f"{case}: {name} relative {err:.1e}")
        assert err <= 1e-9, name
    if case == "dc_motor_limited":  # the limit is active, and python-control's u obeys it
        assert np.isclose(ref.u_command.min(), -2.0) and np.isclose(ref.u_command.max(), 2.0)
        assert np.abs(resp.outputs[pz:]).max() <= 2.0


def test_predictor_controller_with_a_delayed_plant_reproduces_simulate():
    # the input delay h = 3 Ts as python-control sees it: the sampled plant fed through a
    # discrete delay line u[k-3]
    ctrl = _delayed_controller()
    model, Ts, d = ctrl.model, ctrl.Ts, ctrl.delay_samples
    x0, dval, N = np.array([0.3, -0.2]), np.array([0.4]), 200
    ref = dobsym.simulate(linear_plant(model), ctrl, t_final=N * Ts, x0=x0, exogenous=dval,
                          integrator="rk", substeps=40)
    plant = control.sample_system(
        dobsym.to_statespace(model.replace(delay=0.0), inputs=["ud[0]", "d[0]"]), Ts,
        method="zoh")
    shift = np.eye(d, k=-1)  # s_{k+1} = [u_k; s_1; ...], output s_d = u_{k-d}
    line = control.ss(shift, np.eye(d, 1), np.eye(1, d, k=d - 1), 0, dt=Ts,
                      inputs=["u[0]"], outputs=["ud[0]"])
    loop = control.interconnect([plant, line, dobsym.controller_iosystem(ctrl)],
                                inputs=["d[0]"], outputs=["y", "z", "u"])
    xc0 = np.concatenate([ctrl.initial_state(y0=model.Cy @ x0), np.zeros(1)])
    resp = control.input_output_response(loop, Ts * np.arange(N + 1), np.full(N + 1, dval[0]),
                                         np.concatenate([x0, np.zeros(d), xc0]),
                                         return_states=True)
    for name, got, want in (("x", resp.states[:2].T, ref.x),
                            ("u", resp.outputs[-1:].T, ref.u_command)):
        err = np.abs(got - want).max() / np.abs(want).max()
        print(f"predictor: {name} relative {err:.1e}")
        assert err <= 1e-9, name


def test_continuous_controller_iosystem_reproduces_continuous_simulate():
    # a continuous-time controller (Ts=None) with the continuous plant: both integrate the
    # loop (dobsym: CVODES at rtol 1e-12 over each output period; python-control: DOP853)
    model = dc_motor()
    eso = ESO(model, 1)
    ctrl = dobsym.controller(dobsym.dobc(model, 1e-3, 1.0, r=1), eso,
                             eso.place(np.linspace(-40.0, -80.0, 7)))
    x0, dval, T = np.array([0.1, 0.0, 0.0]), np.array([0.002, 0.5]), 0.2
    ref = dobsym.simulate(linear_plant(model), ctrl, t_final=T, x0=x0, exogenous=dval,
                          dt=1e-3, integrator="cvodes", rtol=1e-12, atol=1e-14)
    loop = control.interconnect([dobsym.to_statespace(model), dobsym.controller_iosystem(ctrl)],
                                inputs=["d[0]", "d[1]"], outputs=["y", "z", "u"])
    resp = control.input_output_response(
        loop, ref.t, np.tile(dval[:, None], (1, ref.t.size)), np.concatenate([x0, np.zeros(7)]),
        solve_ivp_method="DOP853", solve_ivp_kwargs={"rtol": 1e-12, "atol": 1e-14},
        return_states=True)
    for name, got, want in (("x", resp.states[:3].T, ref.x),
                            ("u", resp.outputs[-1:].T, ref.u_command)):
        err = np.abs(got - want).max() / np.abs(want).max()
        print(f"continuous: {name} relative {err:.1e}")
        assert err <= 1e-8, name


# --- nonlinear plants -------------------------------------------------------------------------


def pendulum(params=None):
    """A damped pendulum with a torque u and a disturbance torque d."""
    def update(t, x, u, p):
        return np.array([x[1], -p["g"] / p["l"] * np.sin(x[0]) - p["c"] * x[1]
                         + (u[0] + u[1]) / p["l"] ** 2])

    def output(t, x, u, p):
        return np.array([p["l"] * np.sin(x[0]), x[1] ** 2])

    return control.nlsys(update, output, inputs=["tau", "d"], outputs=["pos", "rate2"],
                         states=["angle", "rate"],
                         params=params or {"g": 9.81, "l": 0.5, "c": 0.3})


def test_nlsys_plant_simulated_by_dobsym_equals_python_control():
    sys = pendulum()
    u_op = 0.2
    plant = dobsym.plant_from_nlsys(sys, x_op=[0.0, 0.0], u_op=[u_op], exogenous_inputs="d",
                                    measured_outputs="pos")
    assert plant.nx == 2 and plant.m == 1 and plant.nd == 1
    assert plant.state_names == ("angle", "rate") and dict(plant.params) == sys.params
    # open loop in dobsym: a zero-gain controller (the plant receives u_op) on the model
    # linearized at the origin
    lin = dobsym.linearize(lambda x, u, w: plant.rhs(x, u, w, plant.param_values),
                           [0.0, 0.0], [0.0], [0.0], g=lambda x: x[0],
                           allow_non_equilibrium=True)
    eso = ESO(lin.model, 0)
    ctrl = dobsym.controller(np.zeros((1, 3)), eso, eso.bandwidth(5.0), Ts=0.01,
                             certify=False)
    T, x0 = 3.0, np.array([0.8, -0.5])
    # dobsym's plant integrated by RK4 (50 steps per period of 10 ms, error below 1e-12
    # here) and by CVODES at rtol 1e-12; python-control by DOP853 at rtol 1e-13
    integrators = {"rk": ({"integrator": "rk", "substeps": 50}, 1e-10),
                   "cvodes": ({"integrator": "cvodes", "rtol": 1e-12, "atol": 1e-14}, 1e-8)}
    for g in (9.81, 3.7):  # nominal, and a parameter passed per run
        t = 0.01 * np.arange(301)
        resp = control.input_output_response(
            sys, t, np.vstack([np.full(t.size, u_op), 0.1 + 0.5 * t]), x0,
            params={"g": g}, solve_ivp_method="DOP853",
            solve_ivp_kwargs={"rtol": 1e-13, "atol": 1e-14}, return_states=True)
        for name, (kw, tol) in integrators.items():
            res = dobsym.simulate(plant, ctrl, t_final=T, x0=x0,
                                  exogenous=lambda t: 0.1 + 0.5 * t,  # linear: exact for both
                                  params={"g": g}, **kw)
            assert np.allclose(res.t, t, rtol=0, atol=1e-12)
            err = np.abs(resp.states.T - res.x).max() / np.abs(res.x).max()
            print(f"g = {g}, {name}: dobsym vs python-control open loop, relative {err:.1e}")
            assert err <= tol
            # measure = pos(x) - pos(x_op), python-control's output
            assert np.allclose(res.y[:, 0], resp.outputs[0], rtol=0, atol=tol)


# --- bad inputs -----------------------------------------------------------------------------------

def _discrete():
    return control.ss([[0.5]], [[1.0, 1.0]], [[1.0]], 0, dt=0.1)


def _time_varying():
    return control.nlsys(lambda t, x, u, p: -x + u * np.cos(t), None, inputs=1, states=1,
                         outputs=1)


def _untraceable():
    return control.nlsys(lambda t, x, u, p: np.array([-math.sin(x[0]) + u[0]]), None,
                         inputs=1, states=1, outputs=1)


def _branching():
    return control.nlsys(lambda t, x, u, p: -x + u if x[0] > 0 else x + u, None, inputs=1,
                         states=1, outputs=1)


def _feedthrough_output():
    return control.nlsys(lambda t, x, u, p: -x + u, lambda t, x, u, p: x + u, inputs=1,
                         states=1, outputs=1)


def _continuous_controller():
    model = DisturbedModel([[1.0]], [[1.0]], [[1.0]])
    eso = ESO(model, 0)
    return dobsym.controller(dobsym.dobc(model, 1.0, 1.0, r=0), eso, eso.bandwidth(20.0))


BAD = {
    "discrete sys": (lambda: dobsym.from_statespace(_discrete(), control_inputs=0,
                                                    disturbance_inputs=1,
                                                    measured_outputs=0),
                     dobsym.ModelError, "sys is a discrete-time"),
    "overlap": (lambda: dobsym.from_statespace(random_statespace(), control_inputs=[0, 1],
                                               disturbance_inputs="T_load",
                                               measured_outputs=0),
                dobsym.ModelError, "control_inputs and disturbance_inputs overlap in T_load"),
    "index range": (lambda: dobsym.from_statespace(random_statespace(), control_inputs=0,
                                                   disturbance_inputs=1,
                                                   measured_outputs=[0, 3]),
                    dobsym.ModelError, "measured_outputs: output index 3 is out of range"),
    "unknown name": (lambda: dobsym.from_statespace(random_statespace(),
                                                    control_inputs="volts",
                                                    disturbance_inputs=1,
                                                    measured_outputs=0),
                     dobsym.ModelError, "control_inputs: sys has no input named 'volts'"),
    "repeated": (lambda: dobsym.from_statespace(random_statespace(), control_inputs=[0, "V"],
                                                disturbance_inputs=1, measured_outputs=0),
                 dobsym.ModelError, "control_inputs selects the input"),
    "bool index": (lambda: dobsym.from_statespace(random_statespace(), control_inputs=True,
                                                  disturbance_inputs=1, measured_outputs=0),
                   dobsym.ArgumentTypeError, "control_inputs must hold input indices"),
    "feedthrough": (lambda: dobsym.from_statespace(random_statespace(), control_inputs=3,
                                                   disturbance_inputs=1,
                                                   measured_outputs=[0, 2]),
                    dobsym.ModelError, "feedthrough D from input spare to output other"),
    "not a StateSpace": (lambda: dobsym.from_statespace(control.tf([1], [1, 1]),
                                                        control_inputs=0,
                                                        disturbance_inputs=0,
                                                        measured_outputs=0),
                         dobsym.ArgumentTypeError, "sys must be a control.StateSpace"),
    "delay": (lambda: dobsym.to_statespace(dc_motor().replace(delay=0.1)), dobsym.ModelError,
              "input delay h = 0.1"),
    "names": (lambda: dobsym.to_statespace(dc_motor(), inputs=["V"]), dobsym.ModelError,
              "inputs must have 3 names"),
    "model kind": (lambda: dobsym.to_statespace(np.eye(2)), dobsym.ArgumentTypeError,
                   "model must be a DisturbedModel"),
    "continuous flag": (lambda: dobsym.controller_statespace(dc_motor_controller(),
                                                             continuous=True),
                        dobsym.ModelError, "continuous=True needs a continuous-time"),
    "continuous controller": (lambda: dobsym.controller_statespace(_continuous_controller()),
                              dobsym.ModelError, "pass continuous=True"),
    "controller kind": (lambda: dobsym.controller_iosystem(object()),
                        dobsym.ArgumentTypeError, "controller"),
    "nlsys kind": (lambda: dobsym.plant_from_nlsys(random_statespace()),
                   dobsym.ArgumentTypeError, "sys must be a control.NonlinearIOSystem"),
    "nlsys time": (lambda: dobsym.plant_from_nlsys(_time_varying()), dobsym.ModelError,
                   "updfcn depends on t"),
    "nlsys untraceable": (lambda: dobsym.plant_from_nlsys(_untraceable()),
                          dobsym.ArgumentTypeError, "updfcn must be written with operations"),
    "nlsys branch": (lambda: dobsym.plant_from_nlsys(_branching()), dobsym.ArgumentTypeError,
                     "updfcn must be written with operations"),
    "nlsys outputs": (lambda: dobsym.plant_from_nlsys(_feedthrough_output(),
                                                      measured_outputs=0),
                      dobsym.ModelError, "measured_outputs: the outfcn of sys depends"),
    "nlsys u_op": (lambda: dobsym.plant_from_nlsys(pendulum(), u_op=[1.0, 2.0, 3.0]),
                   dobsym.ModelError, "u_op"),
    "nlsys exogenous": (lambda: dobsym.plant_from_nlsys(pendulum(), exogenous_inputs=5),
                        dobsym.ModelError, "exogenous_inputs: input index 5"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_inputs_name_the_argument(case):
    call, error, message = BAD[case]
    with pytest.raises(error, match=message):
        call()


def test_missing_python_control_says_how_to_install_it(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "control", None)  # import control raises ImportError
    with pytest.raises(dobsym.DobsymError, match=r"pip install 'dobsym\[control\]'"):
        dobsym.to_statespace(dc_motor())
    with pytest.raises(dobsym.DobsymError, match=r"pip install 'dobsym\[control\]'"):
        dobsym.controller_iosystem(dc_motor_controller())


def test_a_continuous_plant_with_a_discrete_controller_needs_sampling():
    # why the docstrings tell to sample the plant: python-control refuses mixed timebases
    ctrl = dc_motor_controller()
    with pytest.raises(ValueError):
        control.interconnect([dobsym.to_statespace(dc_motor()),
                              dobsym.controller_iosystem(ctrl)],
                             inputs=["d[0]", "d[1]"], outputs=["z[0]"])


def test_the_class_methods_are_the_module_functions():
    """DisturbedModel.from_statespace / .to_statespace and NonlinearPlant.from_nlsys are the
    interop functions (one way to do each thing: the methods delegate)."""
    sys = random_statespace()
    kw = {"control_inputs": "V", "disturbance_inputs": ["T_load", 2],
          "measured_outputs": ["angle", "current"], "performance_outputs": 0}
    assert DisturbedModel.from_statespace(sys, **kw) == dobsym.from_statespace(sys, **kw)
    model = dc_motor()
    a, b = model.to_statespace(), dobsym.to_statespace(model)
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in "ABCD")
    assert a.input_labels == b.input_labels and a.output_labels == b.output_labels
    sysn = pendulum()
    p1 = dobsym.NonlinearPlant.from_nlsys(sysn, x_op=[0.0, 0.0], u_op=[0.2],
                                          exogenous_inputs="d", measured_outputs="pos")
    p2 = dobsym.plant_from_nlsys(sysn, x_op=[0.0, 0.0], u_op=[0.2], exogenous_inputs="d",
                                 measured_outputs="pos")
    x, u, d = [0.3, -0.1], [0.5], [0.2]
    assert np.array_equal(np.asarray(p1.rhs(x, u, d, p1.param_values)),
                          np.asarray(p2.rhs(x, u, d, p2.param_values)))
    with pytest.raises(dobsym.ModelError, match="control_inputs"):
        DisturbedModel.from_statespace(sys, control_inputs=99, disturbance_inputs=1,
                                       measured_outputs=0)


def test_controller_methods_delegate_to_the_interop_functions():
    ctrl = dc_motor_controller(limit=2.0)
    a, b = ctrl.to_statespace(name="K"), dobsym.controller_statespace(ctrl, name="K")
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in "ABCD")
    assert a.dt == b.dt and a.input_labels == b.input_labels and a.name == b.name
    s1, s2 = ctrl.to_iosystem(), dobsym.controller_iosystem(ctrl)
    x, y = np.r_[0.1 * np.ones(ctrl.state_size), 0.5], [0.2, -0.1]
    assert np.array_equal(s1.output(0.0, x, y), s2.output(0.0, x, y))


def test_statespace_takes_the_reference_after_y():
    """A tracking controller (reference filter) as a StateSpace with inputs [y; ref]: its
    response to samples of y and of the reference is the controller step's, run by hand."""
    model = dc_motor()
    design = dobsym.dobc(model, 1e-3, 1.0, r=1, Ts=TS, reference=True)
    eso = ESO(model, 1)
    gain = eso.place(np.linspace(-40.0, -80.0, 7), Ts=TS)
    ctrl = dobsym.controller(design, eso, gain, reference=dobsym.reference_filter(1, 20.0, TS))
    K = ctrl.to_statespace()
    assert K.input_labels == ["y[0]", "y[1]", "ref[0]"]
    rng = np.random.default_rng(1)
    N = 200
    y, ref = rng.normal(size=(N, 2)), np.cumsum(rng.normal(size=N)) * 0.01
    resp = control.forced_response(K, T=np.arange(N) * TS, U=np.vstack([y.T, ref[None, :]]))
    eta, u_prev, us = np.zeros(ctrl.state_size), np.zeros(1), []
    for k in range(N):
        e, u = ctrl.step(eta, y[k], u_prev, ref[k])
        eta, u_prev = np.array(e).reshape(-1), np.array(u).reshape(-1)
        us.append(u_prev[0])
    assert np.allclose(np.asarray(resp.outputs).reshape(-1), us, rtol=1e-9, atol=1e-9)
