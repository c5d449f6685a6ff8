"""The thesis case studies: linear models from linearize() equal the printed formulas."""

from __future__ import annotations

import numpy as np
import pytest

import dobsym


def test_maglev_linearization_equals_printed_3_23(maglev_case):
    # thesis (3.23), written from Table 3.1's symbols (G0 = z_t0 - z0)
    p = dobsym.examples.MAGLEV_PARAMS
    kb, kf, mc, Nc, Ap, Lc, Rc = (p[k] for k in ("k_b", "k_f", "m_c", "N_c", "A_p", "L_c", "R_c"))
    I0, G0 = p["I_0"], p["G_0"]
    Leff = Lc + kb * Nc * Ap / G0
    A = np.array([
        [-Rc / Leff, -kb * Nc * Ap * I0 / (G0**2 * Leff), 0.0],
        [-2 * kf * kb**2 * I0 / (mc * G0**2), 0.0, 2 * kf * kb**2 * I0**2 / (mc * G0**3)],
        [0.0, -1.0, 0.0],
    ])
    B2 = np.array([[1 / Leff], [0.0], [0.0]])
    G = maglev_case.model
    np.testing.assert_allclose(G.A, A, rtol=1e-12)
    np.testing.assert_allclose(G.Bu, B2, rtol=1e-12)
    np.testing.assert_array_equal(G.Bw, np.eye(3))
    np.testing.assert_array_equal(G.Cy, np.eye(3))
    np.testing.assert_array_equal(G.Cz, np.eye(3))
    # the operating point of Table 3.1 is an equilibrium of the nonlinear plant (3.22)
    assert maglev_case.linearization.residual_norm < 1e-12
    np.testing.assert_allclose(maglev_case.x_op, [10.0, 0.0, 0.015])
    np.testing.assert_allclose(maglev_case.u_op, [100.0])  # V_c0 of Table 3.1


def test_glucose_linearization_equals_printed_3_28(glucose_case):
    p = dobsym.examples.GLUCOSE_PARAMS
    v1, v2, v3, v4 = glucose_case.x_op
    A = np.array([
        [-1 / p["tau_1"], 0, 0, 0],
        [1 / p["tau_2"], -1 / p["tau_2"], 0, 0],
        [0, p["p_2"] * p["S_I"], -p["p_2"], 0],
        [0, 0, -v4, -v3 - p["k_gezi"]],
    ])
    G = glucose_case.model
    np.testing.assert_allclose(G.A, A, rtol=1e-12)
    np.testing.assert_allclose(G.Bu, [[1 / (p["tau_1"] * p["C_l"])], [0], [0], [0]], rtol=1e-12)
    np.testing.assert_array_equal(G.Bw, [[0], [0], [0], [1]])
    np.testing.assert_array_equal(G.Cy, [[0, 0, 0, 1]])
    np.testing.assert_array_equal(G.Cz, [[0, 0, 0, 1]])


def test_glucose_operating_point_is_the_exact_equilibrium(glucose_case):
    # Sec. 3.6 prints v1(0) = v2(0) = 13.68, v3(0) = 0.011, v4(0) = 100, u_I(0) = 2.77e4 (rounded)
    x, u = glucose_case.x_op, glucose_case.u_op
    assert glucose_case.linearization.residual_norm < 1e-12
    assert x[3] == 100.0
    assert x[0] == pytest.approx(13.68, abs=0.01) and x[1] == pytest.approx(13.68, abs=0.01)
    assert x[2] == pytest.approx(0.011, abs=0.0005)
    assert u[0] == pytest.approx(2.77e4, rel=2e-3)
    r = np.array(glucose_case.plant(x, u, 0.0)).ravel()
    np.testing.assert_allclose(r, 0.0, atol=1e-12)


def test_meal_appearance_convention():
    # (3.27) read literally, C_H in grams: peak C_H / (V_G tau_m e) at tau_m after the meal
    d = dobsym.examples.meal_appearance
    peak = 50.0 / (0.123 * 47.0 * np.e)
    assert float(d(8 * 60 + 47.0)) == pytest.approx(peak, rel=1e-12)
    assert peak == pytest.approx(3.2, abs=0.05)
    assert float(d(8 * 60 - 1.0)) == 0.0


def test_coupled_scalar_and_delayed_oscillator():
    c = dobsym.examples.coupled_scalar(2.0)
    G = c.model
    assert (G.A, G.Bu, G.Bw, G.Cy) == ([[1.0]], [[1.0]], [[1.0]], [[1.0]])
    assert float(c.plant(1.0, 0.0, 0.0)) == 3.0  # (1 + beta) x
    o = dobsym.examples.delayed_oscillator()
    np.testing.assert_array_equal(o.model.A, [[0, 1], [-9, 3]])
    np.testing.assert_array_equal(o.model.Bu, [[0], [1]])
    np.testing.assert_array_equal(o.model.Bw, [[0], [1]])
    assert o.model.delay == 0.5


def test_case_studies_are_frozen(maglev_case):
    with pytest.raises(AttributeError):
        maglev_case.model = None
    with pytest.raises(TypeError):
        maglev_case.params["m_c"] = 1.0
    with pytest.raises(TypeError, match="unknown MAGLEV parameter"):
        dobsym.examples.maglev(mass=3.0)
