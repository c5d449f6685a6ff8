"""The coupled scalar system of thesis Sec. 4.4, eqs. (4.12)-(4.14).

True plant (4.12): ``x' = (1 + beta) x + u + w~(t)`` with ``w~ = sin t``; design model (4.13):
``x' = x + u + w`` where the modelling error is moved into the disturbance
``w(x, w~) = beta x + w~`` (coupled to the state). The controller of (4.14) uses the hand-picked
gains ``Kx = -2``, ``K_{w,0} = -1`` and the ESO (r = 0) with ``L = [41, 400]^T``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ._base import CaseStudy, build_case

__all__ = ["coupled_scalar"]


def coupled_scalar(beta: float = 2.0) -> CaseStudy:
    """Design model (4.13) and true plant (4.12) for the coupling level ``beta``.

    ``params`` holds beta, the gains of (4.14), the ESO gain L and the bounds (4.15) with
    rho = 1: ``beta_w = beta + 1``, ``beta_wdot = 1``, ``beta_dx = beta``, ``beta_dw = 1``.
    The plant's exogenous input ``d`` is ``w~(t) = sin t``.
    """
    b = float(beta)
    if not np.isfinite(b):
        raise ValueError(f"beta must be finite; got {beta!r}")
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 1)
    d = ca.SX.sym("d", 1)
    f = ca.Function("coupled_f", [x, u, w], [x + u + w], ["x", "u", "w"], ["xdot"])
    plant = ca.Function("coupled_plant", [x, u, d], [(1 + b) * x + u + d], ["x", "u", "d"],
                        ["xdot"])
    g = ca.Function("coupled_g", [x], [x], ["x"], ["y"])
    h = ca.Function("coupled_h", [x], [x], ["x"], ["z"])
    params = {
        "beta": b,
        "Kx": -2.0,
        "Kw0": -1.0,
        "L1": 41.0,
        "L2": 400.0,
        "rho": 1.0,
        "beta_w": b + 1.0,
        "beta_wdot": 1.0,
        "beta_dx": b,
        "beta_dw": 1.0,
    }
    return build_case(
        "coupled_scalar", params, f, g, h, plant, np.zeros(1), np.zeros(1),
        description="Coupled scalar system (thesis Sec. 4.4): w = beta x + sin t",
    )
