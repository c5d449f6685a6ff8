"""Benchmark of the verification tools (issue 3): IPOPT on the MAGLEV preview OCP, one (3.9).

Run: ``python benchmarks/bench_verification.py``. Prints the IPOPT solve time and iterations for
MAGLEV (gamma = 0.1, thesis Sec. 3.5.2) with N = 500 and N = 2000 for both transcriptions, the
total time including the CasADi/Opti construction, and the time of one evaluation of (3.9).
Target: N = 2000 under 2 s. On a loaded machine set OPENBLAS_NUM_THREADS=1 (small LAPACK calls
slow down ~100x when OpenBLAS threads are oversubscribed).
"""

from __future__ import annotations

import time

import numpy as np

import dobsym


def main() -> None:
    G = dobsym.examples.maglev().model
    d = dobsym.dobc(G, 0.1)
    amp = np.array([[1.0, 0.3], [0.1, 0.05], [1e-3, 5e-4]])
    freq = np.array([[1.0, 2.3], [1.7, 0.6], [0.9, 3.1]])

    def w(t: float) -> np.ndarray:
        return np.sum(amp * np.sin(freq * t), axis=1)

    x0 = np.array([0.1, 0.0, 1e-3])
    T = 3.0
    ref = dobsym.preview_control(d, x0, w, 0.0, horizon=T).u[0]
    print(f"MAGLEV preview OCP, T = {T} s, u_gamma(0) from (3.9) = {ref:.8g}")
    print(f"{'method':>18} {'grid':>8} {'N':>5} {'IPOPT s':>8} {'iter':>5} {'total s':>8} "
          f"{'rel err u[0]':>12}")
    for method in ("collocation", "multiple_shooting"):
        for grid in ("uniform", "graded"):
            for N in (500, 2000):
                t0 = time.perf_counter()
                sol = dobsym.solve_preview_ocp(G, 0.1, None, x0, w, T=T, N=N, method=method,
                                               grid=grid)
                total = time.perf_counter() - t0
                err = abs(sol.u[0, 0] - ref) / abs(ref)
                print(f"{method:>18} {grid:>8} {N:>5} {sol.solve_time:8.3f} "
                      f"{sol.iterations:>5} {total:8.3f} {err:12.2e}")
    reps = 20
    t0 = time.perf_counter()
    for _ in range(reps):
        dobsym.preview_control(d, x0, w, 0.0)
    one = (time.perf_counter() - t0) / reps
    t0 = time.perf_counter()
    for _ in range(reps):
        d.u(x0, w(0.0))
    dobc_one = (time.perf_counter() - t0) / reps
    print(f"one (3.9) evaluation (adaptive quadrature, default horizon): {one * 1e3:.2f} ms")
    print(f"one DOBC (3.10) evaluation, for scale: {dobc_one * 1e6:.1f} us "
          f"(ratio {one / dobc_one:.0f}x)")


if __name__ == "__main__":
    main()
