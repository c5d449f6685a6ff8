"""The loop of a campaign run that only needs its metrics: :func:`dobsym._simloop.run_loop`'s
mapaccum chunks written straight into arrays allocated once per run (no per-chunk arrays
joined afterwards, one FunctionBuffer per chunk length), so that less of a run holds the
GIL and the threads of a campaign overlap better.

The chunks are the same Function evaluations on the same inputs as ``run_loop``'s, so the
recorded states, samples and quadratures are the same numbers (and the quadratures are
joined the same way, so the metrics' sums run in the same order). Only a run that finishes is
served: where the state dies or the integrator fails, :func:`run_finished` returns None and
the campaign runs ``run_loop`` for the run (for its exact record and reason).
"""

from __future__ import annotations

import time

import numpy as np

from ..simulation import CHUNK_STEPS, Loop, LoopRun, input_rows

__all__ = ["run_finished"]


def run_finished(loop: Loop, s0: np.ndarray, t_grid: np.ndarray,
                 inputs: dict[str, np.ndarray]) -> LoopRun | None:
    """The raw output of ``run_loop(loop, s0, t_grid, inputs)`` when the run finishes alive
    (states (size, N + 1), samples (rows, N + 1), quadratures (nquad, N)); None otherwise."""
    N = len(t_grid) - 1
    if N < 1:
        return None
    t0 = time.perf_counter()
    rows = [input_rows(name, inputs[name], N + 1) for name in loop.inputs]
    nsmp = loop.step.numel_out(1)
    S = np.empty((N + 1, loop.size))
    S[0] = s0
    smp = np.empty((N + 1, nsmp))
    q = np.empty((N, loop.nquad))
    t_row = np.ascontiguousarray(t_grid, dtype=float)
    C = min(N, CHUNK_STEPS)
    buffers: dict[int, tuple] = {}
    for k0 in range(0, N, C):
        nk = min(C, N - k0)
        if nk not in loop.loops:
            loop.loops[nk] = loop.step.mapaccum("closed_loop_chunk", nk)
        if nk not in buffers:
            buffers[nk] = loop.loops[nk].buffer()
        buf, evaluate = buffers[nk]
        views = [S[k0], t_row[k0:k0 + nk], *[r[k0:k0 + nk] for r in rows]]
        outs = [S[k0 + 1:k0 + 1 + nk], smp[k0:k0 + nk], q[k0:k0 + nk]]
        # the same ignores as _simloop._chunk (casadi's and numpy's stubs)
        for i, a in enumerate(views):
            buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type, unused-ignore]
        for i, a in enumerate(outs):
            buf.set_res(i, memoryview(a))  # type: ignore[call-arg, arg-type, unused-ignore]
        evaluate()
        if buf.ret() != 0 or np.any(smp[k0:k0 + nk, -1] < 0.5):
            return None  # failed or died: run_loop records it
    last = [r[N] for r in rows]
    smp[N] = np.asarray(loop.sample(S[N], t_grid[-1], *last)).ravel()
    if smp[N, -1] < 0.5:
        return None
    # the quadratures joined as run_loop joins them (their memory order decides the order of
    # the sums in the metrics, hence their last bits)
    quads = np.hstack([q[k0:k0 + C].T for k0 in range(0, N, C)])
    return LoopRun(states=S.T, samples=smp.T, quads=quads, failure=None,
                   run_time=time.perf_counter() - t0)
