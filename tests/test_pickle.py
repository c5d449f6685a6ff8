"""Pickling (issue 14 item 3: Dask process workers): models, plants, controllers and noise
models survive a pickle round trip, and the unpickled objects simulate bit for bit like the
originals (MAGLEV and glucose, thesis Secs. 3.5-3.6; the DC motor and the delayed oscillator
of ``codegen/*.toml`` through the design job; a parametric plant built here)."""

from __future__ import annotations

import pickle
from pathlib import Path
from types import MappingProxyType

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym import simulate
from dobsym.examples import glucose, maglev
from dobsym.examples.glucose_study import controllers as glucose_controllers
from dobsym.examples.glucose_study import meal_appearance
from dobsym.examples.maglev_study import controllers as maglev_controllers
from dobsym.job._job import _compute
from dobsym.job._schema import load_design_file
from dobsym.noise import AR1, Quantized, Sequence, White

CODEGEN = Path(__file__).resolve().parents[1] / "codegen"


def _round_trip(obj):
    return pickle.loads(pickle.dumps(obj))


def _identical(a, b):
    for k in ("t", "x", "y", "u", "z"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert a.metrics == b.metrics


def _linear_plant(model):
    """The design model as a NonlinearPlant x' = A x + Bu u + Bw d (no parameters)."""
    return dobsym.NonlinearPlant.from_model(model)


def test_disturbed_model_round_trip_is_equal_and_stays_immutable():
    G = dobsym.DisturbedModel([[0, 1], [-2, -3]], [0, 1], [[0], [1]], [1, 0], delay=0.25)
    H = _round_trip(G)
    assert H == G and H.delay == 0.25 and (H.n, H.m, H.q, H.p) == (2, 1, 1, 1)
    assert not H.A.flags.writeable
    with pytest.raises(AttributeError, match="immutable"):
        H.A = np.eye(2)


def test_maglev_case_and_controller_simulate_identically():
    case = maglev()
    ctl = maglev_controllers(case)["dobc_r2"]
    case2, ctl2 = _round_trip((case, ctl))
    assert type(case2) is type(case) and isinstance(case2.params, MappingProxyType)
    assert dict(case2.params) == dict(case.params) and case2.model == case.model
    assert not case2.x_op.flags.writeable
    kw = dict(t_final=0.2, exogenous=0.05, params={"m_c": 1100.0},
              noise=White(1e-5, seed=3))
    _identical(simulate(case, ctl, **kw), simulate(case2, ctl2, **kw))
    assert ctl2.spectral_radius == ctl.spectral_radius  # the cache was dropped, rebuilt equal


def test_glucose_case_and_controller_simulate_identically():
    case = glucose()
    ctl = glucose_controllers(case)["dobc_r2"]
    case2, ctl2 = _round_trip((case, ctl))
    p = case.params

    def meals(t):
        return meal_appearance(t, [(10.0, 50.0)], V_G=p["V_G"], tau_m=p["tau_m"])

    kw = dict(t_final=60.0, exogenous=meals, time_unit="min")
    _identical(simulate(case, ctl, **kw), simulate(case2, ctl2, **kw))


@pytest.mark.parametrize("toml, kind", [("dc_motor.toml", dobsym.Controller),
                                        ("delayed_oscillator.toml",
                                         dobsym.PredictorController)])
def test_design_job_controllers_simulate_identically(toml, kind):
    spec = load_design_file(CODEGEN / toml)
    chains, _, _ = _compute(spec)
    ctl = chains[spec.chain].controller
    assert isinstance(ctl, kind)
    plant = _linear_plant(spec.model)
    plant2, ctl2 = _round_trip((plant, ctl))
    x0 = np.r_[0.1, np.zeros(spec.model.n - 1)]
    kw = dict(t_final=100 * spec.Ts, x0=x0, exogenous=[0.01] * spec.model.q)
    _identical(simulate(plant, ctl, **kw), simulate(plant2, ctl2, **kw))


def test_parametric_plant_and_noise_models_round_trip():
    x, u, p = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    tank = dobsym.NonlinearPlant(ca.Function("f", [x, u, p], [-p * ca.sqrt(x) + u]),
                                 x_op=[4.0], u_op=[2.0], params={"a": 1.0})
    tank2 = _round_trip(tank)
    assert isinstance(tank2.params, MappingProxyType) and dict(tank2.params) == {"a": 1.0}
    np.testing.assert_array_equal(tank2.param_vector({"a": 0.5}), [0.5])
    with pytest.raises(TypeError):
        tank2.params["a"] = 2.0  # type: ignore[index]
    model = dobsym.DisturbedModel([[-0.25]], [1.0], [1.0])
    eso = dobsym.ESO(model, 0)
    ctl = dobsym.controller(dobsym.dobc(model, gamma=1.0), eso, eso.place([-5.0, -6.0]).L,
                            Ts=0.01)
    tank3, ctl2 = _round_trip((tank, ctl))
    for noise in (White(0.01, seed=1), AR1(0.01, 0.9, seed=2),
                  Quantized(1e-3, inner=White(1e-3, seed=4)),
                  Sequence(np.linspace(0.0, 0.01, 101))):
        noise2 = _round_trip(noise)
        np.testing.assert_array_equal(noise2.samples(101, 1), noise.samples(101, 1))
        assert noise2.step == noise.step
        kw = dict(t_final=1.0, x0=[4.2], params={"a": 1.2}, integrator="rk")
        _identical(simulate(tank, ctl, noise=noise, **kw),
                   simulate(tank3, ctl2, noise=noise2, **kw))
