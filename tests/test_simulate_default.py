"""The default integrator of dobsym.simulate (issue 14, item 4): RK4 with substeps chosen from
the plant's fastest mode, the step-doubling check, CVODES for stiff plants, compile="auto" and
the on-disk cache of the compiled loop."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import warnings

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym.examples.maglev_study import controllers, rail_sine_velocity
from dobsym.observer import ESO
from dobsym.simulation import _integrator, _jitcache

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc to JIT-compile with")

MAGLEV_KW = {"exogenous": rail_sine_velocity, "bounds": {2: (0.001, 0.05)}}


TOL = 1e-8  # the default's stated accuracy: rtol's default (simulation._integrator, simulate)


def _rel_error(x: np.ndarray, ref: np.ndarray) -> float:
    """The stated measure: each state's error relative to its largest magnitude over the run."""
    return float(np.max(np.abs(x - ref) / np.max(np.abs(ref), axis=0)))


def _scalar(a: float) -> ca.Function:
    """x' = -a x + u + d: one mode at -a."""
    x, u, d = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("d")
    return ca.Function("scalar", [x, u, d], [-a * x + u + d], ["x", "u", "d"], ["xdot"])


def _scalar_ctl(a: float, Ts: float = 0.01):
    model = dobsym.DisturbedModel([[-a]], [[1.0]], [[1.0]])
    design = dobsym.dobc(model, gamma=1.0, r=0)
    eso = ESO(model, 0)
    return dobsym.controller(design, eso, eso.bandwidth(20.0), Ts=Ts, certify=False)


def _sine(t):
    return ca.sin(3.0 * t)


# --------------------------------------------------------------------------------------------
# (a) accuracy of the default on MAGLEV
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["sampled", "continuous"])
def test_default_meets_its_tolerance_on_maglev(maglev_case, kind):
    # MAGLEV (thesis Sec. 3.5) under the sine rail of Fig. 3.2: the 1 kHz sampled r = 2 DOBC
    # and the continuous one; references independent of the default's choices: RK4 with 64
    # substeps (error ~ 64^-4 of the default's) and CVODES at rtol 1e-12
    if kind == "sampled":
        ctl, kw = controllers(maglev_case)["dobc_r2"], {"t_final": 3.0}
    else:
        ctl, kw = controllers(maglev_case, Ts=None)["dobc_r2"], {"t_final": 1.0, "dt": 1e-3}
    res = dobsym.simulate(maglev_case, ctl, **MAGLEV_KW, **kw)
    dg = res.diagnostics
    assert dg["integrator"].startswith("RK4") and "auto" in dg["integrator"]
    rk64 = dobsym.simulate(maglev_case, ctl, **MAGLEV_KW, **kw, integrator="rk", substeps=64)
    cv = dobsym.simulate(maglev_case, ctl, **MAGLEV_KW, **kw, integrator="cvodes", rtol=1e-12,
                         atol=1e-14)
    assert _rel_error(rk64.x, cv.x) < 1e-8  # the two references agree
    err = _rel_error(res.x, rk64.x)
    assert err < TOL
    assert _rel_error(res.x, cv.x) < TOL
    # the a-posteriori estimate is below the tolerance and not below the actual error
    assert err <= dg["error_estimate"] < TOL
    # the cost (2.9) integrated with the plant agrees too
    assert res.metrics["cost"] == pytest.approx(rk64.metrics["cost"], rel=1e-6)


def test_default_is_more_accurate_than_the_old_cvodes_default(maglev_case):
    # the complaint: CVODES at rtol 1e-8 / atol 1e-10 (the old default) is off by
    # ~1e-5 of the states' range here (measured 7.7e-6); the new default is below 1e-8
    ctl = controllers(maglev_case)["dobc_r2"]
    kw = {**MAGLEV_KW, "t_final": 2.0}
    ref = dobsym.simulate(maglev_case, ctl, **kw, integrator="rk", substeps=64)
    old = dobsym.simulate(maglev_case, ctl, **kw, integrator="cvodes")
    new = dobsym.simulate(maglev_case, ctl, **kw)
    assert _rel_error(new.x, ref.x) < TOL < _rel_error(old.x, ref.x)


# --------------------------------------------------------------------------------------------
# (b) the step-doubling check
# --------------------------------------------------------------------------------------------

def test_check_warns_when_substeps_are_forced_too_small():
    # a mode at -150 with Ts = 10 ms: h lambda = 1.5 per period, far outside RK4's accuracy
    a = 150.0
    plant, ctl = _scalar(a), _scalar_ctl(a)
    kw = {"t_final": 2.0, "x0": [1.0], "exogenous": _sine}
    with pytest.warns(RuntimeWarning, match=r"RK4 error estimate .* exceeds the tolerance rtol "
                                            r"= 1e-08 with 1 substeps .* pass substeps=") as rec:
        bad = dobsym.simulate(plant, ctl, substeps=1, **kw)
    assert rec[0].filename == __file__  # stacklevel=2
    ref = dobsym.simulate(plant, ctl, **kw, integrator="rk", substeps=200)
    assert _rel_error(bad.x, ref.x) > TOL  # the warning is warranted
    assert bad.diagnostics["error_estimate"] > TOL
    suggested = int(re.search(r"pass substeps=(\d+)", str(rec[0].message)).group(1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        good = dobsym.simulate(plant, ctl, **kw)  # the default: no warning
        fixed = dobsym.simulate(plant, ctl, substeps=suggested, **kw)  # nor with the hint
    assert good.diagnostics["error_estimate"] < TOL
    assert fixed.diagnostics["error_estimate"] < TOL
    assert _rel_error(good.x, ref.x) < TOL
    assert _rel_error(fixed.x, ref.x) < TOL


def test_default_runs_again_when_the_check_fails():
    # the unstable oscillator (5.18) under a 10 Hz DOBC: h |lambda| = 0.3 per period asks for
    # 10 substeps, whose estimate (4.6e-8: the open-loop mode grows) exceeds rtol; the
    # default runs again with more
    A = np.array([[0.0, 1.0], [-9.0, 3.0]])
    x, u, d = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("d")
    plant = ca.Function("osc", [x, u, d], [ca.mtimes(ca.DM(A), x) + ca.vertcat(0, u + d)])
    model = dobsym.DisturbedModel(A, [[0.0], [1.0]], [[0.0], [1.0]])
    eso = ESO(model, 1)
    ctl = dobsym.controller(dobsym.dobc(model, gamma=1.0, r=1), eso,
                            eso.place([-6, -7, -8, -9]).L, Ts=0.1, certify=False)
    kw = {"t_final": 3.0, "x0": [0.3, -0.1], "exogenous": [0.7]}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = dobsym.simulate(plant, ctl, **kw)
    dg = res.diagnostics
    assert dg["mode_substeps"] == 10
    assert "10 substeps gave an error estimate" in dg["integrator"]
    assert dg["substeps"] > 10 and dg["error_estimate"] <= TOL
    ref = dobsym.simulate(plant, ctl, **kw, integrator="rk", substeps=400)
    assert _rel_error(res.x, ref.x) < TOL


def test_default_falls_back_to_cvodes_where_rk4_loses_its_order():
    # a step in the input inside a period (t = 0.105): RK4's error there is O(h), more
    # substeps do not reach rtol, so the third run is CVODES's (no warning)
    plant, ctl = _scalar(20.0), _scalar_ctl(20.0)
    kw = {"t_final": 0.5, "x0": [0.0], "exogenous": lambda t: ca.if_else(t > 0.105, 1.0, 0.0)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = dobsym.simulate(plant, ctl, **kw)
    dg = res.diagnostics
    assert dg["integrator"].endswith("run again with CVODES"), dg["integrator"]
    assert dg["substeps"] is None
    cv = dobsym.simulate(plant, ctl, **kw, integrator="cvodes")
    np.testing.assert_array_equal(res.x, cv.x)


def test_check_is_a_sample_of_a_long_run(maglev_case):
    # a long run is checked on 64 + every 16th period, not on all of them
    ctl = controllers(maglev_case)["dobc_r2"]
    res = dobsym.simulate(maglev_case, ctl, **MAGLEV_KW, t_final=3.2, compile=False)
    assert res.diagnostics["check_periods"] == 64 + 3200 // 16
    short = dobsym.simulate(maglev_case, ctl, **MAGLEV_KW, t_final=0.05, compile=False)
    assert short.diagnostics["check_periods"] == 50  # all


@needs_gcc
def test_check_of_a_compiled_run_is_a_smaller_sample(maglev_case, monkeypatch):
    # the check runs in the virtual machine: 64 + every 128th period of a compiled run
    monkeypatch.setattr(_integrator, "_AUTO_JIT_WORK", 10)
    ctl = controllers(maglev_case)["dobc_r2"]
    res = dobsym.simulate(maglev_case, ctl, **MAGLEV_KW, t_final=3.2)
    assert res.diagnostics["compiled"]
    assert res.diagnostics["check_periods"] == 64 + 3200 // 128
    assert res.diagnostics["error_estimate"] < TOL


def test_explicit_methods_keep_their_meaning():
    plant, ctl = _scalar(1.0), _scalar_ctl(1.0)
    kw = {"t_final": 0.5, "x0": [1.0], "exogenous": _sine}
    rk = dobsym.simulate(plant, ctl, integrator="rk", **kw)
    assert rk.diagnostics["integrator"] == "RK4 (fixed step, 10 steps per period)"
    assert rk.diagnostics["error_estimate"] is None and not rk.diagnostics["compiled"]
    assert dobsym.IntegratorOptions(method="rk").compiler is None  # compile="auto": the VM
    cv = dobsym.simulate(plant, ctl, integrator="cvodes", **kw)
    assert cv.diagnostics["integrator"] == "CVODES (BDF, rtol=1e-08, atol=1e-10)"
    given = dobsym.simulate(plant, ctl, substeps=7, **kw)
    assert given.diagnostics["substeps"] == 7
    np.testing.assert_allclose(given.x, dobsym.simulate(plant, ctl, integrator="rk",
                                                        substeps=7, **kw).x, rtol=1e-13)


# --------------------------------------------------------------------------------------------
# (c) the substep choice
# --------------------------------------------------------------------------------------------

BOUND = (120 * TOL) ** 0.25  # the documented h |lambda| per substep at the default rtol


@pytest.mark.parametrize("a, Ts", [
    (1.0, 0.01),     # h |lambda| = 0.01 per period: the floor, 2
    (30.0, 0.01),    # 0.3 per period: 10
    (150.0, 0.01),   # 1.5: 46
    (6000.0, 1e-3),  # 6: 182 > 100 is stiff (below)
    (3000.0, 1e-3),  # 3: 91
])
def test_substeps_follow_the_fastest_mode(a, Ts):
    # the smallest n >= 2 with (Ts / n) |lambda|_max <= (120 rtol)^(1/4), lambda = -a
    res = dobsym.simulate(_scalar(a), _scalar_ctl(a, Ts), t_final=50 * Ts, x0=[1.0],
                          exogenous=_sine)
    dg = res.diagnostics
    assert dg["mode_rate"] == pytest.approx(a * Ts, rel=1e-12)
    want = max(2, math.ceil(a * Ts / BOUND))
    assert dg["mode_substeps"] == (want if want <= 100 else None)
    if want <= 100:
        assert f"RK4 (fixed step, {want} steps per period)" in dg["integrator"]
        assert dg["substeps"] >= want and dg["error_estimate"] <= TOL
    else:
        assert "auto: stiff plant" in dg["integrator"]


def test_fastest_mode_of_a_continuous_controller_counts():
    # a continuous loop integrates the ESO with the plant: its poles choose the substeps
    model = dobsym.DisturbedModel([[-1.0]], [[1.0]], [[1.0]])
    design = dobsym.dobc(model, gamma=1.0, r=0)
    eso = ESO(model, 0)
    slow = dobsym.controller(design, eso, eso.bandwidth(10.0))
    fast = dobsym.controller(design, eso, eso.bandwidth(200.0))
    kw = {"t_final": 1.0, "dt": 0.01, "x0": [1.0]}
    rates, subs = [], []
    for ctl in (slow, fast):
        dg = dobsym.simulate(_scalar(1.0), ctl, **kw).diagnostics
        rates.append(dg["mode_rate"])
        subs.append(dg["substeps"])
        # independently: the Jacobian of [x; eta]' = [-x + K eta; F eta + Bu K eta + L x]
        K, F = np.asarray(ctl.K), np.asarray(ctl.eso.A - ctl.L @ ctl.eso.C)
        J = np.block([[np.array([[-1.0]]), K], [np.asarray(ctl.L), F + ctl.eso.Bu @ K]])
        # (the ESO's double pole is defective: its eigenvalues are known to ~sqrt(eps))
        assert dg["mode_rate"] == pytest.approx(0.01 * np.max(np.abs(np.linalg.eigvals(J))),
                                                rel=1e-6)
    assert subs[0] == math.ceil(rates[0] / BOUND)  # the ESO's double pole at -10
    assert subs[1] == math.ceil(rates[1] / BOUND) > 3 * subs[0]  # its poles near -200


def test_stiff_plant_falls_back_to_cvodes():
    # a mode at -1e8 with Ts = 10 ms: RK4 would need 1e7 substeps
    a = 1e8
    res = dobsym.simulate(_scalar(a), _scalar_ctl(1.0), t_final=0.1, x0=[1.0],
                          exogenous=_sine, rtol=1e-10, atol=1e-12)
    dg = res.diagnostics
    assert dg["integrator"].startswith("CVODES (BDF, rtol=1e-10, atol=1e-12); auto: stiff")
    assert dg["substeps"] is None and dg["error_estimate"] is None and not dg["compiled"]
    # the quasi-static plant x = (u + d) / a
    assert np.max(np.abs(res.x[1:, 0])) < 1e-6


# --------------------------------------------------------------------------------------------
# compile="auto" and (d) the on-disk cache
# --------------------------------------------------------------------------------------------

@needs_gcc
def test_auto_compiles_long_runs_only(monkeypatch):
    plant, ctl = _scalar(2.0), _scalar_ctl(2.0)
    kw = {"t_final": 1.0, "x0": [1.0], "exogenous": _sine}
    short = dobsym.simulate(plant, ctl, **kw)
    assert not short.diagnostics["compiled"]
    assert short.diagnostics["jit"].startswith("short run")
    monkeypatch.setattr(_integrator, "_AUTO_JIT_WORK", 10)
    long = dobsym.simulate(plant, ctl, **kw)
    assert long.diagnostics["compiled"]
    assert long.diagnostics["jit"] in ("built", "disk cache", "process cache")
    np.testing.assert_allclose(long.x, short.x, rtol=1e-12, atol=1e-14)


def test_auto_compile_failure_is_silent(monkeypatch):
    # a compiler that fails (``false``): no warning, the virtual machine, the reason in
    # diagnostics; an explicit compile= keeps its warning (tests/test_simulate.py)
    monkeypatch.setenv("CC", "false")
    monkeypatch.setattr(_integrator, "_AUTO_JIT_WORK", 10)
    plant, ctl = _scalar(3.0), _scalar_ctl(3.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = dobsym.simulate(plant, ctl, t_final=1.0, x0=[1.0])
    assert not res.diagnostics["compiled"]
    assert "'false' failed" in res.diagnostics["jit"]


_CHILD = """
import json, casadi as ca, dobsym
from dobsym.observer import ESO
x, u, d = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("d")
plant = ca.Function("p", [x, u, d], [-{a} * x + u + d], ["x", "u", "d"], ["xdot"])
model = dobsym.DisturbedModel([[-{a}]], [[1.0]], [[1.0]])
eso = ESO(model, 0)
ctl = dobsym.controller(dobsym.dobc(model, gamma=1.0, r=0), eso, eso.bandwidth(20.0), Ts=0.01,
                        certify=False)
res = dobsym.simulate(plant, ctl, t_final=1.0, x0=[1.0], integrator="rk", substeps=3,
                      compile=True)
print(json.dumps({{k: res.diagnostics[k] for k in ("compiled", "jit", "compile_time")}}))
print(json.dumps(res.x[-1].tolist()))
"""


def _child(cache, a: float = 2.0) -> tuple[dict, list]:
    env = {**os.environ, "DOBSYM_CACHE": str(cache)}
    out = subprocess.run([sys.executable, "-c", _CHILD.format(a=a)], capture_output=True,
                         text=True, env=env, check=True, timeout=300).stdout.splitlines()
    return json.loads(out[-2]), json.loads(out[-1])


def _entries(cache) -> list[str]:
    names = sorted(os.listdir(cache))
    assert all(re.fullmatch(r"loop-[0-9a-f]{64}\.so", n) for n in names), names
    return names


@needs_gcc
def test_disk_cache_serves_a_second_process(tmp_path):
    cache = tmp_path / "cache"  # created by dobsym
    first, x_first = _child(cache)
    assert first["compiled"] and first["jit"] == "built" and first["compile_time"] > 0
    names = _entries(cache)  # only dobsym's file: no build folder, source or object left
    assert len(names) == 1
    second, x_second = _child(cache)
    assert second == {"compiled": True, "jit": "disk cache", "compile_time": 0.0}
    assert x_second == x_first
    # a corrupt entry is ignored and rebuilt
    (cache / names[0]).write_bytes(b"not a shared library")
    third, x_third = _child(cache)
    assert third["compiled"] and third["jit"] == "built"
    assert x_third == x_first
    assert _entries(cache) == names
    assert _child(cache)[0]["jit"] == "disk cache"


@needs_gcc
def test_foreign_cache_entry_is_rebuilt(tmp_path, monkeypatch):
    # another loop's library under this loop's name: it loads, but does not compute this
    # loop's step, so it is ignored and rebuilt
    monkeypatch.setenv("DOBSYM_CACHE", str(tmp_path))
    monkeypatch.setattr(_jitcache, "_JIT_CACHE", {})
    kw = {"t_final": 0.5, "x0": [1.0], "integrator": "rk", "substeps": 3, "compile": True}
    ctl = _scalar_ctl(2.0)
    a = dobsym.simulate(_scalar(2.0), ctl, **kw)
    (name_a,) = _entries(tmp_path)
    b = dobsym.simulate(_scalar(5.0), ctl, **kw)
    (name_b,) = set(_entries(tmp_path)) - {name_a}
    shutil.copyfile(tmp_path / name_b, tmp_path / "copy")
    os.replace(tmp_path / "copy", tmp_path / name_a)  # a new file (the old one is mapped)
    monkeypatch.setattr(_jitcache, "_JIT_CACHE", {})
    again = dobsym.simulate(_scalar(2.0), ctl, **kw)
    assert again.diagnostics["jit"] == "built"
    np.testing.assert_array_equal(again.x, a.x)
    assert not np.allclose(a.x, b.x)
    assert sorted(_entries(tmp_path)) == sorted([name_a, name_b])


def test_cache_folder_is_dobsym_s(monkeypatch, tmp_path):
    monkeypatch.setenv("DOBSYM_CACHE", str(tmp_path / "mine"))
    assert _jitcache.cache_dir() == tmp_path / "mine"
    monkeypatch.delenv("DOBSYM_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    if sys.platform.startswith("linux"):
        assert _jitcache.cache_dir() == tmp_path / "xdg" / "dobsym"


def test_the_suite_uses_a_private_cache():
    # tests/conftest.py points DOBSYM_CACHE at a per-session folder
    assert "pytest" in os.environ["DOBSYM_CACHE"]


# --------------------------------------------------------------------------------------------
# (e) bad options
# --------------------------------------------------------------------------------------------

def test_bad_options_are_option_errors():
    plant, ctl = _scalar(1.0), _scalar_ctl(1.0)
    with pytest.raises(dobsym.OptionError, match="substeps must be a positive integer"):
        dobsym.simulate(plant, ctl, t_final=0.1, substeps=0)
    with pytest.raises(dobsym.OptionError, match="integrator must be one of 'cvodes', 'rk', "
                                                 "'auto'"):
        dobsym.simulate(plant, ctl, t_final=0.1, integrator="euler")
    with pytest.raises(dobsym.OptionError, match="compile needs integrator='rk'"):
        dobsym.simulate(plant, ctl, t_final=0.1, compile=True)  # "auto" compiles by itself
    with pytest.raises(dobsym.ArgumentTypeError, match="compile must be True, False"):
        dobsym.IntegratorOptions(compile=None)  # type: ignore[arg-type]
