"""Benchmark of the DOBP (issue 6): build and evaluation times, series vs exact form. Not a test.

Measured in one run with thread CPU time (min and median over repetitions; the machine is
shared):

1. time to build a DOBP (``dobsym.dobp``) for n = 2 (the oscillator of Sec. 5.4) and a random
   n = 50 model, r = 3 (Phi, Gamma_w and the bound's mu by block-matrix exponentials);
2. time per prediction: ``DOBP.predict_eso`` from a ``ControlHistory`` (Python, exact pieces,
   memoised) and the SX ``casadi.Function`` ``dobp_predict`` of a sampled controller;
3. relative error of the 30-term series of Annex 2 (``getGamma_wi``) against the exact form, as
   ||A Dt|| grows (oscillator (5.18), Dt from 0.25 to 8 s), the exact form being checked
   against adaptive quadrature.

    OPENBLAS_NUM_THREADS=1 /work/venv/bin/python benchmarks/bench_predictor.py [--reps 7]

(With OpenBLAS's default thread pool, tiny LAPACK calls inside ``scipy.linalg.expm`` can take
milliseconds on a loaded 2-core machine; one thread is the honest setting for 2x2 matrices.)
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
import scipy.integrate
import scipy.linalg

import dobsym
from dobsym import ControlHistory, DisturbedModel


def cpu_times(fn, reps: int, inner: int = 1) -> tuple[float, float]:
    out = []
    for _ in range(reps):
        t0 = time.thread_time()
        for _ in range(inner):
            fn()
        out.append((time.thread_time() - t0) / inner)
    return min(out), statistics.median(out)


def annex2_series(A, B, Dt, i, terms=30):
    S = np.zeros_like(A)
    for j in range(terms + 1):
        S = S + Dt ** (i + 1 + j) / math.factorial(i + 1 + j) * np.linalg.matrix_power(A, j)
    return S @ B


def fmt(t: float) -> str:
    return f"{t * 1e6:10.1f} us" if t < 1e-2 else f"{t * 1e3:10.2f} ms"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args()
    reps = args.reps

    osc = dobsym.examples.delayed_oscillator(delay=0.5).model
    rng = np.random.default_rng(0)
    n = 50
    big = DisturbedModel(rng.standard_normal((n, n)) / np.sqrt(n) - 1.5 * np.eye(n),
                         rng.standard_normal((n, 2)), rng.standard_normal((n, 3)), delay=0.5)

    print("1. build dobsym.dobp(model, Dt = 0.5, r = 3)   (min / median, thread CPU time)")
    for name, G in (("n = 2  (oscillator)", osc), ("n = 50 (random, m = 2, q = 3)", big)):
        lo, med = cpu_times(lambda G=G: dobsym.dobp(G, 0.5, r=3), reps)
        print(f"   {name:<32}{fmt(lo)} / {fmt(med)}")

    print("\n2. one prediction x_hat(t + Dt), Dt = h = 0.5, Ts = 0.05 (10 held inputs)")
    for name, G in (("n = 2 ", osc), ("n = 50", big)):
        P = dobsym.dobp(G, 0.5, r=3)
        l = P.Psi.shape[1]
        H = ControlHistory.sampled(rng.standard_normal((200, G.m)), 0.05, t0=-5.0)
        eta = rng.standard_normal(l)
        P.predict_eso(eta, H, 1.0)  # fill the memo of pieces
        lo_py, med_py = cpu_times(lambda P=P, H=H, eta=eta: P.predict_eso(eta, H, 1.0), reps,
                                  inner=200)
        f = P.function(0.05)
        ubuf = rng.standard_normal((10, G.m))
        lo_ca, med_ca = cpu_times(lambda f=f, eta=eta, ubuf=ubuf: f(eta, ubuf), reps, inner=200)
        print(f"   {name} predict_eso (history)      {fmt(lo_py)} / {fmt(med_py)}")
        print(f"   {name} dobp_predict casadi.Function {fmt(lo_ca)} / {fmt(med_ca)}   "
              f"(ratio {lo_py / lo_ca:.1f}x)")

    print("\n3. Annex 2 series (30 terms) vs exact Gamma_{w,0}, oscillator (5.18)")
    print(f"   {'Dt':>6} {'||A Dt||':>9} {'series rel. err':>16} {'exact rel. err':>15}")
    A, B = osc.A, osc.Bw
    for Dt in (0.25, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0):
        P = dobsym.dobp(osc, Dt, r=0)
        ref, _ = scipy.integrate.quad_vec(lambda s, Dt=Dt: scipy.linalg.expm(A * (Dt - s)) @ B,
                                          0.0, Dt, epsabs=0.0, epsrel=1e-13, limit=2000)
        nr = np.linalg.norm(ref)
        e_series = np.linalg.norm(annex2_series(A, B, Dt, 0) - ref) / nr
        e_exact = np.linalg.norm(P.Gamma_w[0] - ref) / nr
        print(f"   {Dt:6.2f} {np.linalg.norm(A * Dt, 2):9.1f} {e_series:16.2e} {e_exact:15.2e}")


if __name__ == "__main__":
    main()
