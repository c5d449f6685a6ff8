"""Wall time of the compiled closed-loop simulation (issue 5), measured in one run as ratios.

* the 20 s MAGLEV run (sine rail of Fig. 3.2) with the 1 kHz discrete r = 2 DOBC controller:
  20 000 steps, the loop compiled (``dobsym.simulate``; build time reported separately);
* the 24 h glucose run of Sec. 3.6 (288 steps);
* the same MAGLEV closed loop with python-control's ``input_output_response`` (continuous-time
  ESO + DOBC, since python-control does not interconnect a continuous plant with a discrete
  controller; output on the same 1 ms grid);
* a plain Python per-step loop: the same CVODES plant integrator and the same controller step
  Function, called from Python 20 000 times.

Run: ``python benchmarks/bench_simulation.py`` (python-control from the ``[bench]`` extra).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

import dobsym
from dobsym.examples.glucose import run_study as glucose_study
from dobsym.examples.maglev import controllers, rail_sine_velocity


def _timed(fn, repeat: int = 1) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    case = dobsym.examples.maglev()
    ctl = controllers(case)["dobc_r2"]
    T, Ts = 20.0, 1e-3
    N = int(round(T / Ts))
    kw = {"exogenous": rail_sine_velocity, "bounds": {2: (0.001, 0.05)}}

    t_build, _ = _timed(lambda: dobsym.simulate(case, ctl, t_final=Ts, **kw), repeat=3)
    t_dob, res = _timed(lambda: dobsym.simulate(case, ctl, t_final=T, **kw), repeat=3)
    t_glu, _ = _timed(lambda: glucose_study(names=("dobc_r2",)), repeat=3)
    rk = {"integrator": "rk", "substeps": 4}
    t_rk, res_rk = _timed(lambda: dobsym.simulate(case, ctl, t_final=T, **kw, **rk), repeat=3)

    # --- plain Python per-step loop with the same integrator and controller step -------------
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 2)  # (absolute voltage, t_k)
    tau = ca.SX.sym("tau")
    ode = case.plant(x, p[0], rail_sine_velocity(p[1] + tau))
    dae = {"x": x, "p": p, "t": tau, "ode": ode}
    F_cv = ca.integrator("plant", "cvodes", dae, 0.0, Ts, {"abstol": 1e-10, "reltol": 1e-8})
    F_rk = ca.integrator("plant", "rk", dae, 0.0, Ts, {"number_of_finite_elements": 4})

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
            xk = np.array(F(x0=xk, p=[case.u_op[0] + u_prev[0], k * Ts])["xf"]).reshape(-1)
            gaps[k + 1] = xk[2]
        return gaps

    t_py, gaps = _timed(lambda: python_loop(F_cv))
    dev = np.max(np.abs(gaps - res.x[:, 2]))
    t_py_rk, gaps_rk = _timed(lambda: python_loop(F_rk))
    dev_rk = np.max(np.abs(gaps_rk - res_rk.x[:, 2]))
    dev_int = np.max(np.abs(res_rk.x[:, 2] - res.x[:, 2]))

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
        t_pc, resp = _timed(lambda: control.input_output_response(
            sys_, tgrid, 0, s0, solve_ivp_kwargs={"rtol": 1e-8, "atol": 1e-10}))

    print("closed-loop simulation benchmark (one run, best of 3 for dobsym)")
    print(f"  dobsym MAGLEV 20 s, 1 kHz ({N} steps), compiled loop: {t_dob:8.3f} s "
          f"(of which build ~{t_build:.3f} s, measured as a 1-step run)")
    print(f"  dobsym MAGLEV, fixed-step RK4 (4 steps per period):     {t_rk:8.3f} s "
          f"(max gap difference to CVODES {dev_int:.2e} m)")
    print(f"  dobsym glucose 24 h (288 steps, CVODES):                {t_glu:8.3f} s")
    print(f"  plain Python per-step loop, CVODES:                     {t_py:8.3f} s "
          f"-> {t_py / t_dob:6.1f}x the compiled CVODES loop (max gap difference {dev:.2e} m)")
    print(f"  plain Python per-step loop, RK4:                        {t_py_rk:8.3f} s "
          f"-> {t_py_rk / t_rk:6.1f}x the compiled RK4 loop (max gap difference {dev_rk:.2e} m)")
    if np.isfinite(t_pc):
        print(f"  python-control input_output_response (continuous):      {t_pc:8.3f} s "
              f"-> {t_pc / t_dob:6.1f}x the compiled CVODES loop, {t_pc / t_rk:6.1f}x RK4")
    else:
        print("  python-control not installed (pip install 'dobsym[bench]')")


if __name__ == "__main__":
    main()
