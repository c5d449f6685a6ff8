"""Tests of dobsym.deploy._codegen: generated C vs the Python/CasADi step (issue 8)."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dobsym
from dobsym.deploy import _codegen as codegen
from dobsym.deploy import _verify as verify
from dobsym.examples.glucose_study import GLUCOSE_MEALS, meal_appearance
from dobsym.observer import ESO

pytestmark = [pytest.mark.numerics,  # C vs Python: also under the round-off harness
              pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                 reason="needs gcc and make")]

# thesis Sec. 3.5.3: ESO gain of the MAGLEV study, poles "approximately at s = -20"
MAGLEV_L = np.array([
    [75.98, -634.9, 9.207e-4], [-1.96, 80.75, 1308], [0.001644, -0.9928, 80.7],
    [2464, -0.1201, 0.05615], [0.1273, 2464, -0.8936], [0.09981, 0.5729, 2461],
    [33670, -2.195, 1.155], [2.875, 33680, -15.43], [2.044, 14.36, 33620],
    [1.739e05, -13.21, 8.021], [21.61, 1.74e05, -86.04], [14.13, 117, 1.735e05],
])
# thesis Sec. 3.6.1: ESO gain of the glucose study (Lemma 3.4.1, disk of radius 0.5)
GLUCOSE_L = np.array([[2.55e-9], [-4.34e-9], [1.34e-9], [0.935], [0.497], [0.157], [0.0255]])


@pytest.fixture(scope="module")
def maglev_ctrl(maglev_case, maglev_design):
    # thesis Sec. 3.5: r = 2; discrete at 1 kHz (ZOH)
    return dobsym.controller(maglev_design, ESO(maglev_case.model, 2), MAGLEV_L, Ts=1e-3)


@pytest.fixture(scope="module")
def glucose_ctrl(glucose_case, glucose_design):
    # thesis Sec. 3.6: r = 2, T = 5 min, FOH on y, u_I >= 0 (u >= -u_I(0) in deviations)
    return dobsym.controller(glucose_design, ESO(glucose_case.model, 2), GLUCOSE_L, Ts=5.0,
                             method="foh", u_min=-glucose_case.u_op)


@pytest.fixture(scope="module")
def glucose_trace(glucose_ctrl):
    meals = [(day * 1440 + t, g) for day in range(4) for t, g in GLUCOSE_MEALS]
    return verify.record_trace(glucose_ctrl, 1000,
                                disturbance=lambda t: [meal_appearance(t, meals)])


@pytest.fixture(scope="module")
def maglev_pkg(maglev_ctrl, tmp_path_factory):
    pkg = dobsym.generate_c(maglev_ctrl, tmp_path_factory.mktemp("maglev"), name="maglev")
    verify._make(pkg, "all", cflags=codegen.STRICT_CFLAGS, cc="gcc", make="make")
    return pkg


def test_thesis_gains_are_stable(maglev_ctrl, glucose_ctrl):
    # Sec. 3.5.3: poles near -20; Sec. 3.6.1: inside the disk of radius 0.5
    pm = np.linalg.eigvals(maglev_ctrl.eso.A - MAGLEV_L @ maglev_ctrl.eso.C)
    assert np.all(pm.real < 0) and np.all(np.abs(pm + 20) < 5.0)  # measured: within 4.85
    pg = np.linalg.eigvals(glucose_ctrl.eso.A - GLUCOSE_L @ glucose_ctrl.eso.C)
    assert np.all(pg.real < 0) and np.all(np.abs(pg) <= 0.5)


# ----------------------------------------------------------------------------- agreement


@pytest.mark.parametrize("case", ["maglev", "glucose"])
def test_double_within_the_roundoff_bound_over_1000_steps(case, request, tmp_path,
                                                          glucose_trace):
    ctrl = request.getfixturevalue(f"{case}_ctrl")
    trace = glucose_trace if case == "glucose" else None
    v = dobsym.verify_c(ctrl, tmp_path, steps=1000, name=case, trace=trace)
    assert v.steps == 1000
    assert v.cflags == "-std=c99 -Wall -Wextra -pedantic -Werror -O2"
    assert "-Werror" in v.build_log and "warning" not in v.build_log.lower()
    # the verdict rests on the a priori bound of this trace (numpy's BLAS on the Python side
    # rounds differently on other CPUs), entry by entry, never on a fixed constant
    assert v.passed and v.safety == 2.0
    du = np.abs(v.c.u - v.trace.u)
    de = np.abs(v.c.eta - v.trace.eta_next)
    assert np.all(du <= v.safety * v.bound_u) and np.all(de <= v.safety * v.bound_eta)
    assert v.max_rel_diff <= v.tolerance_rel == v.safety * v.bound_rel
    # the bound is informative: a relative error of 1e-6 would be caught
    assert v.bound_rel < 1e-6
    # the trace is a genuine closed loop: the controller moves
    assert np.abs(v.trace.u).max() > 0 and np.abs(v.trace.x).max() > 0


@pytest.mark.numerics
@pytest.mark.parametrize(("factor", "refused"), [(1e-6, True), (4e-16, False)])
def test_verify_refuses_a_c_step_off_by_more_than_the_bound(maglev_ctrl, tmp_path, monkeypatch,
                                                             factor, refused):
    # A planted error in the shipped C: u scaled by (1 + factor). 1e-6 relative is far above
    # the trace's round-off bound (~1e-9 relative) and must be refused; 2 ulp (4e-16) is
    # round-off and must pass: the bound can fail, and does not fail on round-off.
    real = verify.generate_c

    def planted(*args, **kw):
        pkg = real(*args, **kw)
        src = pkg.out_dir / f"{pkg.name}.c"
        text = src.read_text()
        assert text.count("u[i] = u_new[i];") == 1
        src.write_text(text.replace("u[i] = u_new[i];", f"u[i] = u_new[i] * (1.0 + {factor!r});"))
        return pkg

    monkeypatch.setattr(verify, "generate_c", planted)
    v = dobsym.verify_c(maglev_ctrl, tmp_path, steps=300, name="maglev")
    assert v.passed is (not refused)
    if refused:
        assert np.max(np.abs(v.c.u - v.trace.u) - v.safety * v.bound_u) > 0
        assert v.max_rel_diff > v.tolerance_rel


@pytest.mark.parametrize("case", ["maglev", "glucose"])
def test_float_within_reported_bound(case, request, tmp_path, glucose_trace):
    ctrl = request.getfixturevalue(f"{case}_ctrl")
    trace = glucose_trace if case == "glucose" else None
    v = dobsym.verify_c(ctrl, tmp_path, steps=1000, name=case, precision="float", trace=trace)
    assert v.package.precision == "float"
    assert "typedef float" in (tmp_path / f"{case}.h").read_text()
    assert v.passed
    du = np.abs(v.c.u - v.trace.u)
    de = np.abs(v.c.eta - v.trace.eta_next)
    assert np.all(du <= v.bound_u) and np.all(de <= v.bound_eta)
    # a float build really rounds (differs from double) and the bound is informative
    assert 1e-9 < v.max_rel_diff <= v.bound_rel < 1.0
    assert v.tolerance_rel == v.safety * v.bound_rel


def test_glucose_limits_applied_inside_the_step(glucose_ctrl, glucose_trace, glucose_case,
                                                tmp_path):
    v = dobsym.verify_c(glucose_ctrl, tmp_path, name="glucose", trace=glucose_trace)
    assert v.saturated_steps > 10  # the scenario drives u_I to 0 after the boluses
    u_min = -glucose_case.u_op[0]
    assert np.all(v.c.u >= u_min)
    sat = v.trace.saturated
    np.testing.assert_array_equal(v.c.u[sat, 0], np.full(sat.sum(), u_min))


def test_generated_from_the_controller_step(maglev_ctrl, maglev_pkg):
    assert maglev_pkg.function == maglev_ctrl.step.name()
    assert maglev_pkg.n_instructions == maglev_ctrl.step.n_instructions()
    src = (maglev_pkg.out_dir / "maglev_casadi.c").read_text()
    assert "automatically generated by CasADi" in src
    assert f"int {maglev_ctrl.step.name()}(const casadi_real** arg" in src
    names = {p.name for p in maglev_pkg.files}
    assert names == {"Makefile", "README.md", "main.c", "maglev.c", "maglev.h",
                     "maglev_casadi.c"}
    header = (maglev_pkg.out_dir / "maglev.h").read_text()
    assert "#define MAGLEV_NX 12" in header and "#define MAGLEV_NY 3" in header


# ----------------------------------------------------------------------------- memory


def test_no_heap_no_static_mutable_state(maglev_pkg):
    for f in ("maglev.c", "maglev_casadi.c"):
        text = (maglev_pkg.out_dir / f).read_text()
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), f
    verify._make(maglev_pkg, "lib", cflags=codegen.STRICT_CFLAGS, cc="gcc", make="make")
    nm = subprocess.run(["nm", str(maglev_pkg.out_dir / "maglev.o")], capture_output=True,
                        text=True, check=True).stdout
    kinds = {line.split()[-2] for line in nm.splitlines() if len(line.split()) >= 2}
    assert not kinds & {"b", "B", "d", "D", "C"}, nm  # no writable data, no bss
    exported = {line.split()[-1] for line in nm.splitlines() if line.split()[-2] == "T"}
    assert exported == {"maglev_init", "maglev_step", "maglev_set_applied_input"}


def _valgrind(cmd, text):
    proc = subprocess.run(["valgrind", "--error-exitcode=99", "--leak-check=full", *cmd],
                          input=text, capture_output=True, text=True, timeout=300)
    allocs = re.search(r"total heap usage: ([\d,]+) allocs", proc.stderr)
    return proc, int(allocs.group(1).replace(",", ""))


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="needs valgrind")
def test_example_under_valgrind_zero_errors_and_no_allocation_per_step(maglev_pkg):
    exe = str(maglev_pkg.out_dir / "maglev_example")
    rng = np.random.default_rng(1)
    short = "\n".join(" ".join(f"{v:.6g}" for v in row) for row in rng.normal(size=(10, 3)))
    long_rows = rng.normal(size=(1000, 3))
    long_rows[500] = np.nan  # the error path runs too
    long = "\n".join(" ".join(repr(float(v)) for v in row) for row in long_rows)
    p1, a1 = _valgrind([exe], short + "\n")
    p2, a2 = _valgrind([exe], long + "\n")
    for p in (p1, p2):
        assert p.returncode == 0, p.stderr[-2000:]
        assert "ERROR SUMMARY: 0 errors" in p.stderr
    assert len(p2.stdout.splitlines()) == 1000
    assert a1 == a2  # the heap use of the program does not grow with the number of steps
    assert "step 500: error 1" in p2.stderr


def test_harness_with_asan_ubsan_zero_errors(glucose_ctrl, glucose_trace, tmp_path):
    flags = "-std=c99 -Wall -Wextra -pedantic -Werror -O1 -g -fsanitize=address,undefined " \
            "-fno-sanitize-recover=all -fno-omit-frame-pointer"
    pkg = dobsym.generate_c(glucose_ctrl, tmp_path, name="glucose")
    y = np.array(glucose_trace.y)
    y[[100, 101]] = [[np.inf], [np.nan]]
    run = verify.run_c(pkg, y, cflags=flags)  # any sanitizer report aborts -> CBuildError
    assert run.rc.tolist().count(1) == 2 and len(run.rc) == 1000


# ----------------------------------------------------------------------------- NaN / Inf


def _expected_with_faults(ctrl, y, u_applied=None):
    """The documented behaviour: a non-finite sample leaves the state as is and holds u."""
    eta = np.zeros(ctrl.eso.l)
    u_prev = np.zeros(ctrl.eso.m)
    rc, us, etas = [], [], []
    for k, yk in enumerate(y):
        if u_applied is not None and np.all(np.isfinite(u_applied[k])):
            u_prev = u_applied[k]
        if np.all(np.isfinite(yk)):
            e, u = (np.asarray(v).reshape(-1) for v in ctrl.step(eta, yk, u_prev))
            eta, u_prev = e, u
            rc.append(0)
        else:
            rc.append(1)
        us.append(u_prev)
        etas.append(eta)
    return np.array(rc), np.array(us), np.array(etas)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_nonfinite_measurement_keeps_state_and_holds_u(maglev_ctrl, tmp_path, precision):
    tr = verify.record_trace(maglev_ctrl, 60)
    y = np.array(tr.y)
    y[20, 1] = np.nan
    y[21, 0] = np.inf
    y[40, 2] = -np.inf
    pkg = dobsym.generate_c(maglev_ctrl, tmp_path, name="maglev", precision=precision)
    run = verify.run_c(pkg, y)
    rc, u, eta = _expected_with_faults(maglev_ctrl, y)
    np.testing.assert_array_equal(run.rc, rc)
    assert rc.tolist().count(1) == 3
    # held input and untouched state at the faulty samples
    np.testing.assert_array_equal(run.u[20], run.u[19])
    np.testing.assert_array_equal(run.u[21], run.u[19])
    np.testing.assert_array_equal(run.eta[21], run.eta[19])
    rtol = 1e-12 if precision == "double" else 1e-3
    scale_u = np.abs(u).max()
    scale_e = np.abs(eta).max(axis=0)
    assert np.all(np.abs(run.u - u) <= rtol * scale_u)
    assert np.all(np.abs(run.eta - eta) <= rtol * scale_e)


def test_nonfinite_applied_input_is_refused(maglev_ctrl, tmp_path):
    tr = verify.record_trace(maglev_ctrl, 30)
    ua = np.array(tr.u_prev)
    ua[10] = np.nan
    pkg = dobsym.generate_c(maglev_ctrl, tmp_path, name="maglev")
    run = verify.run_c(pkg, tr.y, u_applied=ua)
    rc, u, eta = _expected_with_faults(maglev_ctrl, tr.y, ua)
    assert np.all(run.rc == 0)
    np.testing.assert_allclose(run.u, u, rtol=1e-12, atol=1e-12 * np.abs(u).max())
    np.testing.assert_allclose(run.eta, eta, rtol=1e-12, atol=1e-9)


# ----------------------------------------------------------------------------- property


@settings(max_examples=4, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), r=st.integers(0, 1),
       precision=st.sampled_from(["double", "float"]))
def test_random_systems_agree_within_bound(seed, r, precision, tmp_path):
    import scipy.signal

    rng = np.random.default_rng(seed)
    n = 2
    model = dobsym.DisturbedModel(A=rng.normal(size=(n, n)), Bu=rng.normal(size=(n, 1)),
                                  Bw=rng.normal(size=(n, 1)), Cy=np.eye(n))
    eso = ESO(model, r)
    poles = -1.0 - np.arange(eso.l) * 0.3
    L = scipy.signal.place_poles(eso.A.T, eso.C.T, poles).gain_matrix.T
    K = rng.normal(size=(1, eso.l))
    # a random K: the loop may be unstable (the limits bound the trace); certify=False is
    # the opt-out of the sampled-loop certificate (issue 13), the round-off is what is tested
    ctrl = dobsym.controller(K, eso, L, Ts=0.05, u_min=-2.0, u_max=2.0, certify=False)
    trace = verify.record_trace(ctrl, 200, x0=rng.normal(size=n))
    v = dobsym.verify_c(ctrl, tmp_path / f"s{seed}{r}{precision}", trace=trace,
                        precision=precision, name="rnd")
    assert v.passed
    assert np.all(np.abs(v.c.u - trace.u) <= v.bound_u)
    assert np.all(np.abs(v.c.eta - trace.eta_next) <= v.bound_eta)


# ----------------------------------------------------------------------------- bad input


def test_bad_inputs(maglev_ctrl, maglev_case, maglev_design, tmp_path):
    cont = dobsym.controller(maglev_design, ESO(maglev_case.model, 2), MAGLEV_L)
    with pytest.raises(ValueError, match="needs a sampled controller"):
        dobsym.generate_c(cont, tmp_path)
    with pytest.raises(TypeError, match="controller must be a dobsym Controller"):
        dobsym.generate_c(maglev_design, tmp_path)
    with pytest.raises(ValueError, match="name must be a C identifier"):
        dobsym.generate_c(maglev_ctrl, tmp_path, name="2fast")
    with pytest.raises(ValueError, match="name must not be a C keyword"):
        dobsym.generate_c(maglev_ctrl, tmp_path, name="static")
    with pytest.raises(ValueError, match="precision must be one of 'double', 'float'"):
        dobsym.generate_c(maglev_ctrl, tmp_path, precision="half")
    with pytest.raises(ValueError, match="steps must be a non-negative integer"):
        verify.record_trace(maglev_ctrl, 2.5)
    tr = verify.record_trace(maglev_ctrl, 5)
    bad = verify.ClosedLoopTrace(**{**tr.__dict__, "y": np.full_like(tr.y, np.nan)})
    with pytest.raises(ValueError, match="the trace must be finite"):
        dobsym.verify_c(maglev_ctrl, tmp_path, trace=bad)
    pkg = dobsym.generate_c(maglev_ctrl, tmp_path, name="maglev")
    with pytest.raises(ValueError, match="y must have 3 columns"):
        verify.run_c(pkg, np.zeros((4, 2)))
    with pytest.raises(dobsym.CBuildError, match="was not found"):
        dobsym.verify_c(maglev_ctrl, tmp_path, steps=3, cc="no-such-compiler-xyz")
    with pytest.raises(dobsym.CBuildError, match="failed"):
        verify.run_c(pkg, np.zeros((2, 3)), cflags="-std=c99 -fno-such-option-xyz")
