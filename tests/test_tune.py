"""Differentiable tuning (issue 16): dobsym.design_space, tuning_problem, tune.

The symbolic design (theta -> controller matrices) is checked against the ordinary numeric
path, the symbolic closed loop against dobsym.simulate, the AD gradient against central finite
differences, and the tuned design against the thesis' design and a grid search on held-out
MAGLEV scenarios with sensor noise and Table 3.1 spread.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym.examples import maglev_study as ms

# sensor noise per 1 ms sample (current A, velocity m/s, gap m) and Table 3.1 spreads
# (coefficients of variation): the assumptions of the robustness study (issue 14)
SD = np.array((1e-2, 1e-3, 1e-5))
CV = {"m_c": 0.05, "R_c": 0.10, "L_c": 0.10, "k_f": 0.02, "k_b": 0.02, "A_p": 0.02}
COST = dobsym.TuningObjective.cost(0.1, 1.0)  # (2.9) with the weights of Sec. 3.5.2


def draws(n: int, seed: int) -> list[dict]:
    """n MAGLEV scenarios: Table 3.1 drawn (normal, truncated at 3 sd) and seeded noise."""
    z = np.clip(np.random.default_rng(seed).standard_normal((n, len(CV))), -3.0, 3.0)
    return [{"params": {k: ms.MAGLEV_PARAMS[k] * (1 + cv * zj)
                        for zj, (k, cv) in zip(row, CV.items(), strict=True)},
             "noise": [dobsym.noise.White(s, seed=1000 * seed + 3 * i + j)
                       for j, s in enumerate(SD)]} for i, row in enumerate(z)]


@pytest.fixture(scope="module")
def case():
    return ms.maglev()


@pytest.fixture(scope="module")
def spaces(case):
    """The thesis' decoupled ESO (Sec. 3.5.3, ZOH-sampled) and a Kalman ESO, both with the
    sampled-data DOBC (gamma = 0.1, R = 1, r = 2) at 1 kHz."""
    m = case.model
    eso = dobsym.ESO(m, 2)
    return {
        "zoh": dobsym.design_space(m, r=2, Ts=1e-3, gamma=0.1, R=1.0,
                                   observer=ms.observer_gain(eso), observer_range=100.0),
        "kalman": dobsym.design_space(m, r=2, Ts=1e-3, gamma=0.1, R=1.0,
                                      observer={"Q_w": np.diag(1e8 * SD**2),
                                                "R_v": np.diag(SD**2)}),
    }


def _scalar():
    """x' = x + 0.2 sin(x) + u + d: a scalar nonlinear plant, its linear design model."""
    x, u, d = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("d")
    plant = dobsym.NonlinearPlant(ca.Function("f", [x, u, d], [x + 0.2 * ca.sin(x) + u + d]))
    model = dobsym.DisturbedModel(A=[[1.2]], Bu=[[1.0]], Bw=[[1.0]], Cy=[[1.0]], Cz=[[1.0]])
    return plant, model


def _moved(space, step=0.05):
    """A point off theta_0 in every parameter (so that no derivative vanishes by symmetry)."""
    return space.theta0 + step * (1 + np.arange(space.size)) / space.size


def _fd_check(pb, theta, h=1e-3, rtol=1e-5):
    """AD gradient = central differences (fourth order: the two-step Richardson combination),
    entry by entry, to rtol relative. The step 1e-3 on theta (log scales and O(1) scalings)
    balances the truncation (h^4) against the rounding noise of the objective (about 1e-10
    relative on MAGLEV: with h = 1e-5 the noise alone would be 1e-5 of a derivative)."""
    J, g = pb.gradient(theta)
    assert np.isclose(J, pb.value(theta), rtol=1e-12)

    def diff(e, k):
        return pb.value(theta + k * h * e) - pb.value(theta - k * h * e)

    fd = np.array([(8 * diff(e, 1) - diff(e, 2)) / (12 * h) for e in np.eye(theta.size)])
    rel = np.abs(g - fd) / np.abs(fd)
    assert np.all(rel < rtol), dict(zip(pb.space.names, rel, strict=True))
    return g


# --- the symbolic design is the ordinary one -------------------------------------------------


@pytest.mark.parametrize("kind", ["zoh", "kalman"])
def test_symbolic_matrices_are_the_ordinary_design(spaces, kind):
    sp = spaces[kind]
    th = ca.MX.sym("th", sp.size)
    mats = sp.matrices(th)
    names = ("Phi", "Gamma_u", "Gamma_1", "Gamma_2", "K")
    f = ca.Function("f", [th], [*(mats[k] for k in names), sp.loop_matrix(mats)])
    for theta in (sp.theta0, _moved(sp, 0.3)):
        ctrl = sp.controller(theta)  # dobsym.dobc(Ts=), ESO gain, dobsym.controller
        d = ctrl.discrete
        ref = (d.Phi, d.Gamma_u, d.Gamma_1, d.Gamma_2, ctrl.K, ctrl.sampled_loop().matrix)
        for name, a, b in zip((*names, "loop"), f(theta), ref, strict=True):
            a = np.array(a)
            assert np.abs(a - b).max() <= 1e-10 * max(np.abs(b).max(), 1e-300), name


def test_radius_bound_is_above_the_spectral_radius(case, spaces):
    sp = spaces["zoh"]
    pb = dobsym.tuning_problem(sp, case, draws(1, 5), COST, t_final=0.01)
    for theta in (sp.theta0, _moved(sp, 0.3)):
        rho = sp.controller(theta).spectral_radius
        bound = pb.radius_bound(theta)
        assert rho <= bound < rho + 2e-3  # k = 2^14: a transient constant C adds log(C)/k


# --- the symbolic loop is dobsym.simulate ------------------------------------------------------


def test_symbolic_loop_at_theta0_reproduces_simulate(case, spaces):
    sp = spaces["zoh"]
    scen = draws(2, 7)
    pb = dobsym.tuning_problem(sp, case, scen, COST, t_final=0.3, substeps=2,
                               exogenous=ms.rail_slope_velocity)
    ctrl = sp.controller(sp.theta0)
    costs = []
    for i, sc in enumerate(scen):
        res = dobsym.simulate(case, ctrl, t_final=0.3, exogenous=ms.rail_slope_velocity,
                              integrator="rk", substeps=2, gamma=0.1, R=1.0, **sc)
        tr = pb.trajectory(sp.theta0, i)
        x = tr["s"][:, :3]
        ref = res.x[1:]
        span = np.abs(ref - res.x[0]).max(axis=0)
        assert np.all(np.abs(x - ref).max(axis=0) <= 1e-9 * span)
        assert np.allclose(tr["sample"][:, 3], res.u[:-1, 0], rtol=0, atol=1e-9 *
                           np.abs(res.u).max())
        costs.append(res.metrics["cost"])
    assert pb.value(sp.theta0) == pytest.approx(np.mean(costs), rel=1e-9)


# --- gradients: AD = central differences ----------------------------------------------------


@pytest.mark.parametrize("kind", ["zoh", "kalman"])
@pytest.mark.parametrize("objective", ["cost", "peak"])
def test_gradient_matches_finite_differences_maglev(case, spaces, kind, objective):
    # every kind of parameter: gamma through the DARE, the ESO (ZOH-sampled gain blocks or
    # the Kalman noise ratios through the filter DARE), the K_w scalings; 0.2 s at 1 kHz
    sp = spaces[kind]
    obj = COST if objective == "cost" else dobsym.TuningObjective.peak("z", 2, tau=1e-5)
    pb = dobsym.tuning_problem(sp, case, draws(2, 3), obj, t_final=0.2,
                               exogenous=ms.rail_slope_velocity)
    g = _fd_check(pb, _moved(sp))
    assert np.all(g != 0)


@pytest.mark.parametrize("observer", ["bandwidth", "kalman"])
def test_gradient_matches_finite_differences_scalar(observer):
    plant, model = _scalar()
    eso = dobsym.ESO(model, 1)
    obs = eso.bandwidth(8.0).L if observer == "bandwidth" else {"Q_w": [[50.0]],
                                                                 "R_v": [[1e-3]]}
    sp = dobsym.design_space(model, r=1, Ts=0.02, gamma=0.5, observer=obs)
    scen = [{"x0": [0.2], "noise": dobsym.noise.White(0.01, seed=1)},
            {"x0": [-0.1], "noise": dobsym.noise.White(0.01, seed=2)}]
    for obj in (dobsym.TuningObjective.cost(1.0), dobsym.TuningObjective.rms("u", 0)):
        pb = dobsym.tuning_problem(sp, plant, scen, obj, t_final=2.0,
                                   exogenous=lambda t: 0.3 * ca.sin(2 * t))
        g = _fd_check(pb, _moved(sp))
        assert np.all(g != 0)


def test_smooth_clamp_gradient_and_exact_limit(case):
    # a limited input: the smooth clamp's gradient is right, and it tends to the exact clamp
    plant, model = _scalar()
    eso = dobsym.ESO(model, 0)
    sp = dobsym.design_space(model, r=0, Ts=0.02, gamma=0.2, observer=eso.bandwidth(10.0).L,
                             u_max=0.8, u_min=-0.8)
    scen = [{"x0": [0.2]}]  # the limit is active over 12 of the 50 periods, then not
    exact = dobsym.tuning_problem(sp, plant, scen, COST, t_final=1.0)
    smooth = dobsym.tuning_problem(sp, plant, scen, COST, t_final=1.0, smooth=1e-3)
    u_exact = exact.trajectory(sp.theta0, 0)["sample"][:, 1]
    u_smooth = smooth.trajectory(sp.theta0, 0)["sample"][:, 1]
    assert np.abs(u_exact).max() == pytest.approx(0.8)  # the limit is active
    assert np.abs(u_smooth - u_exact).max() < 1e-3
    _fd_check(dobsym.tuning_problem(sp, plant, scen, COST, t_final=1.0, smooth=0.05),
              _moved(sp))
    ctrl = sp.controller(sp.theta0)
    res = dobsym.simulate(plant, ctrl, t_final=1.0, x0=[0.2], integrator="rk", substeps=2,
                          gamma=0.1, R=1.0)
    assert np.allclose(res.u[:-1, 0], u_exact, atol=1e-12)


# --- tuning: better on held-out scenarios than the thesis' design and a grid search ---------


def _compare(case, sp, n_train, n_hold, t_final, max_iter):
    train, hold = draws(n_train, 1), draws(n_hold, 2)
    thesis = ms.controllers(case)["dobc_r2"]  # Sec. 3.5.3: Thm 3.3.1 + decoupled ESO
    kw = {"exogenous": ms.rail_slope_velocity, "bounds": {2: ms.GAP_BOUNDS}, "workers": 1}
    res = dobsym.tune(sp, case, train, COST, t_final=t_final, holdout=hold,
                      baselines={"thesis": thesis}, max_iter=max_iter, **kw)
    budget = res.evaluations + res.gradient_evaluations  # every evaluation of the batch
    grid = dobsym.tune(sp, case, train, COST, t_final=t_final, holdout=hold, solver="grid",
                       grid_points=budget, **kw)
    for r in (res, grid):  # certified by the ordinary path, and re-checked
        assert r.spectral_radius < 1.0
        assert r.controller.spectral_radius == r.spectral_radius
        assert r.spectral_radius <= r.radius_bound <= 0.9995 + 1e-9
        dobsym.controller(r.controller.K, r.controller.eso, r.controller.L, Ts=1e-3)
    print(f"\n{res.table()}\ngrid ({grid.evaluations} points): train {grid.train:.6g}, "
          f"held-out {grid.holdout:.6g}; {res.status}, {res.wall_time:.1f} s")
    assert res.train < res.baselines["start"]["train"]
    assert res.holdout < res.baselines["thesis"]["holdout"]
    assert res.holdout < grid.holdout
    return res, grid


def test_tuned_maglev_beats_thesis_and_grid_short(case, spaces):
    _compare(case, spaces["zoh"], 4, 8, 2.0, 15)


@pytest.mark.slow
def test_tuned_maglev_beats_thesis_and_grid_full(case, spaces):
    _compare(case, spaces["zoh"], 8, 32, 5.0, 30)


def test_result_reports_and_bad_inputs(case, spaces):
    sp = spaces["kalman"]
    with pytest.raises(dobsym.OptionError, match="solver"):
        dobsym.tune(sp, case, draws(1, 1), COST, t_final=0.1, solver="adam")
    with pytest.raises(dobsym.ModelError, match="scenarios"):
        dobsym.tune(sp, case, [], COST, t_final=0.1)
    with pytest.raises(dobsym.ModelError, match="scenarios\\[0\\]"):
        dobsym.tuning_problem(sp, case, [{"seed": 1}], COST, t_final=0.1)
    with pytest.raises(dobsym.ModelError, match="theta"):
        dobsym.tuning_problem(sp, case, draws(1, 1), COST, t_final=0.01).value([0.0])
    with pytest.raises(dobsym.ModelError, match="observer"):
        dobsym.design_space(case.model, r=2, Ts=1e-3, gamma=0.1, observer={"Q": 1})


def test_reproduce_tuning_writes_the_table(tmp_path, monkeypatch):
    from dobsym import cli
    from dobsym.examples import tuning_study

    assert cli.REPRODUCERS["tuning"] == "dobsym.examples.tuning_study:reproduce"
    monkeypatch.setattr(tuning_study, "REDUCED",
                        {"train": 1, "holdout": 2, "t_final": 0.5, "max_iter": 2})
    monkeypatch.setattr(tuning_study, "GLUCOSE_REDUCED", {"train": 1, "holdout": 1,
                                                          "max_iter": 1})
    text = tuning_study.reproduce(tmp_path)
    assert "held-out" in text and (tmp_path / "tuning.md").read_text().strip() == text
    assert "risk index" in text
    import json

    out = json.loads((tmp_path / "tuning.json").read_text())["maglev"]
    assert out["tuned"]["spectral_radius"] < 1 and out["grid"]["spectral_radius"] < 1
    assert out["grid"]["points"] == (out["tuned"]["evaluations"]
                                     + out["tuned"]["gradient_evaluations"])


# --- glucose: the risk index ------------------------------------------------------------------


def _meal_signal(gs, meals):
    """The meal appearance of ``meals`` as a function of t (one closure per draw)."""
    return lambda t: gs.meal_appearance(t, meals)


def _glucose_scenarios(n, seed):
    """The meals of Sec. 3.6 moved by up to 30 min and scaled by 0.7-1.3, CGM-like white noise
    of 5 mg/dl per 5-min sample (an assumption, not from the thesis)."""
    from dobsym.examples import glucose_study as gs

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        meals = [(t + rng.uniform(-30, 30), g * rng.uniform(0.7, 1.3))
                 for t, g in gs.GLUCOSE_MEALS]
        out.append({"noise": dobsym.noise.White(5.0, seed=100 * seed + i),
                    "exogenous": _meal_signal(gs, meals)})
    return out


@pytest.fixture(scope="module")
def glucose():
    from dobsym.examples import glucose_study as gs

    case = gs.glucose()
    lim = -np.asarray(case.u_op)  # u_I >= 0
    sp = dobsym.design_space(case.model, r=2, Ts=gs.GLUCOSE_TS, gamma=1e-4, R=1.0,
                             observer={"Q_w": [[1e-8]], "R_v": [[25.0]]}, u_min=lim)
    return case, sp, lim


def test_gradient_matches_finite_differences_glucose_risk(glucose):
    # the risk index with the penalty below 54 mg/dl, through an active u_I >= 0 limit
    case, sp, lim = glucose
    obj = dobsym.TuningObjective.risk(0, offset=100.0)
    pb = dobsym.tuning_problem(sp, case, _glucose_scenarios(2, 3), obj, t_final=480.0,
                               substeps=10)
    u = pb.trajectory(_moved(sp), 0)["sample"][:, 1]
    assert np.sum(u == lim[0]) >= 3  # the limit is active (on 4 of the 96 samples)
    _fd_check(pb, _moved(sp))


def _glucose_population(size):
    from dobsym.examples import tuning_study

    out = tuning_study.glucose_compare(size)
    print("\n" + tuning_study.glucose_markdown(out))
    best = out["tradeoff"][out["best_tradeoff"]]
    assert out["tuned"]["spectral_radius"] < 1
    assert out["tuned"]["holdout"] < best["holdout"]
    assert out["tuned"]["hypo_runs"][1] <= best["hypo_runs"][1]
    return out


def test_tuned_glucose_population_beats_the_tradeoff_search_short():
    # virtual patients (robustness study, issue 14) with AR(1) CGM noise, 24 h days
    _glucose_population({"train": 3, "holdout": 6, "max_iter": 10})


@pytest.mark.slow
def test_tuned_glucose_population_beats_the_tradeoff_search_full():
    _glucose_population({"train": 8, "holdout": 32, "max_iter": 20})


def test_tuned_glucose_lowers_the_risk_on_held_out_days(glucose):
    from dobsym.examples import glucose_study as gs

    case, sp, _ = glucose
    obj = dobsym.TuningObjective.risk(0, offset=100.0)
    res = dobsym.tune(sp, case, _glucose_scenarios(3, 1), obj, t_final=1440.0,
                      holdout=_glucose_scenarios(6, 2), substeps=10, max_iter=10, workers=1,
                      baselines={"thesis": gs.controllers(case)["dobc_r2"]},
                      bounds={3: gs.GLUCOSE_BOUNDS})
    print(f"\n{res.table()}\nruns with a reading < 54 mg/dl (train, held-out): "
          f"{res.diagnostics['hypo_runs']}")
    assert res.spectral_radius < 1
    assert res.holdout < res.baselines["start"]["holdout"]
    assert res.holdout < res.baselines["thesis"]["holdout"]


def test_grid_search_spends_its_budget_and_holds_the_start():
    plant, model = _scalar()
    sp = dobsym.design_space(model, r=0, Ts=0.02, gamma=0.5,
                             observer={"Q_w": [[50.0]], "R_v": [[1e-3]]})
    scen = [{"x0": [0.2], "noise": dobsym.noise.White(0.01, seed=1)}]
    pb = dobsym.tuning_problem(sp, plant, scen, COST, t_final=1.0)
    res = dobsym.tune(sp, plant, scen, COST, t_final=1.0, solver="grid", grid_points=7,
                      max_radius=None)
    vals = res.diagnostics["grid_values"]
    assert res.evaluations == vals.size == 7 and res.gradient_evaluations == 0
    assert vals[0] == pytest.approx(pb.value(sp.theta0), rel=1e-12)  # theta_0 comes first
    assert res.training_objective == pytest.approx(np.min(vals), rel=1e-12)
    assert res.holdout is None and res.holdout_runs is None
    assert res.train == pytest.approx(res.training_objective, rel=1e-9)  # campaign = loop
    assert "| tuned (grid) |" in res.table()
