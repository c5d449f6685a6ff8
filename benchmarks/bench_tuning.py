"""Benchmark of the differentiable tuning (issue 16): the cheap-gradient principle, and a run.

Prints, in one run, for N MAGLEV scenarios (Sec. 3.5, sensor noise and Table 3.1 spread as in
tests/test_tune.py, the rail slope) of T seconds at 1 kHz (RK4, 2 steps per period):

- one objective evaluation of the batch (``TuningProblem.value``: the mapped ``mapaccum`` loop,
  CasADi's virtual machine, not compiled);
- one objective + gradient evaluation (``TuningProblem.gradient``, reverse-mode AD through the
  loop, both DAREs and the ESO sampling); target: at most 5x the forward batch;
- the same N closed loops as N separate ``dobsym.simulate`` calls (integrator "rk", same
  substeps, compile=False) and as one ``dobsym.campaign`` (one thread);
- a whole ``dobsym.tune`` run (IPOPT, the evaluations of training and held-out scenarios
  included) at a reduced size.

Wall times (perf_counter) on a shared machine: read them as indicative.

    python benchmarks/bench_tuning.py            # N = 64, T = 5 s (as issue 16 asks)
    python benchmarks/bench_tuning.py --quick    # N = 16, T = 1 s
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import dobsym  # noqa: E402
from dobsym.examples import maglev_study as ms  # noqa: E402

SD = np.array((1e-2, 1e-3, 1e-5))
CV = {"m_c": 0.05, "R_c": 0.10, "L_c": 0.10, "k_f": 0.02, "k_b": 0.02, "A_p": 0.02}


def draws(n: int, seed: int) -> list[dict]:
    z = np.clip(np.random.default_rng(seed).standard_normal((n, len(CV))), -3.0, 3.0)
    return [{"params": {k: ms.MAGLEV_PARAMS[k] * (1 + cv * zj)
                        for zj, (k, cv) in zip(row, CV.items(), strict=True)},
             "noise": [dobsym.noise.White(s, seed=1000 * seed + 3 * i + j)
                       for j, s in enumerate(SD)]} for i, row in enumerate(z)]


def main(quick: bool) -> None:
    N, T = (16, 1.0) if quick else (64, 5.0)
    case = ms.maglev()
    eso = dobsym.ESO(case.model, 2)
    sp = dobsym.design_space(case.model, r=2, Ts=1e-3, gamma=0.1, R=1.0,
                             observer=ms.observer_gain(eso), observer_range=100.0)
    cost = dobsym.TuningObjective.cost(0.1, 1.0)
    scen = draws(N, 1)
    t0 = time.perf_counter()
    pb = dobsym.tuning_problem(sp, case, scen, cost, t_final=T,
                               exogenous=ms.rail_slope_velocity)
    t_build = time.perf_counter() - t0
    theta = sp.theta0
    t0 = time.perf_counter()
    J = pb.value(theta)
    t_f = time.perf_counter() - t0
    t0 = time.perf_counter()
    pb.gradient(theta)  # builds the gradient Function
    t_g_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    Jg, g = pb.gradient(theta)
    t_g = time.perf_counter() - t0
    t0 = time.perf_counter()
    J2 = pb.value(theta)
    t_f2 = time.perf_counter() - t0
    ctrl = sp.controller(theta)
    t0 = time.perf_counter()
    costs = [dobsym.simulate(case, ctrl, t_final=T, exogenous=ms.rail_slope_velocity,
                             integrator="rk", substeps=2, compile=False, gamma=0.1, R=1.0,
                             **sc).metrics["cost"] for sc in scen]
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    camp = dobsym.campaign(case, ctrl, t_final=T, scenarios=scen, integrator="rk", substeps=2,
                           compile=False, gamma=0.1, R=1.0, workers=1,
                           exogenous=ms.rail_slope_velocity)
    t_camp = time.perf_counter() - t0
    print(f"MAGLEV, {N} scenarios of {T:g} s at 1 kHz ({int(T * 1000)} periods each), "
          f"{sp.size} parameters")
    print(f"  build the problem               {t_build:8.2f} s")
    print(f"  objective (batch, forward)      {min(t_f, t_f2):8.2f} s   J = {J:.10g}")
    print(f"  objective + gradient (reverse)  {t_g:8.2f} s   (first call {t_g_first:.2f} s, "
          f"with building)  ratio {t_g / min(t_f, t_f2):.2f} x forward (target <= 5)")
    print(f"  {N} x dobsym.simulate            {t_sim:8.2f} s   mean cost {np.mean(costs):.10g}"
          f"  (|J - mean| = {abs(J - np.mean(costs)):.2e})")
    print(f"  dobsym.campaign (1 thread)      {t_camp:8.2f} s   mean cost "
          f"{np.nanmean(camp.metrics['cost']):.10g}")
    print(f"  gradient / {N} simulate calls    {t_g / t_sim:8.2f} x;  |grad| = "
          f"{np.linalg.norm(g):.4g}, J from gradient call {Jg - J2:+.1e}")
    # a whole tuning run (reduced: 4 training, 8 held-out scenarios of 2 s, 15 iterations)
    t0 = time.perf_counter()
    res = dobsym.tune(sp, case, draws(4, 1), cost, t_final=2.0, holdout=draws(8, 2),
                      baselines={"thesis": ms.controllers(case)["dobc_r2"]}, max_iter=15,
                      exogenous=ms.rail_slope_velocity, bounds={2: ms.GAP_BOUNDS}, workers=1)
    print(f"\ntune: 4 training / 8 held-out scenarios of 2 s, {res.diagnostics['iterations']} "
          f"IPOPT iterations ({res.status}), {res.evaluations} objective and "
          f"{res.gradient_evaluations} gradient evaluations: {time.perf_counter() - t0:.1f} s")
    print(res.table())
    print(f"certificate: spectral radius {res.spectral_radius:.6f} (bound "
          f"{res.radius_bound:.6f})")


if __name__ == "__main__":
    main("--quick" in sys.argv)
