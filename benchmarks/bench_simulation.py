"""Wall time of the compiled closed-loop simulation (issues 5 and 14), measured in one run as
ratios.

* the 20 s MAGLEV run (sine rail of Fig. 3.2) with the 1 kHz discrete r = 2 DOBC controller:
  20 000 steps, the loop compiled (``dobsym.simulate``; build time reported separately);
* the 24 h glucose run of Sec. 3.6 (288 steps);
* the same MAGLEV closed loop with python-control's ``input_output_response`` (continuous-time
  ESO + DOBC, since python-control does not interconnect a continuous plant with a discrete
  controller; output on the same 1 ms grid);
* a plain Python per-step loop: the same plant-integration Function over one period as the
  compiled loop (built by the same ``dobsym.simulate`` helpers, same integrator, tolerances and
  quadratures; JIT-compiled in the same way when the compiled loop is) and the same
  ``controller.step`` Function, called from Python 20 000 times.

Each dobsym configuration is reported with its integrator, its accuracy and its time: the
default (``integrator="auto"``: RK4 with substeps chosen from the plant's fastest mode, 2 here,
the step-doubling check, JIT-compiled since the run is long; first call with compilation,
then from the cache), CVODES (adaptive BDF, rtol 1e-8, atol 1e-10, the old default) and
fixed-step RK4 (4 steps per 1 ms period) in the CasADi virtual machine and JIT-compiled
(``compile=True``). The accuracy is each plant state's error relative to its largest magnitude
over the run against RK4 with 64 substeps (the measure of the default's stated accuracy).
Times are split as reported by ``result.diagnostics``: building the Functions, compiling them
and running the loop (for the default also the check). Ratios are given for the loop alone
and for the whole ``simulate`` call (best of 3; of 2 for the Python loop and python-control,
which take seconds). The compiled loops go to a fresh temporary ``DOBSYM_CACHE``.

Run: ``python benchmarks/bench_simulation.py`` (python-control from the ``[bench]`` extra).
"""

from __future__ import annotations

import os
import tempfile
import time

import casadi as ca
import numpy as np

import dobsym
from dobsym.examples.glucose_study import run_study as glucose_study
from dobsym.examples.maglev_study import controllers, rail_sine_velocity


def _timed(fn, repeat: int = 1) -> tuple[float, object]:
    """Best wall time of ``repeat`` calls, with the output of that best call."""
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        o = fn()
        dt = time.perf_counter() - t0
        if dt < best:
            best, out = dt, o
    return best, out


def _segment_function(case, ctl, integrator: str, substeps: int, compile: bool) -> ca.Function:
    """The plant integration over one period as dobsym.simulate builds it (time scaled to
    [0, 1], p = (u, t0, h), the same quadratures), compiled as the loop is."""
    from dobsym.simulation._loop import jit, segment

    x, ua = ca.SX.sym("x", 3), ca.SX.sym("ua", 1)
    t0, h, tau = ca.SX.sym("t0"), ca.SX.sym("h"), ca.SX.sym("tau")
    ode = h * case.plant(x, ca.DM(case.u_op) + ua, rail_sine_velocity(t0 + h * tau))
    z = case.h(x) - case.h(ca.DM(case.x_op))
    R = ca.DM(ctl.design.R)
    quad = h * ca.vertcat(z**2, ua**2, ca.mtimes([ua.T, R, ua]), ua)
    dae = {"x": x, "p": ca.vertcat(ua, t0, h), "t": tau, "ode": ode, "quad": quad}
    opts = ({"abstol": 1e-10, "reltol": 1e-8, "max_num_steps": 100000,
             "disable_internal_warnings": True} if integrator == "cvodes" else {})
    seg = segment(dae, integrator, opts, substeps)
    if compile:
        seg, _, _, why = jit(seg, "gcc")
        if why is not None:
            raise RuntimeError(why)
    return seg


def main() -> None:
    case = dobsym.examples.maglev()
    ctl = controllers(case)["dobc_r2"]
    T, Ts = 20.0, 1e-3
    N = int(round(T / Ts))
    kw = {"exogenous": rail_sine_velocity, "bounds": {2: (0.001, 0.05)}}
    configs: dict[str, dict] = {
        "default": {},
        "cvodes": {"integrator": "cvodes", "rtol": 1e-8, "atol": 1e-10},
        "rk4": {"integrator": "rk", "substeps": 4},
        "rk4_jit": {"integrator": "rk", "substeps": 4, "compile": True},
    }
    dobsym.simulate(case, ctl, t_final=Ts, **kw, integrator="rk")  # process warm-up
    t_default_first, default_first = _timed(lambda: dobsym.simulate(case, ctl, t_final=T,
                                                                    **kw))  # compiles
    t_first, first = _timed(lambda: dobsym.simulate(case, ctl, t_final=T, **kw,
                                                    **configs["rk4_jit"]))  # compiles
    t_jit = first.diagnostics["compile_time"]
    if not (first.diagnostics["compiled"] and default_first.diagnostics["compiled"]):
        raise RuntimeError("the JIT compilation failed; install gcc")
    ref = dobsym.simulate(case, ctl, t_final=T, **kw, integrator="rk", substeps=64).x
    scale = np.max(np.abs(ref), axis=0)
    runs = {}
    for name, cfg in configs.items():
        t_call, res = _timed(lambda cfg=cfg: dobsym.simulate(case, ctl, t_final=T, **kw, **cfg),
                             repeat=3)
        runs[name] = (t_call, res)
    t_glu, _ = _timed(lambda: glucose_study(names=("dobc_r2",)), repeat=3)

    # --- plain Python per-step loop with the same plant integration and controller step -----
    def python_loop(F) -> np.ndarray:
        xk = np.array(case.x_op)
        eta = ctl.initial_state(None, u_prev=np.zeros(1), y0=np.zeros(3))
        u_prev = np.zeros(1)
        gaps = np.empty(N + 1)
        gaps[0] = xk[2]
        for k in range(N):
            y = xk - case.x_op
            eta, u = ctl.step(eta, y, u_prev)
            u_prev = np.array(u).reshape(-1)
            xk = np.array(F(x0=xk, p=[u_prev[0], k * Ts, Ts])["xf"]).reshape(-1)
            gaps[k + 1] = xk[2]
        return gaps

    py = {}
    n_default = int(runs["default"][1].diagnostics["substeps"])
    for name, (integ, n, jit) in {"default": ("rk", n_default, True),
                                  "cvodes": ("cvodes", 4, False), "rk4": ("rk", 4, False),
                                  "rk4_jit": ("rk", 4, True)}.items():
        F = _segment_function(case, ctl, integ, n, jit)
        t_py, gaps = _timed(lambda F=F: python_loop(F), repeat=2)
        py[name] = (t_py, np.max(np.abs(gaps - runs[name][1].x[:, 2])))
    dev_int = np.max(np.abs(runs["rk4"][1].x[:, 2] - runs["cvodes"][1].x[:, 2]))
    dev_jit = np.max(np.abs(runs["rk4_jit"][1].x - runs["rk4"][1].x))

    # --- python-control --------------------------------------------------------------------
    try:
        import control
    except ImportError:  # pragma: no cover
        control = None
    t_pc = np.nan
    if control is not None:
        plant_f = case.plant
        cont = controllers(case, Ts=None)["dobc_r2"]
        F_ = np.array(cont.eso.A - cont.L @ cont.eso.C)
        Bu, Lg, K = np.array(cont.eso.Bu), np.array(cont.L), np.array(cont.K)
        x_op, u_op = np.array(case.x_op), float(case.u_op[0])
        tau = ca.SX.sym("tau")
        vel = ca.Function("v", [tau], [rail_sine_velocity(tau)])

        def upd(t, s, u, params):
            xk, eta = s[:3], s[3:]
            uk = float((K @ eta)[0])
            dx = np.array(plant_f(xk, u_op + uk, float(vel(t)))).reshape(-1)
            deta = F_ @ eta + Bu[:, 0] * uk + Lg @ (xk - x_op)
            return np.concatenate([dx, deta])

        sys_ = control.NonlinearIOSystem(upd, None, inputs=0, states=15, outputs=15, dt=0,
                                         name="maglev_cl")
        tgrid = np.linspace(0, T, N + 1)
        s0 = np.concatenate([x_op, np.zeros(12)])
        t_pc, _ = _timed(lambda: control.input_output_response(
            sys_, tgrid, 0, s0, solve_ivp_kwargs={"rtol": 1e-8, "atol": 1e-10}), repeat=2)

    label = {"default": f"default (auto: RK4 x{n_default}, JIT)", "cvodes": "CVODES",
             "rk4": "RK4 x4 (virtual machine)", "rk4_jit": "RK4 x4 (JIT, -O2)"}
    print("closed-loop simulation benchmark, MAGLEV 20 s at 1 kHz "
          f"({N} steps; one run: best of 3 for dobsym, of 2 for the others)")
    dd = runs["default"][1].diagnostics
    print(f"  default: {dd['integrator']}; error estimate {dd['error_estimate']:.1e} on "
          f"{dd['check_periods']} periods ({dd['check_time']:.3f} s)")
    print(f"  default, first call (compiles {default_first.diagnostics['compile_time']:.3f} s): "
          f"{t_default_first:.3f} s; then {dd['jit']}")
    print("  integrators: CVODES = adaptive BDF, rtol 1e-8, atol 1e-10 (the old default);")
    print("               RK4 = fixed step, 4 steps per 1 ms period (0.25 ms), no error control;")
    print("               python-control = scipy solve_ivp RK45, rtol 1e-8, atol 1e-10, "
          "continuous-time ESO + DOBC")
    print(f"  JIT compilation of the RK4 step (first call only, cached after): {t_jit:.3f} s")
    print(f"  RK4 vs CVODES: max gap difference {dev_int:.2e} m; JIT vs virtual machine: max "
          f"state difference {dev_jit:.2e}")
    print(f"  {'dobsym simulate':34s} {'error':>8s} {'call':>8s} {'build':>8s} {'loop':>8s}   "
          f"{'Python loop':>11s} {'ratio loop/call':>16s}   {'python-control':>15s} ratio "
          "loop/call")
    for name, (t_call, res) in runs.items():
        dg = res.diagnostics
        t_run, t_build = dg["run_time"], dg["build_time"]
        t_py, dev = py[name]
        err = float(np.max(np.abs(res.x - ref) / scale))
        pc = (f"{t_pc / t_run:7.1f}x /{t_pc / t_call:5.1f}x" if np.isfinite(t_pc) else "n/a")
        print(f"  {label[name]:34s} {err:8.1e} {t_call:7.3f}s {t_build:7.3f}s {t_run:7.3f}s   "
              f"{t_py:10.3f}s {t_py / t_run:7.1f}x /{t_py / t_call:5.1f}x   "
              f"{'':>15s}{pc}   (Python loop max gap diff {dev:.1e} m)")
    t_def, t_cv = runs["default"][0], runs["cvodes"][0]
    t_vm = runs["rk4"][0]
    print(f"  default vs CVODES: {t_cv / t_def:.1f}x faster per call; vs RK4 x4 in the virtual "
          f"machine: {t_vm / t_def:.1f}x; vs the plain Python loop (CVODES): "
          f"{py['cvodes'][0] / t_def:.1f}x; first call (compiling): "
          f"{t_cv / t_default_first:.1f}x CVODES")
    if np.isfinite(t_pc):
        print(f"  python-control input_output_response: {t_pc:.3f} s")
    else:
        print("  python-control not installed (pip install 'dobsym[bench]')")
    pc_first = f", {t_pc / t_first:.1f}x python-control" if np.isfinite(t_pc) else ""
    print(f"  RK4 (JIT) first call, compilation included: {t_first:.3f} s -> "
          f"{py['rk4_jit'][0] / t_first:.1f}x the Python loop{pc_first}")
    print(f"  dobsym glucose 24 h (288 steps, CVODES rtol 1e-8, atol 1e-10): {t_glu:.3f} s")
    print("  targets (issue 5): >= 10x python-control, >= 20x the Python loop")


if __name__ == "__main__":
    with tempfile.TemporaryDirectory(prefix="dobsym_bench_cache_") as _cache:
        os.environ["DOBSYM_CACHE"] = _cache  # a fresh cache: the first call compiles
        main()
