"""Parametric plants: NonlinearPlant(params=...) and simulate(..., params=...) against plants
built directly with the changed values (MAGLEV Table 3.1, glucose Table 3.2, a linear plant),
the nominal run unchanged, and one compiled loop for every parameter set."""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym import ModelError, simulate
from dobsym.examples import glucose, maglev
from dobsym.examples.glucose_study import GLUCOSE_PARAMS
from dobsym.examples.glucose_study import controllers as glucose_controllers
from dobsym.examples.maglev_study import MAGLEV_PARAMS
from dobsym.examples.maglev_study import controllers as maglev_controllers
from dobsym.observer import ESO


def _bare(case, plant_fn, ctl, **kw):
    """The run of the numeric plant Function ``plant_fn`` with the case's coordinate maps."""
    xop = ca.DM(case.x_op)
    return simulate(plant_fn, ctl, x_op=case.x_op, u_op=case.u_op,
                    measure=lambda x: case.g(x) - case.g(xop),
                    output=lambda x: case.h(x) - case.h(xop), **kw)


@pytest.fixture(scope="module")
def mag():
    case = maglev()
    return case, maglev_controllers(case)["dobc_r2"]


@pytest.fixture(scope="module")
def glu():
    case = glucose()
    return case, glucose_controllers(case)["dobc_r2"]


def test_case_studies_carry_their_tables_as_symbols(mag, glu):
    for (case, _), table in ((mag, MAGLEV_PARAMS), (glu, GLUCOSE_PARAMS)):
        assert list(case.params) == list(table)
        assert case.rhs.numel_in(3) == len(table)
        assert case.plant.n_in() == 3  # the plant at the table values, as before


def test_default_params_run_is_todays_run(mag, glu):
    # "today": the numeric plant Function at the table values (case.plant), through the same
    # loop as before; the parametric case study must give the same trajectory
    case, ctl = mag
    a = simulate(case, ctl, t_final=0.2, exogenous=0.05)
    b = _bare(case, case.plant, ctl, t_final=0.2, exogenous=0.05, gamma=0.1)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-12, atol=1e-12)
    c = simulate(case, ctl, t_final=0.2, exogenous=0.05, params={})
    np.testing.assert_array_equal(a.x, c.x)
    case, ctl = glu
    a = simulate(case, ctl, t_final=600.0, exogenous=lambda t: 0.5 * (t > 100))
    b = _bare(case, case.plant, ctl, t_final=600.0, exogenous=lambda t: 0.5 * (t > 100))
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)


def test_maglev_params_reproduce_the_plant_built_with_them(mag):
    case, ctl = mag
    # heavier carriage with the force constant scaled (gravity balance k_f k_b^2 I_0^2 =
    # m_c g G_0^2 kept, so maglev(**over) is built at the same operating point), other coil
    over = {"m_c": 1100.0, "k_f": 9810.0 * 1.1, "R_c": 10.5, "L_c": 0.12}
    a = simulate(case, ctl, t_final=0.2, exogenous=0.05, params=over)
    other = maglev(**over)
    b = _bare(case, other.plant, ctl, t_final=0.2, exogenous=0.05)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-15)
    nominal = simulate(case, ctl, t_final=0.2, exogenous=0.05)
    assert np.max(np.abs(a.x[:, 2] - nominal.x[:, 2])) > 1e-6  # the values did enter


def test_glucose_params_reproduce_the_plant_built_with_them(glu):
    case, ctl = glu
    over = {"tau_1": 55.0, "p_2": 0.02}  # leave the equilibrium where it is

    def meal(t):
        return 0.5 * (t > 100)

    a = simulate(case, ctl, t_final=600.0, exogenous=meal, params=over)
    b = _bare(case, glucose(**over).plant, ctl, t_final=600.0, exogenous=meal)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)
    nominal = simulate(case, ctl, t_final=600.0, exogenous=meal)
    assert np.max(np.abs(a.x[:, 3] - nominal.x[:, 3])) > 1e-3


def test_unknown_parameter_is_refused_naming_it(mag):
    case, ctl = mag
    with pytest.raises(ModelError, match="params.*mass"):
        simulate(case, ctl, t_final=0.01, params={"mass": 3.0})
    with pytest.raises(ModelError, match="params"):
        simulate(case.plant, ctl, t_final=0.01, x_op=case.x_op, u_op=case.u_op,
                 params={"m_c": 3.0})


def _linear(k: float | None):
    """x' = [[0, 1], [-k, -1]] x + [0; 1] (u + d): k a parameter (None) or a number."""
    x, u, d = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("d", 1)
    p = ca.SX.sym("p", 2)
    kk, c = (p[0], p[1]) if k is None else (k, 1.0)
    rhs = ca.vertcat(x[1], -kk * x[0] - c * x[1] + u + d)
    if k is None:
        return dobsym.NonlinearPlant(ca.Function("lin_p", [x, u, d, p], [rhs]),
                                     params={"k": 2.0, "c": 1.0})
    return ca.Function("lin", [x, u, d], [rhs])


def _linear_ctl():
    model = dobsym.DisturbedModel([[0.0, 1.0], [-2.0, -1.0]], [[0.0], [1.0]], [[0.0], [1.0]])
    design = dobsym.dobc(model, gamma=1.0, r=0)
    eso = ESO(model, 0)
    return dobsym.controller(design, eso, eso.place([-8.0, -9.0, -10.0]).L, Ts=0.01)


def test_a_plant_with_its_own_parameters():
    plant, ctl = _linear(None), _linear_ctl()
    assert plant.nd == 1 and list(plant.params) == ["k", "c"]
    a = simulate(plant, ctl, t_final=2.0, x0=[1.0, 0.0], exogenous=[0.3], params={"k": 3.5})
    b = simulate(_linear(3.5), ctl, t_final=2.0, x0=[1.0, 0.0], exogenous=[0.3])
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-14)
    # (x, u, p): no exogenous input
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    f = ca.Function("lin_xup", [x, u, p], [ca.vertcat(x[1], -p[0] * x[0] - x[1] + u)])
    plant2 = dobsym.NonlinearPlant(f, params={"k": 2.0})
    assert plant2.nd == 0
    c = simulate(plant2, ctl, t_final=2.0, x0=[1.0, 0.0], params={"k": 3.5})
    d = simulate(_linear(3.5), ctl, t_final=2.0, x0=[1.0, 0.0])
    np.testing.assert_allclose(c.x, d.x, rtol=1e-12, atol=1e-14)
    # a continuous controller integrated with the plant
    cont = dobsym.controller(dobsym.dobc(ctl.model, gamma=1.0, r=0), ctl.eso, ctl.L)
    e = simulate(plant, cont, t_final=2.0, dt=0.01, x0=[1.0, 0.0], params={"k": 3.5})
    f2 = simulate(_linear(3.5), cont, t_final=2.0, dt=0.01, x0=[1.0, 0.0])
    np.testing.assert_allclose(e.x, f2.x, rtol=1e-10, atol=1e-13)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_parameters_enter_without_recompiling():
    from dobsym.simulation import _loop as _simloop

    plant, ctl = _linear(None), _linear_ctl()
    kw = {"t_final": 1.0, "x0": [1.0, 0.0], "integrator": "rk", "compile": True}
    first = simulate(plant, ctl, params={"k": 2.5}, **kw)
    assert first.diagnostics["compiled"]
    cached = len(_simloop._JIT_CACHE)
    runs = [simulate(plant, ctl, params={"k": k}, **kw) for k in (1.5, 3.0)]
    assert len(_simloop._JIT_CACHE) == cached  # no new compiled step
    for r, k in zip(runs, (1.5, 3.0), strict=True):
        assert r.diagnostics["compiled"] and r.diagnostics["compile_time"] == 0.0
        ref = simulate(_linear(k), ctl, t_final=1.0, x0=[1.0, 0.0], integrator="rk")
        np.testing.assert_allclose(r.x, ref.x, rtol=1e-12, atol=1e-14)
