"""Closed-loop glucose control, thesis Sec. 3.6: model (3.26), Table 3.2 (patient 1), (3.28).

States (absolute): ``v = [v1, v2, v3, v4]`` (SC insulin, plasma insulin, insulin effect, glucose
in mg/dl); input: the SC insulin delivery ``u_I``; time in minutes. The design model (3.28) is
the linearization at the exact equilibrium with ``v4 = 100 mg/dl``:

    v3 = (k_egp - k_gezi v4) / v4,   v2 = v1 = v3 / S_I,   u_I = C_l v1,

(the text prints the rounded values 13.68, 0.011 and 2.77e4). One disturbance enters the glucose
equation additively (B_1 = e_4), and so does the meal glucose appearance ``d`` of the simulation
plant (3.27).

Meal convention (3.27): ``d(t) = C_H / (V_G tau_m^2) (t - t_meal) exp(-(t - t_meal)/tau_m)`` with
``C_H`` in grams of CHO, ``V_G = 0.123`` and ``tau_m = 47`` min read literally. The peak, at
``t - t_meal = tau_m``, is ``C_H / (V_G tau_m e)``: about 3.2 mg/dl/min for a 50 g meal.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from ._base import CaseStudy, build_case

__all__ = ["glucose", "GLUCOSE_PARAMS", "GLUCOSE_MEALS", "meal_appearance"]

#: Table 3.2 (Kanderian et al. 2009, patient 1) plus the target glucose and (3.27)'s constants.
GLUCOSE_PARAMS = {
    "tau_1": 49.0,  # min, delay in absorption
    "tau_2": 47.0,  # min, delay in absorption
    "C_l": 2020.0,  # ml/min, insulin clearance
    "p_2": 1.6e-2,  # 1/min, delay in insulin action
    "S_I": 8.11e-4,  # ml/uU, insulin sensitivity
    "k_gezi": 2.20e-3,  # 1/min, effect of glucose to reduce glucose itself
    "k_egp": 1.33,  # mg/dl/min, glucose production rate
    "v4_target": 100.0,  # mg/dl, operating glucose
    "V_G": 0.123,  # (3.27)
    "tau_m": 47.0,  # min, (3.27)
}

#: The meals of Sec. 3.6: (time in minutes, grams of CHO).
GLUCOSE_MEALS: tuple[tuple[float, float], ...] = ((8 * 60.0, 50.0), (14 * 60.0, 90.0),
                                                  (22 * 60.0, 70.0))


def meal_appearance(
    t: object,
    meals: Sequence[tuple[float, float]] = GLUCOSE_MEALS,
    *,
    V_G: float = GLUCOSE_PARAMS["V_G"],
    tau_m: float = GLUCOSE_PARAMS["tau_m"],
) -> object:
    """Glucose appearance d(t) of (3.27), summed over the meals (mg/dl/min, t in minutes).

    Works on numbers, numpy arrays and CasADi symbols alike.
    """
    total = 0
    for t_meal, grams in meals:
        s = t - t_meal
        if isinstance(t, (ca.SX, ca.MX)):
            on = ca.if_else(s >= 0, s * ca.exp(-s / tau_m), 0)
        else:
            s_arr = np.asarray(s, dtype=float)
            on = np.where(s_arr >= 0, s_arr * np.exp(-np.maximum(s_arr, 0) / tau_m), 0.0)
        total = total + grams / (V_G * tau_m**2) * on
    return total


def _equilibrium(p: dict) -> tuple[np.ndarray, np.ndarray]:
    v4 = p["v4_target"]
    v3 = (p["k_egp"] - p["k_gezi"] * v4) / v4
    v2 = v3 / p["S_I"]
    v1 = v2
    u = p["C_l"] * v1
    return np.array([v1, v2, v3, v4]), np.array([u])


def _rhs(v: ca.SX, u: ca.SX, dist: ca.SX, p: dict) -> ca.SX:
    return ca.vertcat(
        -v[0] / p["tau_1"] + u / (p["tau_1"] * p["C_l"]),
        (v[0] - v[1]) / p["tau_2"],
        p["p_2"] * p["S_I"] * v[1] - p["p_2"] * v[2],
        -p["k_gezi"] * v[3] - v[2] * v[3] + p["k_egp"] + dist,
    )


def glucose(**overrides: float) -> CaseStudy:
    """Glucose-insulin model (3.26) with Table 3.2 (patient 1) and design model (3.28).

    The operating point is the exact equilibrium of (3.26) at ``v4 = v4_target`` (100 mg/dl).
    Keyword arguments override entries of ``GLUCOSE_PARAMS``.
    """
    p = dict(GLUCOSE_PARAMS)
    unknown = set(overrides) - set(p)
    if unknown:
        raise TypeError(f"unknown glucose parameter(s): {', '.join(sorted(unknown))}")
    p.update({k: float(v) for k, v in overrides.items()})
    x = ca.SX.sym("v", 4)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 1)
    d = ca.SX.sym("d", 1)
    f = ca.Function("glucose_f", [x, u, w], [_rhs(x, u, w, p)], ["x", "u", "w"], ["xdot"])
    plant = ca.Function("glucose_plant", [x, u, d], [_rhs(x, u, d, p)], ["x", "u", "d"],
                        ["xdot"])
    g = ca.Function("glucose_g", [x], [x[3]], ["x"], ["y"])
    h = ca.Function("glucose_h", [x], [x[3]], ["x"], ["z"])
    x_op, u_op = _equilibrium(p)
    return build_case(
        "glucose", p, f, g, h, plant, x_op, u_op,
        description="Glucose (thesis Sec. 3.6, Table 3.2): x = v - v(0), u = u_I - u_I(0), "
        "time in minutes",
        tol=1e-12,
    )
