"""Campaigns (issue 14 item 3): many closed loops on one compiled loop. Each campaign run is
checked against a separate ``simulate`` call with the same arguments (MAGLEV, thesis Sec. 3.5;
a DC motor that is not a thesis example), the thread and Dask engines against each other, a
diverging run, and the on-disk cache across an interruption."""

from __future__ import annotations

import sys
import threading

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym import DobsymError, campaign, simulate
from dobsym.examples import maglev
from dobsym.examples.maglev_study import controllers as maglev_controllers
from dobsym.examples.maglev_study import rail_sine_velocity
from dobsym.noise import White
from dobsym.observer import ESO

# a DC motor (position, speed, current), not a thesis example; the input gain ku and the
# speed damping b are parameters (nominal 2 and 10)
A = np.array([[0.0, 1.0, 0.0], [0.0, -10.0, 1.0], [0.0, -0.02, -2.0]])
BU = np.array([[0.0], [0.0], [2.0]])
BW = np.array([[0.0, 0.0], [-100.0, 0.0], [0.0, 2.0]])
CY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
CZ = np.array([[1.0, 0.0, 0.0]])
TS = 1e-3
MOTOR_KW = {"t_final": 0.2, "x0": [0.01, 0.0, 0.0], "integrator": "rk", "substeps": 4}


@pytest.fixture(scope="module")
def motor():
    x, u, d, p = ca.SX.sym("x", 3), ca.SX.sym("u", 1), ca.SX.sym("d", 2), ca.SX.sym("p", 2)
    Ap = ca.DM(A) + ca.vertcat(ca.SX(1, 3), ca.horzcat(0, 10.0 - p[1], 0), ca.SX(1, 3))
    rhs = ca.mtimes(Ap, x) + ca.vertcat(0, 0, p[0] * u) + ca.mtimes(ca.DM(BW), d)
    plant = dobsym.NonlinearPlant(ca.Function("dc_motor", [x, u, d, p], [rhs]),
                                  params={"ku": 2.0, "b": 10.0})
    model = dobsym.DisturbedModel(A, BU, BW, CY, CZ)
    design = dobsym.dobc(model, gamma=1.0, r=0)
    eso = ESO(model, 0)
    L = eso.place([-40.0, -45.0, -50.0, -55.0, -60.0]).L
    return plant, dobsym.controller(design, eso, L, Ts=TS, certify=False)


@pytest.fixture(scope="module")
def mag():
    case = maglev()
    return case, maglev_controllers(case)["dobc_r2"]


def _same_as_simulate(res, i, sim):
    for name, value in sim.metrics.items():
        np.testing.assert_allclose(res.metrics[name][i], value, rtol=1e-12, atol=1e-15)
    for k in ("x", "u", "y", "z"):
        np.testing.assert_allclose(res.traces[i][k], getattr(sim, k), rtol=1e-12, atol=1e-15)


def test_maglev_campaign_is_separate_simulate_calls(mag):
    case, ctl = mag
    m0 = case.params["m_c"]
    P = [{"m_c": m0 * f} for f in (0.9, 1.0, 1.1)]
    res = campaign(case, ctl, t_final=0.2, exogenous=0.05, params=P, keep_traces=range(3),
                   chunk=2, workers=2)
    assert list(res.status) == ["ok"] * 3
    np.testing.assert_array_equal(res.params["m_c"], [p["m_c"] for p in P])
    for i, p in enumerate(P):
        _same_as_simulate(res, i, simulate(case, ctl, t_final=0.2, exogenous=0.05, params=p))
    assert len(set(res.metrics["cost"])) == 3  # the parameter did reach the plant


def test_maglev_metrics_without_traces_are_simulate_s_bit_for_bit(mag):
    # no trace kept: the metrics come from the loop's output without a result object, the
    # callable rail velocity (Fig. 3.2) is traced once for the scenario, not once per run
    case, ctl = mag
    m0 = case.params["m_c"]
    P = [{"m_c": m0 * f, "R_c": 10.0 * g} for f, g in ((0.95, 1.1), (1.0, 1.0), (1.05, 0.9))]
    V = [White(1e-5, seed=s) for s in (7, 8, 9)]
    kw = dict(t_final=0.3, exogenous=rail_sine_velocity)
    res = campaign(case, ctl, params=P, noise=V, fan="z", workers=2, chunk=2, **kw)
    assert res.ok.all()
    for i in range(3):
        sim = simulate(case, ctl, params=P[i], noise=V[i], **kw)
        assert {k: res.metrics[k][i] for k in sim.metrics} == dict(sim.metrics)
        np.testing.assert_array_equal(res.fan["values"][i], sim.z[:, 0])


def test_dc_motor_grid_of_params_and_seeds_is_separate_simulate_calls(motor):
    plant, ctl = motor
    P = [{"b": 8.0}, {"b": 12.0, "ku": 2.5}]
    V = [White(1e-3, seed=s) for s in (1, 2, 3)]
    res = campaign(plant, ctl, params=P, noise=V, grid=True, keep_traces=range(6), chunk=4,
                   **MOTOR_KW)
    assert len(res) == 6 and res.ok.all()
    np.testing.assert_array_equal(res.index["params"], [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(res.index["noise"], [0, 1, 2, 0, 1, 2])
    for i in range(6):
        sim = simulate(plant, ctl, params=P[i // 3], noise=V[i % 3], **MOTOR_KW)
        _same_as_simulate(res, i, sim)
    # paired (not grid): one entry each per run
    paired = campaign(plant, ctl, params=[P[0], P[1]], noise=[V[0], V[2]], **MOTOR_KW)
    np.testing.assert_array_equal(paired.metrics["cost"], res.metrics["cost"][[0, 5]])


def _grid64():
    P = [{"b": b} for b in np.linspace(8.0, 12.0, 8)]
    V = [White(1e-3, seed=s) for s in range(8)]  # 8 x 8 = 64 runs
    return dict(params=P, noise=V, grid=True, chunk=8, **MOTOR_KW)


def _same_metrics(a, b):
    assert len(a) == len(b) and a.ok.all() and b.ok.all()
    assert set(a.metrics) == set(b.metrics)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name])


def test_threads_processes_and_dask_process_workers_give_identical_metrics(motor):
    distributed = pytest.importorskip("distributed")
    plant, ctl = motor
    kw = _grid64()
    threads = campaign(plant, ctl, engine="threads", workers=2, **kw)
    assert len(threads) == 64 and threads.diagnostics["engine"] == "threads"
    _same_metrics(threads, campaign(plant, ctl, engine="processes", workers=2, **kw))
    # process workers: the plant, controller and noise models travel pickled
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        dask = campaign(plant, ctl, engine="dask", client=client, **kw)
        assert dask.diagnostics["engine"] == "dask"
        _same_metrics(threads, dask)
        lock = threading.Lock()  # does not pickle: the job cannot reach other processes
        with pytest.raises(dobsym.ArgumentTypeError, match="picklable"):
            campaign(plant, ctl, engine="dask", client=client,
                     metrics=lambda r, lock=lock: {"final_x0": r.x[-1, 0]}, **MOTOR_KW)


def test_in_process_dask_workers_take_a_job_that_does_not_pickle(motor):
    distributed = pytest.importorskip("distributed")
    plant, ctl = motor
    lock = threading.Lock()
    kw = dict(params=[{"b": 9.0}, {"b": 11.0}], chunk=1,
              metrics=lambda r, lock=lock: {"final_x0": r.x[-1, 0]}, **MOTOR_KW)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        dask = campaign(plant, ctl, engine="dask", client=client, **kw)
    np.testing.assert_array_equal(dask.metrics["final_x0"],
                                  campaign(plant, ctl, **kw).metrics["final_x0"])


def test_a_diverging_run_is_reported_and_the_others_complete(motor):
    plant, ctl = motor
    # ku = -2 reverses the input: positive feedback; |x[0]| reaches 0.0165 by 0.2 s (0.01 at
    # the nominal ku), so it leaves the bound 0.015
    P = [{"ku": 2.0}, {"ku": -2.0}, {"ku": 2.2}]
    res = campaign(plant, ctl, params=P, bounds={0: (-0.015, 0.015)}, chunk=1, **MOTOR_KW)
    assert list(res.status) == ["ok", "diverged", "ok"]
    assert "diverged" in res.reasons[1] and "x[0]" in res.reasons[1]
    assert res.reasons[0] == res.reasons[2] == ""
    assert np.isnan(res.metrics["cost"][1]) and np.isfinite(res.metrics["cost"][[0, 2]]).all()
    with pytest.raises(dobsym.SimulationDiverged):
        simulate(plant, ctl, params=P[1], bounds={0: (-0.015, 0.015)}, **MOTOR_KW)
    # a run whose own arguments are bad fails alone, with its reason
    bad = campaign(plant, ctl, params=P[:2] + [{"nope": 1.0}], **MOTOR_KW)
    assert bad.status[2] == "failed" and "nope" in bad.reasons[2]


def test_an_interrupted_campaign_resumes_without_recomputing(motor, tmp_path, monkeypatch):
    plant, ctl = motor
    import dobsym.campaigns._campaign as camp

    calls: list[list[int]] = []
    real = camp._run_chunk

    def counting(job, runs, path):
        calls.append(list(runs))
        return real(job, runs, path)

    monkeypatch.setattr(camp, "_run_chunk", counting)
    P = [{"b": b} for b in np.linspace(8.0, 12.0, 8)]
    kw = dict(params=P, noise=[White(1e-3, seed=s) for s in range(8)], chunk=2, workers=1,
              keep_traces=[1, 6], cache_dir=tmp_path, **MOTOR_KW)

    class Stop(Exception):
        pass

    def stop_after_two(done, total):
        if done == 2:
            raise Stop

    with pytest.raises(Stop):
        campaign(plant, ctl, progress=stop_after_two, **kw)
    (folder,) = list(tmp_path.iterdir())  # one folder, created by dobsym
    finished = sorted(folder.glob("*.json"))
    assert len(finished) >= 2
    stamps = {f: f.stat().st_mtime_ns for f in finished}
    calls.clear()
    seen = []
    res = campaign(plant, ctl, progress=lambda d, t: seen.append((d, t)), **kw)
    assert len(calls) == 4 - len(finished)  # only the chunks not on disk
    assert res.diagnostics["chunks_cached"] == len(finished)
    assert {f: f.stat().st_mtime_ns for f in finished} == stamps
    assert seen[-1] == (4, 4)
    assert all(f.suffix in (".json", ".npz") for f in folder.iterdir())
    fresh = campaign(plant, ctl, **{**kw, "cache_dir": None})
    for name in fresh.metrics:
        np.testing.assert_array_equal(res.metrics[name], fresh.metrics[name])
    for i in (1, 6):
        np.testing.assert_array_equal(res.traces[i]["x"], fresh.traces[i]["x"])
    calls.clear()
    campaign(plant, ctl, **kw)  # all cached
    assert calls == []
    # other arguments, other key: nothing reused
    other = campaign(plant, ctl, **{**kw, "params": P[::-1]})
    assert other.diagnostics["chunks_cached"] == 0


def test_quantiles_pandas_and_plot(motor, monkeypatch):
    plant, ctl = motor
    P = [{"b": b} for b in np.linspace(8.0, 12.0, 5)]
    res = campaign(plant, ctl, params=P, **MOTOR_KW)
    qs = res.quantiles((0.1, 0.5), metrics=["cost"])
    np.testing.assert_array_equal(qs["cost"], np.quantile(res.metrics["cost"], [0.1, 0.5]))
    with pytest.raises(dobsym.ModelError, match="q must"):
        res.quantiles((1.5,))
    pd = pytest.importorskip("pandas")
    df = res.to_pandas()
    assert isinstance(df, pd.DataFrame) and len(df) == 5
    np.testing.assert_array_equal(df["param:b"], res.params["b"])
    np.testing.assert_array_equal(df["cost"], res.metrics["cost"])
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(DobsymError, match="pandas"):
        res.to_pandas()
    import matplotlib

    matplotlib.use("Agg")
    fig = res.plot(["cost", "peak_u[0]"])
    assert len([ax for ax in fig.axes if ax.get_visible()]) == 2
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_user_metrics_and_missing_dask(motor, monkeypatch):
    plant, ctl = motor
    res = campaign(plant, ctl, params=[{"b": 9.0}, {"b": 11.0}],
                   metrics=lambda r: {"final_x0": r.x[-1, 0]}, **MOTOR_KW)
    sim = simulate(plant, ctl, params={"b": 11.0}, **MOTOR_KW)
    assert list(res.metrics) == ["final_x0"]
    assert res.metrics["final_x0"][1] == sim.x[-1, 0]
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(DobsymError, match="dask"):
        campaign(plant, ctl, engine="dask", client=object(), **MOTOR_KW)


def test_the_loop_is_built_once_per_scenario(motor, monkeypatch):
    plant, ctl = motor
    import dobsym.campaigns._campaign as camp

    built = []
    real = camp.build_loop

    def counting(spec, compiler):
        built.append(spec)
        return real(spec, compiler)

    monkeypatch.setattr(camp, "build_loop", counting)
    P = [{"b": b} for b in (8.0, 10.0, 12.0)]
    V = [White(1e-3, seed=s) for s in (1, 2)]
    res = campaign(plant, ctl, params=P, noise=V, grid=True, chunk=2, workers=2, **MOTOR_KW)
    assert res.ok.all() and len(res) == 6 and len(built) == 1
    built.clear()
    S = [{"exogenous": [0.0, 0.0]}, {"exogenous": [1e-3, 0.0]}]  # d is part of the step
    res = campaign(plant, ctl, params=P, scenarios=S, grid=True, **MOTOR_KW)
    assert res.ok.all() and len(res) == 6 and len(built) == 2


def test_the_cache_key_sees_the_metrics_and_the_weights(motor, tmp_path):
    plant, ctl = motor
    kw = dict(params=[{"b": 9.0}, {"b": 11.0}], cache_dir=tmp_path, **MOTOR_KW)
    a = campaign(plant, ctl, metrics=lambda r: {"m": r.x[-1, 0]}, **kw)
    b = campaign(plant, ctl, metrics=lambda r: {"m": r.u[-1, 0]}, **kw)
    assert b.diagnostics["chunks_cached"] == 0 and a.metrics["m"][0] != b.metrics["m"][0]
    c = campaign(plant, ctl, gamma=2.0, **kw)
    d = campaign(plant, ctl, gamma=3.0, **kw)
    assert d.diagnostics["chunks_cached"] == 0 and c.metrics["cost"][0] != d.metrics["cost"][0]
    assert campaign(plant, ctl, gamma=3.0, **kw).diagnostics["chunks_cached"] == 1


def test_the_fan_keeps_every_run_on_a_common_grid(motor):
    plant, ctl = motor
    P = [{"b": b} for b in (8.0, 10.0, 12.0)]
    res = campaign(plant, ctl, params=P, fan=("x", 1), fan_points=50, keep_traces=[0],
                   **MOTOR_KW)
    t, vals = res.fan["t"], res.fan["values"]
    assert res.fan["signal"] == "x[1]" and vals.shape == (3, 50) and t.size == 50
    np.testing.assert_allclose(t, np.linspace(0.0, 0.2, 50))
    for i, p in enumerate(P):
        sim = simulate(plant, ctl, params=p, **MOTOR_KW)
        np.testing.assert_array_equal(vals[i], np.interp(t, sim.t, sim.x[:, 1]))
    # grid no finer than the run's (0.2 s at 1 kHz: 201 instants), a diverged run is NaN
    res = campaign(plant, ctl, params=[{"ku": 2.0}, {"ku": -2.0}], fan="z",
                   bounds={0: (-0.015, 0.015)}, **MOTOR_KW)
    assert res.fan["values"].shape == (2, 201)
    assert np.isfinite(res.fan["values"][0]).all() and np.isnan(res.fan["values"][1]).all()
    np.testing.assert_array_equal(
        res.fan["values"][0], simulate(plant, ctl, params={"ku": 2.0}, **MOTOR_KW).z[:, 0])


def test_fan_chart_and_metric_plot(motor):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plant, ctl = motor
    P = [{"b": b} for b in np.linspace(8.0, 12.0, 6)]
    res = campaign(plant, ctl, params=P, fan="z", keep_traces=[0, 5], **MOTOR_KW)
    fig = res.fan_chart()
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["5-95 % of runs", "25-75 % of runs", "median", "run 0", "run 5"]
    assert ax.get_xlabel() == "time (s)" and ax.get_ylabel() == "z[0]"
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), np.median(res.fan["values"], 0))
    plt.close(fig)
    with pytest.raises(dobsym.ModelError, match="fan_chart needs"):
        campaign(plant, ctl, params=P[:1], **MOTOR_KW).fan_chart()
    with pytest.raises(dobsym.ModelError, match="bands"):
        res.fan_chart(bands=[(0.9, 0.1)])


def test_progress_bar_on_stderr(motor, capsys):
    plant, ctl = motor
    P = [{"b": b} for b in np.linspace(8.0, 12.0, 5)]
    campaign(plant, ctl, params=P, chunk=2, workers=1, progress=True, **MOTOR_KW)
    err = capsys.readouterr().err
    lines = err.split("\r")[1:]
    assert lines[0].startswith("campaign [....") and "0/5 runs" in lines[0]
    done = [int(ln.split("] ")[1].split("/")[0]) for ln in lines]
    assert len(done) == 4 and done[0] == 0 and done[-1] == 5 and done == sorted(done)
    assert "elapsed" in lines[-1] and "ETA" in lines[-1] and err.endswith("\n")
    campaign(plant, ctl, params=P, **MOTOR_KW)  # silent by default
    assert capsys.readouterr().err == ""


def test_finished_runs_skip_run_loop_and_a_diverging_one_falls_back_to_it(motor, monkeypatch):
    plant, ctl = motor
    import dobsym.campaigns._campaign as camp

    calls = []
    real = camp.run_loop

    def counting(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(camp, "run_loop", counting)
    P = [{"ku": 2.0}, {"ku": -2.0}, {"ku": 2.2}]
    res = campaign(plant, ctl, params=P, bounds={0: (-0.015, 0.015)}, workers=1, **MOTOR_KW)
    assert list(res.status) == ["ok", "diverged", "ok"] and len(calls) == 1
    for i in (0, 2):  # the metrics of the direct path are simulate's
        sim = simulate(plant, ctl, params=P[i], bounds={0: (-0.015, 0.015)}, **MOTOR_KW)
        assert {k: res.metrics[k][i] for k in sim.metrics} == dict(sim.metrics)
    calls.clear()
    campaign(plant, ctl, params=P[:1], keep_traces=[0], **MOTOR_KW)  # a kept trace: run_loop
    assert len(calls) == 1


def test_runs_that_fail_the_default_s_check_are_run_again_as_simulate_runs_them():
    # simulate's default (integrator="auto") checks an RK4 run by step doubling and runs it
    # again when the estimate exceeds rtol: the unstable oscillator (5.18) at 10 Hz (more
    # substeps) and a step inside a period (CVODES); a campaign run ends the same way
    A = np.array([[0.0, 1.0], [-9.0, 3.0]])
    x, u, d = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("d")
    plant = ca.Function("osc", [x, u, d], [ca.mtimes(ca.DM(A), x) + ca.vertcat(0, u + d)])
    model = dobsym.DisturbedModel(A, [[0.0], [1.0]], [[0.0], [1.0]])
    eso = ESO(model, 1)
    ctl = dobsym.controller(dobsym.dobc(model, gamma=1.0, r=1), eso,
                            eso.place([-6, -7, -8, -9]).L, Ts=0.1, certify=False)
    S = [{"exogenous": [0.7]}, {"exogenous": lambda t: ca.if_else(t > 1.05, 0.7, 0.0)}]
    kw = {"t_final": 3.0, "x0": [0.3, -0.1]}
    res = campaign(plant, ctl, scenarios=S, fan=("x", 0), **kw)
    for i, sc in enumerate(S):
        sim = simulate(plant, ctl, **kw, **sc)
        assert "gave an error estimate" in sim.diagnostics["integrator"]
        assert {k: res.metrics[k][i] for k in sim.metrics} == dict(sim.metrics)
        np.testing.assert_array_equal(res.fan["values"][i], sim.x[:, 0])


def test_a_tracking_controller_s_reference_reaches_every_run():
    # the DC motor's design model as the plant, a tracking DOBC (issue 15) on the angle:
    # simulate(reference=...) per scenario, the same runs in a campaign
    model = dobsym.DisturbedModel(A, BU, BW, CY, CZ)
    x, u, d = ca.SX.sym("x", 3), ca.SX.sym("u", 1), ca.SX.sym("d", 2)
    rhs = ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(BU), u) + ca.mtimes(ca.DM(BW), d)
    plant = dobsym.NonlinearPlant(ca.Function("motor", [x, u, d], [rhs]))
    eso = ESO(model, 0)
    ctl = dobsym.controller(dobsym.dobc(model, gamma=1.0, r=0, Ts=TS, reference=True), eso,
                            eso.place([-40.0, -45.0, -50.0, -55.0, -60.0]).L, Ts=TS,
                            certify=False, reference="derivatives")
    S = [{"reference": 0.5}, {"reference": lambda t: 0.2 * t}]
    res = campaign(plant, ctl, t_final=0.2, scenarios=S, fan="z")
    for i, sc in enumerate(S):
        sim = simulate(plant, ctl, t_final=0.2, **sc)
        assert {k: res.metrics[k][i] for k in sim.metrics} == dict(sim.metrics)
        np.testing.assert_array_equal(res.fan["values"][i], sim.z[:, 0])
    # the reference did reach the loop: the angle moves towards it (no reference: at rest)
    rest = simulate(plant, ctl, t_final=0.2).z[:, 0]
    assert np.all(rest == 0.0) and res.fan["values"][0, -1] > 5e-4
