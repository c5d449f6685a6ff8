"""Reference tracking in the optimal DOBC (issue 15, item 1): what it must show.

1. Tracking optimality: for a polynomial reference and disturbance of degree <= r, the first
   control of ``dobc(..., reference=)`` equals that of ``solve_preview_ocp`` with the tracking
   cost z = Cz x - Sr rho (graded grid; continuous design) on a scalar and a MIMO system, and
   the sampled-data design (``Ts=``) equals the OCP over held inputs (uniform grid of Ts).
2. Zero steady-state error for a constant reference under a constant disturbance on the DC
   motor (codegen/dc_motor.toml, design model: no nonlinear plant is given), with a discrete
   ESO, simulated here; and the steady state of the ideal law is the minimizer of the static
   problem of the docstring of dobsym/_dobc_reference.py (with an offset when A is
   invertible), solved here from the KKT system.
3. The reference filter (linear tracking differentiator): a ramp's slope and its lag.

Every expected value is computed in this file from the model matrices or by IPOPT through
solve_preview_ocp (a direct transcription, independent of the closed form of the gains).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from _signals import poly_derivatives as derivatives
from _signals import sampled_mimo_model as mimo_model
from _signals import scalar_model

import dobsym
from dobsym import ESO, DisturbedModel, ModelError
from dobsym.job._schema import load_design_file

MOTOR = Path(__file__).resolve().parents[1] / "codegen" / "dc_motor.toml"


def polynomial(coef: np.ndarray):
    return lambda t: sum(coef[k] * t**k for k in range(coef.shape[0]))


# (model, gamma, R, r, reference (True or Sr), x0, w coefficients, rho coefficients, T, Ts);
# degrees <= r. T >= 13 slowest closed-loop time constants (mimo: -0.66); the sampled test
# doubles it (the held-input optimum is asserted to 1e-6, as in tests/test_sampled.py).
CASES = {
    "scalar": (scalar_model, 1.0, 1.0, 1, True, [0.3], [[1.0], [0.5]], [[-0.7], [0.4]],
               20.0, 0.1),
    # a selection matrix: rho (2 channels) is tracked by z_0 and z_2, z_1 regulated to zero
    "mimo": (mimo_model, 1.0, np.diag([1.0, 2.0]), 1, [[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]],
             [0.5, -1.0, 0.2, 0.3], [[0.4, -0.3], [0.2, 0.1]], [[1.0, -0.5], [0.3, 0.2]],
             20.0, 0.1),
}


def _case(name: str):
    make, gamma, R, r, ref, x0, wc, rc, T, Ts = CASES[name]
    Sr = None if ref is True else np.array(ref)
    return make(), gamma, R, r, ref, Sr, np.array(x0), np.array(wc), np.array(rc), T, Ts


def _dobc_first_control(design, x0, wc, rc):
    r = design.r
    return (design.Kx @ x0 + design.Kw_stacked @ derivatives(wc, r)
            + design.Kr_stacked @ derivatives(rc, r))


@pytest.mark.parametrize("method", ["collocation", "multiple_shooting"])
@pytest.mark.parametrize("name", list(CASES))
def test_first_control_equals_tracking_preview_ocp(name, method):
    model, gamma, R, r, ref, Sr, x0, wc, rc, T, _ = _case(name)
    design = dobsym.dobc(model, gamma, R, r=r, reference=ref)
    u_dobc = _dobc_first_control(design, x0, wc, rc)
    # the graded grid's error falls like N^-2 (mimo, measured: 6.4e-4 at N = 200, 1.6e-4 at
    # N = 400; the same with multiple shooting)
    sol = dobsym.solve_preview_ocp(model, gamma, R, x0, polynomial(wc), T=T, N=400,
                                   grid="graded", method=method, reference=polynomial(rc),
                                   reference_selection=Sr)
    err = float(np.linalg.norm(u_dobc - sol.u[0]) / np.linalg.norm(sol.u[0]))
    # the reference matters: without its feedforward the law is far from the optimum
    u_blind = u_dobc - design.Kr_stacked @ derivatives(rc, r)
    blind = float(np.linalg.norm(u_blind - sol.u[0]) / np.linalg.norm(sol.u[0]))
    print(f"{name} {method}: u_dobc = {u_dobc}, OCP u[0] = {sol.u[0]}, relative error {err:.2e} "
          f"(without Kr: {blind:.2e})")
    assert err <= 1e-3
    assert blind > 0.05


@pytest.mark.parametrize("name", list(CASES))
def test_sampled_first_control_equals_tracking_preview_ocp(name):
    model, gamma, R, r, ref, Sr, x0, wc, rc, T, Ts = _case(name)
    T = 2 * T
    design = dobsym.dobc(model, gamma, R, r=r, Ts=Ts, reference=ref)
    u_dobc = _dobc_first_control(design, x0, wc, rc)
    sol = dobsym.solve_preview_ocp(model, gamma, R, x0, polynomial(wc), T=T, N=round(T / Ts),
                                   method="multiple_shooting", grid="uniform",
                                   reference=polynomial(rc), reference_selection=Sr,
                                   ipopt_options={"ipopt.tol": 1e-14})
    assert np.allclose(np.diff(sol.t), Ts, rtol=1e-12)
    err = float(np.linalg.norm(u_dobc - sol.u[0]) / np.linalg.norm(sol.u[0]))
    u_blind = u_dobc - design.Kr_stacked @ derivatives(rc, r)
    blind = float(np.linalg.norm(u_blind - sol.u[0]) / np.linalg.norm(sol.u[0]))
    print(f"{name} Ts = {Ts}: u_dobc = {u_dobc}, OCP u[0] = {sol.u[0]}, relative error "
          f"{err:.2e} (without Kr: {blind:.2e})")
    assert err <= 1e-6  # exact over held inputs (the issue asks 1e-3)
    assert blind > 0.05


def test_sampled_reference_gains_tend_to_the_continuous_ones_at_first_order():
    """|Kr(Ts) - Kr| / |Kr| ~ c Ts: halving Ts halves the gap (the limit Ts -> 0 of the held
    input is Thm 3.3.1's law, as for Kx and Kw in tests/test_sampled.py)."""
    model, gamma, R, r, ref, *_ = _case("mimo")
    Kr = dobsym.dobc(model, gamma, R, r=r, reference=ref).Kr_stacked
    gaps = []
    for Ts in (0.02, 0.01, 0.005):
        Krs = dobsym.dobc(model, gamma, R, r=r, Ts=Ts, reference=ref).Kr_stacked
        gaps.append(float(np.linalg.norm(Krs - Kr) / np.linalg.norm(Kr)))
    ratios = [gaps[0] / gaps[1], gaps[1] / gaps[2]]
    print(f"mimo: |Kr(Ts) - Kr| / |Kr| = {gaps}, ratios {ratios}")
    assert gaps[-1] < 0.05
    assert all(1.8 < q < 2.2 for q in ratios)


def test_tracking_leaves_the_disturbance_gains_unchanged():
    model, gamma, R, r, ref, _, *_ = _case("mimo")
    for Ts in (None, 0.1):
        plain = dobsym.dobc(model, gamma, R, r=r, Ts=Ts)
        track = dobsym.dobc(model, gamma, R, r=r, Ts=Ts, reference=ref)
        assert np.array_equal(plain.K, track.K)
        assert len(track.Kr) == r + 1 and all(k.shape == (2, 2) for k in track.Kr)
        assert track.Sr is not None and track.Sr.shape == (3, 2)
        assert plain.Kr == () and plain.Sr is None and plain.Kr_stacked.shape == (2, 0)
        assert "Kr[1]=" in repr(track) and "Kr[" not in repr(plain)


def test_law_evaluates_the_reference_feedforward():
    model, gamma, R, r, ref, _, x0, wc, rc, *_ = _case("mimo")
    d = dobsym.dobc(model, gamma, R, r=r, reference=ref)
    want = _dobc_first_control(d, x0, wc, rc)
    assert np.allclose(d.u(x0, derivatives(wc, r), derivatives(rc, r)), want, rtol=1e-14)
    with pytest.raises(ModelError, match="rho_r"):
        dobsym.dobc(model, gamma, R, r=r).u(x0, derivatives(wc, r), derivatives(rc, r))


# --- 2. steady state ---------------------------------------------------------------------------


def static_optimum(model: DisturbedModel, gR: np.ndarray, Sr: np.ndarray, rho: np.ndarray,
                   w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, u) minimizing |Cz x - Sr rho|^2 + u' gR u s.t. A x + Bu u + Bw w = 0, from the KKT
    system [[Cz'Cz, 0, A'], [0, gR, Bu'], [A, Bu, 0]] (least squares: x may be non-unique
    along ker Cz cap ker A, z and u are not)."""
    n, m = model.n, model.m
    K = np.block([[model.Cz.T @ model.Cz, np.zeros((n, m)), model.A.T],
                  [np.zeros((m, n)), gR, model.Bu.T],
                  [model.A, model.Bu, np.zeros((n, n))]])
    rhs = np.concatenate([model.Cz.T @ Sr @ rho, np.zeros(m), -model.Bw @ w])
    sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
    return sol[:n], sol[n : n + m]


def ideal_equilibrium(design, rho: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Equilibrium of x' = A x + Bu u + Bw w under u = Kx x + Kw[0] w + Kr[0] rho (exact w)."""
    G = design.model
    ff = design.Kw[0] @ w + design.Kr[0] @ rho
    x = np.linalg.solve(design.Acl, -(G.Bu @ ff + G.Bw @ w))
    return x, design.Kx @ x + ff


@pytest.mark.parametrize("Ts", [None, 0.1])
@pytest.mark.parametrize("name", ["scalar", "mimo"])
def test_steady_state_is_the_static_optimum_with_an_offset(name, Ts):
    """A invertible (both plants): the loop settles at the static optimum of the docstring,
    with z != 0, as derived (no integral action in the plant); continuous and sampled."""
    model, gamma, R, r, ref, Sr, *_ = _case(name)
    Sr = np.eye(model.Cz.shape[0]) if Sr is None else Sr
    design = dobsym.dobc(model, gamma, R, r=r, reference=ref, Ts=Ts)
    rng = np.random.default_rng(3)
    rho, w = rng.normal(size=Sr.shape[1]), rng.normal(size=model.q)
    if Ts is None:
        x, u = ideal_equilibrium(design, rho, w)
    else:  # the fixed point of x+ = Ad x + Bd u + Bwd w under the sampled law
        Ad, Bd = _held(model.A, np.hstack([model.Bu, model.Bw]), Ts)
        Bu_d, Bw_d = Bd[:, : model.m], Bd[:, model.m :]
        ff = design.Kw[0] @ w + design.Kr[0] @ rho
        x = np.linalg.solve(np.eye(model.n) - Ad - Bu_d @ design.Kx, Bu_d @ ff + Bw_d @ w)
        u = design.Kx @ x + ff
    xs, us = static_optimum(model, design.gamma * design.R, Sr, rho, w)
    z, zs = model.Cz @ x - Sr @ rho, model.Cz @ xs - Sr @ rho
    print(f"{name} Ts={Ts}: z_ss = {z}, static optimum z = {zs}, u_ss = {u}, static {us}")
    assert np.allclose(u, us, rtol=1e-9, atol=1e-12)
    assert np.allclose(z, zs, rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(z) > 1e-2 * np.linalg.norm(rho)


@pytest.fixture(scope="module")
def motor():
    spec = load_design_file(MOTOR)
    return spec.model, spec.gamma, spec.R, spec.r, spec.Ts, spec.observer["poles"]


def test_dc_motor_type_1_condition_holds(motor):
    # the condition of the docstring, checked here: Cz restricted to ker A has full row rank
    model = motor[0]
    N = scipy.linalg.null_space(model.A)
    assert N.shape[1] == 1 and np.linalg.matrix_rank(model.Cz @ N) == model.Cz.shape[0]


def test_dc_motor_ideal_law_has_no_steady_error(motor):
    model, gamma, R, r, _, _ = motor
    design = dobsym.dobc(model, gamma, R, r=r, reference=True)
    rho, w = np.array([1.0]), np.array([0.05, 1.0])
    x, u = ideal_equilibrium(design, rho, w)
    # the equilibrium input of the motor: zero speed, current 100 w_0, u = 100 w_0 - w_1 = 4 V
    assert abs(x[0] - 1.0) <= 1e-10 and abs(u[0] - 4.0) <= 1e-9


def _augmented(model: DisturbedModel, r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_bar, Bu_bar, C_bar) of the ESO's augmented model (3.18), assembled here."""
    n, q, m = model.n, model.q, model.m
    l = n + (r + 1) * q
    A = np.zeros((l, l))
    A[:n, :n], A[:n, n : n + q] = model.A, model.Bw
    A[n : l - q, n + q :] = np.eye(r * q)
    Bu = np.zeros((l, m))
    Bu[:n] = model.Bu
    C = np.zeros((model.p, l))
    C[:, :n] = model.Cy
    return A, Bu, C


def _held(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    n, k = B.shape
    M = np.zeros((n + k, n + k))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * Ts)
    return E[:n, :n], E[:n, n:]


def test_dc_motor_sampled_eso_loop_has_no_steady_error(motor):
    """The sampled-data tracking DOBC (1 kHz) with the discrete current-form ESO of the model
    file's poles, on the exact ZOH discretization of the design model with a constant load
    torque and supply disturbance, rho = 1 rad from rest (x_hat = 0): the angle error goes to
    zero and w_hat to w."""
    model, gamma, R, r, Ts, poles = motor
    design = dobsym.dobc(model, gamma, R, r=r, Ts=Ts, reference=True)
    L = ESO(model, r).place(poles, Ts=Ts, form="current").L
    Ab, Bb, Cb = _augmented(model, r)
    Phi_a, Gam_a = _held(Ab, Bb, Ts)
    Ad, Bd = _held(model.A, np.hstack([model.Bu, model.Bw]), Ts)
    rho, w = np.array([1.0]), np.array([0.05, 1.0])
    rho_r = np.concatenate([rho, np.zeros(r)])  # rho' = 0
    n, q = model.n, model.q
    x, eta, u = np.zeros(n), np.zeros(eso_l := n + (r + 1) * q), np.zeros(1)
    errs = []
    for _ in range(15000):  # 15 s: the slowest loop mode is -2.01 +- 1.50j (measured here)
        y = model.Cy @ x
        pred = Phi_a @ eta + Gam_a @ u
        eta = pred + L @ (y - Cb @ pred)  # the current estimate, y_k included
        u = design.Kx @ eta[:n] + design.Kw_stacked @ eta[n:] + design.Kr_stacked @ rho_r
        x = Ad @ x + Bd @ np.concatenate([u, w])
        errs.append(float(model.Cz[0] @ x - rho[0]))
    assert eso_l == 7
    print(f"DC motor: z at 1, 5, 15 s: {errs[999]:.3e}, {errs[4999]:.3e}, {errs[-1]:.3e}; "
          f"w_hat {eta[n : n + q]}, u {u}")
    assert abs(errs[0]) > 0.5  # it did start away from the reference
    assert abs(errs[-1]) <= 1e-9
    assert np.allclose(eta[n : n + q], w, rtol=1e-8, atol=1e-10)
    assert abs(u[0] - 4.0) <= 1e-7  # the equilibrium input 100 w_0 - w_1


# --- 3. the reference filter -------------------------------------------------------------------


@pytest.mark.parametrize("order", [1, 2])
def test_reference_filter_ramp_slope_and_lag(order):
    """A ramp rho = a t sampled at Ts: the derivative estimate settles at a, the value estimate
    lags by (order + 1) / bandwidth (the DC group delay of (s + wb)^{-(order+1)}: the sum of
    the order + 1 time constants), exactly with the straight-line hold whatever wb Ts."""
    wb, Ts, a = 20.0, 1e-2, 0.7
    f = dobsym.reference_filter(order, wb, Ts)
    t = np.arange(400) * Ts  # 4 s: 80 time constants
    est = f.run(a * t)
    assert est.shape == (t.size, order + 1)
    lag = (a * t[-1] - est[-1, 0]) / a
    want = (order + 1) / wb
    print(f"order {order}: slope {est[-1, 1]:.12g} (a = {a}), lag {lag:.12g} s (want {want})")
    assert abs(est[-1, 1] - a) <= 1e-9 * a
    assert abs(lag - want) <= 1e-9 * want
    if order == 2:
        assert abs(est[-1, 2]) <= 1e-9 * a  # the ramp's second derivative
    assert f.lag == pytest.approx(want, rel=1e-9)
    # the estimate at t_k uses rho_k: a step in the samples moves the estimate at once
    step = f.run(np.r_[np.zeros(5), np.ones(5)])
    assert step[4, 0] == 0.0 and step[5, 0] > 0.0


def test_reference_filter_state_space_is_the_placed_chain():
    wb, Ts = 5.0, 0.01
    f = dobsym.reference_filter(2, wb, Ts, channels=2)
    assert f.A.shape == (6, 6) and f.B.shape == (6, 2) and f.C.shape == (6, 6)
    assert f.D.shape == (6, 2)
    # z = exp(-wb Ts), triple, per channel
    z = np.linalg.eigvals(f.A)
    assert np.allclose(z, math.exp(-wb * Ts), atol=1e-4)  # a triple root: rounding ~ eps^(1/3)
    # unit DC gain from rho to its estimate, zero to the derivatives
    G1 = f.C @ np.linalg.solve(np.eye(6) - f.A, f.B) + f.D
    assert np.allclose(G1, np.vstack([np.eye(2), np.zeros((4, 2))]), atol=1e-10)
    # a parabola rho = t^2 / 2 in channel 1: rho'' = 1 exactly in steady state (its top
    # derivative, through a unit-DC-gain low-pass), the straight-line hold erring by O(Ts^2)
    t = np.arange(600) * Ts
    est = f.run(np.column_stack([0.5 * t**2, np.zeros_like(t)]))
    assert abs(est[-1, 4] - 1.0) <= 1e-3 and np.all(np.abs(est[:, [1, 3, 5]]) <= 1e-12)
