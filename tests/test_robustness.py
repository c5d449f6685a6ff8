"""Robustness studies (issue 14, item 5): ``dobsym reproduce robustness``.

The first tests run small populations through the study functions; the others run the
reduced default study once (the size of ``dobsym reproduce robustness``, ~25 s) and assert the
claims of the README's "Robustness" table on the tables it writes (JSON), and that the trade-off
search's reported settings reproduce when re-run alone.
"""

from __future__ import annotations

import json
import os

import casadi as ca
import numpy as np
import pytest

from dobsym import cli
from dobsym.errors import ModelError, OptionError
from dobsym.examples import glucose, maglev
from dobsym.examples import robustness_glucose as rg
from dobsym.examples import robustness_maglev as rm
from dobsym.examples import robustness_study as rs

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics

FILES = {f"robustness_{k}.{ext}" for k in ("maglev", "glucose", "tradeoff")
         for ext in ("md", "json")} | {f"fig_robustness_{k}.png" for k in
                                        ("maglev", "glucose", "glucose_fan", "pareto")}


def _row(rows, **match):
    found = [r for r in rows if all(r[k] == v for k, v in match.items())]
    assert len(found) == 1, match
    return found[0]


# --- fast: the building blocks on small populations ---------------------------------------------

def test_patient_state_is_a_steady_state_of_the_patients_plant():
    # each patient starts at an equilibrium of its own (3.26) at 100 mg/dl, checked on the
    # plant built with its parameters (not the formula of patient_state)
    for patient in rg.virtual_population(4):
        x, ub = rg.patient_state(patient)
        xdot = np.array(glucose(**patient).plant(ca.DM(x), ub, 0.0)).ravel()
        assert np.max(np.abs(xdot / np.maximum(np.abs(x), 1e-12))) < 1e-12
        assert x[3] == pytest.approx(100.0)


def test_population_spreads_follow_the_documented_cvs():
    pop = rg.virtual_population(4000, seed=1)
    for name, cv in rg.POPULATION_CV.items():
        vals = np.array([p[name] for p in pop])
        nominal = glucose().params[name]
        assert np.median(vals) == pytest.approx(nominal, rel=0.05)  # median = Table 3.2
        assert np.std(vals) / np.mean(vals) == pytest.approx(cv, rel=0.1)
    assert rg.virtual_population(3) == rg.virtual_population(3)  # fixed seed


def test_maglev_draws_follow_the_documented_cvs():
    draws = rm.maglev_samples(4000, seed=2)
    for name, cv in rm.MAGLEV_CV.items():
        vals = np.array([d[name] for d in draws])
        assert np.mean(vals) == pytest.approx(maglev().params[name], rel=0.01)
        assert np.std(vals) / np.mean(vals) == pytest.approx(cv, rel=0.1)


def test_kalman_scale_one_is_the_sampled_data_studys_kalman_eso():
    from dobsym.examples.sampled_studies import glucose_kalman_gain
    from dobsym.observer import ESO

    eso = ESO(glucose().model, 2)
    ours = rg.glucose_controller("dobc_r2", observer="kalman").L
    assert np.allclose(ours, glucose_kalman_gain(eso).L, rtol=1e-12, atol=0)


def test_bad_inputs_name_the_argument():
    with pytest.raises(OptionError, match="law must be one of"):
        rg.glucose_controller("dobc_r3")
    with pytest.raises(OptionError, match="observer must be one of"):
        rg.glucose_controller("dobc_r0", observer="luenberger")
    with pytest.raises(ModelError, match="kalman_scale"):
        rg.glucose_controller("dobc_r0", observer="kalman", kalman_scale=-1.0)
    with pytest.raises(ModelError, match="n must"):
        rg.virtual_population(0)
    with pytest.raises(ModelError, match="r must be 0, 1 or 2"):
        rg.tradeoff_point(rg.virtual_population(1), kalman_scale=1.0, r=3, gamma=1e-4)


def test_noise_degrades_r2_more_than_r0_small_population():
    rows, _ = rg.population_summary(8, observers=("lmi",), laws=("dobc_r0", "dobc_r2"),
                                    traces=())

    def increase(law, key):
        return (_row(rows, controller=law, noise=True)[key]
                - _row(rows, controller=law, noise=False)[key])

    for key in ("pct_below_70_mean", "total_insulin_U_mean", "n_below_54"):
        assert increase("dobc_r2", key) > increase("dobc_r0", key) + 1.0, key
    assert abs(increase("dobc_r0", "pct_below_70_mean")) < 0.5


def test_tradeoff_settings_reproduce_when_rerun_small():
    out = rg.tradeoff_search(6, scales=(1.0,), rs=(0, 1), gammas=(1e-5, 1e-4))
    assert len(out["rows"]) == 4 and out["pareto"]
    patients = rg.virtual_population(6)
    for i in sorted(set(out["pareto"]) | set(out["meeting"])):
        row = out["rows"][i]
        again = rg.tradeoff_point(patients, kalman_scale=row["kalman_scale"], r=row["r"],
                                  gamma=row["gamma"])
        assert again == row


def test_pareto_front_on_a_hand_made_table():
    rows = [{"a": 0.0, "b": 3.0, "n_failed": 0}, {"a": 1.0, "b": 1.0, "n_failed": 0},
            {"a": 2.0, "b": 2.0, "n_failed": 0}, {"a": 3.0, "b": 0.0, "n_failed": 0},
            {"a": 0.0, "b": 0.0, "n_failed": 1}]
    assert rg.pareto_front(rows, ("a", "b")) == [0, 1, 3]


def test_maglev_r2_beats_r0_under_uncertainty_small():
    rows, _ = rm.maglev_summary(3, scenarios=("slope",), laws=("dobc_r0", "dobc_r2"))
    for cond in ("parameters", "parameters+noise"):
        r2 = _row(rows, condition=cond, controller="dobc_r2")
        r0 = _row(rows, condition=cond, controller="dobc_r0")
        assert r2["n_lost"] == r0["n_lost"] == 0
        assert r2["cost_max"] < r0["cost_p05"]


# --- the reduced default study, its files and the README's claims ------------------------------

@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("robustness")
    here = os.getcwd()
    os.chdir(root)  # anything written outside the output folder would land here
    try:
        assert cli.main(["reproduce", "robustness", "--out", str(root / "out")]) == 0
    finally:
        os.chdir(here)
    folder = root / "out" / "robustness"
    tables = {k: json.loads((folder / f"robustness_{k}.json").read_text())
              for k in ("maglev", "glucose", "tradeoff")}
    return root, folder, tables


def test_the_study_writes_its_files_only_in_the_output_folder(study):
    root, folder, _ = study
    assert sorted(p.name for p in root.iterdir()) == ["out"]
    assert sorted(p.name for p in (root / "out").iterdir()) == ["robustness"]
    assert {p.name for p in folder.iterdir()} == FILES


def test_the_tables_state_what_their_metrics_mean(study):
    _, folder, tables = study
    for key, meanings in (("maglev", rm.METRIC_MEANINGS), ("glucose", rg.METRIC_MEANINGS),
                          ("tradeoff", rg.METRIC_MEANINGS)):
        text = (folder / f"robustness_{key}.md").read_text()
        assert "Assumptions:" in text and "Columns:" in text
        for name, meaning in meanings.items():
            assert name in text and meaning in text, (key, name)
            assert any(name in k for k in tables[key]["metrics"]), (key, name)
    glu = (folder / "robustness_glucose.md").read_text()
    for source in ("Breton & Kovatchev 2008", "Facchinetti et al. 2014", "Hovorka et al. 2004",
                   "Dalla Man et al. 2007", "sd 5 mg/dl", "lag-1 correlation 0.7"):
        assert source in glu
    mag = (folder / "robustness_maglev.md").read_text()
    assert "m_c 5 %" in mag and "10 mA, 1 mm/s, 10 um" in mag
    assert tables["glucose"]["n"] == rs.REDUCED["glucose"] == 16


def test_readme_claim_maglev_r2_lowest_cost_no_levitation_lost(study):
    rows = study[2]["maglev"]["rows"]
    for scen in ("slope", "sine"):
        for cond in ("parameters", "parameters+noise"):
            r2 = _row(rows, scenario=scen, condition=cond, controller="dobc_r2")
            for other in ("dobc_r0", "rejection"):
                o = _row(rows, scenario=scen, condition=cond, controller=other)
                assert r2["cost_median"] < 0.3 * o["cost_median"], (scen, cond, other)
                if scen == "sine":
                    assert r2["peak_gap_mm_median"] < 0.6 * o["peak_gap_mm_median"]
                else:  # the slope's peak gap: the offset transient of the drawn plant, ~equal
                    assert r2["peak_gap_mm_median"] < 1.05 * o["peak_gap_mm_median"]
            noisy = _row(rows, scenario=scen, condition="parameters+noise", controller="dobc_r2")
            clean = _row(rows, scenario=scen, condition="parameters", controller="dobc_r2")
            assert noisy["cost_median"] == pytest.approx(clean["cost_median"], rel=0.02)
    assert all(r["n_lost"] == 0 and r["n_failed"] == 0 for r in rows)
    # the README's numbers (condition "parameters")
    for scen, law, cost in (("slope", "dobc_r2", 9.3), ("slope", "dobc_r0", 39),
                            ("slope", "rejection", 33), ("sine", "dobc_r2", 34),
                            ("sine", "dobc_r0", 665), ("sine", "rejection", 734)):
        got = _row(rows, scenario=scen, condition="parameters", controller=law)["cost_median"]
        assert got == pytest.approx(cost, rel=0.02), (scen, law)


def test_readme_claim_noise_degrades_r2_more_than_r0(study):
    rows = study[2]["glucose"]["rows"]
    n = study[2]["glucose"]["n"]
    for obs in ("lmi", "kalman"):
        d = {law: {noisy: _row(rows, observer=obs, controller=law, noise=noisy)
                   for noisy in (False, True)} for law in ("dobc_r0", "dobc_r2")}
        for key in ("pct_below_70_mean", "pct_below_54_mean"):
            rise2 = d["dobc_r2"][True][key] - d["dobc_r2"][False][key]
            rise0 = d["dobc_r0"][True][key] - d["dobc_r0"][False][key]
            assert rise2 > rise0 + 0.5, (obs, key)
            assert abs(rise0) < 0.5
        assert d["dobc_r0"][True]["n_below_54"] == d["dobc_r0"][False]["n_below_54"] == 0
    lmi2 = _row(rows, observer="lmi", controller="dobc_r2", noise=True)
    assert lmi2["n_below_54"] == n  # every patient
    assert lmi2["pct_below_70_median"] > 90 and lmi2["total_insulin_U_median"] > 1000
    lmi2_clean = _row(rows, observer="lmi", controller="dobc_r2", noise=False)
    assert lmi2_clean["pct_below_70_median"] == pytest.approx(9, abs=0.5)  # README: 9 % -> 97 %
    # The noisy r = 2 LMI run is near-chaotic (noise drives the insulin): its median insulin
    # was 2477.449 U here, 2477.484 with the model matrices perturbed by 1e-14 (the round-off
    # harness) and 2475.19 on another CPU, so it is asserted to 2 % (README: "about 2500") and
    # the fasting minimum only as near zero; its share below 70 moves in steps of 1/289.
    assert lmi2["pct_below_70_median"] == pytest.approx(97, abs=2)
    assert lmi2["total_insulin_U_median"] == pytest.approx(2477, rel=0.02)
    assert lmi2["min_glucose_fasting_median"] < 5.0
    kal2 = _row(rows, observer="kalman", controller="dobc_r2", noise=True)
    # about half the patients: their median minimum (54.2 mg/dl) sits at the threshold, so the
    # count (8 of 16 here) can move by a patient or two with round-off
    assert 4 <= kal2["n_below_54"] <= 12 < n and kal2["min_glucose_median"] > 50
    assert kal2["min_glucose_fasting_median"] == pytest.approx(69, abs=0.5)
    # the fasting night (0-8 h, no meal): noise-free every law stays at 100 mg/dl; with noise
    # the LMI ESO's r = 2 falls below 54 before breakfast, r = 0 stays within 1 mg/dl
    for obs in ("lmi", "kalman"):
        for law in ("dobc_r0", "dobc_r2"):
            clean = _row(rows, observer=obs, controller=law, noise=False)
            assert clean["min_glucose_fasting_p05"] == pytest.approx(100.0, abs=1e-6)
        r0 = _row(rows, observer=obs, controller="dobc_r0", noise=True)
        assert r0["min_glucose_fasting_p05"] > 99.0
    assert lmi2["min_glucose_fasting_p95"] < 54.0
    assert 54.0 < kal2["min_glucose_fasting_median"] < 95.0


def test_readme_claim_noise_free_r2_lower_peak_yet_hypoglycaemia(study):
    rows = study[2]["glucose"]["rows"]
    for obs in ("lmi", "kalman"):
        r2 = _row(rows, observer=obs, controller="dobc_r2", noise=False)
        r0 = _row(rows, observer=obs, controller="dobc_r0", noise=False)
        rej = _row(rows, observer=obs, controller="rejection", noise=False)
        assert r2["peak_glucose_median"] < r0["peak_glucose_median"] - 90
        assert r2["n_below_54"] >= 3 and r0["n_below_54"] == 0
        if obs == "lmi":  # the README's numbers
            assert r2["n_below_54"] == 5 and rej["n_below_54"] == 11
            assert r2["peak_glucose_median"] == pytest.approx(229, abs=0.5)
            assert r0["peak_glucose_median"] == pytest.approx(357, abs=0.5)
        assert r0["min_glucose_p05"] > 95
        assert rej["n_below_54"] > r2["n_below_54"]


def test_readme_claim_tradeoff_settings_exist_and_reproduce(study):
    tr = study[2]["tradeoff"]
    rows = tr["rows"]
    assert len(rows) == len(rg.TRADEOFF_SCALES) * len(rg.TRADEOFF_RS) * len(rg.TRADEOFF_GAMMAS)
    base = tr["baseline"]
    assert (base["r"], base["gamma"], base["kalman_scale"]) == (0, 1e-4, 1.0)
    # the README states the counts and values found at the default size (fixed seeds)
    assert len(tr["meeting"]) == 7
    for i in tr["meeting"]:
        assert rows[i]["n_below_54"] == 0
        assert rows[i]["peak_glucose_median"] < base["peak_glucose_median"] - rg.PEAK_MARGIN
    best = min(tr["meeting"], key=lambda i: rows[i]["peak_glucose_median"])
    assert (rows[best]["kalman_scale"], rows[best]["r"], rows[best]["gamma"]) == (100.0, 1,
                                                                                   1e-4)
    assert rows[best]["peak_glucose_median"] == pytest.approx(294, abs=0.5)
    assert base["peak_glucose_median"] == pytest.approx(357, abs=0.5)
    # a lower gamma with r = 0 also meets it
    assert any((rows[i]["r"], rows[i]["gamma"]) == (0, 1e-5) for i in tr["meeting"])
    # r = 2 with gamma = 1e-5: all patients but at most one below 54 at every Q_w scale
    assert all(r["n_below_54"] >= tr["n"] - 1 for r in rows
               if r["r"] == 2 and r["gamma"] == 1e-5)
    # the reported settings (meeting and the Pareto front) re-run alone give the same row
    patients = rg.virtual_population(tr["n"], tr["seed"])
    for i in sorted(set(tr["meeting"]) | set(tr["pareto"])):
        row = rows[i]
        again = rg.tradeoff_point(patients, kalman_scale=row["kalman_scale"], r=row["r"],
                                  gamma=row["gamma"])
        assert json.loads(json.dumps(again)) == row, i


def test_cli_passes_full_only_with_the_flag(tmp_path, monkeypatch):
    calls = []

    def fake(out_dir, *, progress=None, full=False):
        calls.append(full)
        return "table"

    monkeypatch.setattr(rs, "reproduce", fake)
    assert cli.main(["reproduce", "robustness", "--out", str(tmp_path)]) == 0
    assert cli.main(["reproduce", "robustness", "--full", "--out", str(tmp_path)]) == 0
    assert calls == [False, True]
    assert cli.REPRODUCERS["robustness"] == "dobsym.examples.robustness_study:reproduce"
