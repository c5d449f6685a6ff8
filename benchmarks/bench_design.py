"""Benchmark of dobc() (Thm 3.3.1): design time and relative ARE residual.

Prints, in one run, the time of ``dobsym.dobc`` for the MAGLEV of Sec. 3.5 (n = 3, r = 2) and
for random stabilizable systems with n = 50 and n = 200 (m = q = 4, r = 5), best of several
repetitions (the machines are shared and noisy), and the relative residual of the ARE (3.2).
Target: under 1 s at n = 200 with residual <= 1e-10.

    python benchmarks/bench_design.py
"""

from __future__ import annotations

import time

import numpy as np

import dobsym


def random_model(n: int, m: int, q: int, seed: int) -> dobsym.DisturbedModel:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) / np.sqrt(n) - 0.5 * np.eye(n)  # a few unstable modes remain
    return dobsym.DisturbedModel(A, rng.normal(size=(n, m)), rng.normal(size=(n, q)))


def bench(label: str, model: dobsym.DisturbedModel, gamma: float, r: int, reps: int) -> None:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        design = dobsym.dobc(model, gamma, r=r)
        times.append(time.perf_counter() - t0)
    t = np.array(times)
    print(f"{label:<28} n={model.n:<4} r={r}  min {t.min() * 1e3:9.2f} ms  "
          f"median {np.median(t) * 1e3:9.2f} ms  ARE residual {design.are_residual:.2e}")


def main() -> None:
    bench("MAGLEV (Sec. 3.5)", dobsym.examples.maglev().model, 0.1, 2, reps=20)
    bench("random, m = q = 4", random_model(50, 4, 4, seed=1), 1.0, 5, reps=10)
    bench("random, m = q = 4", random_model(200, 4, 4, seed=2), 1.0, 5, reps=5)


if __name__ == "__main__":
    main()
