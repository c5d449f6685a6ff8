"""Benchmark of the Thm 4.2.1 tools on the example of Sec. 4.4 (not a test; prints timings).

Run: ``python benchmarks/bench_stability.py``. Times are wall-clock medians of a few runs on this
machine; the ratios (to one Clarabel solve of (4.8)) are what carries over to another machine.
"""

from __future__ import annotations

import statistics
import time

import dobsym
from dobsym.examples.coupled_scalar_study import coupling_bounds, stability_loop
from dobsym.stability._problem import _LMIProblem


def timed(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    loop = stability_loop()
    model = dobsym.examples.coupled_scalar().model
    eso = dobsym.ESO(model, 0)
    b2 = coupling_bounds(2.0)
    prob = _LMIProblem(loop, objective="attractive", rho=1.0, eps=1e-6)
    prob.solve(b2, 1.33)  # compile once
    rows = [
        ("one Clarabel solve of (4.8)+(4.10), delta fixed (compiled)",
         timed(lambda: prob.solve(b2, 1.33), 10)),
        ("stability_certificate, beta = 2, delta fixed (1.33 / 0.5), (4.11)",
         timed(lambda: dobsym.stability_certificate(loop, b2, rho=1.0, delta_inf=1.33,
                                                    delta_0=0.5))),
        ("stability_certificate, beta = 2, delta fixed, alpha_0 = 0.111",
         timed(lambda: dobsym.stability_certificate(loop, b2, rho=1.0, delta_inf=1.33,
                                                    delta_0=0.5, alpha_0=0.111))),
        ("stability_certificate, beta = 2, delta fixed, E_0 by lambda_max",
         timed(lambda: dobsym.stability_certificate(loop, b2, rho=1.0, delta_inf=1.33,
                                                    delta_0=0.5, objective_0="lambda_max"))),
        ("stability_certificate, beta = 2, delta searched",
         timed(lambda: dobsym.stability_certificate(loop, b2, rho=1.0))),
        ("stability_certificate, beta = 2, delta searched, E_0 by lambda_max",
         timed(lambda: dobsym.stability_certificate(loop, b2, rho=1.0,
                                                    objective_0="lambda_max"))),
        ("certify_coupling, beta = 9.5 (with 4.9)",
         timed(lambda: dobsym.certify_coupling(loop, coupling_bounds(9.5), rho=1.0))),
        ("max_coupling, bracket (2, 10.3), tol 1e-3, with (4.9)",
         timed(lambda: dobsym.max_coupling(loop, coupling_bounds, rho=1.0,
                                           bracket=(2.0, 10.3)), 1)),
        ("max_coupling, bracket (2, 10.3), tol 1e-3, (4.8) alone",
         timed(lambda: dobsym.max_coupling(loop, coupling_bounds, rho=1.0, bracket=(2.0, 10.3),
                                           ball_condition=False), 1)),
        ("instability_threshold, bracket (0, 20), 200 samples",
         timed(lambda: dobsym.instability_threshold(model, -2.0, -1.0, eso, [[41.0], [400.0]],
                                                    1.0, bracket=(0.0, 20.0)))),
    ]
    base = rows[0][1]
    print(f"{'case':<70}{'time (s)':>10}{'x one solve':>13}")
    for name, t in rows:
        print(f"{name:<70}{t:>10.4f}{t / base:>13.1f}")


if __name__ == "__main__":
    main()
