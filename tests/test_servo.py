"""The DC motor position servo study (issue 15, item 5): dobsym/examples/servo_study.py.

Independent references: the PID numbers are recomputed here from the motor's physical
parameters (the comment of codegen/dc_motor.toml: J, b, K, R, L) by the SIMC rules; the
sampled PID is checked against a plain-Python Astrom-Hagglund recursion; the LADRC gains
against the binomial coefficients of (s + omega_o)^4 and (s + omega_c)^3; the study's own
loop (used for PID and LADRC) against dobsym.simulate on a DOBC controller; the steady state
after the load step against the hand value u = 100 w_0 (speed 0, current 100 w_0 at rest).
The claims asserted on the study's numbers are those of the notebook and the final report.
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

import dobsym
from dobsym.examples import servo_study as ss

J, B, KT, R, L = 0.01, 0.1, 0.01, 1.0, 0.5  # codegen/dc_motor.toml, comment


@pytest.fixture(scope="module")
def out():
    return ss.study()


def test_pid_tuning_is_simc_from_the_physical_parameters():
    # angle/u = KT / (s ((J s + b)(L s + R) + KT^2)): integrator, two lags, k' = KT/(bR+KT^2)
    a2, a1, a0 = J * L, J * R + B * L, B * R + KT ** 2
    p = np.sort(-np.roots([a2, a1, a0]).real)  # 1.9975, 10.0025
    k = KT / a0
    tau2 = 1 / p[0] + 0.5 / p[1]  # half rule: half of the neglected lag to tau2 ...
    theta = 0.5 / p[1] + ss.TS / 2  # ... half to the delay, plus the hold's half sample
    Kc, tI, tD = 1 / (k * 2 * theta), 8 * theta, tau2  # SIMC, tau_c = theta
    want = {"k": k, "tau2": tau2, "theta": theta, "Kc": Kc, "tau_I": tI, "tau_D": tD,
            "K": Kc * (tI + tD) / tI, "Ti": tI + tD, "Td": tI * tD / (tI + tD)}
    got = ss.pid_tuning()
    for name, v in want.items():
        assert got[name] == pytest.approx(v, rel=1e-12), name
    assert got["Tt"] == pytest.approx(math.sqrt(want["Ti"] * want["Td"]), rel=1e-12)
    assert got["K"] == pytest.approx(233.79, abs=0.01)  # the number in the report


def test_the_sampled_pid_is_the_astrom_hagglund_recursion():
    tun = ss.pid_tuning()
    K, Ti, Td, N, Tt, h = tun["K"], tun["Ti"], tun["Td"], tun["N"], tun["Tt"], ss.TS
    step = ss.pid_step(tun)
    rng = np.random.default_rng(5)
    I = D = y_old = u_old = 0.0
    c = np.zeros(3)
    for k in range(400):  # small errors first (no limit), then large (both limits active)
        y = rng.normal(scale=1e-4 if k < 200 else 0.5)
        ref = 0.0 if k < 200 else 1.0
        D = Td / (Td + N * h) * D - K * Td * N / (Td + N * h) * (y - y_old)
        v = K * (ref - y) + I + D
        u = min(max(v, u_old - ss.RATE_LIMIT * h, -ss.U_MAX), u_old + ss.RATE_LIMIT * h,
                ss.U_MAX)
        I += K * h / Ti * (ref - y) + h / Tt * (u - v)
        cn, uk = step(c, [y, 0.0], u_old, [ref, 0.0])
        assert float(uk) == pytest.approx(u, rel=1e-12, abs=1e-12)
        c, y_old, u_old = np.array(cn).ravel(), y, u
        assert c.tolist() == pytest.approx([I, D, y], rel=1e-10, abs=1e-12)


def test_ladrc_is_the_bandwidth_parametrization():
    wc, wo = ss.ADRC["omega_c"], ss.ADRC["omega_o"]
    d = ss.adrc_design()
    assert d["L"].ravel().tolist() == pytest.approx([4 * wo, 6 * wo ** 2, 4 * wo ** 3, wo ** 4],
                                                    rel=1e-10)
    assert d["gains"] == pytest.approx([wc ** 3, 3 * wc ** 2, 3 * wc], rel=1e-14)
    assert wo == 5 * wc  # omega_o = 5 omega_c (Gao 2003: 3-5 x)
    # the discretized ESO has the fourfold pole exp(-omega_o Ts): compare characteristic
    # polynomials (a repeated eigenvalue is ill-conditioned)
    assert np.poly(d["Phi"]) == pytest.approx(np.poly([math.exp(-wo * ss.TS)] * 4), abs=1e-12)


def test_the_study_loop_reproduces_simulate_on_a_dobc_controller():
    # PID and LADRC run in ss.run_loop; the DOBC step through the same loop must give what
    # dobsym.simulate gives (same RK4 discretization, hold and sampling)
    ctrl = ss.dobc_controller(1, ref="derivatives")
    n = 4000
    t = np.arange(n) * ss.TS
    ref = ss.reference("trapezoid", t)
    plant = ss.servo_plant()
    mine = ss.run_loop(plant, ctrl.step, np.zeros(ctrl.state_size), ref, t_final=4.0)
    res = dobsym.simulate(plant, ctrl, t_final=4.0, exogenous=ss.load_torque(),
                          reference=lambda tt: ss.reference("trapezoid", tt)[0].tolist(),
                          integrator="rk", substeps=ss.SUBSTEPS)
    assert np.max(np.abs(res.u[:n, 0])) >= ss.U_MAX - 1e-9  # a limited run
    np.testing.assert_allclose(mine["u"], res.u[:n, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(mine["angle"], res.z[:n, 0], rtol=0, atol=1e-11)


def test_limits_are_never_exceeded_and_are_active(out):
    for scen, runs in out["runs"].items():
        for name, r in runs.items():
            u = r["u"]
            du = np.abs(np.diff(u, prepend=0.0))  # u_prev = 0 before t = 0
            assert np.max(np.abs(u)) <= ss.U_MAX * (1 + 1e-12), (scen, name)
            assert np.max(du) <= ss.RATE_LIMIT * ss.TS * (1 + 1e-9), (scen, name)
    for name, m in out["metrics"]["step"].items():  # the 1 rad step saturates every one
        assert m["at_magnitude"] > 0.05 and m["at_rate"] > 0, name


@pytest.mark.parametrize("name", ss.CONTROLLERS)
def test_zero_steady_state_error_after_the_load_step_without_friction(name):
    # every controller has integral action (the ESO's disturbance estimate, the PID's I):
    # on the frictionless motor the error after the load step goes to zero and u to the
    # hand value 100 w_0 = 2 V
    plant = ss.servo_plant(friction=0.0)
    t_final, n = 14.0, 14000
    t = np.arange(n) * ss.TS
    if name.startswith("dobc"):
        ctrl = ss.dobc_controller(int(name[-1]))
        res = dobsym.simulate(plant, ctrl, t_final=t_final, exogenous=ss.load_torque(),
                              reference=1.0, integrator="rk", substeps=ss.SUBSTEPS)
        angle, u = res.z[:n, 0], res.u[:n, 0]
    else:
        step = (ss.pid_step(ss.pid_tuning()) if name == "pid"
                else ss.adrc_step(ss.adrc_design()))
        ref = np.column_stack([np.ones(n), np.zeros(n)])
        run = ss.run_loop(plant, step, np.zeros(step.numel_in(0)), ref, t_final=t_final)
        angle, u = run["angle"], run["u"]
    assert np.max(np.abs(angle[t > ss.T_LOAD] - 1.0)) > 1e-3  # the load did push it away
    assert abs(angle[-1] - 1.0) <= 1e-6
    assert u[-1] == pytest.approx(100 * ss.LOAD, abs=1e-5)


def test_claims_of_the_study(out):
    m = out["metrics"]
    for scen in ss.SCENARIOS:  # r = 1 (w' fed forward) cuts the load-step peak by > 3x
        assert m[scen]["dobc_r1"]["peak_load_error"] < m[scen]["dobc_r0"]["peak_load_error"] / 3
        # the PID's peak is about twice the LADRC's and the DOBC r = 1's
        assert m[scen]["pid"]["peak_load_error"] > 1.4 * m[scen]["dobc_r1"]["peak_load_error"]
        assert m[scen]["pid"]["peak_load_error"] > 1.4 * m[scen]["adrc"]["peak_load_error"]
        # Coulomb friction: the low-gain DOBC creeps back for seconds (mrad left at 10 s),
        # the high-gain PID and LADRC are back within 2 mrad in about a second
        for c in ("dobc_r0", "dobc_r1"):
            assert m[scen][c]["settle_load"] > 3.0
            assert abs(m[scen][c]["final_error"]) > 5e-4
        for c in ("pid", "adrc"):
            assert m[scen][c]["settle_load"] < 1.1
            assert abs(m[scen][c]["final_error"]) < 1e-4
    best = min(m["step"], key=lambda c: m["step"][c]["peak_load_error"])
    assert best == "dobc_r1"
    tr = m["trapezoid"]  # the slope fed forward (r = 1) vs not (r = 0) on the ramp
    assert tr["dobc_r1"]["rms_error"] < tr["dobc_r0"]["rms_error"] / 2
    assert tr["pid"]["rms_error"] == min(v["rms_error"] for v in tr.values())
    assert tr["dobc_r0"]["at_magnitude"] == 0.0  # r = 0 never saturates on the ramp
    # the end of the ramp: DOBC r = 1 and PID overshoot by > 0.1 rad, the LADRC by < 5 mrad
    assert min(tr["dobc_r1"]["overshoot"], tr["pid"]["overshoot"]) > 0.1
    assert tr["adrc"]["overshoot"] < 5e-3


def test_markdown_and_figures(out):
    text = ss.markdown(out)
    assert text.count("\n| step |") == 4 and text.count("\n| trapezoid |") == 4
    assert "not settled" in text  # DOBC r = 0 after the load step
    figs = ss.figures(out)
    assert set(figs) == {"signals", "load"}
    assert len(figs["signals"].axes) == 6
    import matplotlib.pyplot as plt

    for f in figs.values():
        plt.close(f)


def test_reference_names():
    with pytest.raises(dobsym.OptionError, match="reference name"):
        ss.reference("ramp", [0.0])


def test_a_smaller_gamma_removes_the_dobc_creep():
    # the creeping after the load is the model file's gentle gamma = 1e-3: at 1e-4 the r = 1
    # DOBC is back inside 2 mrad in < 1 s with no residual; r = 1 beats r = 0 at every gamma
    sw = ss.gamma_sweep((1e-3, 1e-4))
    assert sw[1e-3]["dobc_r1"]["settle_load"] > 3.0
    assert sw[1e-4]["dobc_r1"]["settle_load"] < 1.0
    assert abs(sw[1e-4]["dobc_r1"]["final_error"]) < 2e-4
    for g in sw:
        assert sw[g]["dobc_r1"]["peak_load_error"] < sw[g]["dobc_r0"]["peak_load_error"]


def test_a_slower_ladrc_estimates_the_load_too_slowly():
    # the module docstring: omega_c = 4, omega_o = 20 gives a 23 mrad load peak (10 at the
    # study's omega_c = 10, omega_o = 50)
    n = int(round(ss.T_FINAL / ss.TS))
    t = np.arange(n) * ss.TS
    ref = ss.reference("step", t)
    run = ss.run_loop(ss.servo_plant(), ss.adrc_step(ss.adrc_design(4.0, 20.0)), np.zeros(4),
                      ref)
    m = ss.metrics(t, run["angle"], run["u"], ref[:, 0])
    assert m["peak_load_error"] == pytest.approx(0.023, abs=5e-4)


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                    reason="needs gcc and make")
def test_the_c_package_from_the_model_file_runs_the_servo_loop(tmp_path):
    # dobsym design of codegen/dc_motor_servo.toml ([reference] filter, [saturation] with the
    # study's 12 V and 200 V/s, absolute units around 0.5 rad): the same design as the study's
    # DOBC r = 1, and its C step, fed the study's friction-motor run (load step, limits
    # active) in absolute units, gives that run's voltages
    res = ss.c_package(tmp_path / "servo-design")
    mine = ss.dobc_controller(1)
    for a, b in zip(res.design.Kr, mine.design.Kr, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(res.design.K, mine.design.K)
    assert res.package.nr == 1
    run = ss.c_replay(res, "step")
    u = run["u_python"]
    assert np.sum(np.abs(u) >= ss.U_MAX - 1e-12) > 100  # the magnitude limit was active
    err = np.max(np.abs(run["u_c"] - u))
    print(f"C vs simulate's controller: max |du| = {err:.3g} V")
    assert err <= 1e-9  # measured 5.0e-11 V (absolute units: 0.5 rad offsets, ESO gains)
