"""Test-side helpers shared by the verification tests (not fixtures): plants and disturbances."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

import dobsym


def mimo_model(seed: int = 3) -> dobsym.DisturbedModel:
    """A random 4-state, 2-input, 2-disturbance system with mismatched disturbances."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(4, 4))
    Bu = rng.normal(size=(4, 2))
    Bw = rng.normal(size=(4, 2))
    # mismatched: Bw is not in the range of Bu
    assert np.linalg.matrix_rank(np.hstack([Bu, Bw])) == 4
    return dobsym.DisturbedModel(A, Bu, Bw)


def multisine(amp, freq, phase):
    """w_j(t) = sum_k amp[j][k] sin(freq[j][k] t + phase[j][k]) and its exact derivatives."""
    amp, freq, phase = (np.asarray(a, dtype=float) for a in (amp, freq, phase))

    def w(t: float, k: int = 0) -> np.ndarray:
        return np.sum(amp * freq**k * np.sin(freq * t + phase + k * np.pi / 2), axis=1)

    def w_r(t: float, r: int) -> np.ndarray:
        return np.array([w(t, k) for k in range(r + 1)])

    return w, w_r


def scalar_model() -> dobsym.DisturbedModel:
    """x' = x + u + w, y = z = x (the scalar plant of Sec. 4.4)."""
    return dobsym.DisturbedModel([[1.0]], [[1.0]], [[1.0]])


def sampled_mimo_model() -> dobsym.DisturbedModel:
    """n = 4, m = 2, q = 2, p = 2, n_z = 3, seeded; open-loop modes near -1 (a horizon of 20
    time constants is a few tens of time units): the MIMO plant of the sampled-data tests."""
    rng = np.random.default_rng(13)
    A = rng.normal(size=(4, 4)) / 2.0 - 1.0 * np.eye(4)
    return dobsym.DisturbedModel(A, rng.normal(size=(4, 2)), rng.normal(size=(4, 2)),
                                 Cy=rng.normal(size=(2, 4)), Cz=rng.normal(size=(3, 4)))


MOTOR = Path(__file__).resolve().parents[1] / "codegen" / "dc_motor.toml"


def motor_tracking_controller(**kw: Any) -> dobsym.Controller:
    """The DC motor of codegen/dc_motor.toml (not in the thesis): its sampled tracking DOBC
    (reference=True) with the discrete current-form ESO on the file's poles; ``kw`` go to
    :func:`dobsym.controller` (reference, limits, operating point)."""
    from dobsym.job._schema import load_design_file

    spec = load_design_file(MOTOR)
    model, Ts, r = spec.model, spec.Ts, spec.r
    design = dobsym.dobc(model, spec.gamma, spec.R, r=r, Ts=Ts, reference=True)
    eso = dobsym.ESO(model, r)
    gain = eso.place(spec.observer["poles"], Ts=Ts, form="current")
    return dobsym.controller(design, eso, gain, **kw)


def poly_derivatives(coef: np.ndarray, r: int, t: float = 0.0) -> np.ndarray:
    """[f; f'; ...; f^(r)](t) stacked, of the polynomial f(t) = sum_k coef[k] t^k
    (coef (deg+1, channels)): a disturbance's or a reference's w_r of Thm 3.3.1."""
    out = []
    for i in range(r + 1):
        d = np.zeros(coef.shape[1])
        for k in range(i, coef.shape[0]):
            d += coef[k] * math.factorial(k) / math.factorial(k - i) * t ** (k - i)
        out.append(d)
    return np.concatenate(out)
