"""The sampled-data studies of issue 13 (dobsym.examples.sampled_studies): the MAGLEV
sample-rate sweep, the sampled DOBP of Sec. 5.4 at Ts = 0.05 s and the discrete-time ESOs of
the glucose day at 5 min. ``pytest -s`` prints the tables."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym.examples import maglev_study, sampled_studies
from dobsym.examples.delayed_oscillator_study import THESIS_TABLE_5_2

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics


@pytest.fixture(scope="module")
def sweep():
    table = sampled_studies.sample_rate_sweep(
        designs=("continuous", "sampled", "sampled_placed"))
    print("\n" + table.markdown)
    return table


def _rows(table, **match):
    return [r for r in table.rows if all(r[k] == v for k, v in match.items())]


def test_sweep_covers_every_scenario_rate_and_design(sweep):
    assert len(sweep.rows) == 2 * 5 * 3
    assert "| slope | 40 | sampled |" in sweep.markdown


def test_sampled_data_design_is_certified_and_levitates_at_every_rate(sweep):
    # dobc(..., Ts=) + the discrete Kalman ESO: a stable sampled loop at 1 ... 40 ms, and the
    # nonlinear MAGLEV keeps levitating in both rail scenarios
    rows = _rows(sweep, design="sampled")
    assert len(rows) == 10
    for r in rows:
        assert r["radius"] < 1, r
        assert r["levitation"], r
    # measured: the design made for the rate barely degrades with it (peak gap within 10 %
    # from 1 ms to 40 ms in each scenario)
    for scen in ("slope", "sine"):
        peaks = [r["peak_gap_mm"] for r in _rows(sweep, design="sampled", scenario=scen)]
        assert max(peaks) < 1.1 * min(peaks), peaks


def test_continuous_design_certificate_agrees_with_the_nonlinear_outcome(sweep):
    # continuous DOBC + decoupled ESO gain discretized with ZOH: stable up to 10 ms, unstable
    # at 20 ms (radius 1.0028) and 40 ms (1.19)
    rows = _rows(sweep, design="continuous")
    radius = {r["Ts_ms"]: r["radius"] for r in rows}
    assert all(radius[t] < 1 for t in (1, 5, 10)) and all(radius[t] > 1 for t in (20, 40))
    for r in rows:
        if r["radius"] < 1:
            assert r["levitation"], r  # stable certificate -> levitation kept
        elif r["Ts_ms"] == 40:
            assert not r["levitation"], r  # unstable certificate -> lost
        else:
            # The exception, 20 ms: radius 1.0028, so the unstable mode grows only by
            # radius^N = 2.0 over the 250 samples of the 5 s slope and by 16 over the 1000 of
            # the 20 s sine: too little within the horizon to drop the magnet; the sine run
            # already shows it (cost 331 against ~28 at 1-10 ms); on a longer run it settles
            # into a bounded limit cycle instead of a fall
            # (test_continuous_design_at_20_ms_grows_into_a_sustained_oscillation).
            assert r["Ts_ms"] == 20 and r["levitation"] and r["growth"] < 20, r
    sine = {r["Ts_ms"]: r["cost"] for r in _rows(sweep, design="continuous", scenario="sine")}
    assert sine[20] > 5 * sine[10]


def test_continuous_design_at_20_ms_grows_into_a_sustained_oscillation():
    # The exception above, measured on a 60 s sine run: the unstable mode (the slowest sampled
    # eigenvalue 0.877 + 0.485j, |.| = 1.0028, 4.0 Hz) grows until the nonlinearity of (3.22)
    # bounds it: a limit cycle of ~115 V and ~7.8 mm in the last 10 s, the magnet still
    # levitating; the stable 10 ms loop settles to ~1 V and ~0.5 mm there.
    case = maglev_study.maglev()
    last = {}
    for Ts in (10e-3, 20e-3):
        ctrl = sampled_studies.maglev_sweep_controller("continuous", Ts, case)
        res = dobsym.simulate(case, ctrl, t_final=60.0,
                              exogenous=maglev_study.rail_sine_velocity,
                              bounds={2: maglev_study.GAP_BOUNDS})
        tail = res.t >= 50.0
        last[Ts] = (np.abs(res.u[tail, 0]).max(), 1e3 * np.abs(res.z[tail, 2]).max())
    slowest = sampled_studies.maglev_sweep_controller("continuous", 20e-3,
                                                      case).sampled_loop().slowest
    assert abs(slowest) > 1
    assert np.angle(slowest) / (2 * np.pi * 20e-3) == pytest.approx(4.0, abs=0.1)  # Hz
    assert last[20e-3][0] > 50 * last[10e-3][0]  # voltage: 115 V against 1.1 V
    assert last[20e-3][1] > 10 * last[10e-3][1]  # gap: 7.8 mm against 0.5 mm


def test_generic_z_placement_is_certified_but_loses_levitation_on_the_sine(sweep):
    # A documented exception: the MIMO z-plane placement of the same 12 poles (mapped by
    # exp(lambda Ts)) certifies a stable sampled loop at every rate, yet its cross-coupled
    # gain drops the magnet on the sine rail (as the continuous structure="full" placement
    # of Sec. 3.5 does): the certificate is of the linear design model, not of the nonlinear
    # plant's region of attraction. The loss is chaotic: its time jumps with round-off
    # (1 ms: lost at 1.03 s unperturbed, at 0.15-0.17 s with the model matrices perturbed by
    # 1e-14, seeds 1-3). At 1-20 ms it was lost in all four runs, so that is asserted; at
    # 40 ms it was lost in three and kept in one (seed 1), so no verdict is asserted there.
    rows = _rows(sweep, design="sampled_placed")
    assert all(r["radius"] < 1 for r in rows)
    assert not any(r["levitation"] for r in rows if r["scenario"] == "sine" and r["Ts_ms"] <= 20)


def test_sampled_design_costs_less_than_the_continuous_one_where_both_levitate(sweep):
    # measured: cost (2.9) and peak gap of the sampled-data design below the continuous one's
    # in every run where both keep levitation
    for scen in ("slope", "sine"):
        for t in (1, 5, 10, 20):
            c, = _rows(sweep, design="continuous", scenario=scen, Ts_ms=t)
            s, = _rows(sweep, design="sampled", scenario=scen, Ts_ms=t)
            assert s["cost"] < c["cost"] and s["peak_gap_mm"] < c["peak_gap_mm"], (c, s)


# --- Sec. 5.4 at Ts = 0.05 s -----------------------------------------------------------------


@pytest.fixture(scope="module")
def sec54():
    table = sampled_studies.sampled_prediction_table(reference=True)
    print("\n" + table.markdown)
    return table


def test_sampled_dobp_is_certified_and_bounded(sec54):
    assert [r["Omega"] for r in sec54.rows] == [0.5, 2.0, 4.0]
    for r in sec54.rows:
        assert r["radius"] < 1  # the controller was built certified, too
        assert np.isfinite(r["max_abs_x"]) and r["max_abs_x"] < 2.0  # measured 0.27 ... 1.58
        assert r["replay_mismatch"] < 1e-12  # the replayed steps are the simulated ones


def test_sampled_dobp_errors_grow_with_omega_and_sit_near_table_5_2(sec54):
    errs = [r["max_error"] for r in sec54.rows]
    assert errs[0] < errs[1] < errs[2]
    thesis = [row["dobp"] for row in THESIS_TABLE_5_2]  # thesis Table 5.2: 1.7e-4, 0.043, 0.66
    for r, ref in zip(sec54.rows, thesis, strict=True):
        # measured: the sampled DOBP (exact on the sample grid) predicts better than the
        # continuous ESO of the thesis at each Omega, within a factor 2
        assert ref / 2 < r["max_error"] < ref, (r, ref)
        # dobsym's own continuous-ESO run reproduces the printed figure (2 significant digits)
        assert r["continuous"] == pytest.approx(ref, rel=0.03)


def test_the_zoh_loop_of_the_continuous_gain_is_what_the_discrete_gain_replaces():
    # the printed continuous L of Sec. 5.4, sampled with ZOH at 0.05 s, gives an unstable
    # loop; the discrete LMI gain a stable one
    from dobsym.examples.delayed_oscillator_study import SEC54_L, delayed_oscillator

    model = delayed_oscillator(delay=0.5).model
    eso = dobsym.ESO(model, 3)
    pred = dobsym.dobp(model, 0.5, r=3)
    K = [[-45.0, -18.0]]
    zoh = dobsym.predictor_controller(pred, eso, SEC54_L, K, Ts=0.05, method="zoh",
                                      certify=False)
    assert zoh.spectral_radius > 1
    g = sampled_studies.sec54_sampled_gain(eso)
    assert g.Ts == 0.05 and g.form == "current"
    assert np.abs(g.eigenvalues).max() < sampled_studies.SEC54_Z_DISK.radius
    assert dobsym.predictor_controller(pred, eso, g, K).spectral_radius < 1


def test_sampled_dobp_simulation_matches_an_exact_recursion():
    # the truth x(t_k + Dt) of the table comes from dobsym.simulate; check it against the
    # exact ZOH recursion of the delayed oscillator with the sinusoid generator inside
    import scipy.linalg

    from dobsym.examples.delayed_oscillator_study import delayed_oscillator

    Om, Ts = 2.0, 0.05
    case = delayed_oscillator(delay=0.5, Omega=Om)
    eso = dobsym.ESO(case.model, 3)
    ctrl = dobsym.predictor_controller(dobsym.dobp(case.model, 0.5, r=3), eso,
                                       sampled_studies.sec54_sampled_gain(eso, "place"),
                                       [[-45.0, -18.0]])
    steps = 100
    res = dobsym.simulate(case, ctrl, t_final=steps * Ts,
                          exogenous=lambda t: 3.0 * ca.sin(Om * t), rtol=1e-12, atol=1e-14)
    Az = np.zeros((4, 4))
    Az[:2, :2] = [[0.0, 1.0], [-9.0, 3.0]]
    Az[1, 2] = 1.0
    Az[2:, 2:] = [[0.0, 1.0], [-Om**2, 0.0]]
    M = np.zeros((5, 5))
    M[:4, :4], M[1, 4] = Az * Ts, Ts
    E = scipy.linalg.expm(M)
    z = np.array([0.0, 0.0, 0.0, 3.0 * Om])
    d = ctrl.delay_samples
    register = [0.0] * d
    eta, u_prev = ctrl.initial_state(), np.zeros(1)
    xs = []
    for _ in range(steps):
        xs.append(z[:2].copy())
        eta, u = (np.asarray(v, dtype=float).ravel() for v in ctrl.step(eta, z[:2], u_prev))
        register.append(float(u[0]))
        z = E[:4, :4] @ z + E[:4, 4] * register.pop(0)
        u_prev = u
    # CVODES at the study's rtol = 1e-12 agrees to ~5e-9 of the state's scale: far below the
    # smallest prediction error of the table (1.4e-4)
    np.testing.assert_allclose(res.x[:steps], np.array(xs), rtol=0,
                               atol=1e-7 * np.abs(xs).max())


# --- glucose at 5 min ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def glucose_table():
    table = sampled_studies.glucose_sampled_observers()
    print("\n" + table.markdown)
    return table


def test_glucose_discrete_esos_keep_glucose_above_54(glucose_table):
    assert len(glucose_table.rows) == 3 * 2
    for r in glucose_table.rows:
        assert r["radius"] < 1, r
        assert r["min_glucose"] > 54 and r["time_below_54_min"] == 0, r
        assert r["min_insulin"] >= 0, r  # u_I >= 0 kept by every controller


def test_glucose_r2_beats_r0_and_the_discrete_lmi_has_the_lowest_peak(glucose_table):
    def row(obs, ctrl):
        r, = _rows(glucose_table, observer=obs, controller=ctrl)
        return r

    kinds = sampled_studies.GLUCOSE_OBSERVERS
    for k in kinds:  # the r = 2 law lowers the peak for every ESO
        assert row(k, "dobc_r2")["peak_glucose"] < row(k, "dobc_r0")["peak_glucose"]
    peaks = {k: row(k, "dobc_r2")["peak_glucose"] for k in kinds}
    # measured: discrete LMI (203) < continuous LMI (239) < Kalman (268) mg/dl
    assert peaks["discrete_lmi"] < peaks["continuous_lmi"] < peaks["kalman"]
    # the Kalman ESO (tuned for CGM noise) is the slowest: the only one above 250 mg/dl
    assert row("kalman", "dobc_r2")["time_above_250_min"] > 0
    assert row("discrete_lmi", "dobc_r2")["time_above_250_min"] == 0


def test_glucose_discrete_lmi_poles_lie_in_its_z_disk():
    from dobsym.examples.glucose_study import glucose

    eso = dobsym.ESO(glucose().model, 2)
    g = sampled_studies.glucose_observer(eso, "discrete_lmi")
    assert g.Ts == 5.0 and g.form == "current"
    assert np.abs(g.eigenvalues).max() < sampled_studies.GLUCOSE_Z_DISK.radius
    # the disk holds the images exp(lambda Ts) of the continuous design's poles
    Lc = sampled_studies.glucose_observer(eso, "continuous_lmi")
    lam = np.linalg.eigvals(eso.A - np.asarray(Lc) @ eso.C)
    assert np.abs(np.exp(5.0 * lam)).max() < sampled_studies.GLUCOSE_Z_DISK.radius
