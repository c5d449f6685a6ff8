"""The ``[reference]`` table of a model file (issue 15, item 5, last part): ``dobsym design``
builds the C package of a tracking controller from a model file.

The shipped example ``dc_motor_servo.toml`` (codegen/, installed as ``dobsym.model_files``) is
the DC motor of codegen/dc_motor.toml as a position servo: z = angle - rho, r = 1, a reference
filter of 20 rad/s, |u| <= 12 V, 200 V/s, operating point angle = 0.5 rad. The design model is
simulated by dobsym.simulate (no nonlinear plant is given). Expected values by hand from the
model: at rest with a constant load torque w_0 and supply disturbance w_1 the speed is 0, the
current 100 w_0 and the input u = 100 w_0 - w_1 (= 4 V for w = (0.05, 1)).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym.cli import example_files, main
from dobsym.deploy._verify import ClosedLoopTrace, verify_c
from dobsym.job._schema import load_design_file, parse_design

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics

CODEGEN = Path(__file__).resolve().parents[1] / "codegen"
SERVO = CODEGEN / "dc_motor_servo.toml"
SERVO_TEXT = SERVO.read_text()
W = (0.05, 1.0)  # load torque (N m), supply disturbance (V): constant
U_SS = 100 * W[0] - W[1]  # the equilibrium input, by hand (module docstring)
RHO = 1.0  # rad, the reference step (model coordinates: 1 rad from the operating point)
STRICT = "-std=c99 -Wall -Wextra -pedantic"


def _run(args, capsys):
    rc = main(["design", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """``dobsym design --example dc_motor_servo --out DIR --verify``, once."""
    out = tmp_path_factory.mktemp("servo") / "servo-design"
    rc = main(["design", "--example", "dc_motor_servo", "--out", str(out), "--verify"])
    assert rc == 0
    spec = load_design_file(out / "model.toml")
    from dobsym.job._job import _compute

    chains, _, _ = _compute(spec)
    return out, spec, chains["sampled"].controller  # type: ignore[union-attr]


def design_plant(model) -> dobsym.NonlinearPlant:
    return dobsym.NonlinearPlant.from_model(model)


def step_ref(t):
    return RHO if t >= 0.5 else 0.0


def test_the_example_is_shipped_and_parsed():
    assert example_files()["dc_motor_servo"].read_text() == SERVO_TEXT
    spec = load_design_file(SERVO)
    assert spec.reference == {"track": (0,), "kind": "filter", "bandwidth": 20.0}
    assert spec.selection().tolist() == [[1.0]]
    assert spec.rate_limit.tolist() == [200.0] and spec.u_max.tolist() == [12.0]
    assert spec.operating_point["x_op"].tolist() == [0.5, 0.0, 0.0]


def test_the_job_writes_a_tracking_c_package_that_compiles_warning_free(job, tmp_path):
    out, spec, ctrl = job
    d = json.loads((out / "design.json").read_text())
    assert d["reference"]["kind"] == "filter" and d["reference"]["track"] == [0]
    assert d["reference"]["c_reference_size"] == 1 == ctrl.reference_size
    ver = d["verification"]  # within the a priori round-off bound (x safety) of the trace
    assert ver["passed"] and ver["max_rel_diff"] <= ver["tolerance_rel"] < 1e-6
    # the verification trace had a reference step (record_trace's default: 0 -> 1 at 30 %)
    header = (out / "c" / "dc_motor_servo.h").read_text()
    assert re.search(r"#define DC_MOTOR_SERVO_NR 1\b", header)
    assert re.search(r"dc_motor_servo_step\([^)]*ref", header)
    pkg = tmp_path / "c"
    shutil.copytree(out / "c", pkg)
    res = subprocess.run(["make", "-B", "-C", str(pkg), "CC=gcc", f"CFLAGS={STRICT} -O2"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "warning" not in (res.stdout + res.stderr).lower()


def test_readme_states_the_input_line_with_the_reference(job, tmp_path):
    out, spec, ctrl = job
    text = (out / "c" / "README.md").read_text()
    lines = re.findall(r"^printf '([^']*)\\n' \| \./(\S+)", text, flags=re.M)
    (good, exe), (more, _) = lines
    p, nr = spec.model.p, 1
    assert len(good.split()) == p + nr and len(more.split()) == p + nr + 1
    assert "Reference input: ref_k (1 numbers)" in text
    pkg = tmp_path / "c"
    shutil.copytree(out / "c", pkg)
    subprocess.run(["make", "-B", "-C", str(pkg), f"CFLAGS={STRICT}"], check=True,
                   capture_output=True, timeout=300)
    # one sample at the operating point (absolute units: angle 0.5 rad, current 0) with the
    # setpoint 1.5 rad: main prints the same u as the Python runtime (the C API's mirror)
    ok = subprocess.run([str(pkg / exe)], input="0.5 0 1.5\n", capture_output=True, text=True,
                        timeout=60)
    assert ok.returncode == 0
    u_c = float(ok.stdout.split()[0])
    u_py = ctrl.runtime().step([0.5, 0.0], [1.5])[0]
    assert u_c == pytest.approx(u_py, rel=1e-12, abs=1e-15)
    assert u_c != 0.0  # the setpoint moved u: a tracking step (rate limited: 200 V/s * 1 ms)
    bad = subprocess.run([str(pkg / exe)], input=more + "\n", capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 1 and "line 1: expected 3 numbers, got more" in bad.stderr


@pytest.fixture(scope="module")
def servo_run(job):
    out, spec, ctrl = job
    return dobsym.simulate(design_plant(spec.model), ctrl, t_final=15.0,
                           exogenous=lambda t: ca.vertcat(*W), reference=step_ref)


def test_simulate_tracks_the_reference_with_zero_steady_state_error(job, servo_run):
    out, spec, ctrl = job
    res = servo_run
    err = res.z[:, 0] - np.array([step_ref(t) for t in res.t])
    k_step = int(round(0.5 / spec.Ts))
    print(f"|z - rho| just after the step {abs(err[k_step]):.3g}, at 5 s "
          f"{abs(err[5000]):.3g}, at 15 s {abs(err[-1]):.3g}; u_end {res.u[-1, 0]:.12g}")
    assert abs(err[k_step]) >= 0.9 * RHO  # the step happened
    assert abs(err[-1]) <= 1e-8
    assert abs(res.u[-1, 0] - U_SS) <= 1e-6
    du = np.abs(np.diff(res.u[:, 0]))
    assert np.all(du <= 200.0 * spec.Ts * (1 + 1e-12))  # the rate limit held
    assert np.max(np.abs(res.u)) <= 12.0


def _replay(ctrl, res, N):
    """The Python step replayed on the first N samples of a simulate run (its y, its
    reference step, the input it applied, as verify_c replays a trace): a ClosedLoopTrace,
    checked against simulate's own controller within the round-off bound of the step."""
    y = res.y[:N]
    ref = np.array([[step_ref(t)] for t in res.t[:N]])
    step = ctrl.sampled_parts("test")[0]
    eta = np.zeros(ctrl.state_size)
    u_applied = np.vstack([np.zeros((1, ctrl.model.m)), res.u[: N - 1]])
    rows: dict[str, list] = {k: [] for k in ("eta", "u", "eta_next")}
    for k in range(N):
        eta_next, u = (np.asarray(v, dtype=float).reshape(-1)
                       for v in step(eta, y[k], u_applied[k], ref[k]))
        for key, val in (("eta", eta), ("u", u), ("eta_next", eta_next)):
            rows[key].append(val)
        eta = eta_next
    arr = {k: np.array(v) for k, v in rows.items()}
    tr = ClosedLoopTrace(t=res.t[:N], x=res.x[:N], w=np.tile(W, (N, 1)), y=y,
                         u_prev=u_applied, eta=arr["eta"], u=arr["u"],
                         eta_next=arr["eta_next"], saturated=np.zeros(N, bool), ref=ref)
    # simulate's compiled loop and this CasADi step sum in other orders: bit-identical on the
    # file's round numbers, 3.0e-8 V apart with the model perturbed by 1e-14 (the rounding
    # of each product differs), within the bound (~2.6e-7 V)
    bu, _ = dobsym.roundoff_bound(ctrl, tr, "double")
    assert np.all(np.abs(arr["u"] - res.u_command[:N]) <= 2 * bu)  # simulate's controller
    return tr


def test_the_c_step_fed_simulate_measurements_agrees_with_python(job, servo_run, tmp_path):
    """The C step on the samples of dobsym.simulate (y, the applied input, the reference step
    at 0.5 s; absolute units at the C boundary) against the Python step replayed on the same
    samples: verify_c with that trace."""
    out, spec, ctrl = job
    # The C stays within the a priori round-off bound of the step on this trace (verify_c's
    # verdict): measured 4.1e-11 relative over 6 s (bound 1.75e-8); with the model matrices
    # perturbed by 1e-14, 1.35e-9 (bound 5.25e-7). The own-output replay this test used before
    # differed by 7.2e-12 here and by up to 7 V under the perturbation (an open loop fed its
    # own saturated output integrates any difference); a fixed 1e-12 failed on other CPUs.
    v = verify_c(ctrl, tmp_path / "c", name="servo", trace=_replay(ctrl, servo_run, 6000),
                 cflags=STRICT + " -O2")
    print(f"C vs Python on 6 s of simulate's samples: max rel {v.max_rel_diff:.3g}, bound "
          f"{v.bound_rel:.3g}")
    assert v.steps == 6000 and np.all(v.c.rc == 0)
    assert np.all(np.abs(v.c.u - v.trace.u) <= v.bound_u)
    assert np.all(np.abs(v.c.eta - v.trace.eta_next) <= v.bound_eta)
    # the bound is informative: 1.05e-6 relative over these 6 s with the model perturbed by
    # 1e-14 (the product roundings count), so an error of 1e-5 would be caught
    assert v.passed and v.max_rel_diff <= v.tolerance_rel < 1e-5
    assert np.max(np.abs(v.trace.ref)) == RHO  # the trace had the reference step


def test_the_report_has_a_reference_step_section(job):
    out, spec, ctrl = job
    text = (out / "report.md").read_text()
    assert "## Reference tracking" in text and "![reference step response](reference.png)" \
        in text
    assert (out / "reference.png").stat().st_size > 1000
    d = json.loads((out / "design.json").read_text())
    # the cost runs are regulation runs (rho = 0): the same cost as the controller without
    # a reference input
    from dobsym.job._job import _cost_run

    spec0 = parse_design(_servo_data(drop_reference=True), source="x", name="x")
    from dobsym.job._job import _compute

    ch0 = _compute(spec0)[0]["sampled"]
    assert d["comparison"]["sampled"]["cost"] == pytest.approx(
        _cost_run(ch0, spec0, d["comparison"]["sampled"]["cost_run"]["steps"]), rel=1e-12)


def _servo_data(drop_reference=False, **changes):
    import tomllib

    data = tomllib.loads(SERVO_TEXT)
    if drop_reference:
        del data["reference"]
    for k, v in changes.items():
        if v is None:
            data["reference"].pop(k, None)
        else:
            data["reference"][k] = v
    return data


def test_derivatives_kind_takes_rho_and_its_derivative(tmp_path, capsys):
    text = SERVO_TEXT.replace('kind = "filter"', 'kind = "derivatives"').replace(
        "bandwidth = 20.0 ", "# ")
    path = tmp_path / "servo_d.toml"
    path.write_text(text)
    out = tmp_path / "o"
    rc, _, err = _run([str(path), "--out", str(out), "--verify"], capsys)
    assert rc == 0, err
    d = json.loads((out / "design.json").read_text())
    assert d["reference"]["kind"] == "derivatives" and d["reference"]["c_reference_size"] == 2
    assert d["verification"]["passed"]
    readme = (out / "c" / "README.md").read_text()
    good = re.findall(r"^printf '([^']*)\\n' \| \./(\S+)", readme, flags=re.M)[0][0]
    assert len(good.split()) == 2 + 2  # y (angle, current), then rho and rho'


BAD = {
    "track out of range": ("track = [0]", "track = [1]",
                           r"reference.track: must be distinct indices of z in 0 \.\.\. 0"),
    "track repeated": ("track = [0]", "track = [0, 0]", r"reference.track: must be distinct"),
    "track empty": ("track = [0]", "track = []", r"reference.track: must be a non-empty array"),
    "track not ints": ("track = [0]", 'track = ["angle"]',
                       r"reference.track: must be a non-empty array of integer indices"),
    "kind": ('kind = "filter"', 'kind = "lowpass"',
             r"reference.kind: must be one of 'filter', 'derivatives'; got 'lowpass'"),
    "no bandwidth": ("bandwidth = 20.0 ", "# ", r"reference.bandwidth: missing required key"),
    "bandwidth <= 0": ("bandwidth = 20.0", "bandwidth = -1.0",
                       r"reference.bandwidth: must be finite and > 0"),
    "bandwidth over pi/Ts": ("bandwidth = 20.0", "bandwidth = 4000.0",
                             r"reference.bandwidth: must be below pi / sampling.Ts = 3141.59"),
    "order": ("bandwidth = 20.0", "bandwidth = 20.0\norder = 2",
              r"reference.order: must be design.r = 1 .*; got 2"),
    "bandwidth with derivatives": ('kind = "filter"', 'kind = "derivatives"',
                                   r'reference.bandwidth: only applies with kind = "filter"'),
    "unknown key": ("track = [0]", "tracks = [0]",
                    r"reference.tracks: unknown key .*did you mean 'track'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_reference_entries_exit_2_with_one_line(case, tmp_path, capsys):
    old, new, message = BAD[case]
    assert old in SERVO_TEXT
    path = tmp_path / "bad.toml"
    path.write_text(SERVO_TEXT.replace(old, new, 1))
    rc, stdout, err = _run([str(path), "--out", str(tmp_path / "out")], capsys)
    assert rc == 2 and stdout == "", err
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1 and lines[0].startswith("dobsym design: "), err
    assert re.search(message, lines[0]), lines[0]
    assert not (tmp_path / "out").exists()


def test_reference_with_a_delay_is_refused(tmp_path, capsys):
    osc = (CODEGEN / "delayed_oscillator.toml").read_text()
    path = tmp_path / "osc_ref.toml"
    path.write_text(osc + '\n[reference]\nkind = "derivatives"\n')
    rc, _, err = _run([str(path), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2
    assert re.search(r"reference: only for a model without input delay", err.strip()), err


def test_format_md_documents_the_reference_keys():
    fmt = (CODEGEN / "FORMAT.md").read_text()
    assert "## `[reference]`" in fmt
    for key in ("track", "kind", "bandwidth", "order"):
        assert f"| `{key}` |" in fmt, key
    assert "pi / Ts" in fmt and "dc_motor_servo" in fmt


def test_track_selects_entries_of_z(tmp_path):
    """Cz = [angle; speed], track = [0]: the angle only: Sr = [[1], [0]] (n_rho = 1), the
    speed stays a regulated output; the C takes one reference number, and a unit step of it
    settles the angle at 1 and the speed at 0 (the design model is type 1 in the angle)."""
    from dobsym.job._job import run_design

    data = _servo_data()
    data["model"]["Cz"] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    spec = parse_design(data, source=str(tmp_path / "two.toml"), name="two")
    assert spec.selection().tolist() == [[1.0], [0.0]]
    res = run_design(spec, tmp_path / "out")
    assert res.design.Sr.tolist() == [[1.0], [0.0]] and res.controller.reference_size == 1
    assert res.package.nr == 1
    from dobsym.job._report import reference_step

    tr = reference_step(res.controller, 0, 30000)  # 30 s: the slowest mode is |z| = 0.99904
    z = tr.x @ spec.model.Cz.T
    assert abs(z[-1, 0] - 1.0) <= 1e-6 and abs(z[-1, 1]) <= 1e-6
    data["reference"]["track"] = [2]
    with pytest.raises(dobsym.ModelError, match=r"reference.track: .* in 0 \.\.\. 1 \(n_z = 2"):
        parse_design(data)
