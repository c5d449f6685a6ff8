"""Benchmark of the generated C step (issue 8): ns per step, not a test.

MAGLEV controller of thesis Sec. 3.5 (r = 2, l = 12, ESO gain of Sec. 3.5.3, 1 kHz ZOH), whose
step is 204 multiply-adds: K (12), Phi (144), Gamma_1 (36), Gamma_u (12). Measured in one run,
thread CPU time, several repetitions (min and median, the machine is shared):

1. the generated package's ``maglev_step`` (CasADi SX code + wrapper with its NaN checks),
2. a plain hand-written dense C loop computing the same update, same flags,
3. calling the CasADi Function ``controller.step`` from Python (numpy in, DM out).

Targets: generated / hand-written <= 1.0 and Python / generated >= 500.

    /work/venv/bin/python benchmarks/bench_codegen.py [--cflags '-std=c99 -O2'] [--reps 15]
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
from dobsym.observer import ESO

# thesis Sec. 3.5.3
MAGLEV_L = np.array([
    [75.98, -634.9, 9.207e-4], [-1.96, 80.75, 1308], [0.001644, -0.9928, 80.7],
    [2464, -0.1201, 0.05615], [0.1273, 2464, -0.8936], [0.09981, 0.5729, 2461],
    [33670, -2.195, 1.155], [2.875, 33680, -15.43], [2.044, 14.36, 33620],
    [1.739e05, -13.21, 8.021], [21.61, 1.74e05, -86.04], [14.13, 117, 1.735e05],
])


def _carr(name: str, a: np.ndarray) -> str:
    vals = ", ".join(f"{v:.17g}" for v in np.ravel(a))
    return f"static const double {name}[{a.size}] = {{{vals}}};\n"


HAND_C = r"""
#include "hand.h"
%(arrays)s
/* eta_hat = eta + Gu u_prev; u = K eta_hat; eta = Phi eta_hat + Gy y; u_prev = u */
void hand_step(double *eta, const double *y, double *u_prev, double *u) {
  double eh[NX];
  int i, j;
  for (i = 0; i < NX; ++i) {
    double s = eta[i];
    for (j = 0; j < NU; ++j) s += Gu[i * NU + j] * u_prev[j];
    eh[i] = s;
  }
  for (i = 0; i < NU; ++i) {
    double s = 0.0;
    for (j = 0; j < NX; ++j) s += K[i * NX + j] * eh[j];
    u[i] = s;
    u_prev[i] = s;
  }
  for (i = 0; i < NX; ++i) {
    double s = 0.0;
    for (j = 0; j < NX; ++j) s += Phi[i * NX + j] * eh[j];
    for (j = 0; j < NY; ++j) s += Gy[i * NY + j] * y[j];
    eta[i] = s;
  }
}
"""

BENCH_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "maglev.h"
#include "hand.h"

#define NSAMP 1024
static double ysamp[NSAMP][NY];
volatile double sink;

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e9 + ts.tv_nsec;
}

int main(int argc, char **argv) {
  long n = argc > 1 ? atol(argv[1]) : 200000;
  int reps = argc > 2 ? atoi(argv[2]) : 15;
  int r, i;
  unsigned s0 = 12345u;
  for (i = 0; i < NSAMP; ++i) {
    int j;
    for (j = 0; j < NY; ++j) {
      s0 = s0 * 1103515245u + 12345u;
      ysamp[i][j] = 1e-3 * ((double)(s0 >> 8) / 16777216.0 - 0.5);
    }
  }
  for (r = 0; r < reps; ++r) {
    maglev_state st;
    double eta[NX] = {0}, up[NU] = {0}, u[NU], acc = 0.0, t0, t1, t2;
    long k;
    maglev_init(&st, NULL, NULL);
    t0 = now_ns();
    for (k = 0; k < n; ++k) {
      maglev_step(&st, ysamp[k & (NSAMP - 1)], u);
      acc += u[0];
    }
    t1 = now_ns();
    for (k = 0; k < n; ++k) {
      hand_step(eta, ysamp[k & (NSAMP - 1)], up, u);
      acc += u[0];
    }
    t2 = now_ns();
    sink = acc;
    printf("%.4f %.4f\n", (t1 - t0) / n, (t2 - t1) / n);
    if (r == reps - 1) {
      double d = 0.0;
      for (i = 0; i < NX; ++i) d = d > fabs(st.eta[i] - eta[i]) ? d : fabs(st.eta[i] - eta[i]);
      fprintf(stderr, "%.3e\n", d);
    }
  }
  return 0;
}
"""


def _controller() -> dobsym.Controller:
    case = dobsym.examples.maglev()
    design = dobsym.dobc(case.model, gamma=0.1, R=1.0, r=2)
    return dobsym.controller(design, ESO(case.model, 2), MAGLEV_L, Ts=1e-3)


def bench_c(ctrl: dobsym.Controller, cflags: str, n: int, reps: int) -> tuple[list, list, float]:
    d = ctrl.discrete
    assert np.all(d.Gamma_2 == 0)  # ZOH: no Gamma_2 term in the update
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        dobsym.generate_c(ctrl, out, name="maglev")
        l, p, m = ctrl.eso.l, ctrl.eso.p, ctrl.eso.m
        (out / "hand.h").write_text(
            f"#define NX {l}\n#define NY {p}\n#define NU {m}\n"
            "void hand_step(double *eta, const double *y, double *u_prev, double *u);\n")
        arrays = (_carr("Gu", d.Gamma_u) + _carr("K", ctrl.K) + _carr("Phi", d.Phi)
                  + _carr("Gy", d.Gamma_1 - d.Gamma_2))
        (out / "hand.c").write_text(HAND_C % {"arrays": arrays})
        (out / "bench.c").write_text(BENCH_C.replace("#include <time.h>",
                                                     "#include <time.h>\n#include <math.h>"))
        subprocess.run(["gcc", *cflags.split(), "-o", "bench", "bench.c", "maglev.c", "hand.c",
                        "-lm"], cwd=out, check=True)
        proc = subprocess.run([str(out / "bench"), str(n), str(reps)], capture_output=True,
                              text=True, check=True)
    rows = [tuple(map(float, line.split())) for line in proc.stdout.splitlines()]
    return [r[0] for r in rows], [r[1] for r in rows], float(proc.stderr.strip())


def bench_python(ctrl: dobsym.Controller, calls: int, reps: int) -> list[float]:
    rng = np.random.default_rng(0)
    ys = 1e-3 * rng.standard_normal((calls, ctrl.eso.p))
    out = []
    for _ in range(reps):
        eta, u = np.zeros(ctrl.eso.l), np.zeros(ctrl.eso.m)
        t0 = time.thread_time_ns()
        for y in ys:
            e, u_ = ctrl.step(eta, y, u)
            eta, u = np.asarray(e).ravel(), np.asarray(u_).ravel()
        out.append((time.thread_time_ns() - t0) / calls)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cflags", default="-std=c99 -O2")
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--python-calls", type=int, default=2000)
    args = ap.parse_args()
    ctrl = _controller()
    gen, hand, diff = bench_c(ctrl, args.cflags, args.steps, args.reps)
    py = bench_python(ctrl, args.python_calls, max(3, args.reps // 3))
    print(f"MAGLEV step, l = {ctrl.eso.l}, p = {ctrl.eso.p}, m = {ctrl.eso.m}; "
          f"{ctrl.step.n_instructions()} SX instructions; CFLAGS = {args.cflags!r}")
    print(f"(hand loop vs generated state after the last run: max |diff| = {diff:.2e})")
    print(f"{'':34}{'min ns/step':>14}{'median ns/step':>16}")
    for label, xs in (("generated C (maglev_step)", gen), ("hand-written dense C loop", hand),
                      ("Python call of controller.step", py)):
        print(f"{label:34}{min(xs):14.1f}{statistics.median(xs):16.1f}")
    r1 = min(gen) / min(hand)
    r1m = statistics.median(gen) / statistics.median(hand)
    r2 = min(py) / min(gen)
    r2m = statistics.median(py) / statistics.median(gen)
    print(f"generated / hand-written: {r1:.3f} (min), {r1m:.3f} (median)   target <= 1.0")
    print(f"Python / generated:       {r2:.0f}x (min), {r2m:.0f}x (median)   target >= 500x")


if __name__ == "__main__":
    main()
