"""Benchmark of lmi_observer_gain (Lemma 3.4.1): design time with the delta search.

Prints, in one run, the wall time of ``dobsym.lmi_observer_gain`` with ``delta=None`` (grid +
bounded Brent search over delta, Remark 3.1) for

- MAGLEV (Sec. 3.5, l = 12, K = [Kx, Kv Phi], gamma = 0.1, r = 2) in the disk of radius 40,
- glucose (Sec. 3.6.1, l = 7, gamma = 1e-4, r = 2) in the disk of radius 0.5,
- the delayed oscillator (Sec. 5.4, l = 6, r = 3, K = Psi(0.5)) in the disk of radius 40,

with the number of LMI solves, the alpha delta found and the time per solve, plus the time of
one fixed-delta solve and of the pole-placement routes for comparison. Target: each
delta search under 5 s. The machines are shared: read the times as indicative.

    python benchmarks/bench_eso.py
"""

from __future__ import annotations

import time

import scipy.linalg

import dobsym
from dobsym.lmi import Disk


def cases():
    mg = dobsym.examples.maglev()
    eso_m = dobsym.ESO(mg.model, 2)
    yield "MAGLEV (Sec. 3.5)", eso_m, dobsym.dobc(mg.model, 0.1, 1.0, r=2).K, Disk(0, 40), 5.0
    gl = dobsym.examples.glucose()
    eso_g = dobsym.ESO(gl.model, 2)
    yield ("glucose (Sec. 3.6.1)", eso_g, dobsym.dobc(gl.model, 1e-4, 1.0, r=2).K,
           Disk(0, 0.5), 0.01)
    osc = dobsym.examples.delayed_oscillator()
    eso_o = dobsym.ESO(osc.model, 3)
    psi = scipy.linalg.expm(eso_o.A * 0.5)[: eso_o.n]  # Psi(Dt) = [Phi(Dt), Gamma_w(Dt)]
    yield "delayed oscillator (Sec. 5.4)", eso_o, psi, Disk(0, 40), 5.0


def main() -> None:
    print(f"{'case':<30} {'l':>3} {'search [s]':>10} {'solves':>6} {'s/solve':>8} "
          f"{'alpha*delta':>12} {'delta':>9} {'fixed [s]':>9} {'place [ms]':>10}")
    for label, eso, K, region, d_fixed in cases():
        t0 = time.perf_counter()
        res = dobsym.lmi_observer_gain(eso, K, region)
        t_search = time.perf_counter() - t0
        t0 = time.perf_counter()
        dobsym.lmi_observer_gain(eso, K, region, delta=d_fixed)
        t_fixed = time.perf_counter() - t0
        t0 = time.perf_counter()
        eso.bandwidth(0.5 * region.radius)
        t_place = time.perf_counter() - t0
        n_solves = len(res.search)
        print(f"{label:<30} {eso.l:>3} {t_search:>10.2f} {n_solves:>6} "
              f"{t_search / n_solves:>8.3f} {res.alpha_delta:>12.4g} {res.delta:>9.4g} "
              f"{t_fixed:>9.2f} {t_place * 1e3:>10.2f}")
    print("target: each delta search < 5 s; thesis alpha*delta (delayed oscillator) = 6.87e5")


if __name__ == "__main__":
    main()
