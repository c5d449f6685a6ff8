"""Test-side helpers shared by the verification tests (not fixtures): plants and disturbances."""

from __future__ import annotations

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
