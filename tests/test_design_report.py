"""The design report shows the choice of r: step and ramp responses for r' = 0..r (issue 12,
class 9), on a plant that is not in the thesis (a DC motor) and through ``dobsym design``."""

from __future__ import annotations

import numpy as np
import pytest

import dobsym
from dobsym.job._report import ASSUMPTION, order_comparison, order_report

# DC motor: angle, speed, current; voltage input; load torque and supply disturbance; angle and
# current measured (J = 0.01 kg m^2, b = 0.1 N m s, K = 0.01 N m/A, R = 1 Ohm, L = 0.5 H)
J, B, KM, RA, LA = 0.01, 0.1, 0.01, 1.0, 0.5
MOTOR = dobsym.DisturbedModel(
    A=[[0, 1, 0], [0, -B / J, KM / J], [0, -KM / LA, -RA / LA]],
    Bu=[[0], [0], [1 / LA]],
    Bw=[[0, 0], [-1 / J, 0], [0, 1 / LA]],
    Cy=[[1, 0, 0], [0, 0, 1]],
    Cz=[[1, 0, 0]],
)


@pytest.fixture(scope="module")
def motor_r1():
    design = dobsym.dobc(MOTOR, 1e-3, 1.0, r=1)
    eso = dobsym.ESO(MOTOR, 1)
    gain = eso.place(-np.linspace(8.0, 20.0, eso.l))
    return design, dobsym.controller(design, eso, gain, Ts=1e-3)


def test_with_gain_keeps_everything_but_the_gain(motor_r1):
    design, ctrl = motor_r1
    K = np.array(ctrl.K)
    K[:, 5:] = 0.0
    c0 = ctrl.with_gain(K)
    assert type(c0) is type(ctrl) and c0.Ts == ctrl.Ts and c0.method == ctrl.method
    np.testing.assert_array_equal(c0.L, ctrl.L)
    np.testing.assert_array_equal(c0.K, K)


def test_order_comparison_truncates_the_law_on_the_same_observer(motor_r1):
    design, ctrl = motor_r1
    cmp = order_comparison(ctrl, 1, 800)
    assert cmp is not None and cmp.orders == (0, 1)
    assert cmp.step.shape == cmp.ramp.shape == (2, 800)
    # the r' = r row is the shipped controller itself, fed the same step (independent run)
    tr = dobsym.record_trace(ctrl, 800, disturbance=lambda t: np.array([float(t >= cmp.t_on),
                                                                          0.0]))
    np.testing.assert_allclose(cmp.step[1], np.abs(tr.x[:, 0]), rtol=1e-12, atol=1e-15)
    # the r' = 0 row: the law with K_w,1 = 0 (the r = 0 DOBC of Thm 3.3.1, K_w,0 unchanged)
    d0 = dobsym.dobc(MOTOR, 1e-3, 1.0, r=0)
    c0 = ctrl.with_gain(np.hstack([d0.K, np.zeros((1, 2))]))
    tr0 = dobsym.record_trace(c0, 800, disturbance=lambda t: np.array([float(t >= cmp.t_on),
                                                                         0.0]))
    np.testing.assert_allclose(cmp.step[0], np.abs(tr0.x[:, 0]), rtol=1e-12, atol=1e-15)
    # nothing moves before the disturbance arrives
    assert np.all(cmp.step[:, : int(cmp.t_on / 1e-3)] == 0.0)


def test_report_section_states_the_assumption_and_tabulates_each_order(motor_r1):
    _, ctrl = motor_r1
    cmp = order_comparison(ctrl, 1, 400)
    lines = order_report(cmp, 1)
    text = "\n".join(lines)
    assert ASSUMPTION in text and "bounded (r+1)-th derivative" in text
    assert "| r' = 0 |" in text and "| r' = 1 (shipped) |" in text
    assert "r_choice.png" in text


def test_state_law_has_nothing_to_truncate():
    model = dobsym.DisturbedModel([[0, 1], [-9, 3]], [[0], [1]], [[0], [1]], delay=0.5)
    eso = dobsym.ESO(model, 1)
    ctrl = dobsym.predictor_controller(dobsym.dobp(model, 0.5, r=1), eso, eso.bandwidth(3.0),
                                       -np.array([[45.0, 18.0]]), Ts=0.05, method="foh")
    assert order_comparison(ctrl, 1, 50) is None
    assert "acts on the (predicted) state only" in "\n".join(order_report(None, 1))


def test_dobsym_design_report_shows_the_choice_of_r(tmp_path):
    from dobsym.cli import main

    out = tmp_path / "out"
    assert main(["design", "--out", str(out)]) == 0  # the built-in MAGLEV, r = 2
    report = (out / "report.md").read_text()
    assert "## The choice of r" in report and ASSUMPTION in report
    for i in range(3):
        assert f"| r' = {i}" in report
    assert (out / "r_choice.png").stat().st_size > 10_000
