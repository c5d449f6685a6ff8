"""``dobsym design`` with the sampled-data chain (issue 13, item 5): ``sampling.design`` =
"sampled" (default) | "continuous", the discrete-time ESO specifications (observer.poles,
observer.kalman, observer.region.z_disk), the comparison of both chains in report.md and
design.json, the refusal of an unstable requested chain, the DC motor example and a delayed
model's sampled chain."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

import dobsym
from dobsym.cli import main
from dobsym.job._job import s_disk_of
from dobsym.job._schema import ModelFileError, load_design_file, parse_design

CODEGEN = Path(__file__).resolve().parents[1] / "codegen"
HAVE_CC = shutil.which("gcc") is not None and shutil.which("make") is not None
MOTOR = CODEGEN / "dc_motor.toml"
MOTOR_POLES = [-40.0, -47.0, -53.0, -60.0, -67.0, -73.0, -80.0]  # codegen/dc_motor.toml
TS = 1e-3

# a one-state integrator x' = u + w, r = 0 (l = 2, p = 1): every observer specification, fast
INTEGRATOR = """name = "integrator"
[model]
A = [[0.0]]
Bu = [[1.0]]
Bw = [[1.0]]
[design]
gamma = 1.0
r = 0
[observer]
{observer}
[sampling]
Ts = 0.01
{sampling}
"""


def _run(args, capsys):
    rc = main(["design", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _complex(entries):
    """Eigenvalues from design.json: {"re", "im"} entries, or numbers when all are real."""
    return np.array([z["re"] + 1j * z["im"] if isinstance(z, dict) else complex(z)
                     for z in entries])


def _design(tmp_path, capsys, text, name="plant"):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    out = tmp_path / f"{name}-out"
    rc, stdout, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 0, err
    return json.loads((out / "design.json").read_text()), (out / "report.md").read_text(), out


@pytest.fixture(scope="module")
def motor(tmp_path_factory):
    out = tmp_path_factory.mktemp("motor") / "o"
    assert main(["design", str(MOTOR), "--out", str(out)]) == 0
    return json.loads((out / "design.json").read_text()), (out / "report.md").read_text(), out


def _zoh(A, B, Ts):
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * Ts, B * Ts
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


# ----------------------------------------------------------------------------- the default


def test_sampled_is_the_default(tmp_path):
    assert load_design_file(MOTOR).chain == "sampled"
    text = MOTOR.read_text().replace('design = "sampled"  # the default, written out\n', "")
    assert "design =" not in text
    (tmp_path / "m.toml").write_text(text)
    assert load_design_file(tmp_path / "m.toml").chain == "sampled"


def test_dc_motor_ships_the_sampled_chain(motor):
    d, report, out = motor
    assert d["sampling"]["design"] == "sampled" and d["comparison"]["shipped"] == "sampled"
    assert d["dobc"]["Ts"] == TS and d["dobc"]["closed_loop_domain"] == "z"
    assert d["observer"]["discrete"] is True and d["observer"]["domain"] == "z"
    # the s-plane poles of the file mapped by z = exp(lambda Ts) (current form)
    got = np.sort(_complex(d["observer"]["poles"]).real)
    np.testing.assert_allclose(got, np.sort(np.exp(np.array(MOTOR_POLES) * TS)), rtol=1e-8)
    # the shipped gains are those of the sampled-data DOBC, close to Thm 3.3.1's at 1 kHz
    spec = load_design_file(MOTOR)
    cont = dobsym.dobc(spec.model, spec.gamma, spec.R, r=spec.r)
    np.testing.assert_allclose(d["dobc"]["Kx"], cont.Kx, rtol=5e-3)
    assert not np.allclose(d["dobc"]["Kx"], cont.Kx, rtol=1e-6, atol=0)
    # the discrete closed loop of the state feedback under the ZOH is Schur
    Ad, Bd = _zoh(spec.model.A, spec.model.Bu, TS)
    eig = np.linalg.eigvals(Ad + Bd @ np.array(d["dobc"]["Kx"]))
    assert np.max(np.abs(eig)) < 1
    rho = d["certificates"]["sampled_closed_loop_spectral_radius"]
    assert 0 < rho < 1 and d["certificates"]["observer_spectral_radius"] < 1
    for f in ("chains.png", "poles.png", "response.png", "r_choice.png"):
        assert (out / f).stat().st_size > 10_000, f
    assert "design chain: sampled" in report


def test_report_and_json_compare_both_chains(motor):
    d, report, _ = motor
    cmp = d["comparison"]
    s, c = cmp["sampled"], cmp["continuous"]
    assert s["available"] and c["available"] and s["shipped"] and not c["shipped"]
    assert s["dobc"]["Ts"] == TS and c["dobc"]["Ts"] is None
    assert s["observer"]["discrete"] and not c["observer"]["discrete"]
    # at 1 kHz the generic continuous MIMO placement of the same poles, discretized, gives an
    # unstable loop; the sampled chain is stable and has a cost
    assert s["stable"] and 0 < s["spectral_radius"] < 1
    assert not c["stable"] and c["spectral_radius"] > 1 and c["cost"] is None
    assert s["spectral_radius"] == d["certificates"]["sampled_closed_loop_spectral_radius"]
    assert math.isfinite(s["cost"]) and s["cost"] > 0
    # both rows of the report with their numbers
    assert "## Sampled-data vs continuous design" in report
    assert "| sampled (shipped) |" in report and "| continuous |" in report
    assert f"{s['spectral_radius']:.8f} (stable)" in report
    assert f"{c['spectral_radius']:.8f} (**unstable**)" in report
    assert f"| {s['cost']:.6g} |" in report
    assert "Shipped: the **sampled** chain" in report


def test_the_cost_is_the_sum_over_an_independent_run(motor):
    # the comparison run: the design model from rest, a unit step in w1 at t = 0; the loop
    # simulated here with the exact ZOH plant and the controller's own step (public API)
    d, _, _ = motor
    spec = load_design_file(MOTOR)
    m = spec.model
    des = dobsym.dobc(m, spec.gamma, spec.R, r=spec.r, Ts=TS)
    eso = dobsym.ESO(m, spec.r)
    ctrl = dobsym.controller(des, eso, eso.place(MOTOR_POLES, Ts=TS))
    N = d["comparison"]["sampled"]["cost_run"]["steps"]
    Ad, Bd = _zoh(m.A, np.hstack([m.Bu, m.Bw]), TS)
    x, eta, u_prev, w = np.zeros(m.n), ctrl.initial_state(), np.zeros(m.m), np.array([1.0, 0])
    J = 0.0
    for _ in range(N):
        eta, u = (np.asarray(v).ravel() for v in ctrl.step(eta, m.Cy @ x, u_prev))
        z = m.Cz @ x
        J += (z @ z + spec.gamma * u @ u) * TS
        x = Ad @ x + Bd @ np.concatenate([u, w])
        u_prev = u
    assert abs(J - d["comparison"]["sampled"]["cost"]) <= 1e-9 * J


# ----------------------------------------------------------------------------- opt-out, refusal


def test_continuous_opt_out_ships_thm_331(tmp_path, capsys):
    # maglev_poles: design = "continuous" ships the gains of Thm 3.3.1 (thesis Sec. 3.5.2:
    # Kx = [-60.58, 591.18, 40061]) with the continuous ESO; the sampled chain is compared
    text = (CODEGEN / "maglev_poles.toml").read_text().replace(
        "Ts = 0.001", 'Ts = 0.001\ndesign = "continuous"', 1)
    d, report, _ = _design(tmp_path, capsys, text)
    assert d["sampling"]["design"] == "continuous" and d["dobc"]["Ts"] is None
    np.testing.assert_allclose(d["dobc"]["Kx"], [[-60.58, 591.18, 40061]], rtol=2e-4)
    assert d["observer"]["discrete"] is False
    cmp = d["comparison"]
    assert cmp["continuous"]["shipped"] and not cmp["sampled"]["shipped"]
    assert cmp["sampled"]["dobc"]["Ts"] == 1e-3 and cmp["sampled"]["stable"]
    assert "Shipped: the **continuous** chain" in report
    # the sampled-data gains move by under 2 % at 1 kHz
    np.testing.assert_allclose(cmp["sampled"]["dobc"]["Kx"], d["dobc"]["Kx"], rtol=2e-2)


def test_unstable_requested_chain_is_refused_naming_the_other(tmp_path, capsys):
    path = tmp_path / "motor.toml"
    path.write_text(MOTOR.read_text().replace('design = "sampled"', 'design = "continuous"', 1))
    out = tmp_path / "out"
    rc, stdout, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 2 and stdout == ""
    assert re.fullmatch(r"dobsym design: the sampled closed loop of the design model is "
                        r"unstable \(spectral radius 1\.\d+ >= 1\); lower Ts or retune the "
                        r"observer\. The sampled chain is stable \(spectral radius 0\.\d+\): "
                        r'set sampling.design = "sampled" in the model file to ship it\n', err)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["motor.toml"]


def test_a_fast_observer_needs_the_z_plane_placement(tmp_path, capsys):
    # the integrator with an observer far too fast for a discretized continuous ESO at
    # Ts = 0.01 (poles at -2000)
    text = INTEGRATOR.format(observer="poles = [-2000.0, -2100.0]", sampling="")
    text = text.replace('design = "sampled"', "")
    path = tmp_path / "fast.toml"
    path.write_text(text)
    rc, _, err = _run([str(path), "--out", str(tmp_path / "o")], capsys)
    # the discrete placement maps the poles to exp(-20), exp(-21): stable; the continuous
    # one is not: requesting the continuous chain is refused with the suggestion
    assert rc == 0, err
    path.write_text(text.replace("Ts = 0.01", 'Ts = 0.01\ndesign = "continuous"'))
    rc, _, err = _run([str(path), "--out", str(tmp_path / "o2")], capsys)
    assert rc == 2 and 'set sampling.design = "sampled"' in err


# ----------------------------------------------------------------------------- observer specs

SPECS = {
    # key: (observer table, discrete ESO in the sampled chain?)
    "poles": ("poles = [-8.0, -10.0]", True),
    "kalman": ("kalman = { Q_w = [[100.0]], R_v = [[1e-4]] }", True),
    "z_disk": ("region = { z_disk = [0.9, 0.05] }\ndelta = 1.0", True),
    "L": ("L = [[18.0], [80.0]]", False),
    "bandwidth": ("bandwidth = 9.0", False),
    "decoupled": ('poles = [-8.0, -10.0]\nstructure = "decoupled"', False),
    "s_region": ("region = { disk = [-9.0, 3.0] }\ndelta = 1.0", False),
}


@pytest.mark.parametrize("kind", list(SPECS))
def test_each_observer_specification(kind, tmp_path, capsys):
    table, discrete = SPECS[kind]
    d, report, _ = _design(tmp_path, capsys, INTEGRATOR.format(observer=table, sampling=""))
    obs = d["observer"]
    assert d["sampling"]["design"] == "sampled" and d["dobc"]["Ts"] == 0.01
    assert obs["discrete"] is discrete and obs["domain"] == ("z" if discrete else "s")
    poles = _complex(obs["poles"])
    if discrete:
        assert np.all(np.abs(poles) < 1)
        assert "discrete-time" in obs["how"] and "no discrete-time counterpart" not in obs["how"]
    else:
        assert np.all(poles.real < 0)
        # the report says the continuous ESO is discretized under the sampled-data DOBC
        assert "has no discrete-time counterpart" in obs["how"]
        assert "under the sampled-data DOBC" in obs["how"] and obs["how"] in report
    if kind == "poles":
        np.testing.assert_allclose(np.sort(poles.real), np.exp([-0.1, -0.08]), rtol=1e-9)
    if kind == "z_disk":
        assert np.all(np.abs(poles - 0.9) < 0.05)
        assert d["observer"]["lmi"]["region"] == {"z_disk": [0.9, 0.05]}
        assert "discrete" in d["observer"]["lmi"]["reference"]
    cmp = d["comparison"]
    for name in ("sampled", "continuous"):
        assert cmp[name]["available"] and cmp[name]["stable"], (name, cmp[name])
        assert cmp[name]["cost"] > 0
    assert cmp["continuous"]["observer"]["discrete"] is False


def test_kalman_continuous_chain_uses_the_intensity_r_v_ts(tmp_path, capsys):
    table = "kalman = { Q_w = [[100.0]], R_v = [[1e-4]] }"
    d, _, _ = _design(tmp_path, capsys, INTEGRATOR.format(observer=table, sampling=""))
    eso = dobsym.ESO(dobsym.DisturbedModel([[0.0]], [[1.0]], [[1.0]]), 0)
    L = eso.kalman([[100.0]], [[1e-4 * 0.01]]).L
    np.testing.assert_allclose(d["comparison"]["continuous"]["observer"]["L"], L, rtol=1e-9)


def test_z_disk_maps_to_the_s_disk_on_the_same_real_interval():
    c, rho, Ts = 0.9, 0.05, 0.01
    sc, sr = s_disk_of((c, rho), Ts)
    assert math.isclose(math.exp((sc - sr) * Ts), c - rho, rel_tol=1e-12)
    assert math.isclose(math.exp((sc + sr) * Ts), c + rho, rel_tol=1e-12)
    with pytest.raises(dobsym.DesignError, match="no continuous-time counterpart"):
        s_disk_of((0.2, 0.3), Ts)


BAD = {
    "design value": ({"sampling": {"Ts": 0.01, "design": "discrete"}},
                     r"sampling.design: must be one of 'sampled', 'continuous'; got 'discrete'"),
    "z_disk outside": ({"observer": {"region": {"z_disk": [0.5, 0.6]}}},
                       r"observer.region.z_disk: a disk of the z-plane inside the unit disk"),
    "z_disk mixed": ({"observer": {"region": {"z_disk": [0.5, 0.1], "disk": [-1.0, 0.5]}}},
                     r"observer.region.z_disk: a region of the z-plane; it does not intersect"),
    "kalman no R_v": ({"observer": {"kalman": {"Q_w": [[1.0]]}}},
                      r"observer.kalman.R_v: missing required key"),
    "kalman shape": ({"observer": {"kalman": {"Q_w": [[1.0, 0.0]], "R_v": [[1.0]]}}},
                     r"observer.kalman.Q_w: .*1 columns"),
    "kalman key": ({"observer": {"kalman": {"Q_w": 1.0, "R_v": 1.0, "Q": 1.0}}},
                   r"observer.kalman.Q: unknown key"),
    "two specs": ({"observer": {"kalman": {"Q_w": 1.0, "R_v": 1.0}, "bandwidth": 3.0}},
                  r"observer: give exactly one of L, poles, bandwidth, region, kalman"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_sampled_keys_name_the_key(case):
    base = {"model": {"A": [[0.0]], "Bu": [[1.0]], "Bw": [[1.0]]}, "design": {"gamma": 1.0},
            "observer": {"bandwidth": 3.0}, "sampling": {"Ts": 0.01}}
    change, match = BAD[case]
    with pytest.raises(ModelFileError, match=match):
        parse_design({**base, **change})


# ----------------------------------------------------------------------------- delayed model


@pytest.mark.parametrize("observer", ["poles = [-2.0, -2.5, -3.0, -3.5, -4.0, -4.5]",
                                      "bandwidth = 3.0"])
def test_delayed_oscillator_sampled_chain(observer, tmp_path, capsys):
    # the DOBP of Sec. 5.4 (h = 0.5 = 10 samples of 0.05) with the sampled-data DOBC gain on
    # the prediction; with poles, a discrete ESO (the prediction exact on the sample grid)
    text = (CODEGEN / "delayed_oscillator.toml").read_text()
    text = re.sub(r'\ndesign = "continuous".*\n', '\ndesign = "sampled"\n', text)
    text = text.replace("bandwidth = 3.0 ", observer + " ", 1)
    d, report, _ = _design(tmp_path, capsys, text, name="osc")
    assert d["sampling"]["design"] == "sampled" and d["dobc"]["Ts"] == 0.05
    p = d["predictor"]
    assert p["delay_samples"] == 10 and p["law"] == "dobc" and p["K"] == d["dobc"]["K"]
    assert d["observer"]["discrete"] is observer.startswith("poles")
    rho = d["certificates"]["sampled_closed_loop_spectral_radius"]
    assert 0 < rho < 1
    cmp = d["comparison"]
    assert cmp["continuous"]["available"] and cmp["continuous"]["dobc"]["Ts"] is None
    assert cmp["sampled"]["spectral_radius"] == rho
    assert "## Predictor (Thm 5.2.1)" in report and "## Sampled-data vs continuous" in report


# ----------------------------------------------------------------------------- the DC motor C


@pytest.mark.skipif(not HAVE_CC, reason="needs gcc and make")
def test_dc_motor_file_designs_and_verifies(tmp_path, capsys):
    out = tmp_path / "motor"
    rc, stdout, err = _run([str(MOTOR), "--out", str(out), "--verify"], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    v = d["verification"]
    assert v["passed"] and v["max_rel_diff"] <= v["tolerance_rel"] and v["steps"] == 1000
    assert "sampled chain; discrete observer" in stdout and "C verified" in stdout
    assert sorted(p.name for p in (out / "c").iterdir()) == [
        "Makefile", "README.md", "dc_motor.c", "dc_motor.h", "dc_motor_casadi.c", "main.c"]
