"""Issue 12, property test: random finite but badly scaled models through the whole design chain.

dobc -> ESO (+ bandwidth or place) -> controller(..., Ts) -> sampled_loop -> generate_c either
raises a DobsymError or gives finite matrices and a sampled loop whose spectral radius is that
of its matrix, which equals the loop built here independently from the exact ZOH plant and the
discrete observer (state [x; eta; u_{k-1}], see SampledController.sampled_loop). Any other
exception (numpy, scipy, CasADi) escapes and fails the test.
"""

from __future__ import annotations

import tempfile
import warnings

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dobsym
from dobsym import DobsymError


def _entry():
    """0 (one in six), or +-10^e with e in [-8, 8]: entries spanning 16 decades."""
    return st.tuples(st.integers(0, 5), st.sampled_from([-1.0, 1.0]), st.floats(-8.0, 8.0)).map(
        lambda t: 0.0 if t[0] == 0 else t[1] * 10.0 ** t[2])


@st.composite
def _case(draw):
    n = draw(st.integers(1, 6))
    m, q = draw(st.integers(1, 3)), draw(st.integers(1, 3))
    p = draw(st.integers(1, 3) if draw(st.integers(0, 4)) == 0 else st.integers(min(q, n), 3))

    def mat(rows, cols):
        return np.array(draw(st.lists(_entry(), min_size=rows * cols, max_size=rows * cols)),
                        dtype=float).reshape(rows, cols)

    A, Bu, Bw, Cy = mat(n, n), mat(n, m), mat(n, q), mat(p, n)
    if draw(st.booleans()):  # often a stable diagonal part, so that some designs go through
        A = A - np.diag([10.0 ** draw(st.floats(-8.0, 8.0)) for _ in range(n)])
    Cz = np.eye(n) if draw(st.booleans()) else mat(draw(st.integers(1, 3)), n)
    return {
        "model": (A, Bu, Bw, Cy, Cz),
        "gamma": 10.0 ** draw(st.floats(-4.0, 4.0)),
        "r": draw(st.integers(0, 2)),
        "Ts": 10.0 ** draw(st.floats(-5.0, 1.0)),
        "omega": 10.0 ** draw(st.floats(-1.0, 4.0)),
        "place": draw(st.booleans()),
        "spread": draw(st.floats(0.3, 2.0)),
    }


def _finite(*arrays) -> None:
    for a in arrays:
        assert np.all(np.isfinite(np.asarray(a))), "a designed matrix is not finite"


def _independent_loop(ctrl: dobsym.Controller) -> np.ndarray:
    """The sampled loop on [x; eta; u_{k-1}] from the exact ZOH of the plant and the causal
    realisation of the discrete observer (dobsym.observer.DiscreteObserver)."""
    G, d, K = ctrl.model, ctrl.discrete, ctrl.K
    n, m, l = G.n, G.m, ctrl.eso.l
    Z = np.zeros((n + m, n + m))
    Z[:n, :n], Z[:n, n:] = G.A * ctrl.Ts, G.Bu * ctrl.Ts
    E = scipy.linalg.expm(Z)
    Ad, Bd = E[:n, :n], E[:n, n:]
    Cy, Phi, Gu, G1, G2 = G.Cy, d.Phi, d.Gamma_u, d.Gamma_1, d.Gamma_2
    # eta_hat = eta + Gu u_prev + G2 Cy x, u = K eta_hat, eta' = Phi eta_hat + (G1 - G2) Cy x
    H = np.hstack([G2 @ Cy, np.eye(l), Gu])  # eta_hat as a row block of the loop state
    U = K @ H
    M = np.vstack([np.hstack([Ad, np.zeros((n, l + m))]) + Bd @ U,
                   Phi @ H + np.hstack([(G1 - G2) @ Cy, np.zeros((l, l + m))]),
                   U])
    return M


def _check_chain(case: dict, out_dir: str) -> str:
    """Run the chain; return where it stopped (a DobsymError) or "generated"."""
    A, Bu, Bw, Cy, Cz = case["model"]
    try:
        model = dobsym.DisturbedModel(A, Bu, Bw, Cy=Cy, Cz=Cz)
        design = dobsym.dobc(model, case["gamma"], r=case["r"])
    except DobsymError:
        return "dobc"
    _finite(design.S, design.Kx, design.Acl, design.Phi, design.K, *design.Kw)
    try:
        eso = dobsym.ESO(model, case["r"])
    except DobsymError:
        return "eso"
    poles = -case["omega"] * np.logspace(0.0, case["spread"], eso.l)
    designs = [lambda: eso.place(poles), lambda: eso.bandwidth(case["omega"])]
    gain = None
    for make in designs if case["place"] else designs[::-1]:  # the drawn one, then the other
        try:
            gain = make()
            break
        except DobsymError:
            continue
    if gain is None:
        return "observer gain"
    _finite(gain.L, gain.eigenvalues)
    try:
        ctrl = dobsym.controller(design, eso, gain, Ts=case["Ts"])
    except DobsymError:
        return "controller"
    d = ctrl.discrete
    _finite(ctrl.K, ctrl.L, d.Phi, d.Gamma_u, d.Gamma_1, d.Gamma_2)
    try:
        loop = ctrl.sampled_loop()
    except DobsymError:
        return "sampled_loop"
    _finite(loop.matrix, loop.eigenvalues)
    rho = float(np.max(np.abs(np.linalg.eigvals(loop.matrix))))
    assert np.isclose(loop.spectral_radius, rho, rtol=1e-12, atol=0.0)
    with np.errstate(all="ignore"):
        M = _independent_loop(ctrl)
    if np.all(np.isfinite(M)):
        # the same matrix up to the rounding of the products (relative to its size)
        err = np.linalg.norm(M - loop.matrix)
        assert err <= 1e-8 * max(np.linalg.norm(loop.matrix), np.finfo(float).tiny)
    try:
        pkg = dobsym.generate_c(ctrl, out_dir, name="prop")
    except DobsymError:
        return "generate_c"
    assert pkg is not None
    return "generated"


def _run(case: dict, tally: dict[str, int]) -> None:
    with tempfile.TemporaryDirectory() as out, warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # scipy's ARE/LAPACK notes
        where = _check_chain(case, out)
    tally[where] = tally.get(where, 0) + 1


TALLY: dict[str, int] = {}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=_case())
def test_badly_scaled_chain_short(case):
    _run(case, TALLY)


@pytest.mark.slow
@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=_case())
def test_badly_scaled_chain_long(case):
    _run(case, TALLY)
