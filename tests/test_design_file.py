"""Tests of ``dobsym design MODEL.toml`` (dobsym.job._schema, dobsym.job._job) on the
example files in codegen/."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

import dobsym
from dobsym.cli import main
from dobsym.examples.delayed_oscillator_study import SEC54_L
from dobsym.job._schema import ModelFileError, load_design_file, parse_design
from dobsym.model import DisturbedModel
from dobsym.observer import ESO

CODEGEN = Path(__file__).resolve().parents[1] / "codegen"
HAVE_CC = shutil.which("gcc") is not None and shutil.which("make") is not None

# thesis Sec. 3.5.2 (rounded in the text)
MAGLEV_KX = [-60.58, 591.18, 40061]
MAGLEV_KW = [[-0.098, 30.63, -529.13], [0.17, -0.4, -137.5], [0.007, -0.105, -4.08]]
# thesis Sec. 3.6.1
GLUCOSE_KX = [-23.255, -22.434, -31920, 3.0263]
GLUCOSE_KW = [1945.3, 3.495e5, 4.438e7]


def _close_to_printed(ours, printed):
    """Equal to the thesis' printed value within its last printed digit (or 2 % for the
    two-significant-digit entries such as 0.17 or 0.007)."""
    ours, printed = np.ravel(ours), np.ravel(printed)
    return np.all(np.abs(ours - printed) <= np.maximum(0.02 * np.abs(printed), 6e-3))


def _leftovers(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


def _run(args, capsys):
    rc = main(["design", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_maglev_file(tmp_path, capsys):
    out = tmp_path / "maglev-design"
    rc, stdout, err = _run([str(CODEGEN / "maglev.toml"), "--out", str(out)], capsys)
    assert rc == 0, err
    assert "maglev" in stdout
    d = json.loads((out / "design.json").read_text())
    assert _close_to_printed(d["dobc"]["Kx"], MAGLEV_KX)
    for ours, printed in zip(d["dobc"]["Kw"], MAGLEV_KW, strict=True):
        assert _close_to_printed(ours, printed)
    assert d["dobc"]["r"] == 2 and d["sampling"]["Ts"] == 1e-3
    assert d["observer"]["L"][9] == [1.739e05, -13.21, 8.021]  # Sec. 3.5.3, copied through
    assert d["certificates"]["are_residual"] < 1e-9
    assert 0 < d["certificates"]["sampled_closed_loop_spectral_radius"] < 1
    for f in ("design.json", "report.md", "response.png", "poles.png", "model.toml",
              "c/maglev.h", "c/maglev.c", "c/maglev_casadi.c", "c/Makefile", "c/main.c",
              "c/README.md"):
        assert (out / f).is_file(), f
    report = (out / "report.md").read_text()
    assert "![pole map](poles.png)" in report and "| Kx |" in report
    assert _leftovers(tmp_path) == []


@pytest.mark.skipif(not HAVE_CC, reason="needs gcc and make")
def test_glucose_file_with_verification(tmp_path, capsys):
    out = tmp_path / "g"
    rc, stdout, err = _run([str(CODEGEN / "glucose.toml"), "--out", str(out), "--verify"],
                           capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    assert _close_to_printed(d["dobc"]["Kx"], GLUCOSE_KX)
    assert _close_to_printed([k[0][0] for k in d["dobc"]["Kw"]], GLUCOSE_KW)
    assert d["sampling"]["method"] == "foh" and d["sampling"]["Ts"] == 5.0
    assert d["saturation"]["u_min"] == [-27647.348951911223]
    v = d["verification"]
    assert v["passed"] and v["max_rel_diff"] <= v["tolerance_rel"] < 1e-6 and v["steps"] == 1000
    assert "-Werror" in v["cflags"]
    # the verification's build products do not stay in the shipped package
    assert sorted(p.name for p in (out / "c").iterdir()) == [
        "Makefile", "README.md", "glucose.c", "glucose.h", "glucose_casadi.c", "main.c"]
    assert "C verified over 1000 steps" in stdout


def test_no_file_designs_the_builtin_maglev(tmp_path, capsys):
    out = tmp_path / "default"
    rc, stdout, err = _run(["--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    assert d["name"] == "maglev" and "built-in" in d["source"]
    assert _close_to_printed(d["dobc"]["Kx"], MAGLEV_KX)
    assert not (out / "model.toml").exists()


def test_poles_file_places_the_requested_poles(tmp_path, capsys):
    out = tmp_path / "p"
    rc, _, err = _run([str(CODEGEN / "maglev_poles.toml"), "--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    got = np.sort_complex(np.round([z["re"] + 1j * z["im"] for z in d["observer"]["poles"]], 6))
    want = np.sort_complex(np.array([-18.0, -18.5, -19.0, -19.5, -20.0, -20.5, -21.0, -21.5,
                                     -20 + 3j, -20 - 3j, -22 + 2j, -22 - 2j]))
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert d["saturation"] == {"u_min": [-100.0], "u_max": [100.0]}


def test_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc, _, err = _run([str(CODEGEN / "maglev.toml"), "--out", str(out)], capsys)
    assert rc == 2 and "already exists" in err
    assert (out / "keep.txt").read_text() == "mine"
    # issue 12 (data loss): --force replaces only a folder dobsym wrote itself; this one holds
    # a user's file, so it is refused and the file survives (it used to be deleted)
    rc, _, err = _run([str(CODEGEN / "maglev.toml"), "--out", str(out), "--force"], capsys)
    assert rc == 2 and "dobsym did not write it" in err
    assert (out / "keep.txt").read_text() == "mine"
    # a folder that dobsym wrote is replaced by --force
    own = tmp_path / "own"
    assert _run([str(CODEGEN / "maglev.toml"), "--out", str(own)], capsys)[0] == 0
    rc, _, err = _run([str(CODEGEN / "maglev.toml"), "--out", str(own), "--force"], capsys)
    assert rc == 0, err
    assert (own / "design.json").exists()
    assert _leftovers(tmp_path) == []


MAGLEV_TEXT = (CODEGEN / "maglev.toml").read_text()

BROKEN = {
    "missing key": (
        ("Bu = [[0.47619047619047616], [0.0], [0.0]]   # 1 / L_eff\n", ""),
        "model.Bu: missing required key"),
    "wrong shape": (
        ("Bw = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
         "Bw = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]"),
        r"model.Bw: must have 3 rows \(n = 3\); got shape \(2, 3\)"),
    "non-numeric entry": (
        ("[-1.962, 0.0, 1308.0]", '[-1.962, "x", 1308.0]'),
        r"model.A\[1\]\[1\]: expected a number, got 'x'"),
    "ragged rows": (
        ("[-1.962, 0.0, 1308.0]", "[-1.962, 1308.0]"),
        r"model.A: rows must all have the same length; got \[3, 2, 3\]"),
    "observer gain shape": (
        ("[14.13, 117, 1.735e05]]", "[14.13, 117, 1.735e05], [1, 2, 3]]"),
        r"observer.L: must have 12 rows \(l = n \+ \(r\+1\) q = 12\); got shape \(13, 3\)"),
    "unknown key": (
        ("\ngamma = 0.1\n", "\ngama = 0.1\n"),
        r"design.gama: unknown key \(known keys: R, gamma, law, r\); did you mean 'gamma'\?"),
    "negative Ts": (
        ("Ts = 0.001", "Ts = -1"), r"sampling.Ts: must be finite and > 0; got -1"),
    "bad method": (
        ('method = "zoh"', 'method = "tustin"'),
        r"sampling.method: must be one of 'zoh', 'foh'; got 'tustin'"),
    "string gamma": (
        ("\ngamma = 0.1\n", '\ngamma = "0.1"\n'),
        r"design.gamma: expected a number, got '0.1' \(str\)"),
    "invalid TOML": (("\ngamma = 0.1\n", "\ngamma = = 0.1\n"), r"\(file\): not valid TOML"),
    # 0.0105 s = 10.5 samples of 1 ms: the sampled DOBP needs h on the sample grid
    "delay off the grid": (
        ("Cz = [[1.0,", "delay = 0.0105\nCz = [[1.0,"),
        r"model.delay: the input delay h = 0.0105 is not a whole number of sample times "
        r"sampling.Ts = 0.001 \(10.5 samples\)"),
    "law without delay": (
        ("\ngamma = 0.1\n", '\ngamma = 0.1\nlaw = "state"\n'),
        r"design.law: only applies to a delayed model \(model.delay > 0\)"),
    "unstable observer": (
        ("[75.98, -634.9, 9.207e-4]", "[-75.98e6, -634.9, 9.207e-4]"),
        r"the observer A_bar - L C_bar is not Hurwitz"),
    "bad name": (('name = "maglev"', 'name = "my-plant"'), r"name: name must be a C ident"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_file_exit_2_names_key_no_output(case, tmp_path, capsys):
    (old, new), message = BROKEN[case]
    assert old in MAGLEV_TEXT
    path = tmp_path / "broken.toml"
    path.write_text(MAGLEV_TEXT.replace(old, new, 1))
    out = tmp_path / "out"
    rc, stdout, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 2
    assert err.startswith("dobsym design: ")
    assert re.search(message, err), err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.toml"]


def test_missing_table_and_observer_choice():
    base = {"model": {"A": [[0.0]], "Bu": [[1.0]], "Bw": [[1.0]]}, "design": {"gamma": 1.0},
            "sampling": {"Ts": 0.1}}
    with pytest.raises(ModelFileError, match=r"^observer: missing required table \[observer\]"):
        parse_design(base)
    with pytest.raises(ModelFileError, match="give exactly one of L, poles, bandwidth"):
        parse_design({**base, "observer": {"L": [[1.0], [1.0]], "bandwidth": 3.0}})
    with pytest.raises(ModelFileError, match=r"observer.poles: needs l = n \+ \(r\+1\) q = 2"):
        parse_design({**base, "observer": {"poles": [-1.0]}})
    with pytest.raises(ModelFileError, match=r"observer.region.radius: unknown region"):
        parse_design({**base, "observer": {"region": {"radius": 1.0}}})
    with pytest.raises(ModelFileError, match=r"observer.region.disk: is \[center, radius\]"):
        parse_design({**base, "observer": {"region": {"disk": 1.0}}})
    with pytest.raises(ModelFileError, match=r"observer.delta: only applies with"):
        parse_design({**base, "observer": {"bandwidth": 3.0, "delta": 1.0}})
    with pytest.raises(ModelFileError, match=r"saturation.u_min: must have m = 1 entries"):
        parse_design({**base, "observer": {"bandwidth": 3.0},
                      "saturation": {"u_min": [1.0, 2.0]}})
    spec = parse_design({**base, "observer": {"bandwidth": 3.0}}, name="plant")
    assert spec.name == "plant" and spec.model.n == 1 and spec.r == 0
    err = pytest.raises(ModelFileError, parse_design, {**base, "observer": {"L": "x"}})
    assert err.value.key == "observer.L"


def test_load_errors(tmp_path):
    with pytest.raises(ModelFileError, match=r"\(file\): cannot read"):
        load_design_file(tmp_path / "nope.toml")
    spec = load_design_file(CODEGEN / "glucose.toml")
    assert spec.name == "glucose" and spec.method == "foh" and spec.u_min.tolist() == [
        -27647.348951911223]


def test_lmi_region_observer(tmp_path, capsys):
    # Lemma 3.4.1 on a scalar integrator plant (n = 1, r = 1): eigenvalues in the disk
    path = tmp_path / "lmi.toml"
    path.write_text("""name = "integrator"
[model]
A = [[0.0]]
Bu = [[1.0]]
Bw = [[1.0]]
[design]
gamma = 1.0
r = 1
[observer]
region = { disk = [-6.0, 4.0] }
delta = 1.0
[sampling]
Ts = 0.01
""")
    out = tmp_path / "o"
    rc, _, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    poles = np.array([z["re"] + 1j * z["im"] for z in d["observer"]["poles"]])
    assert np.all(np.abs(poles + 6.0) < 4.0)
    lmi = d["observer"]["lmi"]
    assert lmi["delta"] == 1.0 and lmi["alpha"] > 0 and lmi["region"] == {"disk": [-6.0, 4.0]}


# ----------------------------------------------------------------------------- input delay

OSC_TEXT = (CODEGEN / "delayed_oscillator.toml").read_text()
OSC_A = np.array([[0.0, 1.0], [-9.0, 3.0]])  # thesis (5.18)
OSC_B = np.array([[0.0], [1.0]])  # Bu = Bw of (5.18)
OSC_H, OSC_TS, OSC_R = 0.5, 0.05, 3  # h = Dt, ZOH period of Sec. 5.4, ESO order r = 3


def _psi_by_expm(A, Bw, r, Dt):
    """Psi(Dt) = [Phi(Dt), Gamma_w(Dt)] of (5.14b) as the first n rows of expm(A_bar Dt), A_bar
    the ESO matrix of (3.17) (x' = A x + Bw w, w^(i)' = w^(i+1), w^(r+1) = 0)."""
    n, q = Bw.shape
    l = n + (r + 1) * q
    Ab = np.zeros((l, l))
    Ab[:n, :n], Ab[:n, n : n + q] = A, Bw
    for i in range(r):
        Ab[n + i * q : n + (i + 1) * q, n + (i + 1) * q : n + (i + 2) * q] = np.eye(q)
    return scipy.linalg.expm(Ab * Dt)[:n]


def _growth_rate(ctrl, steps=3000, seed=0):
    """Asymptotic growth factor per sample of the linear delayed design model (5.1) (exact ZOH
    of u, w = 0, the delay h = d Ts as a shift register) in closed loop with ``ctrl.step``,
    from a random initial condition: the ratio of the envelopes (maxima over 200 samples) of
    ||(x, u)|| after a third of the run and at its end, per sample between them."""
    model = ctrl.eso.model
    n, m, d = model.n, model.m, ctrl.delay_samples
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = model.A * ctrl.Ts, model.Bu * ctrl.Ts
    E = scipy.linalg.expm(M)
    Ad, Bd = E[:n, :n], E[:n, n:]
    rng = np.random.default_rng(seed)
    x = rng.normal(size=n)
    eta = rng.normal(size=ctrl.state_size)
    register = [rng.normal(size=m) for _ in range(d)]  # u_{k-d}, ..., u_{k-1}
    norms = []
    for _ in range(steps):
        eta, u = (np.asarray(v).ravel() for v in ctrl.step(eta, model.Cy @ x, register[-1]))
        x = Ad @ x + Bd @ register.pop(0)
        register.append(u)
        norms.append(np.linalg.norm(np.concatenate([x, u])))
    norms = np.array(norms)
    w, k0 = 200, steps // 3
    return (norms[-w:].max() / norms[k0 : k0 + w].max()) ** (1.0 / (steps - w - k0))


def _osc_controller(method, law):
    model = DisturbedModel(A=OSC_A, Bu=OSC_B, Bw=OSC_B, delay=OSC_H)
    des = dobsym.dobc(model, 0.1, np.eye(1), r=OSC_R)
    eso = ESO(model, OSC_R)
    K = des.K if law == "dobc" else des.Kx
    # ZOH: unstable by design (the radius test compares both sides of 1): no certificate
    return dobsym.predictor_controller(dobsym.dobp(model, OSC_H, r=OSC_R), eso,
                                       eso.bandwidth(3.0), K, Ts=OSC_TS, method=method,
                                       certify=False)


@pytest.mark.skipif(not HAVE_CC, reason="needs gcc and make")
def test_delayed_oscillator_file_designs_a_predictor_controller_and_verifies_c(tmp_path,
                                                                               capsys):
    out = tmp_path / "osc"
    rc, stdout, err = _run([str(CODEGEN / "delayed_oscillator.toml"), "--out", str(out),
                            "--verify"], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    p = d["predictor"]
    assert p["delay"] == OSC_H and p["horizon"] == OSC_H  # Dt = h (Sec. 5.3-5.4)
    assert p["delay_samples"] == 10 and p["horizon_samples"] == 10
    assert p["law"] == "dobc" and p["K"] == d["dobc"]["K"]  # [Kx, Kv Phi] of Thm 3.3.1
    np.testing.assert_allclose(p["Psi"], _psi_by_expm(OSC_A, OSC_B, OSC_R, OSC_H),
                               rtol=1e-12, atol=1e-14)
    assert d["sampling"]["method"] == "foh" and d["sampling"]["Ts"] == OSC_TS
    # all ESO poles at -3 (observer.bandwidth): a 6-fold root, so compare the characteristic
    # polynomial with (s + 3)^6 rather than the (ill-conditioned) computed roots
    poles = [z["re"] + 1j * z["im"] for z in d["observer"]["poles"]]
    np.testing.assert_allclose(np.poly(poles).real, np.poly([-3.0] * 6), rtol=1e-6)
    rho = d["certificates"]["sampled_closed_loop_spectral_radius"]
    assert 0 < rho < 1
    # the reported radius is the growth rate of an independent simulation of the loop
    assert abs(_growth_rate(_osc_controller("foh", "dobc")) - rho) < 1e-3
    v = d["verification"]
    assert v["passed"] and v["max_rel_diff"] <= v["tolerance_rel"] < 1e-6 and v["steps"] == 1000
    assert "-Werror" in v["cflags"]
    assert "#define DELAYED_OSCILLATOR_NX 16" in (out / "c" / "delayed_oscillator.h").read_text()
    assert sorted(p.name for p in (out / "c").iterdir()) == [
        "Makefile", "README.md", "delayed_oscillator.c", "delayed_oscillator.h",
        "delayed_oscillator_casadi.c", "main.c"]
    for f in ("report.md", "response.png", "poles.png", "model.toml"):
        assert (out / f).is_file(), f
    report = (out / "report.md").read_text()
    assert "## Predictor (Thm 5.2.1)" in report and "Dt = h = 0.5" in report
    assert "[Kx, Kv Phi]" in report
    assert "DOBP" in stdout and "C verified over 1000 steps" in stdout
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize(("method", "law"), [("foh", "dobc"), ("foh", "state"),
                                             ("zoh", "dobc")])
def test_predictor_loop_radius_matches_a_simulation(method, law):
    # the stability check's matrix against the growth of the simulated loop, on both sides of
    # 1 (ZOH on y: unstable with this ESO, the reason the example file uses FOH)
    ctrl = _osc_controller(method, law)
    rho = float(np.max(np.abs(np.linalg.eigvals(ctrl.sampled_loop().matrix))))
    sim = _growth_rate(ctrl)
    print(f"\n{method}/{law}: spectral radius {rho:.6f}, simulated growth {sim:.6f}")
    assert abs(sim - rho) < 1e-3
    assert (rho < 1) == (method == "foh")


def test_state_law_applies_kx_to_the_prediction(tmp_path, capsys):
    path = tmp_path / "osc_state.toml"
    path.write_text(OSC_TEXT.replace('law = "dobc"', 'law = "state"', 1))
    out = tmp_path / "o"
    rc, _, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    assert d["predictor"]["law"] == "state" and d["predictor"]["K"] == d["dobc"]["Kx"]
    rho = d["certificates"]["sampled_closed_loop_spectral_radius"]
    assert abs(_growth_rate(_osc_controller("foh", "state")) - rho) < 1e-3
    assert "u_k = Kx x_hat(t_k + Dt)" in (out / "report.md").read_text()


@pytest.mark.parametrize("case", ["zoh", "printed_L"])
def test_unstable_predictor_loop_is_refused(case, tmp_path, capsys):
    # ZOH on y (see test_predictor_loop_radius_matches_a_simulation), or the L printed in
    # Sec. 5.4 (tests/test_predictor_controller.py: its sampled loop diverges)
    if case == "zoh":
        text = OSC_TEXT.replace('method = "foh"', 'method = "zoh"', 1)
    else:
        L = "[" + ", ".join(f"[{a}, {b}]" for a, b in SEC54_L) + "]"
        text = OSC_TEXT.replace("bandwidth = 3.0", f"L = {L}", 1)
    path = tmp_path / "osc.toml"
    path.write_text(text)
    out = tmp_path / "out"
    rc, _, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 2
    assert re.search(r"the sampled closed loop of the delayed design model with the DOBP "
                     r"controller is unstable \(spectral radius 1\.\d+ >= 1; h = 0.5 = 10 "
                     r"samples", err), err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["osc.toml"]


def test_delay_not_a_multiple_of_ts_is_refused(tmp_path, capsys):
    path = tmp_path / "osc.toml"
    path.write_text(OSC_TEXT.replace("delay = 0.5", "delay = 0.52", 1))
    out = tmp_path / "out"
    rc, stdout, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 2 and stdout == ""
    assert err.startswith(f"dobsym design: {path}: model.delay: the input delay h = 0.52 is "
                          "not a whole number of sample times sampling.Ts = 0.05 (10.4 "
                          "samples)"), err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["osc.toml"]


def test_law_choices():
    base = {"model": {"A": OSC_A.tolist(), "Bu": OSC_B.tolist(), "Bw": OSC_B.tolist(),
                      "delay": 0.5},
            "design": {"gamma": 0.1, "law": "fsa"}, "observer": {"bandwidth": 3.0},
            "sampling": {"Ts": 0.05}}
    with pytest.raises(ModelFileError, match=r"design.law: must be one of 'dobc', 'state'; "
                                             r"got 'fsa'"):
        parse_design(base)
    spec = parse_design({**base, "design": {"gamma": 0.1}})
    assert spec.law == "dobc" and spec.model.delay == 0.5
    with pytest.raises(ModelFileError, match=r"model.delay: must be >= 0; got -0.5"):
        parse_design({**base, "model": {**base["model"], "delay": -0.5}})


def test_lmi_region_with_a_delay_bounds_the_prediction_error(tmp_path, capsys):
    # Sec. 5.3: Lemma 3.4.1 with (3.20b) replaced by P - alpha Psi^T(Dt) Psi(Dt) >= 0
    path = tmp_path / "osc_lmi.toml"
    path.write_text(OSC_TEXT.replace("bandwidth = 3.0",
                                     "region = { disk = [-3.0, 1.5] }\ndelta = 1.0", 1))
    out = tmp_path / "o"
    rc, _, err = _run([str(path), "--out", str(out)], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    lmi = d["observer"]["lmi"]
    np.testing.assert_allclose(lmi["K"], _psi_by_expm(OSC_A, OSC_B, OSC_R, OSC_H),
                               rtol=1e-12, atol=1e-14)
    poles = np.array([z["re"] + 1j * z["im"] for z in d["observer"]["poles"]])
    assert np.all(np.abs(poles + 3.0) < 1.5)
    assert 0 < d["certificates"]["sampled_closed_loop_spectral_radius"] < 1
