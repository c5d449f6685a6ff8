"""Campaigns at scale (issue 14, item 3): wall time measured in one run, printed as ratios.

MAGLEV of thesis Sec. 3.5 (nonlinear plant (3.22), Table 3.1; the 1 kHz sampled r = 2 DOBC),
20 s on the sine rail of Fig. 3.2 (20 000 steps), ``--runs`` runs (default 1000), each with its
own Table 3.1 parameters (m_c +-5 %, R_c and L_c +-10 %, uniform, seeded) and its own seeded
measurement noise (White for even runs, AR1 for odd ones). ``simulate`` and ``campaign`` are
called with their defaults (integrator, substeps, compilation: printed from the diagnostics).

1. time per campaign run against one warm ``simulate`` call of the same run;
2. scaling on this machine: threads with 1 and with 2 workers (target >= 1.6x), and the
   process pool (``engine="processes"``) with 2 workers;
3. Dask: a LocalCluster of 2 process workers (1 thread each) against 2 threads (target
   overhead <= 25 %; the cluster's start-up is reported, not counted);
4. one 20 s ``simulate`` call in a fresh process (subprocess: the import and the first call,
   with its building and compiling) against the same sampled closed loop as a plain Python
   loop (RK4 of the plant with simulate's substeps, ``controller.step``, per step from Python;
   target >= 20x) and as a discrete-time ``control.nlsys`` run by python-control's
   ``input_output_response`` (target >= 10x). The Python loop's largest state difference to
   ``simulate`` is printed: it is the same loop.

Run: ``python benchmarks/bench_campaign.py [--runs N] [--repeat R] [--skip-dask]
[--skip-loop] [--skip-campaign]`` (dask and python-control
from the ``[test]`` extra). The machine may be shared: each timing is the best of
``--repeat`` (default 1) measurements, the campaign configurations interleaved; the load
average is printed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import casadi as ca
import numpy as np

import dobsym
from dobsym.examples import maglev
from dobsym.examples.maglev_study import controllers, rail_sine_velocity
from dobsym.noise import AR1, White

T_FINAL = 20.0

FRESH = """
import time
t0 = time.perf_counter()
import dobsym
from dobsym.examples import maglev
from dobsym.examples.maglev_study import controllers, rail_sine_velocity
t1 = time.perf_counter()
case = maglev()
ctl = controllers(case)["dobc_r2"]
t2 = time.perf_counter()
res = dobsym.simulate(case, ctl, t_final=%r, exogenous=rail_sine_velocity)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, res.diagnostics.get("compiled"), res.diagnostics.get("jit"))
"""


def _timed(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        o = fn()
        dt = time.perf_counter() - t0
        if dt < best:
            best, out = dt, o
    return best, out


def _runs(case, n, white_only=False):
    rng = np.random.default_rng(2024)
    p0 = case.params
    P = [{"m_c": p0["m_c"] * rng.uniform(0.95, 1.05), "R_c": p0["R_c"] * rng.uniform(0.9, 1.1),
          "L_c": p0["L_c"] * rng.uniform(0.9, 1.1)} for _ in range(n)]
    V = [White(1e-5, seed=i) if i % 2 == 0 or white_only else AR1(1e-5, 0.9, seed=i)
         for i in range(n)]
    return P, V


def _python_loop(case, ctl, substeps, n_steps):
    """The sampled loop of simulate, step by step in Python: RK4 of the plant over each
    period with the held input, then controller.step."""
    Ts = ctl.Ts
    plant, measure, step = case.plant, case.measure, ctl.step
    t_sym = ca.SX.sym("t")
    d_fun = ca.Function("d", [t_sym], [rail_sine_velocity(t_sym)])
    u_op = np.asarray(case.u_op, dtype=float)
    x = np.array(case.x_op, dtype=float)
    u_prev = np.zeros(ctl.eso.m)
    eta = np.asarray(ctl.initial_state(u_prev=u_prev, y0=np.array(measure(x)).ravel()))
    h = Ts / substeps

    def f(xx, u, t):
        return np.array(plant(xx, u, d_fun(t))).ravel()

    xs = [x]
    for k in range(n_steps):
        t = k * Ts
        y = np.array(measure(x)).ravel()
        eta_n, u = step(eta, y, u_prev)
        eta, u = np.array(eta_n).ravel(), np.array(u).ravel()
        ua = u_op + u
        for i in range(substeps):
            ti = t + i * h
            k1 = f(x, ua, ti)
            k2 = f(x + 0.5 * h * k1, ua, ti + 0.5 * h)
            k3 = f(x + 0.5 * h * k2, ua, ti + 0.5 * h)
            k4 = f(x + h * k3, ua, ti + h)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        u_prev = u
        xs.append(x)
    return np.array(xs)


def _python_control(case, ctl, substeps, n_steps):
    """The same loop as a discrete-time control.nlsys (state [x; eta; u_prev])."""
    import control

    Ts, nx, ns = ctl.Ts, case.nx, ctl.state_size
    plant, measure, step = case.plant, case.measure, ctl.step
    t_sym = ca.SX.sym("t")
    d_fun = ca.Function("d", [t_sym], [rail_sine_velocity(t_sym)])
    u_op = np.asarray(case.u_op, dtype=float)
    h = Ts / substeps

    def f(xx, u, t):
        return np.array(plant(xx, u, d_fun(t))).ravel()

    def update(t, s, _u, _params):
        x, eta, u_prev = s[:nx], s[nx:nx + ns], s[nx + ns:]
        eta_n, u = step(eta, np.array(measure(x)).ravel(), u_prev)
        u = np.array(u).ravel()
        ua = u_op + u
        for i in range(substeps):
            ti = t + i * h
            k1 = f(x, ua, ti)
            k2 = f(x + 0.5 * h * k1, ua, ti + 0.5 * h)
            k3 = f(x + 0.5 * h * k2, ua, ti + 0.5 * h)
            k4 = f(x + h * k3, ua, ti + h)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return np.concatenate([x, np.array(eta_n).ravel(), u])

    sys_ = control.nlsys(update, None, states=nx + ns + ctl.eso.m, inputs=0,
                         outputs=nx + ns + ctl.eso.m, dt=Ts)
    x0 = np.array(case.x_op, dtype=float)
    u0 = np.zeros(ctl.eso.m)
    s0 = np.concatenate([x0, ctl.initial_state(u_prev=u0, y0=np.array(measure(x0)).ravel()),
                         u0])
    T = np.arange(n_steps + 1) * Ts
    return control.input_output_response(sys_, T, 0.0, s0)


def _campaign_part(case, ctl, args):
    P, V = _runs(case, args.runs, args.white_only)
    kw = dict(t_final=T_FINAL, exogenous=rail_sine_velocity, params=P, noise=V,
              chunk=args.chunk)
    one = dict(t_final=T_FINAL, exogenous=rail_sine_velocity, params=P[0], noise=V[0])
    dobsym.simulate(case, ctl, **one)  # builds and compiles once (cached in the process)
    t_sim, sim = _timed(lambda: dobsym.simulate(case, ctl, **one), max(args.repeat, 3))
    print(f"simulate, one 20 s run (warm): {t_sim * 1e3:.1f} ms; diagnostics:")
    for k, v in sim.diagnostics.items():
        print(f"    {k}: {v}")
    configs = (("threads x1", dict(engine="threads", workers=1)),
               ("threads x2", dict(engine="threads", workers=2)),
               ("processes x2", dict(engine="processes", workers=2)))
    times = {label: np.inf for label, _ in configs}
    res = None
    for _ in range(args.repeat):  # interleaved: the machine's load changes over time
        for label, ekw in configs:
            t0 = time.perf_counter()
            res = dobsym.campaign(case, ctl, **ekw, **kw)
            times[label] = min(times[label], time.perf_counter() - t0)
    for label, _ in configs:
        print(f"campaign {args.runs} runs, {label}: {times[label]:.2f} s "
              f"({times[label] / args.runs * 1e3:.1f} ms per run), "
              f"{int(np.sum(res.ok))} ok")
    print("campaign diagnostics:", {k: v for k, v in res.diagnostics.items()
                                    if k not in ("cache",)})
    print(f"  per run (threads x1) / one simulate call: "
          f"{times['threads x1'] / args.runs / t_sim:.2f}")
    print(f"  scaling threads x1 / threads x2: {times['threads x1'] / times['threads x2']:.2f}x"
          f"  (target >= 1.6)")
    print(f"  scaling threads x1 / processes x2: "
          f"{times['threads x1'] / times['processes x2']:.2f}x")
    if not args.skip_dask:
        import distributed

        t0 = time.perf_counter()
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      dashboard_address=None) as cluster, \
                distributed.Client(cluster) as client:
            t_start = time.perf_counter() - t0
            t_dask, dres = _timed(lambda: dobsym.campaign(case, ctl, engine="dask",
                                                          client=client, **kw), args.repeat)
        same = all(np.array_equal(res.metrics[k], dres.metrics[k], equal_nan=True)
                   for k in res.metrics)
        print(f"campaign {args.runs} runs, dask 2 process workers: {t_dask:.2f} s (cluster "
              f"start {t_start:.1f} s, not counted); metrics identical to threads: {same}")
        print(f"  dask overhead against threads x2: "
              f"{100 * (t_dask / times['threads x2'] - 1):+.0f} %  (target <= 25 %)")


def _loop_part(case, ctl, args):
    n_steps = int(round(T_FINAL / ctl.Ts))
    out = subprocess.run([sys.executable, "-c", FRESH % T_FINAL], capture_output=True,
                         text=True, check=True)
    t_imp, t_case, t_fresh, compiled, jit = out.stdout.strip().split(maxsplit=4)
    t_fresh_f = float(t_fresh)
    print(f"fresh process: import {float(t_imp):.2f} s, case + controller "
          f"{float(t_case):.2f} s, simulate 20 s {t_fresh_f:.2f} s (jit: {jit}, "
          f"compiled: {compiled})")
    sim = dobsym.simulate(case, ctl, t_final=T_FINAL, exogenous=rail_sine_velocity)
    substeps = int(sim.diagnostics.get("substeps") or 10)
    t_py, xs = _timed(lambda: _python_loop(case, ctl, substeps, n_steps), 1)
    print(f"plain Python loop (RK4, {substeps} substeps, controller.step): {t_py:.2f} s; "
          f"max |x_python - x_simulate| = {np.max(np.abs(xs - sim.x)):.2e}")
    print(f"  Python loop / simulate (fresh process): {t_py / t_fresh_f:.1f}x  (target >= 20)")
    try:
        import control  # noqa: F401
    except ImportError:
        print("python-control not installed: skipped")
        return
    t_pc, resp = _timed(lambda: _python_control(case, ctl, substeps, n_steps), 1)
    dx = np.max(np.abs(np.asarray(resp.states)[:case.nx].T - sim.x))
    print(f"python-control input_output_response (discrete nlsys): {t_pc:.2f} s; "
          f"max |x - x_simulate| = {dx:.2e}")
    print(f"  python-control / simulate (fresh process): {t_pc / t_fresh_f:.1f}x  "
          f"(target >= 10)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--skip-dask", action="store_true")
    ap.add_argument("--white-only", action="store_true", help="White noise for every run "
                    "(AR1's samples are drawn by a Python loop, which holds the GIL)")
    ap.add_argument("--skip-campaign", action="store_true")
    ap.add_argument("--skip-loop", action="store_true", help="skip item 4 (fresh process, "
                    "Python loop, python-control)")
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    case = maglev()
    ctl = controllers(case)["dobc_r2"]
    if not args.skip_loop:
        _loop_part(case, ctl, args)
    if not args.skip_campaign:
        _campaign_part(case, ctl, args)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
