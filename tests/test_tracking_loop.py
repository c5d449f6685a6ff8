"""Reference tracking in the loop (issue 15, item 1, wiring): the controller step takes the
reference (samples through the reference filter, or derivatives given by the caller), and
``dobsym.simulate(..., reference=)`` feeds it.

Plant: the DC motor of codegen/dc_motor.toml (not in the thesis; no nonlinear plant is given,
so the design model is simulated, by dobsym.simulate's integrator). Expected values are worked
out by hand from the model: at rest with a constant load torque w_0 and supply disturbance w_1
the speed is 0, the current 100 w_0 and the input u = 100 w_0 - w_1 (= 4 V for w = (0.05, 1)).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym import ESO, ModelError
from dobsym.job._schema import load_design_file

MOTOR = Path(__file__).resolve().parents[1] / "codegen" / "dc_motor.toml"
W = (0.05, 1.0)  # load torque (N m), supply disturbance (V): constant
U_SS = 100 * W[0] - W[1]  # the equilibrium input, by hand (module docstring)
RHO = 1.0  # rad


@pytest.fixture(scope="module")
def motor():
    spec = load_design_file(MOTOR)
    model, Ts, r = spec.model, spec.Ts, spec.r
    design = dobsym.dobc(model, spec.gamma, spec.R, r=r, Ts=Ts, reference=True)
    eso = ESO(model, r)
    gain = eso.place(spec.observer["poles"], Ts=Ts, form="current")
    return model, design, eso, gain


def design_plant(model) -> dobsym.NonlinearPlant:
    return dobsym.NonlinearPlant.from_model(model)


def constant_w(t):
    return ca.vertcat(*W)


REFERENCES = {
    "filter": (lambda Ts: dobsym.reference_filter(1, 20.0, Ts), RHO),
    "derivatives": (lambda Ts: "derivatives", [RHO, 0.0]),  # rho and rho' = 0
}


@pytest.mark.parametrize("kind", list(REFERENCES))
@pytest.mark.parametrize("limited", [False, True])
def test_zero_steady_state_error_for_a_constant_reference_under_a_constant_disturbance(
        motor, kind, limited):
    model, design, eso, gain = motor
    make, ref = REFERENCES[kind]
    lim = {"rate_limit": 20.0, "u_min": -6.0, "u_max": 6.0} if limited else {}
    ctrl = dobsym.controller(design, eso, gain, reference=make(design.Ts), **lim)
    # 15 s: the slowest loop mode is -2.01 +- 1.50j (tests/test_tracking.py); the limited
    # loop spends its first seconds at the limits (|z - rho| = 0.46 at 5 s): 20 s
    res = dobsym.simulate(design_plant(model), ctrl, t_final=20.0 if limited else 15.0,
                          exogenous=constant_w, reference=ref)
    err = res.z[:, 0] - RHO
    print(f"{kind} limited={limited}: |z - rho| at 0, 5, 15 s: {abs(err[0]):.3g}, "
          f"{abs(err[5000]):.3g}, {abs(err[-1]):.3g}; u_end {res.u[-1, 0]:.12g}")
    assert abs(err[0]) == RHO  # it started away from the reference
    assert abs(err[-1]) <= 1e-8
    assert abs(res.u[-1, 0] - U_SS) <= 1e-6
    if limited:  # both limits were active, and held
        du = np.abs(np.diff(res.u[:, 0]))
        assert np.all(du <= 20.0 * ctrl.Ts * (1 + 1e-12))
        assert np.sum(du >= 20.0 * ctrl.Ts * (1 - 1e-12)) >= 10
        assert np.max(np.abs(res.u)) <= 6.0 and np.sum(np.abs(res.u) == 6.0) >= 10


def test_a_ramp_reference_is_followed_with_the_derivatives(motor):
    # rho = 0.2 t with rho' given: the r = 1 design feeds the slope forward, exact for a
    # polynomial reference of degree <= r (tests/test_tracking.py): no steady error on a ramp
    model, design, eso, gain = motor
    ctrl = dobsym.controller(design, eso, gain, reference="derivatives")
    res = dobsym.simulate(design_plant(model), ctrl, t_final=15.0, exogenous=constant_w,
                          reference=lambda t: [0.2 * t, 0.2])
    err = res.z[:, 0] - 0.2 * res.t
    print(f"ramp: |error| at 5, 10, 15 s: {abs(err[5000]):.3g} {abs(err[10000]):.3g} "
          f"{abs(err[-1]):.3g}")
    assert abs(err[5000]) > 1e-7  # it did have a transient (the ramp starts at t = 0)
    assert abs(err[-1]) <= 1e-9


def test_the_feedforward_leaves_the_sampled_loop_certificate_unchanged(motor):
    model, design, eso, gain = motor
    plain = dobsym.controller(design, eso, gain)
    for ref in ("derivatives", dobsym.reference_filter(1, 20.0, design.Ts)):
        track = dobsym.controller(design, eso, gain, reference=ref)
        assert np.array_equal(track.sampled_loop().matrix, plain.sampled_loop().matrix)
        assert track.spectral_radius == plain.spectral_radius


def test_the_step_with_a_reference_is_the_law_plus_the_feedforward(motor):
    # u = K eta_hat + Kr rho_r (the gains of dobc(..., reference=True)), no limit active
    model, design, eso, gain = motor
    ctrl = dobsym.controller(design, eso, gain, reference="derivatives")
    plain = dobsym.controller(design, eso, gain)
    rng = np.random.default_rng(2)
    eta, y, u_prev, rho_r = (rng.normal(size=s) for s in (7, 2, 1, 2))
    u = float(ctrl.step(eta, y, u_prev, rho_r)[1])
    u0 = float(plain.step(eta, y, u_prev)[1])
    ff = float((design.Kr_stacked @ rho_r)[0])
    assert u == pytest.approx(u0 + ff, rel=1e-12, abs=1e-12 * (abs(u0) + abs(ff)))


def test_reference_errors(motor):
    model, design, eso, gain = motor
    plain = dobsym.controller(design, eso, gain)
    with pytest.raises(ModelError, match="reference"):
        dobsym.simulate(design_plant(model), plain, t_final=0.01, reference=1.0)
    ctrl = dobsym.controller(design, eso, gain, reference="derivatives")
    with pytest.raises(ModelError, match="reference"):
        dobsym.simulate(design_plant(model), ctrl, t_final=0.01, reference=[1.0, 2.0, 3.0])
    regulate = dobsym.dobc(model, 1e-3, 1.0, r=1, Ts=design.Ts)  # no Kr
    with pytest.raises(ModelError, match="reference needs a tracking design"):
        dobsym.controller(regulate, eso, gain, reference="derivatives")
    with pytest.raises(dobsym.OptionError, match="reference"):
        dobsym.controller(design, eso, gain, reference="samples")
    with pytest.raises(ModelError, match="order r = 1"):
        dobsym.controller(design, eso, gain, reference=dobsym.reference_filter(2, 20.0, 1e-3))
    with pytest.raises(ModelError, match="Ts"):
        dobsym.controller(design, eso, gain, reference=dobsym.reference_filter(1, 20.0, 1e-2))
