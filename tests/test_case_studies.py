"""The thesis' closed-loop findings on the nonlinear MAGLEV (Sec. 3.5.3) and glucose (Sec. 3.6)
case studies, asserted on the metrics of dobsym.examples.{maglev,glucose}.run_study."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from dobsym.examples.glucose_study import run_study as glucose_study
from dobsym.examples.maglev_study import MAGLEV_SCENARIOS, rail_sine_velocity, rail_slope_velocity
from dobsym.examples.maglev_study import run_study as maglev_study

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics

# --------------------------------------------------------------------------------------------
# MAGLEV, Sec. 3.5
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=["slope", "sine"])
def maglev_run(request, maglev_case):
    return maglev_study(request.param, case=maglev_case)


def test_rail_scenarios():
    # Fig. 3.1 as specified in issue 5: 0.75 m/s reached with |a| <= 0.5 m/s^2, |j| <= 1 m/s^3
    t = np.linspace(0, 5, 5001)
    v = np.array(rail_slope_velocity(ca.DM(t))).reshape(-1)
    a = np.gradient(v, t)
    assert v[0] == 0 and v[-1] == pytest.approx(0.75)
    assert np.max(np.abs(a)) <= 0.5 + 1e-3
    assert np.max(np.abs(np.diff(a) / np.diff(t))) <= 1.0 + 1e-2
    # Fig. 3.2: 0.2 Hz, amplitude 0.5, 3rd-order 1 Hz low-pass: the velocity starts at rest and
    # settles to 0.5 * 2 pi 0.2 |H(j 0.4 pi)| (|H| of the Butterworth at 0.2 Hz: 1 - 3e-5)
    vs = np.array(rail_sine_velocity(ca.DM(t))).reshape(-1)
    assert vs[0] == pytest.approx(0.0, abs=1e-12)
    late = np.array(rail_sine_velocity(ca.DM(np.linspace(10, 15, 2001)))).reshape(-1)
    assert np.max(np.abs(late)) == pytest.approx(0.5 * 2 * np.pi * 0.2, rel=1e-3)


def test_maglev_r2_beats_r0_and_rejection(maglev_run):
    # thesis Sec. 3.5.3: "a significant jump in the controller performance from r = 0 to r = 2"
    mt = maglev_run.metrics
    assert not maglev_run.diverged
    for other in ("dobc_r0", "rejection"):
        assert mt["dobc_r2"]["cost"] < 0.5 * mt[other]["cost"]
        assert mt["dobc_r2"]["rms_gap_mm"] < mt[other]["rms_gap_mm"]
        assert mt["dobc_r2"]["rms_voltage_V"] < mt[other]["rms_voltage_V"]
    assert mt["dobc_r2"]["peak_gap_mm"] < mt["dobc_r0"]["peak_gap_mm"]


def test_maglev_r0_and_rejection_alike(maglev_run):
    # thesis Sec. 3.5.3: "The performance between (3.24) and (3.25), with r = 0, is almost the
    # same". Measured (decoupled L): cost 30.8 vs 32.7 (slope), 719 vs 658 (sine).
    mt = maglev_run.metrics
    for key in ("cost", "rms_gap_mm", "peak_gap_mm", "rms_voltage_V"):
        ratio = mt["dobc_r0"][key] / mt["rejection"][key]
        assert 0.8 < ratio < 1.25, (key, ratio)


def test_maglev_metrics_complete(maglev_run):
    for name in ("rejection", "dobc_r0", "dobc_r2"):
        mt = maglev_run.metrics[name]
        assert set(mt) == {"peak_gap_mm", "rms_gap_mm", "peak_voltage_V", "rms_voltage_V",
                           "cost"}
        assert all(np.isfinite(v) and v > 0 for v in mt.values())
        res = maglev_run.results[name]
        assert res.t[-1] == pytest.approx(MAGLEV_SCENARIOS[maglev_run.scenario])
        np.testing.assert_allclose(res.x[0], [10.0, 0.0, 0.015])  # from the operating point


def test_maglev_thesis_printed_gain_same_findings(maglev_case):
    # The L printed in Sec. 3.5.3 (its first two rows run together in the text).
    st = maglev_study("slope", observer="thesis", case=maglev_case)
    mt = st.metrics
    assert mt["dobc_r2"]["cost"] < 0.5 * min(mt["dobc_r0"]["cost"], mt["rejection"]["cost"])
    assert mt["dobc_r2"]["peak_gap_mm"] < mt["dobc_r0"]["peak_gap_mm"]


def test_maglev_full_placement_loses_levitation(maglev_case):
    # The generic MIMO placement (ESO.place(..., structure="full")) at the same 12 poles gives a
    # cross-coupled L; on the sine scenario the r = 2 run loses levitation (measured: the gap
    # leaves [1, 50] mm at t = 0.633 s). The study reports it instead of crashing.
    st = maglev_study("sine", observer="full", case=maglev_case, names=("dobc_r2",))
    assert "dobc_r2" in st.diverged
    assert "air gap" in st.diverged["dobc_r2"] and "left its bound" in st.diverged["dobc_r2"]
    part = st.results["dobc_r2"]
    assert part.t[-1] < 20.0 and np.all(np.isfinite(part.x))
    assert np.isnan(st.metrics["dobc_r2"]["cost"])


def _rel_change(a: dict, b: dict) -> dict:
    return {k: abs(a[k] - b[k]) / max(abs(a[k]), 1e-12) if a[k] or b[k] else 0.0 for k in a}


def test_maglev_accuracy_halving_tolerance_and_step(maglev_case):
    # issue 5: halving the integrator tolerance / step changes no metric by more than 0.1 %
    base = maglev_study("slope", case=maglev_case, names=("dobc_r2", "rejection"))
    tight = maglev_study("slope", case=maglev_case, names=("dobc_r2", "rejection"), rtol=5e-9,
                         atol=5e-11)
    rk = maglev_study("slope", case=maglev_case, names=("dobc_r2",), integrator="rk",
                      substeps=4)
    rk2 = maglev_study("slope", case=maglev_case, names=("dobc_r2",), integrator="rk",
                       substeps=8)
    for name in ("dobc_r2", "rejection"):
        ch = _rel_change(dict(base.metrics[name]), dict(tight.metrics[name]))
        assert max(ch.values()) < 1e-3, ch
    ch = _rel_change(dict(rk.metrics["dobc_r2"]), dict(rk2.metrics["dobc_r2"]))
    assert max(ch.values()) < 1e-3, ch
    ch = _rel_change(dict(base.metrics["dobc_r2"]), dict(rk2.metrics["dobc_r2"]))
    assert max(ch.values()) < 1e-3, ch


# --------------------------------------------------------------------------------------------
# Glucose, Sec. 3.6
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=["lmi", "thesis"])
def glucose_run(request, glucose_case):
    # the ESO of Sec. 3.6.1 designed by the LMI (disk of radius 0.5), and the printed L
    return glucose_study(case=glucose_case, observer=request.param)


def test_glucose_r2_keeps_glucose_safe_with_lower_peak(glucose_run):
    # thesis Sec. 3.6: never above 250 or below 54 mg/dl; r = 2 "able to give better behavior"
    mt = glucose_run.metrics
    r2 = mt["dobc_r2"]
    assert r2["min_glucose"] > 54 and r2["peak_glucose"] < 250
    assert r2["time_above_250_min"] == 0 and r2["time_below_54_min"] == 0
    assert r2["peak_glucose"] < mt["dobc_r0"]["peak_glucose"]
    assert r2["peak_glucose"] < mt["rejection"]["peak_glucose"]


def test_glucose_r2_bolus_after_each_meal(glucose_run, glucose_case):
    # thesis Sec. 3.6: "With r = 2, the controller accurately generates a peak of insulin -i.e.
    # an insulin bolus- at the same instant when a meal is detected"
    from dobsym.examples.glucose_study import GLUCOSE_MEALS

    res = glucose_run.results["dobc_r2"]
    basal = float(glucose_case.u_op[0])
    uI = res.u_abs[:, 0]
    for t_meal, _ in GLUCOSE_MEALS:
        k = int(round(t_meal / 5.0))
        before = np.max(uI[k - 12:k + 1])  # the hour before the meal (up to its sample)
        if t_meal == GLUCOSE_MEALS[0][0]:
            assert before == pytest.approx(basal, rel=1e-6)  # basal until the first meal
        assert before < 2 * basal
        assert np.max(uI[k + 1:k + 4]) > 10 * basal  # bolus within the first 3 samples (15 min)


def test_glucose_r0_stays_close_to_basal(glucose_run, glucose_case):
    # thesis Sec. 3.6: "with r = 0, the controller does almost nothing -note that the control
    # action is almost null if compared with the others". Measured: r0 deviates at most
    # 1.1e4 uU/min from basal (2.76e4), the r = 2 bolus 1.26e6.
    basal = float(glucose_case.u_op[0])
    dev = {n: np.max(np.abs(glucose_run.results[n].u_abs[:, 0] - basal))
           for n in ("dobc_r0", "dobc_r2", "rejection")}
    assert dev["dobc_r0"] < 0.05 * dev["dobc_r2"]
    assert dev["dobc_r0"] < 0.2 * dev["rejection"]


def test_glucose_r2_without_limit_shows_negative_lobe(glucose_run, glucose_case):
    # The r = 2 law commands a negative lobe after each bolus; u_I >= 0 clips it. Without the
    # limit the delivery goes negative (non-physical) and the lobe undoes the bolus (measured:
    # peak 329 mg/dl instead of 236).
    basal = float(glucose_case.u_op[0])
    con = glucose_run.results["dobc_r2"]
    unc = glucose_run.results["dobc_r2_unconstrained"]
    assert np.min(unc.u_abs[:, 0]) < -basal
    assert np.min(con.u_abs[:, 0]) == pytest.approx(0.0, abs=1e-6)
    clipped = np.sum(con.u_abs[:, 0] < 1e-6)
    assert clipped >= 3  # the limit is active after each of the 3 meals
    assert (glucose_run.metrics["dobc_r2_unconstrained"]["peak_glucose"]
            > glucose_run.metrics["dobc_r2"]["peak_glucose"])


def test_glucose_accuracy_halving_tolerance_and_step(glucose_case, glucose_run):
    names = ("dobc_r2", "rejection")
    obs = glucose_run.observer
    tight = glucose_study(case=glucose_case, names=names, rtol=5e-9, atol=5e-11, observer=obs)
    for n in names:
        ch = _rel_change(dict(glucose_run.metrics[n]), dict(tight.metrics[n]))
        assert max(ch.values()) < 1e-3, ch
    rk = glucose_study(case=glucose_case, names=names, integrator="rk", substeps=10,
                       observer=obs)
    rk2 = glucose_study(case=glucose_case, names=names, integrator="rk", substeps=20,
                        observer=obs)
    for n in names:
        ch = _rel_change(dict(rk.metrics[n]), dict(rk2.metrics[n]))
        assert max(ch.values()) < 1e-3, ch


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def _cli() -> list[str]:
    exe = shutil.which("dobsym", path=os.path.dirname(sys.executable))
    return [exe] if exe else [sys.executable, "-m", "dobsym.cli"]


@pytest.mark.parametrize("study,figures", [
    ("maglev", ("fig_3_3_maglev_slope.png", "fig_3_4_maglev_sine.png")),
    ("glucose", ("fig_3_6_glucose.png", "fig_3_6_r2_without_limit.png")),
])
def test_cli_reproduce_writes_figures_and_table(tmp_path, study, figures):
    out = tmp_path / "results"
    proc = subprocess.run([*_cli(), "reproduce", study, "--out", str(out)], capture_output=True,
                          text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    sub = out / study
    for f in figures:
        assert (sub / f).stat().st_size > 10_000
    md = (sub / f"{study}_metrics.md").read_text()
    data = json.loads((sub / f"{study}_metrics.json").read_text())
    assert "|---" in md and len(data) >= 3
    assert md.splitlines()[2] in proc.stdout  # the table is printed
    if study == "maglev":
        assert "lost levitation" in md  # the full placement's finding is in the table
