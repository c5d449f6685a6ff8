"""The delayed oscillator of thesis Sec. 5.4, eq. (5.18) (Léchappé et al. 2015; Sanz et al. 2016).

``x' = [[0, 1], [-9, 3]] x + [0, 1]^T u(t - h) + [0, 1]^T w(t)``, ``w = 3 sin(Omega t)``,
``x(0) = 0``, full-state measurement, controlled by ``u = -[45, 18] x_hat(t + Dt)`` (5.19) with
``Dt = h`` through a ZOH of period 0.05 s.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ._base import CaseStudy, build_case

__all__ = ["delayed_oscillator"]


def delayed_oscillator(delay: float = 0.5, Omega: float = 0.5) -> CaseStudy:
    """Model (5.18) with input delay ``h = delay`` and disturbance frequency ``Omega`` (rad/s).

    ``params`` holds h, Omega, the amplitude 3 of w, the FSA gain [45, 18] of (5.19), the ZOH
    period 0.05 s and the ESO order r = 3 of Sec. 5.4. The plant's exogenous input ``d`` is
    ``w(t) = 3 sin(Omega t)`` (the plant itself is the linear model; the delay is applied by the
    simulator).
    """
    h = float(delay)
    if not np.isfinite(h) or h < 0:
        raise ValueError(f"delay must be finite and >= 0; got {delay!r}")
    A = ca.DM([[0, 1], [-9, 3]])
    B = ca.DM([[0], [1]])
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 1)
    d = ca.SX.sym("d", 1)
    rhs = ca.mtimes(A, x) + ca.mtimes(B, u)
    f = ca.Function("oscillator_f", [x, u, w], [rhs + B * w], ["x", "u", "w"], ["xdot"])
    plant = ca.Function("oscillator_plant", [x, u, d], [rhs + B * d], ["x", "u", "d"],
                        ["xdot"])
    g = ca.Function("oscillator_g", [x], [x], ["x"], ["y"])
    h_fun = ca.Function("oscillator_h", [x], [x], ["x"], ["z"])
    params = {
        "h": h,
        "Omega": float(Omega),
        "amplitude": 3.0,
        "K_fsa_1": 45.0,
        "K_fsa_2": 18.0,
        "Ts": 0.05,
        "r": 3,
    }
    return build_case(
        "delayed_oscillator", params, f, g, h_fun, plant, np.zeros(2), np.zeros(1),
        delay=h,
        description="Delayed oscillator (thesis Sec. 5.4, eq. 5.18)",
    )
