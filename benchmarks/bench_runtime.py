"""Benchmark of one controller step called from Python (issue 15, item 3): us per step, not a test.

Measured in one run, thread CPU time, several repetitions (min and median; the machine is
shared), on two controllers with rate and magnitude limits and a reference:

* ``adrc2``: the second-order linear ADRC case of pyadrc (double integrator y'' = b0 u + f,
  b0 = 1, closed-loop bandwidth 10 rad/s, ESO 5x faster, 1 kHz): dobsym's r = 0 ESO on the
  same model (l = 3, p = 1, m = 1) and a tracking DOBC with the "derivatives" reference;
  beside it ``pyadrc.StateSpace(2, ...)``, the same size of observer (its step: ESO update,
  law, rate and magnitude limits, in numpy);
* ``dc_motor``: codegen/dc_motor.toml with a reference filter (l = 7 + 2 filter states,
  p = 2, m = 1) and an operating point.

For each: ``ctrl.runtime().step`` (the fast path), ``ctrl.step`` (the CasADi Function called
with numpy arrays) and the generated C step (``<name>_step`` in a C loop, same inputs).
Targets: the Python runtime step <= pyadrc's, and <= 3 us.

    .venv/bin/python benchmarks/bench_runtime.py [--reps 7] [--calls 20000]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import dobsym
from dobsym.job._schema import load_design_file

TS = 1e-3
MOTOR = Path(__file__).resolve().parents[1] / "codegen" / "dc_motor.toml"

BENCH_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "ctl.h"

#define NSAMP 1024
static ctl_real ysamp[NSAMP][CTL_NY + CTL_NR + 1];
volatile double sink;

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e9 + ts.tv_nsec;
}

int main(int argc, char **argv) {
  long n = argc > 1 ? atol(argv[1]) : 200000;
  int reps = argc > 2 ? atoi(argv[2]) : 7;
  int r, i, j;
  unsigned s0 = 12345u;
  for (i = 0; i < NSAMP; ++i) {
    for (j = 0; j < CTL_NY + CTL_NR; ++j) {
      s0 = s0 * 1103515245u + 12345u;
      ysamp[i][j] = 1e-3 * ((double)(s0 >> 8) / 16777216.0 - 0.5);
    }
  }
  for (r = 0; r < reps; ++r) {
    ctl_state st;
    ctl_real u[CTL_NU];
    double acc = 0.0, t0;
    long k;
    ctl_init(&st, NULL, NULL);
    t0 = now_ns();
    for (k = 0; k < n; ++k) {
      const ctl_real *v = ysamp[k & (NSAMP - 1)];
      STEP_CALL;
      acc += u[0];
    }
    sink = acc;
    printf("%.4f\n", (now_ns() - t0) / n);
  }
  return 0;
}
"""


def adrc_controller() -> dobsym.Controller:
    # y'' = b0 u + f: x = [y, y'], the total disturbance f on the second state (r = 0 ESO)
    model = dobsym.DisturbedModel([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[0.0], [1.0]],
                                  Cy=[[1.0, 0.0]], Cz=[[1.0, 0.0]])
    design = dobsym.dobc(model, 1e-4, 1.0, r=0, Ts=TS, reference=True)
    eso = dobsym.ESO(model, 0)
    gain = eso.place([-50.0, -50.5, -51.0], Ts=TS)
    return dobsym.controller(design, eso, gain, reference="derivatives", rate_limit=100.0,
                             u_min=-10.0, u_max=10.0)


def motor_controller() -> dobsym.Controller:
    spec = load_design_file(MOTOR)
    design = dobsym.dobc(spec.model, spec.gamma, spec.R, r=spec.r, Ts=spec.Ts, reference=True)
    eso = dobsym.ESO(spec.model, spec.r)
    gain = eso.place(spec.observer["poles"], Ts=spec.Ts, form="current")
    return dobsym.controller(design, eso, gain, reference=dobsym.reference_filter(1, 20.0, TS),
                             rate_limit=40.0, u_min=-6.0, u_max=6.0, x_op=[1.0, 0.0, 0.0])


def _samples(ctrl: dobsym.Controller, calls: int) -> tuple[list, list]:
    rng = np.random.default_rng(0)
    op = ctrl.operating_point
    ys = [list(op.y_op + 1e-3 * rng.standard_normal(ctrl.eso.p)) for _ in range(calls)]
    rs = [list(op.ref_op + 1e-3 * rng.standard_normal(ctrl.reference_size))
          for _ in range(calls)]
    return ys, rs


def bench_runtime(ctrl: dobsym.Controller, calls: int, reps: int) -> list[float]:
    ys, rs = _samples(ctrl, calls)
    rt = ctrl.runtime()
    step = rt.step
    out = []
    for _ in range(reps):
        rt.reset()
        t0 = time.thread_time_ns()
        for y, r in zip(ys, rs, strict=True):
            step(y, r)
        out.append((time.thread_time_ns() - t0) / calls / 1e3)
    return out


def bench_casadi(ctrl: dobsym.Controller, calls: int, reps: int) -> list[float]:
    ys, rs = _samples(ctrl, calls)
    ys_a, rs_a = np.array(ys) - ctrl.operating_point.y_op, np.array(rs)
    f = ctrl.step
    out = []
    for _ in range(reps):
        eta, u = np.zeros(ctrl.state_size), np.zeros(ctrl.eso.m)
        t0 = time.thread_time_ns()
        for y, r in zip(ys_a, rs_a, strict=True):
            e, u_ = f(eta, y, u, r)
            eta, u = np.asarray(e).ravel(), np.asarray(u_).ravel()
        out.append((time.thread_time_ns() - t0) / calls / 1e3)
    return out


def bench_pyadrc(calls: int, reps: int) -> list[float] | None:
    try:
        import pyadrc
    except ImportError:
        return None
    adrc = pyadrc.StateSpace(2, TS, 1.0, 10.0, 5.0, r_lim=(-100.0, 100.0),
                             m_lim=(-10.0, 10.0))
    rng = np.random.default_rng(0)
    ys = list(1e-3 * rng.standard_normal(calls))
    out = []
    for _ in range(reps):
        u = 0.0
        t0 = time.thread_time_ns()
        for y in ys:
            u = adrc(y, u, 1.0)
        out.append((time.thread_time_ns() - t0) / calls / 1e3)
    return out


def bench_c(ctrl: dobsym.Controller, n: int, reps: int) -> list[float]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        dobsym.generate_c(ctrl, out, name="ctl")
        call = "ctl_step(&st, v, u)" if ctrl.reference_size == 0 else \
            "ctl_step(&st, v, v + CTL_NY, u)"
        (out / "bench.c").write_text(BENCH_C.replace("STEP_CALL", call))
        subprocess.run(["gcc", "-std=c99", "-O2", "-o", "bench", "bench.c", "ctl.c", "-lm"],
                       cwd=out, check=True)
        proc = subprocess.run([str(out / "bench"), str(n), str(reps)], capture_output=True,
                              text=True, check=True)
    return [float(v) / 1e3 for v in proc.stdout.split()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--calls", type=int, default=20_000)
    ap.add_argument("--c-steps", type=int, default=200_000)
    args = ap.parse_args()
    ad = bench_pyadrc(args.calls, args.reps)
    print(f"{'':44}{'min us/step':>12}{'median us/step':>16}")

    def row(label: str, xs: list[float]) -> None:
        print(f"{label:44}{min(xs):12.3f}{statistics.median(xs):16.3f}")

    results = {}
    for name, make in (("adrc2", adrc_controller), ("dc_motor", motor_controller)):
        ctrl = make()
        print(f"-- {name}: state {ctrl.state_size}, p = {ctrl.eso.p}, m = {ctrl.eso.m}, "
              f"ref {ctrl.reference_size}")
        rt = bench_runtime(ctrl, args.calls, args.reps)
        results[name] = rt
        row("ctrl.runtime().step (fast path)", rt)
        row("ctrl.step (CasADi Function from Python)", bench_casadi(ctrl, args.calls // 10,
                                                                     max(3, args.reps // 2)))
        row("generated C <name>_step", bench_c(ctrl, args.c_steps, args.reps))
        if name == "adrc2":
            if ad is None:
                print("pyadrc.StateSpace(2, ...)                   not installed "
                      "(pip install '.[bench]')")
            else:
                row("pyadrc.StateSpace(2, ...) step", ad)
    if ad is not None:
        r = min(results["adrc2"]) / min(ad)
        rm = statistics.median(results["adrc2"]) / statistics.median(ad)
        print(f"runtime / pyadrc (adrc2): {r:.2f} (min), {rm:.2f} (median)   target <= 1")
    print(f"runtime step: {min(results['adrc2']):.2f} us (adrc2), "
          f"{min(results['dc_motor']):.2f} us (dc_motor)   target <= 3 us")


if __name__ == "__main__":
    main()
