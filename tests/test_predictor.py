"""DOBP of Thm 5.2.1 (eqs. 5.4, 5.5, 5.11, 5.13, 5.16) and the baselines of Table 5.1.

References are computed independently of the code under test: fine ODE integrations of (5.1)
(DOP853, piecewise between input switches) for the solution (5.2), adaptive quadrature of the
defining integrals with analytic matrix exponentials (A = V J V^-1, J in real block form) for
Gamma_w and Gamma_u, and the printed Tables 5.2-5.3 of the thesis.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest
import scipy.integrate
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dobsym
from dobsym import ControlHistory, DisturbedModel
from dobsym.examples.delayed_oscillator_study import (
    SEC54_L,
    THESIS_TABLE_5_2,
    THESIS_TABLE_5_3,
    predictor_study,
    reproduce,
)

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics

# --- helpers -----------------------------------------------------------------------------------


def random_model(n: int, m: int, q: int, seed: int, delay: float = 0.0) -> DisturbedModel:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) - 0.5 * np.eye(n)
    return DisturbedModel(A, rng.standard_normal((n, m)), rng.standard_normal((n, q)),
                          delay=delay)


def polynomial(coeffs: np.ndarray):
    """w(t) = sum_k coeffs[k] t^k (coeffs (deg+1, q)) and its i-th derivative."""

    def deriv(t: float, i: int = 0) -> np.ndarray:
        out = np.zeros(coeffs.shape[1])
        for k in range(i, coeffs.shape[0]):
            out += coeffs[k] * math.factorial(k) / math.factorial(k - i) * t ** (k - i)
        return out

    return deriv


def ode_solution(model, x0, t0, Dt, w, history) -> np.ndarray:
    """x(t0 + Dt) of (5.1) by DOP853, restarted at every input switch seen by the plant."""
    h = model.delay
    cuts = [t0] + [s + h for s in history.times if t0 < s + h < t0 + Dt] + [t0 + Dt]
    x = np.array(x0, dtype=float)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        u = history.value(0.5 * (a + b) - h)

        def rhs(s, z, u=u):
            return model.A @ z + model.Bu @ u + model.Bw @ w(s)

        sol = scipy.integrate.solve_ivp(rhs, (a, b), x, method="DOP853", rtol=1e-13,
                                        atol=1e-14)
        x = sol.y[:, -1]
    return x


def annex2_series(A, B, Dt, i, terms=30):
    """getGamma_wi of Annex 2: the power series of Gamma_{w,i} truncated after 30 terms."""
    S = np.zeros_like(A)
    for j in range(terms + 1):
        S = S + Dt ** (i + 1 + j) / math.factorial(i + 1 + j) * np.linalg.matrix_power(A, j)
    return S @ B


# --- must show: prediction = exact solution (5.2) for perfect estimates -------------------------


@pytest.mark.parametrize("r,degree", [(0, 0), (1, 1), (2, 2), (3, 3), (3, 1)])
def test_exact_for_polynomial_disturbance_of_degree_at_most_r(r, degree):
    # Thm 5.2.1: with x_hat = x, w_hat_r = w_r and w^{(r+1)} = 0, R_e = R_r = 0 in (5.12).
    G = random_model(3, 2, 2, seed=10 + r, delay=0.0)
    rng = np.random.default_rng(r)
    w = polynomial(rng.standard_normal((degree + 1, 2)))
    t0, Dt = 1.3, 0.8
    H = ControlHistory([0.0], [[0.4, -0.7]], end=5.0)
    x0 = rng.standard_normal(3)
    P = dobsym.dobp(G, Dt, r=r)
    w_r = np.concatenate([w(t0, i) for i in range(r + 1)])
    pred = P.predict(x0, w_r, H, t0)
    ref = ode_solution(G, x0, t0, Dt, w, H)
    assert np.max(np.abs(pred - ref)) <= 1e-9


def test_exact_with_zoh_inputs_switching_inside_the_window():
    # Def. 5.1 with irregular switching instants inside [t - h, t + Dt - h] (Dt < h: all past).
    G = random_model(3, 2, 1, seed=3, delay=0.35)
    rng = np.random.default_rng(7)
    times = np.sort(rng.uniform(0.0, 2.0, 9))
    H = ControlHistory(np.concatenate([[-1.0], times]), rng.standard_normal((10, 2)), end=2.5)
    w = polynomial(rng.standard_normal((3, 1)))
    t0, Dt = 1.5, 0.3
    lo, hi = t0 - G.delay, t0 + Dt - G.delay
    assert np.sum((times > lo) & (times < hi)) >= 1  # switches inside the window
    x0 = rng.standard_normal(3)
    P = dobsym.dobp(G, Dt, r=2)
    pred = P.predict(x0, np.concatenate([w(t0, i) for i in range(3)]), H, t0)
    ref = ode_solution(G, x0, t0, Dt, w, H)
    assert np.max(np.abs(pred - ref)) <= 1e-9


def test_exact_with_planned_inputs_when_horizon_exceeds_delay():
    # Footnote 1 of Thm 5.2.1: Dt > h needs the inputs planned on [t, t + Dt - h].
    G = random_model(2, 1, 1, seed=5, delay=0.2)
    rng = np.random.default_rng(11)
    Ts = 0.05
    t0, Dt = 1.0, 0.9
    H = ControlHistory.sampled(rng.standard_normal((40, 1)), Ts, t0=0.0)  # up to t = 2.0
    assert H.end >= t0 + Dt - G.delay > t0  # the record holds planned inputs beyond t0
    w = polynomial(rng.standard_normal((4, 1)))
    x0 = rng.standard_normal(2)
    P = dobsym.dobp(G, Dt, r=3)
    pred = P.predict(x0, np.concatenate([w(t0, i) for i in range(4)]), H, t0)
    ref = ode_solution(G, x0, t0, Dt, w, H)
    assert np.max(np.abs(pred - ref)) <= 1e-9


def test_remainder_of_degree_r_plus_one_is_within_bound_5_13():
    # w = c t^{r+1}: w^{(r+1)} = (r+1)! c is constant, R_r = int_0^Dt Gamma_{w,r}(tau) d tau
    # w^{(r+1)}, nonzero, and (5.13) bounds it (tightly for small ||A Dt||).
    G = dobsym.examples.delayed_oscillator(delay=0.0).model
    r, Dt, c = 2, 0.2, 1.7
    coeffs = np.zeros((r + 2, 1))
    coeffs[r + 1] = c
    w = polynomial(coeffs)
    eps = math.factorial(r + 1) * c
    P = dobsym.dobp(G, Dt, r=r)
    H = ControlHistory([0.0], [[0.0]], end=10.0)
    t0, x0 = 0.7, np.array([0.3, -0.2])
    err = np.linalg.norm(ode_solution(G, x0, t0, Dt, w, H)
                         - P.predict(x0, np.concatenate([w(t0, i) for i in range(r + 1)]), H, t0))
    bound = P.truncation_bound(eps)
    assert 0.5 * bound < err <= bound


def test_sec54_perfect_estimates_error_within_bound_5_13():
    # The oscillator (5.18) with w = 3 sin(Omega t): with eta_hat = eta the DOBP error is R_r,
    # bounded by (5.13) with eps_r = 3 Omega^{r+1}.
    Om, Dt, r = 2.0, 0.5, 3
    G = dobsym.examples.delayed_oscillator(delay=Dt, Omega=Om).model
    P = dobsym.dobp(G, Dt, r=r)
    H = ControlHistory([-1.0], [[0.0]], end=10.0)

    def w(s):
        return np.array([3 * np.sin(Om * s)])

    t0, x0 = 1.1, np.array([0.5, -1.0])
    w_r = [3 * Om**i * np.sin(Om * t0 + i * np.pi / 2) for i in range(r + 1)]
    err = np.linalg.norm(ode_solution(G, x0, t0, Dt, w, H) - P.predict(x0, w_r, H, t0))
    assert 0 < err <= P.truncation_bound(3 * Om ** (r + 1))


# --- must show: Gamma_w, Gamma_u vs quadrature (random, stiff, long horizons) -------------------


def analytic_system(draw_seed: int, n: int, kind: str):
    """A = V J V^-1 with J real block diagonal of known exponential; returns A, expA(tau)."""
    rng = np.random.default_rng(draw_seed)
    blocks = []
    k = 0
    while k < n:
        if kind == "stiff":
            sigma = -(10.0 ** rng.uniform(-1, 4))
        elif kind == "long":
            sigma = -(10.0 ** rng.uniform(-1.5, 0.3))
        else:
            sigma = rng.uniform(-2.0, 1.0)
        if k + 1 < n and rng.random() < 0.5:
            blocks.append((sigma, rng.uniform(0.2, 5.0)))
            k += 2
        else:
            blocks.append((sigma, None))
            k += 1
    V = np.eye(n) + 0.3 * rng.standard_normal((n, n))
    Vi = np.linalg.inv(V)
    J = np.zeros((n, n))
    k = 0
    for s, om in blocks:
        if om is None:
            J[k, k] = s
            k += 1
        else:
            J[k : k + 2, k : k + 2] = [[s, om], [-om, s]]
            k += 2

    def expA(tau: float) -> np.ndarray:
        E = np.zeros((n, n))
        k = 0
        for s, om in blocks:
            if om is None:
                E[k, k] = np.exp(s * tau)
                k += 1
            else:
                c, si = np.cos(om * tau), np.sin(om * tau)
                E[k : k + 2, k : k + 2] = np.exp(s * tau) * np.array([[c, si], [-si, c]])
                k += 2
        return V @ E @ Vi

    stiffest = max(abs(s) for s, _ in blocks)
    return V @ J @ Vi, expA, stiffest


def quad(f, a, b, stiffest):
    # break points where e^{A (Dt - s)} varies fastest (near the right end for stiff modes)
    pts = [b - d for d in np.geomspace(0.1 / stiffest, b - a, 12) if a < b - d < b]
    val, err = scipy.integrate.quad_vec(f, a, b, epsabs=0.0, epsrel=1e-12, points=pts or None,
                                        limit=2000)
    return val


kinds = st.sampled_from(["normal", "stiff", "long"])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(1, 4), q=st.integers(1, 2),
       r=st.integers(0, 3), kind=kinds, frac=st.floats(0.05, 1.0))
def test_gamma_w_matches_quadrature(seed, n, q, r, kind, frac):
    A, expA, stiffest = analytic_system(seed, n, kind)
    Dt = {"normal": 3.0, "stiff": 5.0, "long": 40.0}[kind] * frac
    Bw = np.random.default_rng(seed + 1).standard_normal((n, q))
    P = dobsym.dobp(DisturbedModel(A, np.ones((n, 1)), Bw), Dt, r=r)
    for i in range(r + 1):
        ref = quad(lambda s, i=i: expA(Dt - s) @ Bw * s**i / math.factorial(i), 0.0, Dt,
                   stiffest)
        assert np.linalg.norm(P.Gamma_w[i] - ref) <= 1e-8 * np.linalg.norm(ref) + 1e-300
    # Phi too
    assert np.linalg.norm(P.Phi - expA(Dt)) <= 1e-9 * max(1.0, np.linalg.norm(expA(Dt)))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(1, 4), m=st.integers(1, 2), kind=kinds,
       frac=st.floats(0.05, 1.0), ab=st.tuples(st.floats(0, 1), st.floats(0, 1)))
def test_gamma_u_matches_quadrature(seed, n, m, kind, frac, ab):
    A, expA, stiffest = analytic_system(seed, n, kind)
    Dt = {"normal": 3.0, "stiff": 5.0, "long": 40.0}[kind] * frac
    Bu = np.random.default_rng(seed + 2).standard_normal((n, m))
    P = dobsym.dobp(DisturbedModel(A, Bu, np.ones((n, 1))), Dt, r=0)
    a, b = sorted(ab)
    a, b = a * Dt, b * Dt
    ref = quad(lambda s: expA(Dt - s) @ Bu, a, b, stiffest) if b > a else np.zeros((n, m))
    got = P.Gamma_u(a, b)
    assert got.shape == (n, m)
    scale = np.linalg.norm(quad(lambda s: expA(Dt - s) @ Bu, 0.0, Dt, stiffest))
    assert np.linalg.norm(got - ref) <= 1e-8 * max(np.linalg.norm(ref), 1e-6 * scale)


@pytest.mark.parametrize(
    "A,Dt",
    [(np.array([[-50.0]]), 1.0),  # ||A Dt|| = 50
     (dobsym.examples.delayed_oscillator().model.A, 8.0)],  # ||A Dt|| = 76
)
def test_annex2_series_fails_for_large_norm_where_the_exact_form_does_not(A, Dt):
    n = A.shape[0]
    B = np.eye(n)[:, -1:]
    P = dobsym.dobp(DisturbedModel(A, B, B), Dt, r=1)
    lam = np.linalg.eigvals(A)
    expA = lambda tau: scipy.linalg.expm(A * tau)  # noqa: E731 - reference, adaptive quad
    for i in range(2):
        ref, _ = scipy.integrate.quad_vec(
            lambda s, i=i: expA(Dt - s) @ B * s**i / math.factorial(i), 0.0, Dt,
            epsabs=0.0, epsrel=1e-12, limit=2000)
        exact_err = np.linalg.norm(P.Gamma_w[i] - ref) / np.linalg.norm(ref)
        series_err = np.linalg.norm(annex2_series(A, B, Dt, i) - ref) / np.linalg.norm(ref)
        assert exact_err < 1e-9
        assert series_err > 1.0, (np.abs(lam).max() * Dt, series_err)
    # and the series is fine where ||A Dt|| is small (Sec. 5.4's Dt = 0.5: ||A Dt|| = 4.7)
    if n == 2:
        P5 = dobsym.dobp(DisturbedModel(A, B, B), 0.5, r=1)
        assert np.allclose(annex2_series(A, B, 0.5, 0), P5.Gamma_w[0], rtol=1e-13, atol=0)


def test_scalar_gamma_w_closed_form():
    # Gamma_{w,0} for scalar a: (e^{a Dt} - 1) / a; the 30-term series gives ~7e16 for a Dt = -50
    P = dobsym.dobp(DisturbedModel([[-50.0]], [1.0], [1.0]), 1.0, r=0)
    assert P.Gamma_w[0][0, 0] == pytest.approx((1 - np.exp(-50.0)) / 50.0, rel=1e-14)
    assert annex2_series(np.array([[-50.0]]), np.ones((1, 1)), 1.0, 0)[0, 0] > 1e16


def test_psi_is_the_first_rows_of_expm_of_the_eso_augmentation():
    # (5.14b): Psi(Dt) = [Phi, Gamma_w] = [I_n, 0] expm(A_bar Dt), A_bar of (3.18).
    G = dobsym.examples.delayed_oscillator(delay=0.5).model
    eso = dobsym.ESO(G, 3)
    P = dobsym.dobp(G, 0.5, r=3)
    E = scipy.linalg.expm(eso.A * 0.5)[: G.n]
    assert np.allclose(P.Psi, E, rtol=1e-13, atol=1e-15)
    assert P.Psi.shape == (2, 6) and len(P.Gamma_w) == 4
    assert np.array_equal(P.Gamma_w_stacked, P.Psi[:, 2:])
    assert not P.Psi.flags.writeable


def test_zero_horizon_predicts_the_current_state():
    G = random_model(2, 1, 1, seed=1, delay=0.1)
    P = dobsym.dobp(G, 0.0, r=2)
    H = ControlHistory([0.0], [[1.0]], end=1.0)
    assert np.allclose(P.predict([1.0, 2.0], [3.0, 4.0, 5.0], H, 0.5), [1.0, 2.0])


# --- the sampled predictor as an SX casadi.Function ---------------------------------------------


def buffer_from(history, t, Ts, P):
    N = int(round(P.horizon / Ts))
    return np.array([history.value(t - P.delay + (j + 0.5) * Ts) for j in range(N)])


@pytest.mark.parametrize("h,Dt", [(0.5, 0.5), (0.2, 0.5), (0.5, 0.2), (0.0, 0.3)])
def test_casadi_function_matches_predict_eso(h, Dt):
    Ts = 0.05
    G = dobsym.examples.delayed_oscillator(delay=h).model
    P = dobsym.dobp(G, Dt, r=3)
    f = P.function(Ts)
    assert f.is_a("SXFunction")
    assert f.name_in() == ["eta_hat", "u_buf"] and f.name_out() == ["x_pred"]
    rng = np.random.default_rng(0)
    H = ControlHistory.sampled(rng.standard_normal((60, 1)), Ts, t0=-1.0)
    t = 0.6  # a sample instant
    eta = rng.standard_normal(6)
    ubuf = buffer_from(H, t, Ts, P)
    got = np.array(f(eta, ubuf)).reshape(-1)
    assert np.allclose(got, P.predict_eso(eta, H, t), rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_casadi_function_generates_c_that_compiles_and_agrees(tmp_path):
    G = dobsym.examples.delayed_oscillator(delay=0.5).model
    P = dobsym.dobp(G, 0.5, r=3)
    f = P.function(0.05)
    src = tmp_path / "dobp_predict.c"
    cg = ca.CodeGenerator(str(src.name), {"with_header": False})
    cg.add(f)
    cg.generate(str(tmp_path) + "/")
    lib = tmp_path / "libdobp.so"
    subprocess.run(["gcc", "-O1", "-shared", "-fPIC", str(src), "-o", str(lib)], check=True)
    fc = ca.external("dobp_predict", str(lib))
    rng = np.random.default_rng(1)
    eta, ubuf = rng.standard_normal(6), rng.standard_normal((10, 1))
    assert np.allclose(np.array(fc(eta, ubuf)), np.array(f(eta, ubuf)), rtol=1e-14, atol=1e-14)


# --- baselines ---------------------------------------------------------------------------------


def test_lechappe_is_exact_for_a_constant_disturbance():
    # Table 5.1 / Lechappe et al. 2015: null prediction error for constant disturbances.
    G = random_model(2, 1, 1, seed=4, delay=0.3)
    Dt = 0.4
    Lp = dobsym.lechappe_predictor(G, Dt)
    rng = np.random.default_rng(2)
    H = ControlHistory.sampled(rng.standard_normal((60, 1)), 0.05, t0=-1.0)

    def w(s):
        return np.array([0.8])

    t0 = 0.5
    x_past = rng.standard_normal(2)
    x_now = ode_solution(G, x_past, t0 - Dt, Dt, w, H)
    ref = ode_solution(G, x_now, t0, Dt, w, H)
    assert np.allclose(Lp.predict(x_now, x_past, H, t0), ref, rtol=0, atol=1e-9)


def test_sanz_with_exact_future_disturbance_is_trapezoid_accurate():
    # With w_bar(s) = w(s + Dt) exactly, the Sanz prediction error is the trapezoid error,
    # O((Dt / intervals)^2): 100 intervals are ~100 times more accurate than 10.
    G = random_model(2, 1, 1, seed=6, delay=0.25)
    Dt, t0 = 0.5, 0.9
    H = ControlHistory.sampled(np.ones((60, 1)), 0.05, t0=-1.0)

    def w(s):
        return np.array([np.sin(2 * s)])

    x0 = np.array([0.2, -0.4])
    ref = ode_solution(G, x0, t0, Dt, w, H)
    errs = []
    for N in (10, 100):
        S = dobsym.sanz_predictor(G, Dt, r=0, intervals=N)
        window = np.array([w(t0 + s + Dt) for s in S.nodes])
        errs.append(np.linalg.norm(S.predict(x0, window, H, t0) - ref))
    assert errs[0] / errs[1] == pytest.approx(100.0, rel=0.2)  # measured 100.07
    assert errs[1] < 2e-5


def test_sanz_w_bar_is_the_taylor_prediction():
    G = random_model(2, 1, 2, seed=8)
    S = dobsym.sanz_predictor(G, 0.5, r=2)
    w_r = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])  # [w; w'; w''], q = 2
    assert np.allclose(S.w_bar(w_r), [1 + 0.5 * 3 + 0.125 * 5, 2 + 0.5 * 4 + 0.125 * 6])
    assert S.w_bar(np.stack([w_r, w_r])).shape == (2, 2)


# --- must show: Tables 5.2-5.3 ------------------------------------------------------------------
# Findings (Sec. 5.4 set-up, see dobsym.examples.delayed_oscillator_study.predictor_study):
# * window: t + Dt in [Dt, 15] for both tables (Table 5.2's "[Dt, inf)" reproduces with 15 s);
# * integration: plant, disturbance generator and ESO are propagated exactly (matrix
#   exponential on a 5 ms grid), the ESO (5.14a) in continuous time, u through the 0.05 s ZOH;
# * the ESO starts at eta_hat(0) = eta(0) (with eta_hat(0) = 0 the DOBP error is 2.3, Sanz 1.06);
# * history before t = 0: the plant at rest for Léchappé (x = 0, u = 0), and for Sanz the
#   ESO's disturbance model extended backwards from eta_hat(0) (with w_bar = 0 before t = 0 the
#   Sanz figure for Omega = 0.5 is 0.295 at t = 0.115 s instead of 8.9e-4);
# * the loop: the three prediction errors do not depend on which predictor drives (5.19)
#   (the control term of each is exact), so every figure comes from one DOBP-driven run.
# The printed L is L^T (2 x 6).


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("predictor")
    calls = []
    text = reproduce(out, progress=lambda f, m="": calls.append(f))
    return out, text, calls


TABLE_ROWS = [("table_5_2", i) for i in range(3)] + [("table_5_3", i) for i in range(3)]


@pytest.mark.parametrize("table,i", TABLE_ROWS, ids=[f"{t}-row{i}" for t, i in TABLE_ROWS])
def test_tables_5_2_and_5_3_reproduce_within_10_percent(reproduced, table, i):
    out, _, _ = reproduced
    rows = json.loads((out / "tables.json").read_text())[table]
    thesis = (THESIS_TABLE_5_2 if table == "table_5_2" else THESIS_TABLE_5_3)[i]
    row = rows[i]
    assert (row["Omega"], row["Dt"]) == (thesis["Omega"], thesis["Dt"])
    assert set(row) == {"Omega", "Dt", "dobp", "lechappe", "sanz"}
    # ordering: DOBP below Sanz below Léchappé
    assert row["dobp"] < row["sanz"] < row["lechappe"]
    for p in ("dobp", "lechappe", "sanz"):
        # largest deviation measured: Table 5.3, Dt = 1, Sanz: 0.01363 vs printed 0.013 (+4.8 %)
        assert row[p] == pytest.approx(thesis[p], rel=0.10), (p, row[p], thesis[p])


def test_reproduce_writes_figure_and_prints_tables(reproduced):
    out, text, calls = reproduced
    assert (out / "fig_5_1.png").stat().st_size > 10_000
    assert "Table 5.2" in text and "Table 5.3" in text
    assert "1.7e-04" in text or "0.00017" in text  # the thesis' DOBP figure printed beside ours
    assert calls and calls[-1] == 1.0 and calls == sorted(calls)
    data = json.loads((out / "tables.json").read_text())
    assert set(data) == {"table_5_2", "table_5_3"} and len(data["table_5_2"]) == 3


def test_reproduce_includes_own_lmi_design(reproduced):
    # Sec. 5.3: Lemma 3.4.1 with K = Psi(Dt), disk of radius 40 (the printed L: alpha delta =
    # 6.87e5). Our design must keep the eigenvalues in the disk and predict at least as well.
    out, text, _ = reproduced
    path = out / "lmi_design.json"
    if not path.exists():
        pytest.skip("dobsym.lmi not available")
    data = json.loads(path.read_text())
    L = np.array(data["L"])
    eso = dobsym.ESO(dobsym.examples.delayed_oscillator().model, 3)
    assert np.all(np.abs(np.linalg.eigvals(eso.A - L @ eso.C)) < 40.0)
    assert data["table_5_2_row"]["dobp"] < 1.7e-4 * 1.1
    assert "LMI" in text


def test_prediction_errors_do_not_depend_on_the_driving_loop():
    a = predictor_study(2.0, 0.5, T=3.0, loop="dobp")
    b = predictor_study(2.0, 0.5, T=3.0, loop="lechappe")
    assert np.max(np.abs(a.x - b.x)) > 0.1  # different closed loops ...
    for p in ("dobp", "lechappe", "sanz"):  # ... identical prediction errors
        assert np.max(np.abs(a.errors[p] - b.errors[p])) < 1e-9


def test_sanz_needs_its_pre_history_and_dobp_needs_the_eso_start():
    # Omega = 0.5, Dt = 0.5; the maxima of these variants occur before t = 1 s, so T = 3 s.
    base = predictor_study(0.5, 0.5, T=3.0)
    zero_hist = predictor_study(0.5, 0.5, T=3.0, sanz_prehistory="zero")
    zero_start = predictor_study(0.5, 0.5, T=3.0, eso_start="zero")
    assert base.max_error["sanz"] < 1e-3
    assert zero_hist.max_error["sanz"] > 0.25  # measured 0.295 (thesis: 8.9e-4)
    assert zero_start.max_error["dobp"] > 1.0  # measured 2.30 (thesis: 1.7e-4)
    assert np.array_equal(base.errors["dobp"], zero_hist.errors["dobp"])


def test_study_defaults_to_the_printed_gain_transposed():
    assert SEC54_L.shape == (6, 2)
    eso = dobsym.ESO(dobsym.examples.delayed_oscillator().model, 3)
    lam = np.linalg.eigvals(eso.A - SEC54_L @ eso.C)
    assert np.all(lam.real < 0) and np.max(np.abs(lam)) < 40.0  # inside the disk of radius 40


# --- must show: bad input ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def osc():
    return dobsym.examples.delayed_oscillator(delay=0.5).model


def test_negative_horizon(osc):
    with pytest.raises(ValueError, match=r"horizon must be finite and >= 0"):
        dobsym.dobp(osc, -0.1, r=3)
    with pytest.raises(ValueError, match=r"horizon must be finite and >= 0"):
        dobsym.lechappe_predictor(osc, float("nan"))
    with pytest.raises(ValueError, match=r"horizon must be a real number"):
        dobsym.sanz_predictor(osc, "soon", r=1)


def test_negative_r(osc):
    with pytest.raises(ValueError, match=r"r must be a non-negative integer; got -1"):
        dobsym.dobp(osc, 0.5, r=-1)
    with pytest.raises(ValueError, match=r"r must be a non-negative integer; got 1.5"):
        dobsym.dobp(osc, 0.5, r=1.5)
    with pytest.raises(ValueError, match=r"intervals must be >= 1"):
        dobsym.sanz_predictor(osc, 0.5, r=1, intervals=0)


def test_history_not_covering_the_window(osc):
    P = dobsym.dobp(osc, 0.5, r=3)
    H = ControlHistory.sampled(np.zeros((10, 1)), 0.05, t0=0.0)  # covers [0, 0.5]
    with pytest.raises(ValueError, match=r"covers \[0, 0.5\] but the prediction needs u on "
                                         r"\[-0.3, 0.2\]"):
        P.predict_eso(np.zeros(6), H, 0.2)
    with pytest.raises(ValueError, match=r"needs u on \[0.6, 1.1\]"):
        P.predict(np.zeros(2), np.zeros(4), H, 1.1)
    Lp = dobsym.lechappe_predictor(osc, 0.5)
    with pytest.raises(ValueError, match=r"needs u on \[-0.5, 0\]"):  # x_p(t - Dt)
        Lp.predict(np.zeros(2), np.zeros(2), H, 0.5)


def test_inconsistent_delay(osc):
    P = dobsym.dobp(osc, 0.6, r=3)  # h = 0.5
    with pytest.raises(ValueError, match=r"inconsistent delay: the input delay h = 0.5 is not a "
                                         r"whole number of samples Ts = 0.2 \(2.5 samples\)"):
        P.function(0.2)
    P2 = dobsym.dobp(osc, 0.52, r=3)
    with pytest.raises(ValueError, match=r"inconsistent delay: the horizon Dt = 0.52"):
        P2.function(0.05)
    with pytest.raises(ValueError, match=r"the study needs Dt = h on the ZOH grid"):
        predictor_study(0.5, 0.52)


def test_bad_history_and_arguments(osc):
    with pytest.raises(ValueError, match=r"times must be strictly increasing"):
        ControlHistory([0.0, 0.0], [[1.0], [2.0]], end=1.0)
    with pytest.raises(ValueError, match=r"end must not precede the last switching instant"):
        ControlHistory([0.0, 1.0], [[1.0], [2.0]], end=0.5)
    with pytest.raises(ValueError, match=r"values must have 2 rows"):
        ControlHistory([0.0, 1.0], [[1.0], [2.0], [3.0]], end=2.0)
    H = ControlHistory([0.0], [[1.0]], end=1.0)
    with pytest.raises(ValueError, match=r"must not precede the last one"):
        H.append(-1.0, [0.0])
    P = dobsym.dobp(osc, 0.5, r=3)
    with pytest.raises(ValueError, match=r"0 <= a <= b <= Dt = 0.5"):
        P.Gamma_u(0.3, 0.1)
    with pytest.raises(ValueError, match=r"0 <= a <= b <= Dt = 0.5"):
        P.Gamma_u(0.0, 0.6)
    with pytest.raises(ValueError, match=r"w_hat_r must have 4 entries"):
        P.predict(np.zeros(2), np.zeros(3), ControlHistory([-1.0], [[0.0]], end=5.0), 0.5)
    with pytest.raises(ValueError, match=r"the control history has 2 inputs; the model has m = 1"):
        P.predict_eso(np.zeros(6), ControlHistory([-1.0], [[0.0, 1.0]], end=5.0), 0.5)
    with pytest.raises(TypeError, match=r"model must be a DisturbedModel"):
        dobsym.dobp(np.eye(2), 0.5, r=1)
    with pytest.raises(ValueError, match=r"eps must be finite and >= 0"):
        P.truncation_bound(-1.0)
    S = dobsym.sanz_predictor(osc, 0.5, r=3)
    with pytest.raises(ValueError, match=r"w_bar_window must have 101 rows"):
        S.integral(np.zeros((100, 1)))


def test_control_history_append_and_value():
    H = ControlHistory([0.0], [[1.0]], end=0.1)
    H2 = H.append(0.1, [2.0], end=0.2).append(0.2, [3.0])
    assert H2.end == 0.2 and H.end == 0.1  # immutable: append returns a new record
    assert H2.value(0.05)[0] == 1.0 and H2.value(0.1)[0] == 2.0 and H2.value(0.2)[0] == 3.0
    s0, s1, v = H2.segments(0.05, 0.15)
    assert np.allclose(s0, [0.05, 0.1]) and np.allclose(s1, [0.1, 0.15])
    assert np.allclose(v.ravel(), [1.0, 2.0])


def test_control_history_since_keeps_the_window():
    H = ControlHistory.sampled(np.arange(10.0), 0.1, t0=0.0)
    W = H.since(0.45)
    assert W.start == 0.45 and W.end == H.end and W.value(0.45)[0] == 4.0
    P = dobsym.dobp(random_model(2, 1, 1, seed=2, delay=0.2), 0.3, r=1)
    assert np.allclose(P.control_term(W, 0.7), P.control_term(H, 0.7), rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match=r"covers \[0, 1\]"):
        H.since(1.5)


def test_table_5_2_window_to_infinity_equals_the_15_s_window():
    # Table 5.2 states t + Dt in [Dt, inf): with T = 40 s the maxima are those of T = 15 s
    # (measured identical to 4 digits for Omega = 0.5, 2, 4: the steady state is periodic).
    long = predictor_study(0.5, 0.5, T=40.0)
    short = predictor_study(0.5, 0.5, T=15.0)
    for p in ("dobp", "lechappe", "sanz"):
        assert long.max_error[p] == pytest.approx(short.max_error[p], rel=1e-3)


def test_dobp_observer_gain_is_lemma_3_4_1_with_psi():
    # Sec. 5.3: Lemma 3.4.1 with (3.20b) replaced by P - alpha Psi' Psi >= 0. Re-check the
    # returned certificate here from P, L, alpha, delta (not trusting the solver's status).
    case = dobsym.examples.delayed_oscillator()
    pred = dobsym.dobp(case.model, 0.5, r=3)
    res = dobsym.dobp_observer_gain(pred, dobsym.lmi.Disk(0, 40), delta=5.0)
    np.testing.assert_array_equal(res.K, pred.Psi)
    eso = dobsym.ESO(case.model, 3)
    F = eso.A - res.L @ eso.C
    assert np.all(np.abs(np.linalg.eigvals(F)) < 40)
    P, a, d = res.P, res.alpha, res.delta
    assert d == 5.0 and a > 0
    scale = np.sqrt(np.diag(P))
    Pn = P / np.outer(scale, scale)  # congruence by diag(P)^-1/2 for a well-scaled check
    assert np.linalg.eigvalsh(Pn - a * (pred.Psi / scale).T @ (pred.Psi / scale)).min() > -1e-9
    top = P @ F + F.T @ P + 2 * d * P
    M = np.block([[top, P @ eso.Bw], [(P @ eso.Bw).T, -np.eye(eso.q)]])
    s = np.concatenate([scale, np.ones(eso.q)])
    assert np.linalg.eigvalsh(M / np.outer(s, s)).max() < 1e-9
    with pytest.raises(TypeError, match="predictor must be a DOBP"):
        dobsym.dobp_observer_gain(eso, dobsym.lmi.Disk(0, 40))


def test_reproduce_writes_markdown_tables_with_the_printed_thesis_values(reproduced):
    # issue 12 (newcomer friction): the tables are Markdown as well as JSON, and the thesis'
    # figures are printed as printed (21.03 of Table 5.3, not re-rounded to 21)
    out, text, _ = reproduced
    md = (out / "tables.md").read_text()
    assert md.strip() == text.strip()
    assert md.count("\n|---") == 2  # Tables 5.2 and 5.3
    assert "/ 21.03" in md and "/ 0.6 " in md + " " and "/ 1.12" in md
    assert "max ||x(t + Dt) - x_hat(t + Dt)||_2" in md  # what the metric is
