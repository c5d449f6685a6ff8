"""Tests of dobsym.simulate: the compiled closed loop against exact LTI recursions, delays,
saturation, the coordinate maps, bad inputs and the divergence stop."""

from __future__ import annotations

import dataclasses
import os
import shutil

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import dobsym
from dobsym import SimulationDiverged, simulate
from dobsym.observer import ESO

A = np.array([[0.0, 1.0], [-9.0, 3.0]])  # thesis (5.18), an unstable oscillator
BU = np.array([[0.0], [1.0]])
BW = np.array([[0.0], [1.0]])
D_CONST = 0.7  # constant exogenous input of the linear test plant


def _plant() -> ca.Function:
    x, u, d = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("d", 1)
    rhs = ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(BU), u) + ca.mtimes(ca.DM(BW), d)
    return ca.Function("lin", [x, u, d], [rhs], ["x", "u", "d"], ["xdot"])


def _loop(delay: float = 0.0, *, Ts: float | None = 0.1, u_min=None):
    model = dobsym.DisturbedModel(A, BU, BW, delay=delay)
    design = dobsym.dobc(model, gamma=1.0, r=1)
    eso = ESO(model, 1)
    L = eso.place([-6, -7, -8, -9]).L
    # the delay is not compensated: the loop may be unstable (the tests compare trajectories);
    # certify=False is the opt-out of the sampled-loop certificate (issue 13)
    ctl = dobsym.controller(design, eso, L, Ts=Ts, u_min=u_min, certify=False)
    return model, eso, L, ctl


def _gamma(h: float, B: np.ndarray) -> np.ndarray:
    """int_0^h e^{A s} ds B by a block exponential (independent of dobsym)."""
    n = A.shape[0]
    M = np.zeros((n + B.shape[1], n + B.shape[1]))
    M[:n, :n] = A * h
    M[:n, n:] = B * h
    return scipy.linalg.expm(M)[:n, n:]


def _eso_zoh(eso: ESO, L: np.ndarray, Ts: float):
    F = eso.A - L @ eso.C
    B = np.hstack([eso.Bu, L])
    l = F.shape[0]
    M = np.zeros((l + B.shape[1], l + B.shape[1]))
    M[:l, :l] = F * Ts
    M[:l, l:] = B * Ts
    E = scipy.linalg.expm(M)
    return E[:l, :l], E[:l, l:l + 1], E[:l, l + 1:]


def _reference(delay: float, Ts: float, N: int, x0: np.ndarray):
    """Exact sampled loop: ZOH plant with a (fractional) input delay, ZOH ESO, u = K eta_hat."""
    model, eso, L, ctl = _loop(delay, Ts=Ts)
    Phi, Gu, Gy = _eso_zoh(eso, L, Ts)
    D = int(np.floor(delay / Ts + 1e-9))
    frac = delay - D * Ts
    Ad = scipy.linalg.expm(A * Ts)
    x, eta = x0.copy(), np.zeros(eso.l)
    hist = {k: np.zeros(1) for k in range(-D - 2, 0)}
    xs, us = [x.copy()], []
    for k in range(N):
        y = x.copy()
        u = ctl.K @ eta
        hist[k] = u
        us.append(u)
        u_early, u_late = hist[k - D - 1], hist[k - D]
        x = (Ad @ x + scipy.linalg.expm(A * (Ts - frac)) @ _gamma(frac, BU) @ u_early
             + _gamma(Ts - frac, BU) @ u_late + _gamma(Ts, BW)[:, 0] * D_CONST)
        eta = Phi @ eta + Gu @ u + Gy @ y
        xs.append(x.copy())
    return ctl, np.array(xs), np.array(us)


@pytest.mark.parametrize("delay", [0.0, 0.2, 0.23])
def test_sampled_loop_matches_exact_recursion(delay):
    # ZOH plant + ZOH ESO: the compiled loop equals the exact discrete recursion, including an
    # input delay that is a multiple of Ts (0.2) and one that switches mid-period (0.23).
    Ts, N = 0.1, 30
    x0 = np.array([0.3, -0.1])
    ctl, xs, us = _reference(delay, Ts, N, x0)
    res = simulate(_plant(), ctl, t_final=N * Ts, x0=x0, exogenous=[D_CONST], rtol=1e-11,
                   atol=1e-13)
    assert res.x.shape == (N + 1, 2) and res.t.shape == (N + 1,)
    np.testing.assert_allclose(res.x, xs, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(res.u_command[:N], us, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(res.y, res.x)  # default measure Cy (x - x_op), Cy = I, x_op = 0


def test_continuous_controller_matches_matrix_exponential():
    model, eso, L, ctl = _loop(Ts=None)
    n, l = 2, eso.l
    F = eso.A - L @ eso.C
    M = np.zeros((n + l + 1, n + l + 1))
    M[:n, :n] = A
    M[:n, n:n + l] = BU @ ctl.K
    M[:n, -1] = BW[:, 0] * D_CONST
    M[n:n + l, :n] = L @ model.Cy
    M[n:n + l, n:n + l] = F + eso.Bu @ ctl.K
    x0 = np.array([0.3, -0.1])
    res = simulate(_plant(), ctl, t_final=2.0, x0=x0, exogenous=lambda t: D_CONST, dt=0.05,
                   rtol=1e-11, atol=1e-13)
    s0 = np.concatenate([x0, np.zeros(l), [1.0]])
    ref = np.array([scipy.linalg.expm(M * t) @ s0 for t in res.t])
    np.testing.assert_allclose(res.x, ref[:, :n], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(res.eta_hat, ref[:, n:n + l], rtol=1e-7, atol=1e-9)


def test_result_shapes_and_frozen(maglev_case):
    from dobsym.examples.maglev_study import controllers

    ctl = controllers(maglev_case)["dobc_r2"]
    res = simulate(maglev_case, ctl, t_final=0.05, exogenous=0.1)
    N1 = 51
    assert res.x.shape == (N1, 3) and res.u.shape == (N1, 1) and res.y.shape == (N1, 3)
    assert res.eta_hat.shape == (N1, 12) and res.x_hat.shape == (N1, 3)
    assert res.w_hat.shape == (N1, 3, 3)  # (time, derivative order 0..r, q)
    np.testing.assert_array_equal(res.w_hat[:, 1, :], res.eta_hat[:, 6:9])
    np.testing.assert_allclose(res.x[0], maglev_case.x_op)
    np.testing.assert_allclose(res.u_abs, res.u + maglev_case.u_op)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.t = np.zeros(3)  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        res.x[0, 0] = 1.0
    assert {"cost", "int_zz", "int_uRu", "peak_z[2]", "rms_u[0]", "int_u[0]"} <= set(res.metrics)


def test_cost_is_the_integral_of_2_9():
    # Constant applied input: int gamma u'Ru dt = gamma u^2 T exactly; int z'z against the
    # trapezoidal rule on a fine grid.
    model, eso, L, ctl = _loop(Ts=0.01)
    res = simulate(_plant(), ctl, t_final=1.0, x0=[0.3, -0.1], exogenous=[D_CONST])
    uRu = float(np.sum(res.u[:-1, 0] ** 2) * 0.01)
    assert res.metrics["int_uRu"] == pytest.approx(uRu, rel=1e-9)
    zz = np.trapezoid(np.sum(res.z**2, axis=1), res.t)
    assert res.metrics["int_zz"] == pytest.approx(zz, rel=1e-3)
    assert res.metrics["cost"] == pytest.approx(res.metrics["int_zz"] + 1.0 * uRu, rel=1e-9)


def test_saturation_feeds_the_applied_input_to_the_observer(glucose_case):
    # thesis Sec. 3.6: u_I >= 0, i.e. u >= -u_I(0). (a) the controller knows the limit: the
    # applied input never goes below it and the ESO (FOH) is fed the applied input; (b) the
    # same limit only at the actuator: the ESO is fed the unsaturated command.
    from dobsym.examples.glucose_study import controllers, meal_appearance

    lim = -glucose_case.u_op
    ctl_a = controllers(glucose_case)["dobc_r2"]
    ctl_b = controllers(glucose_case)["dobc_r2_unconstrained"]
    kw = {"t_final": 1440.0, "exogenous": meal_appearance}
    a = simulate(glucose_case, ctl_a, **kw)
    b = simulate(glucose_case, ctl_b, actuator_min=lim, **kw)
    for res in (a, b):
        assert np.all(res.u[:, 0] >= lim[0] - 1e-9)
        assert np.all(res.u_abs[:, 0] >= -1e-6)
    assert np.min(b.u_command[:, 0]) < lim[0] - 1e3  # the command of (b) does go below 0
    np.testing.assert_array_equal(a.u, a.u_command)

    def replay(res, fed):
        # FOH ESO (DiscreteObserver) recursion fed with `fed` as u_{k-1}
        dob = ctl_a.discrete
        zeta = ctl_a.initial_state(None, u_prev=np.zeros(1), y0=res.y[0])
        out = []
        for k in range(len(res.t)):
            u_prev = fed[k - 1] if k else np.zeros(1)
            eh = zeta + dob.Gamma_u @ u_prev + dob.Gamma_2 @ res.y[k]
            out.append(eh)
            zeta = dob.Phi @ eh + (dob.Gamma_1 - dob.Gamma_2) @ res.y[k]
        return np.array(out)

    scale = np.max(np.abs(a.eta_hat), axis=0)
    np.testing.assert_allclose(replay(a, a.u) / scale, a.eta_hat / scale, atol=1e-9)
    np.testing.assert_allclose(replay(b, b.u_command) / scale, b.eta_hat / scale, atol=1e-9)
    err = np.max(np.abs(replay(b, b.u) - b.eta_hat) / scale)
    assert err > 1e-2  # (b)'s observer did not see the applied input
    # and the plant sees the difference (measured: peak glucose 236.0 (a) vs 233.1 mg/dl (b))
    assert np.max(np.abs(a.x[:, 3] - b.x[:, 3])) > 1.0


def test_custom_measure_output_and_operating_point(maglev_case):
    from dobsym.examples.maglev_study import controllers

    ctl = controllers(maglev_case)["dobc_r2"]
    xop = np.array(maglev_case.x_op)
    a = simulate(maglev_case, ctl, t_final=0.2, exogenous=0.05)
    b = simulate(maglev_case.plant, ctl, t_final=0.2, exogenous=0.05, x_op=xop,
                 u_op=maglev_case.u_op, measure=lambda x: x - ca.DM(xop),
                 output=lambda x: x[2] - xop[2], gamma=0.1)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12)
    assert b.z.shape == (201, 1)
    np.testing.assert_allclose(b.z[:, 0], a.z[:, 2], rtol=1e-12)


def test_plot_draws_three_panels_and_overlays():
    model, eso, L, ctl = _loop()
    res = simulate(_plant(), ctl, t_final=1.0, exogenous=[D_CONST])
    fig = res.plot(title="test")
    assert len(fig.axes) == 3
    fig2 = res.plot(axes=fig.axes, label="again")
    assert fig2 is fig
    assert len(fig.axes[0].lines) == 4  # two z components, twice
    with pytest.raises(ValueError, match="axes must hold 3 Axes"):
        res.plot(axes=fig.axes[:2])


def test_divergence_maglev_without_control(maglev_case):
    # The open-loop MAGLEV is unstable (eig 7.07 +- 16.7j): with K = 0 the magnet hits the rail
    # or drops; the run stops at the bound with a message, not a wall of NaNs.
    from dobsym.examples.maglev_study import observer_gain

    eso = ESO(maglev_case.model, 2)
    ctl = dobsym.controller(np.zeros((1, 12)), eso, observer_gain(eso), Ts=1e-3,
                            certify=False)  # no control: the loop is the unstable plant
    with pytest.raises(SimulationDiverged,
                       match=r"at t = [0-9.e-]+ s the state air gap = [0-9.e-]+ left its "
                             r"bound \[0.001, 0.05\]") as info:
        simulate(maglev_case, ctl, t_final=5.0, exogenous=0.1,
                 state_names=("I", "z_dot", "air gap"), bounds={"air gap": (0.001, 0.05)})
    exc = info.value
    assert isinstance(exc, dobsym.SolverError) and exc.status == "diverged"
    assert exc.state == "air gap" and exc.bound == (0.001, 0.05)
    assert 0 < exc.t < 5.0
    part = exc.result
    assert part.t[-1] == pytest.approx(exc.t)
    assert np.all(np.isfinite(part.x))
    assert not (0.001 <= part.x[-1, 2] <= 0.05)
    assert np.all((part.x[:-1, 2] >= 0.001) & (part.x[:-1, 2] <= 0.05))


def test_divergence_integrator_failure_is_reported():
    # x' = x^2 from x = 1 blows up at t = 1 inside a period: CVODES fails; the message says
    # when (no bounds given).
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    plant = ca.Function("blow", [x, u], [x**2 + 0 * u])
    model = dobsym.DisturbedModel([[0.0]], [[1.0]], [[1.0]])
    eso = ESO(model, 0)
    ctl = dobsym.controller(np.zeros((1, 2)), eso, [[2.0], [1.0]], Ts=0.1, certify=False)
    with pytest.raises(SimulationDiverged, match="integrator failed in the period starting at "
                                                 r"t = 0.9 s") as info:
        simulate(plant, ctl, t_final=2.0, x0=[1.0])
    assert np.all(np.isfinite(info.value.result.x))


def test_bad_inputs(maglev_case):
    from dobsym.examples.maglev_study import controllers

    ctl = controllers(maglev_case)["dobc_r2"]
    cont = controllers(maglev_case, Ts=None)["dobc_r2"]
    with pytest.raises(ValueError, match="t_final must be finite and > 0"):
        simulate(maglev_case, ctl, t_final=0.0)
    with pytest.raises(ValueError, match="t_final must be finite and > 0"):
        simulate(maglev_case, ctl, t_final=-1.0)
    with pytest.raises(ValueError, match=r"must be a positive multiple of Ts = 0.001"):
        simulate(maglev_case, ctl, t_final=0.0105)
    with pytest.raises(ValueError, match="x0 must have 3 entries"):
        simulate(maglev_case, ctl, t_final=0.01, x0=[10.0, 0.0])
    with pytest.raises(ValueError, match="x0 must be finite"):
        simulate(maglev_case, ctl, t_final=0.01, x0=[10.0, np.nan, 0.015])
    with pytest.raises(ValueError, match="x0: the state x\\[2\\] = 0.1 is outside its bound"):
        simulate(maglev_case, ctl, t_final=0.01, x0=[10.0, 0.0, 0.1], bounds={2: (0.001, 0.05)})
    with pytest.raises(ValueError, match="exogenous must have 1 entries"):
        simulate(maglev_case, ctl, t_final=0.01, exogenous=[1.0, 2.0])
    with pytest.raises(ValueError, match="exogenous must return 1 values"):
        simulate(maglev_case, ctl, t_final=0.01, exogenous=lambda t: ca.vertcat(t, t))
    with pytest.raises(TypeError, match="exogenous must be a casadi.Function or a callable"):
        simulate(maglev_case, ctl, t_final=0.01, exogenous=lambda t: {0.0: 1.0}[t])
    with pytest.raises(ValueError, match="exogenous gives non-finite values at t = 0"):
        simulate(maglev_case, ctl, t_final=0.01, exogenous=lambda t: np.sin(float(t)))
    with pytest.raises(TypeError, match="controller must be a dobsym Controller"):
        simulate(maglev_case, "pid", t_final=0.01)
    with pytest.raises(TypeError, match="plant must be a casadi.Function"):
        simulate(lambda x, u, d: x, ctl, t_final=0.01)
    x, u2, d = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("d", 1)
    bad = ca.Function("bad", [x, u2, d], [x])
    with pytest.raises(ValueError, match="the plant's input u must have 1 entries"):
        simulate(bad, ctl, t_final=0.01)
    with pytest.raises(ValueError, match="measure must return 3 values"):
        simulate(maglev_case, ctl, t_final=0.01, measure=lambda x: x[0])
    with pytest.raises(ValueError, match="integrator must be one of 'cvodes', 'rk'"):
        simulate(maglev_case, ctl, t_final=0.01, integrator="euler")
    with pytest.raises(ValueError, match="substeps must be a positive integer"):
        simulate(maglev_case, ctl, t_final=0.01, integrator="rk", substeps=0)
    with pytest.raises(ValueError, match="rtol must be finite and > 0"):
        simulate(maglev_case, ctl, t_final=0.01, rtol=0.0)
    with pytest.raises(ValueError, match="bounds: unknown state 'gap'"):
        simulate(maglev_case, ctl, t_final=0.01, bounds={"gap": (0, 1)})
    with pytest.raises(ValueError, match="bounds: state index must be in 0..2"):
        simulate(maglev_case, ctl, t_final=0.01, bounds={3: (0, 1)})
    with pytest.raises(ValueError, match=r"bounds\[2\]: lower must be < upper"):
        simulate(maglev_case, ctl, t_final=0.01, bounds={2: (1, 0)})
    with pytest.raises(ValueError, match="state_names must have 3 entries"):
        simulate(maglev_case, ctl, t_final=0.01, state_names=("a",))
    with pytest.raises(ValueError, match="dt is the output grid of continuous controllers"):
        simulate(maglev_case, ctl, t_final=0.01, dt=0.001)
    with pytest.raises(ValueError, match="eta_hat0 must have 12 entries"):
        simulate(maglev_case, cont, t_final=0.01, eta_hat0=np.zeros(3))
    delayed = maglev_case.model.replace(delay=0.01)
    eso = ESO(delayed, 2)
    cd = dobsym.controller(cont.K, eso, cont.L)
    with pytest.raises(ValueError, match="input delay with a continuous-time controller"):
        simulate(maglev_case, cd, t_final=0.01)


# --------------------------------------------------------------------------------------------
# compile=: the RK4 loop JIT-compiled to C
# --------------------------------------------------------------------------------------------

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc to JIT-compile with")


def _fields(res) -> dict:
    return {"x": res.x, "u": res.u, "u_command": res.u_command, "eta_hat": res.eta_hat,
            "z": res.z, "y": res.y}


@needs_gcc
@pytest.mark.parametrize("Ts, delay, t_final", [
    (0.1, 0.25, 250.0),  # sampled, fractional input delay; 2500 steps: a 2000-step chunk + rest
    (None, 0.0, 2.0),    # continuous controller on the output grid dt
])
def test_compiled_loop_matches_virtual_machine(tmp_path, monkeypatch, Ts, delay, t_final):
    # same operations in the same order: the JIT-compiled loop reproduces the SX virtual
    # machine to rounding; no JIT file is left in the working directory
    monkeypatch.chdir(tmp_path)
    _, _, _, ctl = _loop(delay, Ts=Ts)
    kw = {"t_final": t_final, "x0": [0.3, -0.1], "exogenous": [D_CONST], "integrator": "rk",
          "substeps": 3}
    if Ts is None:
        kw["dt"] = 0.05
    vm = simulate(_plant(), ctl, **kw)
    jit = simulate(_plant(), ctl, compile=True, **kw)
    assert not vm.diagnostics["compiled"] and jit.diagnostics["compiled"]
    assert jit.diagnostics["integrator"] == "RK4 (fixed step, 3 steps per period)"
    assert len(jit.t) == len(vm.t) == round(t_final / (Ts or 0.05)) + 1
    for name, a in _fields(vm).items():
        np.testing.assert_allclose(_fields(jit)[name], a, rtol=1e-12, atol=1e-14, err_msg=name)
    for key, v in vm.metrics.items():
        assert jit.metrics[key] == pytest.approx(v, rel=1e-12, abs=1e-14), key
    again = simulate(_plant(), ctl, compile="gcc", **kw)  # cached for the process
    assert again.diagnostics["compiled"] and again.diagnostics["compile_time"] == 0.0
    np.testing.assert_array_equal(again.x, jit.x)
    assert os.listdir(tmp_path) == []


@needs_gcc
def test_compiled_loop_maglev_stops_on_divergence(maglev_case):
    # the nonlinear plant, compiled: same trajectory, and the bound stop still works
    from dobsym.examples.maglev_study import controllers

    ctl = controllers(maglev_case)["dobc_r2"]
    kw = {"t_final": 0.3, "exogenous": 0.1, "integrator": "rk", "substeps": 2}
    vm = simulate(maglev_case, ctl, **kw)
    jit = simulate(maglev_case, ctl, compile=True, **kw)
    assert jit.diagnostics["compiled"]
    np.testing.assert_allclose(jit.x, vm.x, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(jit.eta_hat, vm.eta_hat, rtol=1e-12, atol=1e-14)
    off = dobsym.controller(np.zeros_like(ctl.K), ctl.eso, ctl.L, Ts=ctl.Ts, certify=False)
    with pytest.raises(SimulationDiverged, match="the state x\\[2\\]") as info:
        simulate(maglev_case, off, t_final=2.0, exogenous=0.1, bounds={2: (0.001, 0.05)},
                 integrator="rk", substeps=2, compile=True)
    assert info.value.result.diagnostics["compiled"]


@pytest.mark.parametrize("compiler", ["/nonexistent/dobsym-cc", "false"])
def test_compile_falls_back_with_a_warning(tmp_path, monkeypatch, compiler):
    # a compiler that is missing, or that fails (``false`` exits 1): RuntimeWarning, and the
    # run goes on in the virtual machine with the same result
    monkeypatch.chdir(tmp_path)
    _, _, _, ctl = _loop(Ts=0.1)
    kw = {"t_final": 3.0, "x0": [0.3, -0.1], "exogenous": [D_CONST], "integrator": "rk"}
    with pytest.warns(RuntimeWarning, match="could not JIT-compile the loop") as rec:
        res = simulate(_plant(), ctl, compile=compiler, **kw)
    assert rec[0].filename == __file__  # stacklevel=2: points at the caller
    assert not res.diagnostics["compiled"]
    np.testing.assert_array_equal(res.x, simulate(_plant(), ctl, **kw).x)
    assert os.listdir(tmp_path) == []


def test_compile_bad_inputs():
    _, _, _, ctl = _loop(Ts=0.1)
    with pytest.raises(ValueError, match="compile needs integrator='rk'"):
        simulate(_plant(), ctl, t_final=1.0, compile=True)
    for bad in (1.5, "", None):
        with pytest.raises(TypeError, match="compile must be True, False or a C compiler"):
            simulate(_plant(), ctl, t_final=1.0, integrator="rk", compile=bad)
