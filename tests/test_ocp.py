"""Tests of the IPOPT preview OCP (3.1), the backward sweep of (3.4) and closed-loop costs.

Each compares independent computations of the same optimum: the closed form (3.9) by
quadrature (dobsym.feedback), the direct transcription solved by IPOPT, and the Riccati/costate
ODEs (3.4) integrated backwards by CVODES.
"""

from __future__ import annotations

import numpy as np
import pytest
from _signals import mimo_model, multisine

import dobsym
from dobsym import ModelError, SolverError

METHODS = ["collocation", "multiple_shooting"]




def maglev_w():
    # a smooth multi-sine in all three channels, slower than the convergence bandwidth (18.4)
    return multisine(
        [[1.0, 0.3], [0.1, 0.05], [1e-3, 5e-4]],
        [[1.0, 2.3], [1.7, 0.6], [0.9, 3.1]],
        [[0.0, 1.0], [0.3, 0.0], [1.2, 0.4]],
    )


def mimo_w(bw):
    return multisine([[1.0, 0.5], [0.7, 0.4]], np.array([[0.2, 0.35], [0.25, 0.3]]) * bw,
                     [[0.0, 1.0], [0.5, 2.0]])


def cases(maglev_case):
    """(name, model, gamma, x0, w, T): T long enough that (3.1) with S_T is (3.9) to ~1e-5."""
    G = maglev_case.model
    M = mimo_model()
    bw = dobsym.dobc(M, 1.0).convergence_bandwidth
    S = dobsym.DisturbedModel(A=1.0, Bu=1.0, Bw=1.0)
    return {
        "maglev": (G, 0.1, np.array([0.1, 0.0, 1e-3]), maglev_w()[0], 3.0),
        "mimo": (M, 1.0, np.ones(4), mimo_w(bw)[0], 20.0),
        "scalar": (S, 1.0, np.array([1.0]), lambda t: [np.sin(0.5 * t) + 0.5], 18.0),
    }


@pytest.fixture(scope="module")
def all_cases(maglev_case):
    return cases(maglev_case)


# ------------------------------------------------------------------------------------------
# u_gamma(t0) from (3.9) against IPOPT's first control
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["maglev", "mimo", "scalar"])
def test_first_control_matches_3_9(all_cases, name, method):
    model, gamma, x0, w, T = all_cases[name]
    d = dobsym.dobc(model, gamma)
    ref = dobsym.preview_control(d, x0, w, 0.0, horizon=T).u  # exact (3.1) with S_T
    ref_inf = dobsym.preview_control(d, x0, w, 0.0).u  # (3.9), T -> inf
    assert np.abs(ref - ref_inf).max() <= 1e-5 * np.abs(ref_inf).max()
    errs = []
    for N in (50, 200):
        sol = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=N, method=method,
                                       grid="graded")
        assert sol.status == "Solve_Succeeded"
        assert sol.u.shape == (N, model.m) and sol.x.shape == (N + 1, model.n)
        assert sol.t.shape == (N + 1,) and sol.t[0] == 0.0 and sol.t[-1] == pytest.approx(T)
        np.testing.assert_allclose(sol.x[0], x0, atol=1e-9)
        errs.append(float(np.abs(sol.u[0] - ref).max() / np.abs(ref).max()))
    assert errs[1] <= 1e-3, errs
    assert errs[1] < errs[0] / 4, errs  # the graded grid: first step T/N^2


@pytest.mark.parametrize("method", METHODS)
def test_uniform_grid_first_node_bias(all_cases, method):
    # A piecewise-constant u[0] on a uniform grid averages u_gamma over the first step: its
    # error is O(h) (measured: 0.25 and 0.057 for N = 50, 200) and far above the graded grid.
    model, gamma, x0, w, T = all_cases["maglev"]
    ref = dobsym.preview_control(dobsym.dobc(model, gamma), x0, w, 0.0, horizon=T).u
    errs = {}
    for N in (50, 200):
        sol = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=N, method=method)
        errs[N] = float(np.abs(sol.u[0] - ref).max() / np.abs(ref).max())
    assert errs[200] < errs[50] / 3
    graded = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=50, method=method,
                                      grid="graded")
    assert float(np.abs(graded.u[0] - ref).max() / np.abs(ref).max()) < errs[200] / 5


@pytest.mark.parametrize("method", METHODS)
def test_state_trajectory_matches_receding_horizon(all_cases, method):
    # Not only t0: the receding-horizon (3.9) closed loop and IPOPT's states agree on [0, 1]
    # (the OCP horizon 3 leaves e^{-7.15 * 2} of the tail at t = 1).
    model, gamma, x0, w, T = all_cases["maglev"]
    d = dobsym.dobc(model, gamma)
    x_err, u_err = [], []
    for N in (300, 600):
        sol = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=N, method=method)
        keep = sol.t <= 1.0 + 1e-12
        tr = dobsym.preview_control_trajectory(d, x0, w, sol.t[keep])
        x_err.append(np.abs(sol.x[keep] - tr.x).max(axis=0) / np.abs(tr.x).max(axis=0))
        # u[k] is close to the interval mean of u_gamma; measured 1.3e-3 at N = 600, O(h^2)
        mid = 0.5 * (tr.u[:-1] + tr.u[1:])
        u_err.append(np.abs(sol.u[: keep.sum() - 1] - mid).max() / np.abs(tr.u).max())
    assert np.all(x_err[1] < 1e-3), x_err  # measured ~5e-4 per state
    assert np.all(x_err[1] < x_err[0] / 3), x_err  # second order in h
    assert u_err[1] < u_err[0] / 3 and u_err[1] < 2e-3, u_err


def test_collocation_and_shooting_agree(all_cases):
    model, gamma, x0, w, T = all_cases["mimo"]
    a = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=100)
    b = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=100,
                                 method="multiple_shooting")
    np.testing.assert_allclose(a.u, b.u, rtol=1e-4, atol=1e-5 * np.abs(a.u).max())
    assert a.cost == pytest.approx(b.cost, rel=1e-6)


def test_shooting_cost_is_the_true_cost(all_cases):
    # Multiple shooting integrates the cost exactly: IPOPT's optimal value equals the cost of
    # its piecewise-constant control applied to the model, integrated by DOP853.
    model, gamma, x0, w, T = all_cases["scalar"]
    N = 12
    sol = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=N,
                                   method="multiple_shooting", terminal="none")

    # The reference integrates one interval at a time: across the jumps of the piecewise-
    # constant control an adaptive integrator's error depends on where its steps fall (over
    # the whole window at once it moved by 2.8e-5 relative between casadi 3.7 and 3.8).
    total, x = 0.0, np.asarray(x0, dtype=float)
    for k in range(N):
        uk = sol.u[k]
        c = dobsym.closed_loop_cost(model, lambda t, x, uk=uk: uk, x, w, gamma=gamma,
                                    T=float(sol.t[k + 1] - sol.t[k]), t0=float(sol.t[k]))
        total += c.cost
        x = c.x[-1]
    assert sol.cost == pytest.approx(total, rel=1e-8)


def test_samples_as_disturbance(all_cases):
    model, gamma, x0, w, T = all_cases["maglev"]
    ts = np.linspace(0.0, T, 3001)
    ws = np.array([w(t) for t in ts])
    a = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=100, grid="graded")
    b = dobsym.solve_preview_ocp(model, gamma, None, x0, (ts, ws), T=T, N=100, grid="graded")
    np.testing.assert_allclose(b.u, a.u, rtol=1e-3, atol=1e-4 * np.abs(a.u).max())


def test_ipopt_is_silent(all_cases, capfd):
    model, gamma, x0, w, T = all_cases["scalar"]
    for method in METHODS:
        dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=20, method=method)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_solver_failure_carries_status(all_cases):
    # The OCP is a QP that IPOPT solves in 1-2 iterations, so an iteration limit of 1 may
    # still succeed; a limit of 0 always stops before convergence.
    model, gamma, x0, w, T = all_cases["maglev"]
    with pytest.raises(SolverError, match="Maximum_Iterations_Exceeded") as exc:
        dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=20,
                                 ipopt_options={"ipopt.max_iter": 0})
    assert exc.value.status == "Maximum_Iterations_Exceeded"


# ------------------------------------------------------------------------------------------
# the backward sweep (3.4) with CasADi integrators
# ------------------------------------------------------------------------------------------
def test_sweep_with_ST_keeps_S_constant(all_cases):
    # eq. (3.6): with S(T) = S_T, S(s) = S_T on [t, T]; v(t) is (3.8).
    model, gamma, x0, w, T = all_cases["maglev"]
    d = dobsym.dobc(model, gamma)
    sw = dobsym.backward_sweep(model, gamma, None, w, T=T, steps=60)
    assert sw.S.shape == (61, 3, 3) and sw.v.shape == (61, 3)
    assert np.abs(sw.S - d.S).max() <= 1e-9 * np.abs(d.S).max()
    ref = dobsym.preview_control(d, x0, w, 0.0, horizon=T)
    np.testing.assert_allclose(sw.v[0], ref.v, rtol=1e-7, atol=1e-9 * np.abs(ref.v).max())
    np.testing.assert_allclose(sw.u(x0), ref.u, rtol=1e-8)
    # and at an inner node
    p = dobsym.preview_control(d, x0, w, float(sw.t[30]), horizon=T - float(sw.t[30]))
    np.testing.assert_allclose(sw.v[30], p.v, rtol=1e-7, atol=1e-9 * np.abs(p.v).max())


def test_sweep_with_zero_terminal_converges_to_3_9(all_cases):
    # S(T) = 0: the finite-horizon optimum without terminal weight tends to (3.9) as T grows.
    model, gamma, x0, w, _ = all_cases["maglev"]
    d = dobsym.dobc(model, gamma)
    ref = dobsym.preview_control(d, x0, w, 0.0).u
    errs = []
    for T in (0.25, 0.5, 1.0, 2.0):
        sw = dobsym.backward_sweep(model, gamma, None, w, T=T, terminal="zero", steps=40)
        errs.append(float(np.abs(sw.u(x0) - ref).max() / np.abs(ref).max()))
        assert np.abs(sw.S[-1]).max() == 0.0
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False)), errs
    assert errs[0] > 1e-2 and errs[-1] < 1e-6


def test_sweep_zero_terminal_matches_ipopt_none(all_cases):
    # A T short enough that the terminal weight matters: IPOPT with terminal="none" is the
    # S(T) = 0 sweep, and differs from terminal="are".
    model, gamma, x0, w, _ = all_cases["maglev"]
    T = 0.5
    sw = dobsym.backward_sweep(model, gamma, None, w, T=T, terminal="zero", steps=40)
    none = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=200, grid="graded",
                                    terminal="none")
    are = dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=200, grid="graded")
    ref = sw.u(x0)
    assert np.abs(none.u[0] - ref).max() <= 1e-3 * np.abs(ref).max()
    assert np.abs(are.u[0] - ref).max() > 1e-2 * np.abs(ref).max()


# ------------------------------------------------------------------------------------------
# closed-loop cost comparison
# ------------------------------------------------------------------------------------------
def test_cost_ordering_maglev(all_cases):
    # preview-optimal <= DOBC r = 2 <= DOBC r = 0 (exact derivatives), rejection (3.24) beside.
    # With terminal="preview" the window cost is the cost-to-go of (2.9), which (3.9) minimizes.
    model, gamma, x0, _, _ = all_cases["maglev"]
    w, w_r = maglev_w()
    T = 2.0
    d = dobsym.dobc(model, gamma)
    law = dobsym.preview_law(d, w, (0.0, T), steps=200)
    kw = dict(gamma=gamma, T=T, terminal="preview", n_eval=101)
    J_opt = dobsym.closed_loop_cost(model, law, x0, w, **kw).cost
    J = {}
    for r in (0, 2):
        dr = dobsym.dobc(model, gamma, r=r)
        J[r] = dobsym.closed_loop_cost(
            model, lambda t, x, dr=dr, r=r: dr.u(x, w_r(t, r)), x0, w, **kw
        ).cost
    Kw_rej = dobsym.rejection_gain(model, d.Kx, [0, 0, 1])
    # thesis Sec. 3.5.2: K~w = [-2.1, 35.97, 742.16]
    np.testing.assert_allclose(Kw_rej[0], [-2.1, 35.97, 742.16], rtol=0.02)
    J_rej = dobsym.closed_loop_cost(model, lambda t, x: d.Kx @ x + Kw_rej @ w(t), x0, w,
                                    **kw).cost
    assert J_opt <= J[2] <= J[0]
    assert J[0] - J_opt > 0  # strictly suboptimal
    assert J_rej > J[0]  # the rejection baseline is the worst of the four here


def test_closed_loop_cost_lqr_value():
    # w = 0 and u = Kx x: the cost over [0, inf) is x0' S x0 (LQR); with terminal="are" the
    # window cost equals it for any T.
    G = dobsym.DisturbedModel(A=[[0, 1], [-1, 0.5]], Bu=[0, 1], Bw=[1, 0])
    d = dobsym.dobc(G, 0.5)
    x0 = np.array([1.0, -0.5])
    c = dobsym.closed_loop_cost(G, lambda t, x: d.Kx @ x, x0, lambda t: [0.0], gamma=0.5,
                                T=1.3, terminal="are")
    assert c.cost == pytest.approx(float(x0 @ d.S @ x0), rel=1e-8)
    assert c.x.shape == (201, 2) and c.u.shape == (201, 1)


# ------------------------------------------------------------------------------------------
# bad input
# ------------------------------------------------------------------------------------------
@pytest.fixture
def maglev_args(all_cases):
    model, gamma, x0, w, T = all_cases["maglev"]
    return model, gamma, x0, w


def test_bad_w_dimension(maglev_args):
    model, gamma, x0, _ = maglev_args
    with pytest.raises(ModelError, match="must return q = 3 values; got shape \\(2,\\)"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, lambda t: [0.0, 1.0], T=1.0, N=10)


def test_bad_w_nonfinite(maglev_args):
    model, gamma, x0, _ = maglev_args
    with pytest.raises(ModelError, match="w\\(t\\) must be finite"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, lambda t: [0.0, np.inf, 0.0], T=1.0,
                                 N=10)
    ts = np.linspace(0, 1, 5)
    ws = np.zeros((5, 3))
    ws[2, 1] = np.nan
    with pytest.raises(ModelError, match="samples must be finite"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, (ts, ws), T=1.0, N=10)


def test_bad_w_samples_short(maglev_args):
    model, gamma, x0, _ = maglev_args
    ts = np.linspace(0, 0.5, 5)
    with pytest.raises(ModelError, match="sampled on \\[0, 0.5\\]; \\[0, 1\\] is needed"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, (ts, np.zeros((5, 3))), T=1.0, N=10)


@pytest.mark.parametrize("T", [0.0, -1.0, float("inf")])
def test_bad_T(maglev_args, T):
    model, gamma, x0, w = maglev_args
    with pytest.raises(ValueError, match="T must be finite and > 0"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=T, N=10)


@pytest.mark.parametrize("N", [1, 0, 2.5, True])
def test_bad_N(maglev_args, N):
    model, gamma, x0, w = maglev_args
    with pytest.raises(ValueError, match="N must be an integer >= 2"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=1.0, N=N)


def test_bad_options(maglev_args):
    model, gamma, x0, w = maglev_args
    with pytest.raises(ValueError, match="method must be one of 'collocation', "
                                         "'multiple_shooting'; got 'shooting'"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=1.0, N=10, method="shooting")
    with pytest.raises(ValueError, match="terminal must be one of 'are', 'none'"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=1.0, N=10, terminal="zero")
    with pytest.raises(ValueError, match="grid must be one of 'uniform', 'graded'"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=1.0, N=10, grid="log")
    with pytest.raises(ValueError, match="grading must be >= 1"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=1.0, N=10, grid="graded",
                                 grading=0.5)
    with pytest.raises(ValueError, match="degree must be an integer in 1..9"):
        dobsym.solve_preview_ocp(model, gamma, None, x0, w, T=1.0, N=10, degree=0)
    with pytest.raises(ModelError, match="x0 must have 3 entries"):
        dobsym.solve_preview_ocp(model, gamma, None, [1.0], w, T=1.0, N=10)
    with pytest.raises(TypeError, match="model must be a DisturbedModel"):
        dobsym.solve_preview_ocp("maglev", gamma, None, x0, w, T=1.0, N=10)
    with pytest.raises(ValueError, match="gamma must be finite and > 0"):
        dobsym.solve_preview_ocp(model, -1.0, None, x0, w, T=1.0, N=10)


def test_bad_sweep_and_cost_input(maglev_args):
    model, gamma, x0, w = maglev_args
    with pytest.raises(ValueError, match="terminal must be one of 'are', 'zero'"):
        dobsym.backward_sweep(model, gamma, None, w, T=1.0, terminal="none")
    with pytest.raises(ValueError, match="T must be finite and > 0"):
        dobsym.backward_sweep(model, gamma, None, w, T=0.0)
    with pytest.raises(ModelError, match="must return q = 3 values"):
        dobsym.backward_sweep(model, gamma, None, lambda t: 0.0, T=1.0)
    with pytest.raises(ValueError, match="law\\(t, x\\) must return m = 1 finite values"):
        dobsym.closed_loop_cost(model, lambda t, x: [0.0, 0.0], x0, w, gamma=gamma, T=1.0)
    with pytest.raises(TypeError, match="law must be a callable"):
        dobsym.closed_loop_cost(model, 3.0, x0, w, gamma=gamma, T=1.0)
    with pytest.raises(ValueError, match="terminal must be one of 'none', 'are', 'preview'"):
        dobsym.closed_loop_cost(model, lambda t, x: [0.0], x0, w, gamma=gamma, T=1.0,
                                terminal="zero")
