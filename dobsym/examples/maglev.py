"""MAGLEV case study, thesis Sec. 3.5: plant (3.22), Table 3.1, design model (3.23).

States (absolute): ``x = [I, z_dot, G]`` with ``G = z_t - z`` the air gap (Table 3.1 lists the
nominal gap as z_{t,0} - z_0 = 0.015 m); the design state is ``[dI, z_dot, dG]`` as in (3.23).
Input: the coil voltage ``V_c``. The magnetic force is ``k_f B^2`` with ``B = k_b I / G``; (3.22)
prints ``k_f (I / (z - z_t))^2``, but only ``k_f B^2`` balances gravity at Table 3.1's operating
point (k_f k_b^2 I_0^2 / (m_c G_0^2) = 9.81) and reproduces the matrix A of (3.23), whose entries
carry k_b^2. The coil equation ``V_c = R_c I + L_c I' + N_c A_p B'`` gives, with
``B' = k_b (I' / G - I G' / G^2)`` and ``G' = z_t' - z'``,

    I' = (V_c - R_c I + N_c A_p k_b I G' / G^2) / (L_c + N_c A_p k_b / G).

The design model adds one unknown disturbance to each state equation (B_w = I_3). The simulation
plant's exogenous input is the rail velocity ``d = z_t'`` (it enters G' and, through B', I').
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ._base import CaseStudy, build_case

__all__ = ["maglev", "MAGLEV_PARAMS"]

#: Table 3.1 (Michail 2009; Yang et al. 2011).
MAGLEV_PARAMS = {
    "m_c": 1000.0,  # carriage mass, kg
    "g": 9.81,  # gravity, m/s^2
    "k_f": 9810.0,  # force constant, N/T^2
    "k_b": 0.0015,  # flux constant, T m/A
    "R_c": 10.0,  # coil resistance, Ohm
    "L_c": 0.1,  # coil inductance, H
    "N_c": 2000.0,  # number of turns
    "A_p": 0.01,  # pole face area, m^2
    "B_0": 1.0,  # nominal flux density, T
    "I_0": 10.0,  # nominal current, A
    "G_0": 0.015,  # nominal air gap z_t0 - z_0, m
    "V_c0": 100.0,  # nominal voltage, V
}


def _rhs(x: ca.SX, V: ca.SX, zt_dot: ca.SX, p: dict) -> ca.SX:
    current, zdot, gap = x[0], x[1], x[2]
    gap_dot = zt_dot - zdot
    leff = p["L_c"] + p["N_c"] * p["A_p"] * p["k_b"] / gap
    i_dot = (V - p["R_c"] * current + p["N_c"] * p["A_p"] * p["k_b"] * current * gap_dot
             / gap**2) / leff
    z_ddot = p["g"] - p["k_f"] / p["m_c"] * (p["k_b"] * current / gap) ** 2
    return ca.vertcat(i_dot, z_ddot, gap_dot)


def maglev(**overrides: float) -> CaseStudy:
    """The MAGLEV of Sec. 3.5: nonlinear plant (3.22) with Table 3.1, linear model (3.23).

    Keyword arguments override entries of Table 3.1 (e.g. ``maglev(m_c=1200.0)``); the
    operating point is recomputed (V_c0 = R_c I_0 balances the coil, the gap G_0 and the
    current I_0 are the nominal ones; gravity balance needs k_f k_b^2 I_0^2 = m_c g G_0^2).
    """
    p = dict(MAGLEV_PARAMS)
    unknown = set(overrides) - set(p)
    if unknown:
        raise TypeError(f"unknown MAGLEV parameter(s): {', '.join(sorted(unknown))}")
    p.update({k: float(v) for k, v in overrides.items()})
    p["V_c0"] = p["R_c"] * p["I_0"]
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 3)
    d = ca.SX.sym("d", 1)
    f = ca.Function("maglev_f", [x, u, w], [_rhs(x, u, 0, p) + w], ["x", "u", "w"], ["xdot"])
    plant = ca.Function("maglev_plant", [x, u, d], [_rhs(x, u, d, p)], ["x", "u", "d"], ["xdot"])
    g = ca.Function("maglev_g", [x], [x], ["x"], ["y"])  # y = [I, z_dot, gap]
    h = ca.Function("maglev_h", [x], [x], ["x"], ["z"])  # z = x (Cz = I_3)
    x_op = np.array([p["I_0"], 0.0, p["G_0"]])
    u_op = np.array([p["V_c0"]])
    return build_case(
        "maglev", p, f, g, h, plant, x_op, u_op,
        description="MAGLEV (thesis Sec. 3.5, Table 3.1): x = [dI, z_dot, d(gap)], u = dV_c",
        tol=1e-9,
    )
