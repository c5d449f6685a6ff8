"""The sampled-data chain of issue 13, part 1: what it must show.

1. The sampled-data DOBC ``dobc(..., Ts=)`` is the preview-optimal control over ZOH-held
   inputs for a polynomial disturbance of degree <= r (against the direct OCP, and for the
   scalar plant against a dynamic programme written here), and tends to Thm 3.3.1 as Ts -> 0
   at first order, with the first-order term predicted independently.
2. The discrete ESO: placement, Kalman and discrete LMI gains checked against matrices
   assembled here (the augmented model, its exact ZOH, scipy's Riccati solvers, the LMIs of
   :mod:`dobsym.lmi._discrete`), and both forms against a numpy recursion of their equations.
3. The DC motor of the issue: every discrete ESO gives a certified sampled loop and a C package
   that verifies; the continuous placement sampled at 1 ms is refused.

Every expected value is computed in this file from the model matrices (numpy/scipy), or taken
from the issue; nothing is produced by the code under test.
"""

from __future__ import annotations

import math
import re
import shutil

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from _signals import poly_derivatives as w_derivatives
from _signals import sampled_mimo_model as mimo_model
from _signals import scalar_model
from scipy.optimize import linear_sum_assignment

import dobsym
from dobsym import ESO, DesignError, DisturbedModel

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics

# --- independent constructions ------------------------------------------------------------------


def augmented(model: DisturbedModel, r: int) -> tuple[np.ndarray, ...]:
    """(A_bar, Bu_bar, C_bar, Bw_bar) of (3.18), assembled from the model matrices."""
    n, q, p, m = model.n, model.q, model.p, model.m
    l = n + (r + 1) * q
    A = np.zeros((l, l))
    A[:n, :n] = model.A
    A[:n, n : n + q] = model.Bw
    for i in range(r):  # w^{(i)}' = w^{(i+1)}
        A[n + i * q : n + (i + 1) * q, n + (i + 1) * q : n + (i + 2) * q] = np.eye(q)
    Bu = np.zeros((l, m))
    Bu[:n] = model.Bu
    C = np.zeros((p, l))
    C[:, :n] = model.Cy
    Bw = np.zeros((l, q))
    Bw[l - q :] = np.eye(q)
    return A, Bu, C, Bw


def held(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """e^{A Ts} and int_0^Ts e^{A s} ds B: the exact ZOH pair."""
    n, k = B.shape
    M = np.zeros((n + k, n + k))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * Ts)
    return E[:n, :n], E[:n, n:]


def matched_error(achieved: np.ndarray, requested: np.ndarray) -> float:
    """max |achieved_i - requested_pi(i)| over the best one-to-one matching."""
    D = np.abs(np.asarray(achieved)[:, None] - np.asarray(requested)[None, :])
    i, j = linear_sum_assignment(D)
    return float(D[i, j].max())


# --- the plants (the scalar and MIMO ones: tests/_signals.py) -----------------------------------


def dc_motor() -> DisturbedModel:
    # the DC motor of issue 13: x = [angle, speed, current], u = voltage, w = [load torque,
    # supply disturbance]; angle and current measured, angle regulated
    J, b, K, R, L = 0.01, 0.1, 0.01, 1.0, 0.5
    A = np.array([[0, 1, 0], [0, -b / J, K / J], [0, -K / L, -R / L]])
    Bu = np.array([[0], [0], [1 / L]])
    Bw = np.array([[0, 0], [-1 / J, 0], [0, 1 / L]])
    return DisturbedModel(A, Bu, Bw, Cy=[[1, 0, 0], [0, 0, 1]], Cz=[[1, 0, 0]])


def maglev_model() -> DisturbedModel:
    return dobsym.examples.maglev().model


# --- 1. sampled-data optimality -----------------------------------------------------------------

# (model, gamma, R, r, Ts, horizon T, x0, w coefficients: w(t) = sum_k coef[k] t^k, degree <= r).
# Each horizon is >= 20 time constants of the slowest closed-loop mode, so the finite horizon
# (terminal weight S of the continuous ARE, which ignores w) changes u[0] by far less than 1e-6.
OCP_CASES = {
    "scalar": (scalar_model, 1.0, 1.0, 1, 0.1, 20.0, [0.3], [[1.0], [0.5]]),
    "maglev": (maglev_model, 0.1, 1.0, 2, 5e-3, 3.0, [0.1, -0.2, 0.01],
               [[0.1, 0.2, -0.3], [1.0, -0.5, 0.2], [0.3, 0.1, -0.4]]),
    "mimo": (mimo_model, 1.0, np.diag([1.0, 2.0]), 1, 0.1, 40.0, [0.5, -1.0, 0.2, 0.3],
             [[0.4, -0.3], [0.2, 0.1]]),
}


def _polynomial(coef: np.ndarray):
    return lambda t: sum(coef[k] * t**k for k in range(coef.shape[0]))


@pytest.mark.parametrize("case", list(OCP_CASES))
def test_first_control_equals_preview_ocp(case):
    make, gamma, R, r, Ts, T, x0, coef = OCP_CASES[case]
    model, x0, coef = make(), np.array(x0), np.array(coef)
    design = dobsym.dobc(model, gamma, R, r=r, Ts=Ts)
    u_dobc = design.Kx @ x0 + design.Kw_stacked @ w_derivatives(coef, r)
    sol = dobsym.solve_preview_ocp(model, gamma, R, x0, _polynomial(coef), T=T,
                                   N=round(T / Ts), method="multiple_shooting",
                                   grid="uniform", terminal="are",
                                   ipopt_options={"ipopt.tol": 1e-14})
    assert np.allclose(np.diff(sol.t), Ts, rtol=1e-12)
    err = float(np.linalg.norm(u_dobc - sol.u[0]) / np.linalg.norm(sol.u[0]))
    print(f"{case}: u_dobc = {u_dobc}, OCP u[0] = {sol.u[0]}, relative error {err:.2e}")
    assert err <= 1e-6


def test_scalar_first_control_equals_dynamic_programme():
    """The scalar case against a dynamic programme written here: [x; w; w'] (w = 1 + 0.5 t is
    its own exosystem) with u held, the period's cost int (x^2 + u^2) dt by quadrature
    (scipy.integrate.quad_vec, not Van Loan), then the backward Riccati recursion of the
    finite-horizon problem without terminal cost over 400 periods (40 time units, the closed
    loop decays like e^{-1.41 t})."""
    Ts, N, x0 = 0.1, 400, 0.3
    H = np.zeros((4, 4))  # [x, w, w', u]
    H[0, 0], H[0, 1], H[0, 3], H[1, 2] = 1.0, 1.0, 1.0, 1.0
    Q = np.diag([1.0, 0.0, 0.0, 1.0])
    E = scipy.linalg.expm(H * Ts)
    W, _ = scipy.integrate.quad_vec(
        lambda s: scipy.linalg.expm(H.T * s) @ Q @ scipy.linalg.expm(H * s), 0.0, Ts,
        epsabs=1e-15, epsrel=1e-13)
    W = 0.5 * (W + W.T)
    Phi, Gam = E[:3, :3], E[:3, 3:]
    Qx, Nx, Ru = W[:3, :3], W[:3, 3:], W[3:, 3:]
    P = np.zeros((3, 3))
    for _ in range(N):
        G = Ru + Gam.T @ P @ Gam
        F = np.linalg.solve(G, Gam.T @ P @ Phi + Nx.T)  # u_k = -F xi_k
        P = Qx + Phi.T @ P @ Phi - (Phi.T @ P @ Gam + Nx) @ F
        P = 0.5 * (P + P.T)
    u_dp = float((-F @ np.array([x0, 1.0, 0.5]))[0])
    design = dobsym.dobc(scalar_model(), 1.0, 1.0, r=1, Ts=Ts)
    u_dobc = float(design.Kx[0, 0] * x0 + design.Kw[0][0, 0] * 1.0 + design.Kw[1][0, 0] * 0.5)
    err = abs(u_dobc - u_dp) / abs(u_dp)
    print(f"scalar: u_dobc = {u_dobc:.15g}, dynamic programme {u_dp:.15g}, rel. error {err:.2e}")
    assert err <= 1e-9
    # the gains themselves, entry by entry
    assert np.allclose(-F, np.hstack([design.Kx, *design.Kw]), rtol=1e-9, atol=0)


def test_sampled_gains_tend_to_thm331_at_first_order(maglev_case):
    """|K(Ts) - K| / |K| ~ c Ts (first order) on MAGLEV (Sec. 3.5.2 weights), and the first-order
    term is predicted independently: a held input is, to first order, the average of the
    continuous optimal control over the period, so K(Ts) = K + (Ts/2) d/dt(K xi) + O(Ts^2)
    with xi' = [Acl, Bu Kw + Bw E; 0, A_w] xi along the optimal loop; the remainder after that
    term is second order."""
    model, r = maglev_case.model, 2
    n, q = model.n, model.q
    cont = dobsym.dobc(model, 0.1, 1.0, r=r)
    Kw = np.hstack(cont.Kw)
    Acl = model.A + model.Bu @ cont.Kx
    E = np.hstack([np.eye(q), np.zeros((q, r * q))])
    Aw = np.zeros(((r + 1) * q, (r + 1) * q))
    Aw[: r * q, q:] = np.eye(r * q)
    Kc = np.hstack([cont.Kx, Kw])
    D = np.hstack([cont.Kx @ Acl, cont.Kx @ (model.Bu @ Kw + model.Bw @ E) + Kw @ Aw])
    Tss = np.array([1e-2, 5e-3, 2.5e-3, 1.25e-3])
    e1, e2 = [], []
    for Ts in Tss:
        d = dobsym.dobc(model, 0.1, 1.0, r=r, Ts=Ts)
        Kd = np.hstack([d.Kx, *d.Kw])
        assert Kd.shape == (1, n + (r + 1) * q)
        e1.append(np.linalg.norm(Kd - Kc) / np.linalg.norm(Kc))
        e2.append(np.linalg.norm(Kd - Kc - 0.5 * Ts * D) / np.linalg.norm(Kc))
    s1 = np.polyfit(np.log(Tss), np.log(e1), 1)[0]
    s2 = np.polyfit(np.log(Tss), np.log(e2), 1)[0]
    print("Ts:", Tss.tolist())
    print("relative |K(Ts) - K|:", np.round(e1, 8).tolist(), f"slope {s1:.4f}")
    print("after the first-order term:", np.round(e2, 10).tolist(), f"slope {s2:.4f}")
    assert 0.9 <= s1 <= 1.1
    assert 1.8 <= s2 <= 2.2
    assert all(b < a for a, b in zip(e1, e2, strict=True))


def held_cost(model: DisturbedModel, gR: np.ndarray, Ts: float):
    """(Ad, Bd, Qxx, Nx, Rd): the plant with u held and the exact cost of one period,
    int [x; u]' diag(Cz'Cz, gR) [x; u] dt, by Van Loan (expm of [[-H', Qbar], [0, H]] Ts)."""
    n, m = model.n, model.m
    H = np.zeros((n + m, n + m))
    H[:n, :n], H[:n, n:] = model.A, model.Bu
    Qbar = scipy.linalg.block_diag(model.Cz.T @ model.Cz, gR)
    Z = np.block([[-H.T, Qbar], [np.zeros_like(H), H]]) * Ts
    E = scipy.linalg.expm(Z)
    Phi = E[n + m :, n + m :]
    W = Phi.T @ E[: n + m, n + m :]
    W = 0.5 * (W + W.T)
    return Phi[:n, :n], Phi[:n, n:], W[:n, :n], W[:n, n:], W[n:, n:]


def dare_residual(Ad, Bd, Qxx, Nx, Rd, S) -> float:
    G = Ad.T @ S @ Bd + Nx
    res = Ad.T @ S @ Ad - S - G @ np.linalg.solve(Rd + Bd.T @ S @ Bd, G.T) + Qxx
    return float(np.linalg.norm(res) / max(np.linalg.norm(S), np.linalg.norm(Qxx)))


@pytest.mark.parametrize("case", ["maglev", "mimo"])
def test_sampled_dare_residual_is_the_one_assembled_here(case):
    make, gamma, R, r, Ts = OCP_CASES[case][:5]
    model = make()
    design = dobsym.dobc(model, gamma, R, r=r, Ts=Ts)
    Ad, Bd, Qxx, Nx, Rd = held_cost(model, gamma * np.atleast_2d(R), Ts)
    mine = dare_residual(Ad, Bd, Qxx, Nx, Rd, design.S)
    print(f"{case}: DARE residual reported {design.are_residual:.2e}, assembled here {mine:.2e}")
    assert mine <= 1e-12 and design.are_residual <= 1e-12
    # Kx = -(Rd + Bd'S Bd)^{-1} (Bd'S Ad + Nx'), and Acl = Ad + Bd Kx Schur
    Kx = -np.linalg.solve(Rd + Bd.T @ design.S @ Bd, Bd.T @ design.S @ Ad + Nx.T)
    assert np.allclose(design.Kx, Kx, rtol=1e-10, atol=1e-12 * np.abs(Kx).max())
    assert np.abs(np.linalg.eigvals(Ad + Bd @ Kx)).max() < 1.0


def test_sampled_dare_refined_beyond_the_schur_solution():
    """The ill-conditioned n = 200 model of benchmarks/bench_sampled.py (||S|| ~ 3e9, cond(S)
    ~ 4e10). Measured: scipy's solve_discrete_are alone leaves a relative residual of 4.9e-8
    on the DARE assembled here (4.6e-7 on the library's own discretization); the design's S
    (refined by a Newton-Hewer step) 4e-10 here (it reports 8e-11 on its own discretization:
    the rounding of two discretizations, 1e-16 relative, shows through the conditioning)."""
    rng = np.random.default_rng(2)
    n = 200
    A = rng.normal(size=(n, n)) / np.sqrt(n) - 0.5 * np.eye(n)
    model = DisturbedModel(A, rng.normal(size=(n, 4)), rng.normal(size=(n, 4)))
    design = dobsym.dobc(model, 1.0, r=2, Ts=0.05)
    Ad, Bd, Qxx, Nx, Rd = held_cost(model, np.eye(4), 0.05)
    S0 = scipy.linalg.solve_discrete_are(Ad, Bd, Qxx, Rd, s=Nx)
    plain = dare_residual(Ad, Bd, Qxx, Nx, Rd, 0.5 * (S0 + S0.T))
    mine = dare_residual(Ad, Bd, Qxx, Nx, Rd, design.S)
    print(f"n = 200: DARE residual of scipy's solution {plain:.2e}, of the design's {mine:.2e} "
          f"(reported {design.are_residual:.2e})")
    assert mine <= 1e-9
    assert mine <= 0.1 * plain


# --- 2. the discrete ESO ------------------------------------------------------------------------

# (model, r, Ts, s-plane poles, z-plane poles): MIMO p = 3 and p = 2, SISO p = 1; distinct poles
# with a complex pair each.
ESO_CASES = {
    "maglev": (maglev_model, 2, 5e-3,
               [-20, -24, -28, -32, -36, -40, -44, -48, -52, -56, -30 + 10j, -30 - 10j],
               [0.70, 0.72, 0.74, 0.76, 0.78, 0.80, 0.82, 0.84, 0.86, 0.88, 0.8 + 0.1j,
                0.8 - 0.1j]),
    # (the random pair is weakly observable over a few samples, smallest singular value of the
    # sampled observability matrix 2.5e-6 at Ts = 0.1: faster poles, e.g. -2..-4.5, are placed
    # only to ~1e-7, and z-poles 0.3..0.8 miss by 4e-6, which place() refuses)
    "mimo": (mimo_model, 1, 0.1, [-1, -1.25, -1.5, -1.75, -2, -2.25, -1.5 + 0.5j, -1.5 - 0.5j],
             [0.80, 0.82, 0.84, 0.86, 0.88, 0.90, 0.85 + 0.05j, 0.85 - 0.05j]),
    "scalar": (scalar_model, 1, 0.1, [-3, -4 + 1j, -4 - 1j], [0.6, 0.7 + 0.1j, 0.7 - 0.1j]),
}


def error_matrix(Phi_a: np.ndarray, C: np.ndarray, L: np.ndarray, form: str) -> np.ndarray:
    """The estimation error matrix of the form (_discrete_eso's docstring): predictor
    e_{k+1} = (Phi_a - Lp C) e_k; current (I - Lc C) Phi_a."""
    if form == "predictor":
        return Phi_a - L @ C
    return (np.eye(Phi_a.shape[0]) - L @ C) @ Phi_a


@pytest.mark.parametrize("form", ["current", "predictor"])
@pytest.mark.parametrize("domain", ["s", "z"])
@pytest.mark.parametrize("case", list(ESO_CASES))
def test_discrete_placement_achieves_the_requested_poles(case, domain, form):
    make, r, Ts, s_poles, z_poles = ESO_CASES[case]
    model = make()
    A, _, C, _ = augmented(model, r)
    Phi_a = scipy.linalg.expm(A * Ts)
    want = np.exp(np.array(s_poles) * Ts) if domain == "s" else np.array(z_poles)
    gain = ESO(model, r).place(s_poles if domain == "s" else z_poles, Ts=Ts, domain=domain,
                               form=form)
    assert (gain.Ts, gain.form) == (Ts, form)
    eig = np.linalg.eigvals(error_matrix(Phi_a, C, gain.L, form))
    err = matched_error(eig, want)
    print(f"{case} {domain} {form}: max |z - z_requested| = {err:.2e}, "
          f"max |L| = {np.abs(gain.L).max():.3g}")
    assert err <= 1e-8  # measured: <= 4e-9 (MAGLEV, MIMO), 1e-14 (SISO)
    assert matched_error(gain.requested, want) <= 1e-15  # the poles it says it was asked for
    assert matched_error(gain.eigenvalues, eig) <= 1e-8  # ... and the ones it reports


# (model, r, Ts, Q_w, R_v, Q_x): the intensity of w^{(r+1)}, the measurement noise, the
# optional state noise
KALMAN_CASES = {
    "maglev": (maglev_model, 2, 5e-3, np.diag([1e4, 1e2, 1e-2]), np.diag([1e-4, 1e-4, 1e-8]),
               None),
    "mimo": (mimo_model, 1, 0.1, np.array([[2.0, 0.3], [0.3, 1.0]]),
             np.array([[1e-2, 1e-3], [1e-3, 2e-2]]), 0.1 * np.eye(4)),
    "scalar": (scalar_model, 1, 0.1, np.array([[10.0]]), np.array([[1e-2]]), None),
}


def van_loan_Qd(A: np.ndarray, W: np.ndarray, Ts: float) -> np.ndarray:
    """int_0^Ts e^{A s} W e^{A' s} ds from expm([[-A, W], [0, A']] Ts) (Van Loan 1978)."""
    l = A.shape[0]
    M = np.zeros((2 * l, 2 * l))
    M[:l, :l], M[:l, l:], M[l:, l:] = -A, W, A.T
    E = scipy.linalg.expm(M * Ts)
    Qd = E[l:, l:].T @ E[:l, l:]
    return 0.5 * (Qd + Qd.T)


def _noise(model, r, Q_w, Q_x):
    A, _, C, Bw = augmented(model, r)
    W = Bw @ Q_w @ Bw.T
    if Q_x is not None:
        W[: model.n, : model.n] += Q_x
    return A, C, W


@pytest.mark.parametrize("form", ["current", "predictor"])
@pytest.mark.parametrize("case", list(KALMAN_CASES))
def test_sampled_kalman_equals_the_dare_filter(case, form):
    make, r, Ts, Q_w, R_v, Q_x = KALMAN_CASES[case]
    model = make()
    A, C, W = _noise(model, r, Q_w, Q_x)
    Phi_a = scipy.linalg.expm(A * Ts)
    P = scipy.linalg.solve_discrete_are(Phi_a.T, C.T, van_loan_Qd(A, W, Ts), R_v)
    Lc = np.linalg.solve(C @ P @ C.T + R_v, C @ P).T  # P C' (C P C' + R)^{-1}, P symmetric
    want = Lc if form == "current" else Phi_a @ Lc
    gain = ESO(model, r).kalman(Q_w, R_v, Ts=Ts, Q_x=Q_x, form=form)
    assert (gain.Ts, gain.form, gain.method) == (Ts, form, "kalman")
    err = float(np.linalg.norm(gain.L - want) / np.linalg.norm(want))
    eig = np.linalg.eigvals(error_matrix(Phi_a, C, want, form))
    print(f"{case} {form}: |L - L_dare| / |L_dare| = {err:.2e}, max |eig| = "
          f"{np.abs(eig).max():.6f}")
    assert err <= 1e-8
    assert matched_error(gain.eigenvalues, eig) <= 1e-8
    assert np.abs(eig).max() < 1.0


@pytest.mark.parametrize("case", list(KALMAN_CASES))
def test_continuous_kalman_equals_the_care_filter(case):
    make, r, _, Q_w, R_v, Q_x = KALMAN_CASES[case]
    model = make()
    A, C, W = _noise(model, r, Q_w, Q_x)
    P = scipy.linalg.solve_continuous_are(A.T, C.T, W, R_v)
    want = P @ C.T @ np.linalg.inv(R_v)
    gain = ESO(model, r).kalman(Q_w, R_v, Q_x=Q_x)
    assert (gain.Ts, gain.form) == (None, None)
    err = float(np.linalg.norm(gain.L - want) / np.linalg.norm(want))
    print(f"{case} continuous: |L - L_care| / |L_care| = {err:.2e}")
    assert err <= 1e-8
    assert matched_error(gain.eigenvalues, np.linalg.eigvals(A - want @ C)) <= 1e-8 * max(
        1.0, float(np.abs(gain.eigenvalues).max()))


def test_sampled_kalman_is_the_limit_of_the_covariance_recursion():
    """The scalar case by another road: Q_d by quadrature (not Van Loan) and the Riccati
    difference equation of the filter iterated to its fixed point (not a DARE solver)."""
    model, r, Ts = scalar_model(), 1, 0.1
    Q_w, R_v = np.array([[10.0]]), np.array([[1e-2]])
    A, C, W = _noise(model, r, Q_w, None)
    Qd, _ = scipy.integrate.quad_vec(
        lambda s: scipy.linalg.expm(A * s) @ W @ scipy.linalg.expm(A.T * s), 0.0, Ts,
        epsabs=1e-16, epsrel=1e-13)
    assert np.allclose(Qd, van_loan_Qd(A, W, Ts), rtol=1e-10, atol=0)
    Phi_a = scipy.linalg.expm(A * Ts)
    P = np.eye(3)
    for _ in range(5000):
        K = np.linalg.solve(C @ P @ C.T + R_v, C @ P).T
        P_next = Phi_a @ (P - K @ C @ P) @ Phi_a.T + Qd
        P_next = 0.5 * (P_next + P_next.T)
        done = np.linalg.norm(P_next - P) <= 1e-15 * np.linalg.norm(P)
        P = P_next
        if done:
            break
    assert done
    Lc = np.linalg.solve(C @ P @ C.T + R_v, C @ P).T
    for form, want in (("current", Lc), ("predictor", Phi_a @ Lc)):
        L = ESO(model, r).kalman(Q_w, R_v, Ts=Ts, form=form).L
        assert np.allclose(L, want, rtol=1e-9, atol=0), (form, L, want)


def _own_recursion(Phi_a, Gamma_a, C, L, form, eta_hat0, ys, law):
    """The observer equations of the form, looped in numpy from eta_hat_0 (the estimate used
    for u_0); ``law(k, eta_hat_k)`` gives u_k. Returns the estimates and the inputs."""
    est, us = [eta_hat0], []
    for k in range(len(ys) - 1):
        eh = est[-1]
        u = law(k, eh)
        us.append(u)
        if form == "predictor":  # eta_{k+1} = Phi_a eta_k + Gamma_a u_k + Lp (y_k - C eta_k)
            est.append(Phi_a @ eh + Gamma_a @ u + L @ (ys[k] - C @ eh))
        else:  # eta_pred = Phi_a eta_hat_k + Gamma_a u_k; eta_hat = eta_pred + Lc (y - C eta_pred)
            pred = Phi_a @ eh + Gamma_a @ u
            est.append(pred + L @ (ys[k + 1] - C @ pred))
    return np.array(est), np.array(us)


FORM_CASES = {  # (model, r, Ts, how the gain is designed)
    "maglev-kalman": (maglev_model, 2, 5e-3, lambda e, Ts, f: e.kalman(
        np.diag([1e4, 1e2, 1e-2]), np.diag([1e-4, 1e-4, 1e-8]), Ts=Ts, form=f)),
    "scalar-place": (scalar_model, 1, 0.1, lambda e, Ts, f: e.place(
        [-3, -4 + 1j, -4 - 1j], Ts=Ts, form=f)),
}


@pytest.mark.parametrize("form", ["current", "predictor"])
@pytest.mark.parametrize("case", list(FORM_CASES))
def test_forms_agree_with_a_recursion_of_their_equations(case, form):
    make, r, Ts, design_gain = FORM_CASES[case]
    model = make()
    eso = ESO(model, r)
    gain = design_gain(eso, Ts, form)
    A, Bu, C, _ = augmented(model, r)
    Phi_a, Gamma_a = held(A, Bu, Ts)
    rng = np.random.default_rng(7)
    steps, l, m, p = 60, eso.l, model.m, model.p
    ys = rng.normal(size=(steps, p))
    us_rand = rng.normal(size=(steps, m))
    eta_hat0, u_m1 = rng.normal(size=l), rng.normal(size=m)
    scale = 1.0 + np.abs(gain.L).max()

    # the DiscreteObserver's step, fed random inputs
    obs = eso.discretize(gain)
    f = obs.step_function()
    zeta = eta_hat0 - obs.Gamma_u @ u_m1 - obs.Gamma_2 @ ys[0]  # its carried state at k = 0
    mine, _ = _own_recursion(Phi_a, Gamma_a, C, gain.L, form, eta_hat0, ys,
                             lambda k, eh: us_rand[k])
    got = []
    u_prev = u_m1
    for k in range(steps):
        zeta_next, eh = f(zeta, ys[k], u_prev)
        got.append(np.array(eh).ravel())
        zeta, u_prev = np.array(zeta_next).ravel(), us_rand[k]
    err = np.abs(np.array(got) - mine).max() / np.abs(mine).max()
    print(f"{case} {form}: DiscreteObserver vs recursion, relative {err:.1e}")
    assert err <= 1e-11

    # the controller's step in its own loop (u_k = K eta_hat_k, no limits)
    design = dobsym.dobc(model, 0.1 if case.startswith("maglev") else 1.0, 1.0, r=r, Ts=Ts)
    ctrl = dobsym.controller(design, eso, gain, certify=False)
    assert (ctrl.Ts, ctrl.method) == (Ts, form)
    mine, u_mine = _own_recursion(Phi_a, Gamma_a, C, gain.L, form, eta_hat0, ys,
                                  lambda k, eh: design.K @ eh)
    eta = ctrl.initial_state(eta_hat0, u_prev=u_m1, y0=ys[0])
    u_prev, u_got = u_m1, []
    for k in range(steps - 1):
        assert np.allclose(np.array(ctrl.estimate(eta, ys[k], u_prev)).ravel(), mine[k],
                           rtol=1e-10, atol=1e-10 * scale * np.abs(mine).max())
        eta_next, u = ctrl.step(eta, ys[k], u_prev)
        u_got.append(np.array(u).ravel())
        eta, u_prev = np.array(eta_next).ravel(), u_got[-1]
    err = np.abs(np.array(u_got) - u_mine).max() / np.abs(u_mine).max()
    print(f"{case} {form}: controller step vs recursion, u relative {err:.1e}")
    assert err <= 1e-10


# --- the discrete LMI (Lemma 3.4.1 in discrete time), re-checked here ---------------------------

DC_TS, DC_GAMMA = 1e-3, 1e-4
DC_POLES = np.linspace(-40.0, -80.0, 7)  # the s-plane poles, l = 3 + 2 * 2 = 7


@pytest.fixture(scope="module")
def dc_design():
    return dobsym.dobc(dc_motor(), DC_GAMMA, 1.0, r=1, Ts=DC_TS)


@pytest.fixture(scope="module")
def dc_lmi(dc_design):
    eso = ESO(dc_motor(), 1)
    return {form: dobsym.lmi_observer_gain(eso, dc_design.K, dobsym.Disk(0.9, 0.09), Ts=DC_TS,
                                           form=form) for form in ("current", "predictor")}


def _jacobi_max_eig(M: np.ndarray) -> float:
    """lambda_max of D M D, D = diag(|M_ii|)^{-1/2}: the sign of M's eigenvalues (a congruence
    keeps the inertia) on a scale where rounding is relative to 1."""
    M = 0.5 * (M + M.T)
    d = 1.0 / np.sqrt(np.abs(np.diag(M)))
    return float(np.linalg.eigvalsh(d[:, None] * M * d[None, :]).max())


def recheck_discrete_lmi(model, r, Ts, K, gain, region, form):
    """The LMIs of dobsym/_lmi_discrete.py's docstring, assembled from the returned P, Y, alpha,
    delta and the model: returns the margins (each must be <= 0 but (3.20b) >= 0)."""
    A, _, C, Bw = augmented(model, r)
    Phi_a = scipy.linalg.expm(A * Ts)
    G = held(A, Bw, Ts)[1] / Ts  # Ts G = int_0^Ts e^{A_bar s} ds Bw_bar
    Cd = C if form == "predictor" else C @ Phi_a  # F = Phi_a - L Cd
    P, Y, L = np.asarray(gain.P), np.asarray(gain.Y), np.asarray(gain.L)
    q = model.q
    assert np.allclose(P, P.T, rtol=0, atol=1e-14 * np.abs(P).max())
    assert np.linalg.norm(Y - P @ L) <= 1e-10 * np.linalg.norm(Y)  # Y = P L
    PF = P @ Phi_a - Y @ Cd
    H = (PF - P) / Ts
    h = math.sqrt(Ts)
    La = np.block([[H + H.T + 2 * gain.delta * P, P @ G, h * H.T],
                   [G.T @ P, -np.eye(q), h * G.T @ P],
                   [h * H, h * P @ G, -P]])
    Lb = P - gain.alpha * K.T @ K
    Lc = np.kron(region.N, P) + np.kron(region.M, PF) + np.kron(region.M.T, PF.T)
    alpha_max = 1.0 / np.linalg.eigvalsh(K @ np.linalg.solve(P, K.T)).max()
    z = np.linalg.eigvals(Phi_a - L @ Cd)
    assert matched_error(z, gain.eigenvalues) <= 1e-9
    return {"3.20a": _jacobi_max_eig(La), "3.20b": -_jacobi_max_eig(-Lb),
            "3.20c": _jacobi_max_eig(Lc), "P": -_jacobi_max_eig(-P),
            "alpha": gain.alpha / alpha_max - 1.0,
            "region": float(max(abs(zi - region.center) for zi in z) - region.radius),
            "decay": float(np.max(np.abs(z) ** 2) - (1.0 - 2.0 * gain.delta * Ts))}


def _assert_certificate(m, case):
    print(f"{case}: " + ", ".join(f"{k} {v:.3g}" for k, v in m.items()))
    assert m["3.20a"] < 0  # strictly, as assembled: it is the bound (3.21)
    assert m["3.20b"] >= -1e-12  # alpha = 1 / lambda_max(K P^-1 K') sits on its boundary
    assert abs(m["alpha"]) <= 1e-10
    # (3.20c) may sit at the rounding level of its boundary (docstring of _lmi_discrete); the
    # region itself is checked on the eigenvalues
    assert m["3.20c"] <= 1e-9
    assert m["P"] > 0
    assert m["region"] < 0
    assert m["decay"] <= 1e-12  # |z|^2 <= 1 - 2 delta Ts


@pytest.mark.parametrize("form", ["current", "predictor"])
def test_discrete_lmi_certificate_rechecked_dc_motor(dc_design, dc_lmi, form):
    gain = dc_lmi[form]
    assert (gain.Ts, gain.form, gain.method) == (DC_TS, form, "lmi")
    m = recheck_discrete_lmi(dc_motor(), 1, DC_TS, dc_design.K, gain, dobsym.Disk(0.9, 0.09),
                             form)
    _assert_certificate(m, f"DC motor {form}")


def test_discrete_lmi_certificate_rechecked_maglev(maglev_case):
    model, Ts, region = maglev_case.model, 5e-3, dobsym.Disk(0.85, 0.12)
    K = dobsym.dobc(model, 0.1, 1.0, r=2, Ts=Ts).K
    gain = dobsym.lmi_observer_gain(ESO(model, 2), K, region, Ts=Ts, form="current")
    m = recheck_discrete_lmi(model, 2, Ts, K, gain, region, "current")
    _assert_certificate(m, "MAGLEV current")


# --- 3. the DC motor of the issue ---------------------------------------------------------------

HAVE_CC = shutil.which("gcc") is not None and shutil.which("make") is not None


def _dc_gain(route: str, form: str, dc_lmi):
    eso = ESO(dc_motor(), 1)
    if route == "place":  # the poles mapped to the z-plane by exp(lambda Ts)
        return eso.place(np.exp(DC_POLES * DC_TS), Ts=DC_TS, domain="z", form=form)
    if route == "kalman":
        return eso.kalman(np.diag([1e4, 1e4]), np.diag([1e-6, 1e-6]), Ts=DC_TS, form=form)
    return dc_lmi[form]


def own_loop_eigenvalues(model, r, Ts, K, L, form):
    """Eigenvalues of the sampled loop assembled here: the plant with u held (ZOH), y_k =
    Cy x_k, and the observer equations of the form; state [x_k; eta_k] with eta_k the
    predictor estimate (predictor form) or the prediction before y_k (current form)."""
    A, Bu, C, _ = augmented(model, r)
    Phi_a, Gamma_a = held(A, Bu, Ts)
    Ad, Bd = held(model.A, model.Bu, Ts)
    n, l, Cy = model.n, A.shape[0], model.Cy
    if form == "predictor":  # u = K eta; eta+ = Phi_a eta + Gamma_a u + Lp (Cy x - C eta)
        U = np.hstack([np.zeros((K.shape[0], n)), K])
        M = np.block([[Ad, np.zeros((n, l))], [L @ Cy, Phi_a - L @ C]])
    else:  # eta_hat = eta + Lc (Cy x - C eta); u = K eta_hat; eta+ = Phi_a eta_hat + Gamma_a u
        Eh = np.hstack([L @ Cy, np.eye(l) - L @ C])  # eta_hat as a map of [x; eta]
        U = K @ Eh
        M = np.vstack([np.hstack([Ad, np.zeros((n, l))]), Phi_a @ Eh])
    M = M + np.vstack([Bd, Gamma_a]) @ U
    return np.linalg.eigvals(M)


@pytest.mark.parametrize("form", ["current", "predictor"])
@pytest.mark.parametrize("route", ["place", "kalman", "lmi"])
def test_dc_motor_discrete_routes_certify(dc_design, dc_lmi, route, form):
    gain = _dc_gain(route, form, dc_lmi)
    ctrl = dobsym.controller(dc_design, ESO(dc_motor(), 1), gain)  # certifies (raises if >= 1)
    assert (ctrl.Ts, ctrl.method) == (DC_TS, form)
    model = dc_motor()
    mine = own_loop_eigenvalues(model, 1, DC_TS, dc_design.K, gain.L, form)
    # separation: the loop's modes are those of Ad + Bd Kx and of the observer's error matrix
    A, _, C, _ = augmented(model, 1)
    Ad, Bd = held(model.A, model.Bu, DC_TS)
    err_modes = np.linalg.eigvals(error_matrix(scipy.linalg.expm(A * DC_TS), C, gain.L, form))
    union = np.concatenate([np.linalg.eigvals(Ad + Bd @ dc_design.Kx), err_modes])
    loop = ctrl.sampled_loop().eigenvalues
    print(f"DC motor {route} {form}: spectral radius {ctrl.spectral_radius:.9f} (assembled "
          f"here {np.abs(mine).max():.9f}), observer modes max |z| "
          f"{np.abs(err_modes).max():.6f}, max |L| = {np.abs(gain.L).max():.4g}")
    assert ctrl.spectral_radius < 1.0
    assert abs(ctrl.spectral_radius - np.abs(mine).max()) <= 1e-9
    assert matched_error(mine, union) <= 1e-7
    assert matched_error(union, loop) <= 1e-7  # each mode found among the certified loop's


@pytest.mark.skipif(not HAVE_CC, reason="needs gcc and make to build the C package")
@pytest.mark.parametrize("route", ["place", "kalman", "lmi"])
def test_dc_motor_c_package_verifies(dc_design, dc_lmi, route, tmp_path):
    ctrl = dobsym.controller(dc_design, ESO(dc_motor(), 1), _dc_gain(route, "current", dc_lmi))
    res = dobsym.verify_c(ctrl, tmp_path / f"dc_motor_{route}", steps=1000)
    print(f"DC motor {route}: C vs CasADi max relative difference {res.max_rel_diff:.2e}")
    assert res.passed


def test_dc_motor_continuous_placement_sampled_is_refused(dc_design):
    """The continuous generic placement of the same poles, discretized exactly at 1 ms, is
    unstable in the sampled loop: the issue quotes radius 2.99; with this DOBC (gamma = 1e-4,
    R = 1, r = 1, Ts = 1 ms) the radius is 18.82 (252.8 at gamma = 1), recomputed here. Its gain
    is ~1e5 (issue), the discrete placement's ~1e2 (issue)."""
    model = dc_motor()
    eso = ESO(model, 1)
    gc = eso.place(DC_POLES)
    assert gc.Ts is None
    # the ZOH realisation of the continuous ESO, assembled here: eta_{k+1} = Phi_o eta_k +
    # G_u u_k + G_y y_k, u_k = K eta_k (eta_k: the estimate at t_k)
    A, Bu, C, _ = augmented(model, 1)
    Phi_o, G = held(A - gc.L @ C, np.hstack([Bu, gc.L]), DC_TS)
    Ad, Bd = held(model.A, model.Bu, DC_TS)
    K = dc_design.K
    M = np.block([[Ad, Bd @ K], [G[:, 1:] @ model.Cy, Phi_o + G[:, :1] @ K]])
    rho = float(np.abs(np.linalg.eigvals(M)).max())
    with pytest.raises(DesignError, match="spectral radius") as info:
        dobsym.controller(dc_design, eso, gc, Ts=DC_TS)
    named = float(re.search(r"spectral radius ([0-9.eE+-]+) >= 1", str(info.value)).group(1))
    gz = eso.place(np.exp(DC_POLES * DC_TS), Ts=DC_TS, domain="z")
    print(f"continuous placement at 1 ms: radius named {named}, assembled here {rho:.6g}; "
          f"max |L| continuous {np.abs(gc.L).max():.3g}, discrete {np.abs(gz.L).max():.3g}")
    assert rho > 1.0
    assert abs(named - rho) <= 1e-5 * rho  # printed to 6 significant digits
    assert np.abs(gc.L).max() > 1e5  # issue: ~1e5
    assert np.abs(gz.L).max() < 1e3  # issue: ~1e2
