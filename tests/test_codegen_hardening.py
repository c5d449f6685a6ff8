"""Hardening of the generated C (issue 12): recovery from a huge input, names that would break
the package, and the example program / README against the user's plant."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

import dobsym
from dobsym.deploy import _codegen as codegen
from dobsym.deploy import _verify as verify
from dobsym.errors import ModelError
from dobsym.observer import ESO

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="needs gcc and make")

K_FSA = np.array([[-45.0, -18.0]])  # thesis (5.19)


@pytest.fixture(scope="module")
def predictor_ctrl():
    # thesis Sec. 5.4: delayed oscillator, h = Dt = 0.5, r = 3, Ts = 0.05; a sampled ESO gain
    # with every pole at -3 and FOH on y (a stable sampled loop, as in test_predictor_controller)
    case = dobsym.examples.delayed_oscillator(delay=0.5, Omega=0.5)
    eso = ESO(case.model, 3)
    return dobsym.predictor_controller(dobsym.dobp(case.model, 0.5, r=3), eso, eso.bandwidth(3.0),
                                       K_FSA, Ts=0.05, method="foh")


@pytest.fixture(scope="module")
def plain_ctrl(maglev_case, maglev_design):
    # thesis Sec. 3.5: r = 2, 1 kHz; every ESO pole at -20 (Sec. 3.5.3: "approximately -20")
    eso = ESO(maglev_case.model, 2)
    return dobsym.controller(maglev_design, eso, eso.bandwidth(20.0), Ts=1e-3)


@pytest.fixture(scope="module")
def glucose_ctrl(glucose_case, glucose_design):
    eso = ESO(glucose_case.model, 2)
    return dobsym.controller(glucose_design, eso, eso.bandwidth(0.05), Ts=5.0,
                             u_min=-glucose_case.u_op)


@pytest.fixture(params=["predictor", "plain"])
def ctrl(request):
    return request.getfixturevalue(f"{request.param}_ctrl")


def _build(pkg, target="all"):
    return verify._make(pkg, target, cflags=codegen.STRICT_CFLAGS, cc="gcc", make="make")


# ----------------------------------------------------------------------------- class 4: freeze


def _admissible(v, bound):
    return bool(np.all(np.isfinite(v)) and np.all(np.abs(v) <= bound))


def _expected(ctrl, pkg, y, u_applied=None, eta0=None, u_prev0=None):
    """The documented behaviour in Python: an input that is not finite (1) or beyond INPUT_MAX
    (3) is refused, an update beyond STATE_MAX (2) is not stored; the state is held."""
    eta = np.zeros(ctrl.state_size) if eta0 is None else np.asarray(eta0, dtype=float)
    u_prev = np.zeros(ctrl.eso.m) if u_prev0 is None else np.asarray(u_prev0, dtype=float)
    rc, us, etas = [], [], []
    for k, yk in enumerate(np.asarray(y, dtype=float)):
        if u_applied is not None and _admissible(u_applied[k], pkg.input_max):
            u_prev = np.asarray(u_applied[k], dtype=float)
        if not np.all(np.isfinite(yk)):
            rc.append(1)
        elif not _admissible(yk, pkg.input_max):
            rc.append(3)
        else:
            with np.errstate(all="ignore"):
                e, u = (np.asarray(v, dtype=float).reshape(-1) for v in ctrl.step(eta, yk, u_prev))
            if _admissible(e, pkg.state_max) and _admissible(u, pkg.state_max):
                eta, u_prev = e, u
                rc.append(0)
            else:
                rc.append(2)
        us.append(u_prev)
        etas.append(eta)
    return np.array(rc), np.array(us), np.array(etas)


def _assert_agrees(run, rc, u, eta, rtol=1e-12):
    np.testing.assert_array_equal(run.rc, rc)
    assert np.all(np.abs(run.u - u) <= rtol * np.abs(u).max(axis=0) + 1e-300)
    assert np.all(np.abs(run.eta - eta) <= rtol * np.abs(eta).max(axis=0) + 1e-300)


def test_state_bound_is_an_overflow_certificate(ctrl):
    # with the state and the inputs anywhere within STATE_MAX, the update stays finite
    step = ctrl.step
    S = codegen._limits(step, "double", None)[1]
    top = codegen._REALMAX["double"] / 2
    assert codegen._magnitude_bound(step, S) <= top
    assert codegen._magnitude_bound(step, 1.2 * S) > top  # and tight (two digits)
    rng = np.random.default_rng(0)
    for _ in range(20):
        signs = [rng.choice([-1.0, 1.0], size=n) for n in (ctrl.state_size, ctrl.eso.p,
                                                             ctrl.eso.m)]
        out = step(*(S * s for s in signs))
        assert all(np.all(np.isfinite(np.asarray(o))) for o in out)


def test_huge_applied_input_is_refused_and_the_step_resumes(ctrl, tmp_path):
    # before issue 12: set_applied_input(1e300) once, then every step failed until _init
    tr = verify.record_trace(ctrl, 120)
    pkg = dobsym.generate_c(ctrl, tmp_path, name="frz")
    ua = np.full((120, ctrl.eso.m), np.nan)  # NaN rows: refused, the step's own u stays
    ua[20] = 1e300
    ua[50] = -1e300
    ua[70] = 2.0 * pkg.input_max
    run = verify.run_c(pkg, tr.y, u_applied=ua, eta0=tr.eta[0], u_prev0=tr.u_prev[0])
    assert run.rc_applied[[20, 50, 70]].tolist() == [3, 3, 3]
    assert np.all(run.rc == 0)  # the steps after the refused input run normally
    _assert_agrees(run, *_expected(ctrl, pkg, tr.y, ua, tr.eta[0], tr.u_prev[0]))


@pytest.mark.parametrize("fault", ["plus", "minus", "alternating"])
def test_huge_measurement_is_refused_and_the_step_resumes(ctrl, fault, tmp_path):
    tr = verify.record_trace(ctrl, 150)
    pkg = dobsym.generate_c(ctrl, tmp_path, name="frz")
    y = np.array(tr.y)
    rows = {"plus": [30], "minus": [30], "alternating": list(range(30, 40))}[fault]
    sign = {"plus": [1.0], "minus": [-1.0], "alternating": [(-1.0) ** k for k in range(10)]}
    y[rows, 0] = 1e300 * np.array(sign[fault])
    run = verify.run_c(pkg, y, eta0=tr.eta[0], u_prev0=tr.u_prev[0])
    assert np.all(run.rc[rows] == 3) and np.all(np.delete(run.rc, rows) == 0)
    np.testing.assert_array_equal(run.eta[rows[-1]], run.eta[rows[0] - 1])  # state held
    _assert_agrees(run, *_expected(ctrl, pkg, y, None, tr.eta[0], tr.u_prev[0]))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_update_beyond_the_state_bound_is_never_stored(ctrl, sign, tmp_path):
    # input_max = STATE_MAX lets y = +-STATE_MAX through: the update is finite (the bound is an
    # overflow certificate) but leaves STATE_MAX; it is refused (2) and nothing is stored
    S = codegen._limits(ctrl.step, "double", None)[1]
    tr = verify.record_trace(ctrl, 100)
    pkg = dobsym.generate_c(ctrl, tmp_path, name="frz", input_max=S)
    assert pkg.state_max == pkg.input_max == S
    y = np.array(tr.y)
    y[[20, 21, 60]] = sign * S
    run = verify.run_c(pkg, y, eta0=tr.eta[0], u_prev0=tr.u_prev[0])
    assert run.rc[[20, 21, 60]].tolist() == [2, 2, 2]
    assert np.all(np.delete(run.rc, [20, 21, 60]) == 0)
    assert np.abs(run.eta).max() <= S
    _assert_agrees(run, *_expected(ctrl, pkg, y, None, tr.eta[0], tr.u_prev[0]))


def test_default_input_max_keeps_out_what_the_state_bound_alone_would_not(predictor_ctrl,
                                                                          tmp_path):
    # why INPUT_MAX sits far below STATE_MAX: y = 1e300 accepted (input_max = STATE_MAX) gives
    # a finite state of ~1e302 which the controller's own dynamics (fed back its u, y from a
    # recording) carry to STATE_MAX: error 2 at every later step, as documented, until _init.
    # With the default INPUT_MAX the sample is refused and the loop goes on unharmed.
    c = predictor_ctrl
    tr = verify.record_trace(c, 100)
    y = np.array(tr.y)
    y[20] = 1e300
    S = codegen._limits(c.step, "double", None)[1]
    wide = dobsym.generate_c(c, tmp_path / "wide", name="frz", input_max=S)
    run = verify.run_c(wide, y, eta0=tr.eta[0], u_prev0=tr.u_prev[0])
    assert run.rc[20] == 0 and np.all(run.rc[-20:] == 2)
    assert np.all(np.isfinite(run.eta)) and np.abs(run.eta).max() <= S
    pkg = dobsym.generate_c(c, tmp_path / "default", name="frz")
    run = verify.run_c(pkg, y, eta0=tr.eta[0], u_prev0=tr.u_prev[0])
    assert run.rc[20] == 3 and np.count_nonzero(run.rc) == 1


def test_float_build_refuses_and_resumes(predictor_ctrl, tmp_path):
    c = predictor_ctrl
    tr = verify.record_trace(c, 80)
    pkg = dobsym.generate_c(c, tmp_path, name="frz", precision="float")
    assert pkg.state_max < 3.4e38 and pkg.input_max < pkg.state_max
    y = np.array(tr.y)
    y[10, 1] = 1e300  # inf in float: error 1
    y[20, 0] = 1e30  # finite in float, beyond INPUT_MAX: error 3
    run = verify.run_c(pkg, y, eta0=tr.eta[0], u_prev0=tr.u_prev[0])
    assert run.rc[10] == 1 and run.rc[20] == 3
    assert np.all(np.delete(run.rc, [10, 20]) == 0)
    rc, u, eta = _expected(c, pkg, np.where(np.abs(y) > 3.4e38, np.inf, y), None, tr.eta[0],
                           tr.u_prev[0])
    _assert_agrees(run, rc, u, eta, rtol=1e-4)


def test_limits_documented_and_input_max_checked(plain_ctrl, tmp_path):
    pkg = dobsym.generate_c(plain_ctrl, tmp_path, name="lim")
    header = (tmp_path / "lim.h").read_text()
    readme = (tmp_path / "README.md").read_text()
    assert "#define LIM_ERR_RANGE 3" in header
    assert f"#define LIM_INPUT_MAX ((lim_real){pkg.input_max!r})" in header
    assert f"#define LIM_STATE_MAX ((lim_real){pkg.state_max:.2g})" in header
    assert "the next\n * admissible sample resumes" in header
    assert "`LIM_ERR_RANGE` (3)" in readme and "**Recovery.**" in readme
    _build(pkg)
    with pytest.raises(ModelError, match="input_max must not exceed the state bound"):
        dobsym.generate_c(plain_ctrl, tmp_path, name="lim", input_max=10 * pkg.state_max)
    with pytest.raises(ModelError, match="input_max must be finite and > 0"):
        dobsym.generate_c(plain_ctrl, tmp_path, name="lim", input_max=-1.0)


# ----------------------------------------------------------------------------- class 5: names


@pytest.mark.parametrize(("name", "why"), [
    ("_Bool", "C keyword"), ("_Complex", "C keyword"), ("_Imaginary", "C keyword"),
    ("_Alignas", "C keyword"), ("_Static_assert", "C keyword"), ("static", "C keyword"),
    ("while", "C keyword"), ("bool", "C keyword"), ("restrict", "C keyword"),
    ("__x", "must not start with '_'"), ("_X", "must not start with '_'"),
    ("_x", "must not start with '_'"), ("a__b", "must not contain '__'"),
    ("motor_", "must not contain '__' or end with '_'"),
    ("casadi_x", "must not start with 'casadi'"), ("CasADi", "must not start with 'casadi'"),
    ("main", "C library identifier"), ("isfinite", "C library identifier"),
    ("math", "C standard header"), ("stdio", "C standard header"), ("harness", "file names"),
])
def test_reserved_names_refused(plain_ctrl, name, why, tmp_path):
    out = tmp_path / "pkg"
    with pytest.raises(ModelError, match=rf"^name .*{re.escape(why)}.*{re.escape(repr(name))}"):
        dobsym.generate_c(plain_ctrl, out, name=name)
    assert not out.exists()  # refused before anything is written


@pytest.mark.parametrize(("kind", "name", "symbol"), [
    ("plain", "dobc", "dobc_step"), ("predictor", "dobp", "dobp_step"),
])
def test_names_colliding_with_the_casadi_step_refused(request, kind, name, symbol, tmp_path):
    c = request.getfixturevalue(f"{kind}_ctrl")
    assert c.step.name() == symbol
    with pytest.raises(ModelError, match=rf"name '{name}' makes the wrapper define {symbol}"):
        dobsym.generate_c(c, tmp_path / "pkg", name=name)
    assert not (tmp_path / "pkg").exists()


def test_collision_check_refuses_exactly_what_does_not_compile(plain_ctrl, monkeypatch,
                                                                tmp_path):
    # the root cause: <name>_step of the wrapper is CasADi's entry point dobc_step
    monkeypatch.setattr(codegen, "_check_collisions", lambda *a: None)
    pkg = dobsym.generate_c(plain_ctrl, tmp_path, name="dobc")
    with pytest.raises(dobsym.CBuildError, match="conflicting types for .dobc_step"):
        _build(pkg)


def test_underscore_names_trip_casadi_without_the_check(plain_ctrl, monkeypatch, tmp_path):
    # the root cause of the internal assertion: CasADi refuses '<name>_casadi' as a name
    monkeypatch.setattr(codegen, "check_c_name", lambda n: n)
    for name in ("_Bool", "__x", "motor_"):
        with pytest.raises(RuntimeError, match="check_name"):
            dobsym.generate_c(plain_ctrl, tmp_path / name, name=name)


@pytest.mark.parametrize(("kind", "name"), [
    ("plain", "dobp"), ("predictor", "dobc"), ("plain", "dobc_step"), ("plain", "Main"),
    ("plain", "x_1"), ("predictor", "Dobp"),
])
def test_neighbouring_names_generate_and_compile(request, kind, name, tmp_path):
    c = request.getfixturevalue(f"{kind}_ctrl")
    pkg = dobsym.generate_c(c, tmp_path, name=name)
    log = _build(pkg)
    assert "warning" not in log.lower()
    proc = subprocess.run([str(tmp_path / f"{name}_example")], input="0 " * c.eso.p + "\n",
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and len(proc.stdout.split()) == c.eso.m


# ----------------------------------------------------------------------------- class 8: README


def _readme_lines(tmp_path):
    text = (tmp_path / "README.md").read_text()
    return re.findall(r"^printf '([^']*)\\n' \| \./(\S+)", text, flags=re.M)


@pytest.mark.parametrize("kind", ["glucose", "predictor", "plain"])  # p = 1, 2, 3
def test_readme_input_line_matches_the_plant_and_main_rejects_extra(request, kind, tmp_path):
    c = request.getfixturevalue(f"{kind}_ctrl")
    p = c.eso.p
    assert p == {"glucose": 1, "predictor": 2, "plain": 3}[kind]
    pkg = dobsym.generate_c(c, tmp_path, name="rd")
    _build(pkg)
    (good, exe), (more, _) = _readme_lines(tmp_path)
    assert exe == "rd_example" and good.split() == ["0"] * p and len(more.split()) == p + 1

    def run(text):
        return subprocess.run([str(tmp_path / exe)], input=text, capture_output=True,
                              text=True, timeout=60)

    ok = run(good + "\n")
    assert ok.returncode == 0 and len(ok.stdout.split()) == c.eso.m
    for text, msg in [(more + "\n", f"line 1: expected {p} numbers, got more"),
                      (good + "\n" + good + " 7\n", f"line 2: expected {p} numbers, got more"),
                      (" ".join(["1"] * (p - 1)) + "\n", f"expected {p} numbers, got {p - 1}"),
                      (good + " abc\n", f"line 1: unexpected text after {p} numbers"),
                      ("1 " * 5000 + "\n", "line 1: longer than")]:
        bad = run(text)
        assert bad.returncode == 1 and msg in bad.stderr, (text[:40], bad.stderr)
    two = run(good + "\n" + good + "\n" + more + "\n")
    assert two.returncode == 1 and len(two.stdout.splitlines()) == 2  # stops at the bad line


@pytest.mark.parametrize("kind", ["glucose", "predictor", "plain"])
def test_readme_and_header_state_the_sampled_loop_certificate(request, kind, tmp_path):
    c = request.getfixturevalue(f"{kind}_ctrl")
    rho = c.sampled_loop().spectral_radius
    dobsym.generate_c(c, tmp_path, name="cert")
    verdict = "< 1: stable" if rho < 1 else ">= 1: NOT stable"
    line = f"Sampled loop with the design model: spectral radius {rho:.6g} ({verdict}"
    assert line in (tmp_path / "README.md").read_text()
    assert line in (tmp_path / "cert.h").read_text()
