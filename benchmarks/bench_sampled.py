"""Benchmark of the sampled-data designs (issue 13): the sampled DOBC and the discrete ESOs.

Prints, in one run,

- ``dobsym.dobc(..., Ts=)`` (DARE with cross term + block Stein equation on the exactly
  discretized [x; w_r]) for random stabilizable systems with n = 50 and n = 200 (m = q = 4,
  r = 2, Ts = 0.05), with the relative DARE residual; the continuous ``dobc`` beside it;
- the sampled Kalman ESO (Van Loan noise covariance + DARE on the augmented model) and the
  discrete LMI of Lemma 3.4.1 (delta search) for MAGLEV (Sec. 3.5, r = 2, Ts = 5 ms),
  both in the current-estimator form, with the z-plane placement for comparison.

Times are wall time (perf_counter), min and median of a few repetitions, with one BLAS thread
(set below unless OPENBLAS_NUM_THREADS is given): the machines are shared and noisy, read them
as indicative. Targets: sampled dobc under 1.5 s at n = 200 with
DARE residual <= 1e-10.

    python benchmarks/bench_sampled.py
"""

from __future__ import annotations

import os

# One BLAS thread, as the test suite runs (tests/conftest.py): on the shared 2-core machine a
# threaded OpenBLAS makes these small and mid-size factorizations slower and noisier.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import dobsym  # noqa: E402


def random_model(n: int, m: int, q: int, seed: int) -> dobsym.DisturbedModel:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) / np.sqrt(n) - 0.5 * np.eye(n)  # a few unstable modes remain
    return dobsym.DisturbedModel(A, rng.normal(size=(n, m)), rng.normal(size=(n, q)))


def timed(fn: Callable[[], Any], reps: int) -> tuple[np.ndarray, Any]:
    times, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return np.array(times), out


def fmt(t: np.ndarray) -> str:
    return f"min {t.min() * 1e3:9.2f} ms  median {np.median(t) * 1e3:9.2f} ms"


def bench_dobc(n: int, seed: int, reps: int, Ts: float = 0.05) -> tuple[float, float]:
    model = random_model(n, 4, 4, seed)
    t, design = timed(lambda: dobsym.dobc(model, 1.0, r=2, Ts=Ts), reps)
    tc, _ = timed(lambda: dobsym.dobc(model, 1.0, r=2), reps)
    print(f"dobc(Ts={Ts:g}) random, m = q = 4  n={n:<4} r=2  {fmt(t)}  "
          f"DARE residual {design.are_residual:.2e}   (continuous dobc: {fmt(tc)})")
    return float(t.min()), float(design.are_residual)


def bench_maglev_eso(reps: int) -> None:
    case = dobsym.examples.maglev()
    Ts = 5e-3
    eso = dobsym.ESO(case.model, 2)
    K = dobsym.dobc(case.model, 0.1, 1.0, r=2, Ts=Ts).K
    t, g = timed(lambda: eso.kalman(np.diag([1e4, 1e2, 1e-2]), np.diag([1e-4, 1e-4, 1e-8]),
                                    Ts=Ts), reps)
    print(f"MAGLEV kalman(Ts=5 ms)          l={eso.l:<3} {fmt(t)}  "
          f"max |z| {np.abs(g.eigenvalues).max():.4f}")
    poles = np.exp(-np.linspace(20.0, 64.0, eso.l) * Ts)
    t, _ = timed(lambda: eso.place(poles, Ts=Ts, domain="z"), reps)
    print(f"MAGLEV place(Ts=5 ms, z-plane)  l={eso.l:<3} {fmt(t)}")
    region = dobsym.Disk(0.85, 0.12)
    t, g = timed(lambda: dobsym.lmi_observer_gain(eso, K, region, Ts=Ts), max(1, reps // 5))
    print(f"MAGLEV discrete LMI (delta search, Disk(0.85, 0.12))  {fmt(t)}  "
          f"solves {len(g.search)}  alpha*delta {g.alpha * g.delta:.4g}")


def main() -> None:
    bench_dobc(50, seed=1, reps=10)
    t200, res200 = bench_dobc(200, seed=2, reps=5)
    bench_maglev_eso(reps=10)
    met = "met" if t200 < 1.5 and res200 <= 1e-10 else "NOT met"
    print(f"target (sampled dobc, n = 200): < 1.5 s and DARE residual <= 1e-10: {met} "
          f"({t200:.3f} s, {res200:.1e})")


if __name__ == "__main__":
    main()
