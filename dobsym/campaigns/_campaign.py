"""Campaigns: many closed loops of :func:`dobsym.simulate` (parameter sets x noise seeds x
scenarios) on one compiled loop, in parallel, streamed, with an on-disk cache.

Every run is the loop of :func:`dobsym.simulate` (the same validation ``setup_run``, the same
``closed_loop_step``, the same ``run_loop``): a campaign run and a ``simulate`` call with the
same arguments give the same trajectory. The step is built once per scenario (and noise
structure) and per worker, and shared by every run of it: the run's parameter vector ``p``
and its noise samples ``v_k``/``w_k`` are inputs of the step, not part of it.

Runs are grouped in chunks (``chunk`` runs each); a chunk is the unit of parallel work (a task
of the thread or process pool, or one Dask task) and of the cache (``_campaign_cache``: a
restarted campaign reads the chunks it finds instead of recomputing them). Memory is bounded:
a finished run leaves its metrics, its parameter vector, and optionally its ``fan`` signal on
at most ``fan_points`` instants; whole traces only of the runs in ``keep_traces``. Models,
plants, controllers and noise models pickle, so the job (sent once per worker) reaches Dask
process workers and spawned processes alike.
"""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import multiprocessing
import os
import pickle
import sys
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType, SimpleNamespace
from typing import Any, TextIO

import casadi as ca
import numpy as np

from .._validation import check_choice, check_int
from ..controllers import SampledController
from ..errors import ArgumentTypeError, DobsymError, ModelError, OptionError
from ..simulation import (
    IntegratorOptions,
    Loop,
    LoopRun,
    SimulationDiverged,
    SimulationResult,
    SimulationRun,
    build_loop,
    choose_compiler,
    collect_result,
    initial_loop_state,
    run_loop,
    run_metrics,
    setup_run,
    simulate,
)
from ..simulation import Outcome as _Outcome
from ..simulation import check_outcome as _check_run
from ..simulation import run as _run_checked
from ._cache import cache_folder, chunk_keys, read_chunk, write_chunk
from ._loop import run_finished
from ._result import CampaignResult, FanSpec, fan_spec

__all__ = ["CampaignResult", "campaign"]

_ENGINES = ("threads", "processes", "dask")
_TRACES = ("t", "x", "y", "u", "z")
_SIM_KEYS = ("x0", "exogenous", "measure", "output", "x_op", "u_op", "eta_hat0", "u_prev",
             "actuator_min", "actuator_max", "bounds", "state_names", "gamma", "R", "dt",
             "time_unit", "process_noise", "reference")
_SCENARIO_KEYS = frozenset(_SIM_KEYS) | {"noise", "params"}


def _entries(name: str, value: object) -> list[Any]:
    """A per-run argument as a list (None: one entry, None)."""
    if value is None:
        return [None]
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence):
        raise ArgumentTypeError(f"{name} must be a sequence with one entry per run (a list); "
                                f"got {type(value).__name__}")
    out = list(value)
    if not out:
        raise ModelError(f"{name} must not be empty")
    return out


def _combine(params: object, noise: object, scenarios: object,
             grid: bool) -> tuple[list[Any], list[Any], list[dict], np.ndarray]:
    """The per-run entries and the (N, 3) index of each run into them."""
    P, V, S = (_entries("params", params), _entries("noise", noise),
               _entries("scenarios", scenarios))
    for i, sc in enumerate(S):
        if sc is None:
            S[i] = {}
            continue
        if not isinstance(sc, Mapping):
            raise ArgumentTypeError(f"scenarios[{i}] must be a mapping of simulate keywords; "
                                    f"got {type(sc).__name__}")
        bad = set(sc) - _SCENARIO_KEYS
        if bad:
            raise ModelError(f"scenarios[{i}]: unknown simulate keyword(s) "
                             f"{', '.join(sorted(map(str, bad)))}")
    if grid:
        idx = np.array(list(itertools.product(range(len(P)), range(len(V)), range(len(S)))),
                       dtype=int)
    else:
        sizes = {nm: len(e) for nm, e in (("params", P), ("noise", V), ("scenarios", S))
                 if len(e) > 1}
        n = max(sizes.values(), default=1)
        if any(v != n for v in sizes.values()):
            raise ModelError("params, noise and scenarios must have the same number of entries "
                             f"(one per run; or grid=True); got {sizes}")
        idx = np.array([[i if len(P) > 1 else 0, i if len(V) > 1 else 0,
                         i if len(S) > 1 else 0] for i in range(n)], dtype=int)
    return P, V, S, idx


@dataclass(eq=False)
class _Job:
    """Everything a chunk needs: the runs' arguments and the loops built so far."""

    plant: object
    controller: SampledController
    opts: IntegratorOptions
    base: dict[str, Any]
    P: list[Any]
    V: list[Any]
    S: list[dict]
    idx: np.ndarray
    metrics: Callable[[SimulationResult], Mapping[str, float]] | None
    keep: frozenset[int]
    fan: FanSpec | None = None
    loops: dict[tuple, Loop] = field(default_factory=dict)
    traced: dict[int, object] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __getstate__(self) -> dict[str, Any]:  # for process workers: no lock, no loops
        state = dict(self.__dict__)
        state["loops"], state["traced"], state["lock"] = {}, {}, None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.lock = threading.Lock()

    def setup(self, i: int) -> tuple[SimulationRun, dict[str, Any]]:
        """The validated run ``i`` and its keywords."""
        ip, iv, isc = (int(v) for v in self.idx[i])
        kw = dict(self.base)
        kw.update(self.S[isc])
        if self.P[ip] is not None:
            kw["params"] = self.P[ip]
        if self.V[iv] is not None:
            kw["noise"] = self.V[iv]
        sim = {k: kw.get(k) for k in (*_SIM_KEYS, "t_final", "noise", "params")}
        sim["time_unit"] = kw.get("time_unit") or "s"
        sim["exogenous"] = self.exogenous(isc, sim["exogenous"])
        return setup_run(self.plant, self.controller, self.opts, sim), kw

    def exogenous(self, isc: int, exo: object) -> object:
        """A callable ``exogenous`` of scenario ``isc`` as the SX Function of the time it
        gives, traced once per scenario (not once per run); anything else unchanged (and a
        callable that does not trace is left to ``simulate``'s validation)."""
        if not callable(exo) or isinstance(exo, ca.Function):
            return exo
        with self.lock:
            if isc not in self.traced:
                t = ca.SX.sym("t")
                try:
                    out = exo(t)
                    self.traced[isc] = (ca.Function("exogenous_t", [t], [ca.vec(ca.SX(out))])
                                        if not isinstance(out, Mapping) else exo)
                except Exception:
                    self.traced[isc] = exo
            return self.traced[isc]

    def loop(self, i: int, run: SimulationRun) -> Loop:
        """The loop of run ``i``: built once per scenario and noise structure."""
        spec = run.spec
        q = None if spec.quantize is None else tuple(spec.quantize.tolist())
        compiler = _compiler(self.opts, spec, run.t_grid.size - 1)
        key = (int(self.idx[i, 2]), spec.noise, spec.process_noise, q, spec.method,
               spec.substeps, compiler)
        with self.lock:
            if key not in self.loops:
                self.loops[key] = build_loop(spec, compiler)[0]
            return self.loops[key]


def _compiler(opts: IntegratorOptions, spec: Any, steps: int) -> str | None:
    """The compiler of one run as :func:`dobsym.simulate` chooses it."""
    return choose_compiler(opts, spec, steps)[0]


def _signals(run: SimulationRun, raw: LoopRun) -> SimpleNamespace | None:
    """The recorded t, x, y, u, z of a run that finished, as views of the raw loop output
    (the columns :func:`dobsym.simulate`'s result is made of); None when it did not finish."""
    if raw.failure is not None or not np.all(raw.samples[-1, :] > 0.5):
        return None
    spec, cols, off = run.spec, [], 0
    for size in spec.sample_sizes:
        cols.append(raw.samples[off:off + size, :].T)
        off += size
    y, _, ua, _, z, _ = cols
    return SimpleNamespace(t=run.t_grid, x=raw.states[:spec.nx, :].T, y=y, u=ua, z=z)


def _checked(opts: IntegratorOptions, run: SimulationRun, loop: Loop, raw: LoopRun,
             s0: np.ndarray) -> tuple[SimulationRun, LoopRun]:
    """The run as :func:`dobsym.simulate` ends it: an ``integrator="auto"`` RK4 run passes
    simulate's step-doubling check, or is run again as simulate runs it (more substeps, or
    CVODES)."""
    if opts.method != "auto" or run.spec.method != "rk":
        return run, raw
    first = _Outcome(run.spec, loop, raw, {"integrator": ""})
    if _check_run(opts, first, run.t_grid, run.inputs, 0) is None:
        return run, raw
    again = _run_checked(opts, run.spec, dict(run.notes), s0, run.t_grid, run.inputs)
    return dataclasses.replace(run, spec=again.spec), again.raw


def _one(job: _Job, i: int) -> dict[str, Any]:
    """Run ``i``: its metrics, status, reason, parameter vector (and trace when kept). A run
    that finished and needs no result object (default metrics, trace not kept) takes its
    metrics straight from the loop's output, by the function ``simulate`` uses."""
    out: dict[str, Any] = {"p": [], "status": "ok", "reason": "", "metrics": {}}
    try:
        run, kw = job.setup(i)
        out["p"] = run.inputs.get("p", np.zeros(0)).tolist()
        loop = job.loop(i, run)
        s0 = initial_loop_state(run, kw.get("eta_hat0"), kw.get("u_prev"))
        light = job.metrics is None and i not in job.keep
        raw = run_finished(loop, s0, run.t_grid, run.inputs) if light else None
        if raw is None:
            raw = run_loop(loop, s0, run.t_grid, run.inputs)
        run, raw = _checked(job.opts, run, loop, raw, s0)
        sig: Any = _signals(run, raw) if light else None
        if sig is not None:
            values: Mapping[str, float] = run_metrics(run, raw, sig.z, sig.u, sig.t, sig.t.size)
        else:
            sig = collect_result(run, raw, {"compiled": loop.compiled, "run_time": raw.run_time})
            values = sig.metrics if job.metrics is None else job.metrics(sig)
            if i in job.keep:
                out["trace"] = {k: np.asarray(getattr(sig, k)) for k in _TRACES}
        out["metrics"] = {str(k): float(v) for k, v in dict(values).items()}
        if job.fan is not None:
            out["fan"] = job.fan.values(sig)
    except SimulationDiverged as exc:
        out["status"], out["reason"] = "diverged", str(exc)
    except Exception as exc:  # a failed run is recorded, never fatal to the campaign
        out["status"], out["reason"] = "failed", f"{type(exc).__name__}: {exc}"
    return out


def _run_chunk(job: _Job, runs: Sequence[int], path: str | None) -> list[dict[str, Any]]:
    """The runs of one chunk, written to ``path`` (.json + .npz) when caching."""
    out = [_one(job, i) for i in runs]
    if path is not None:
        write_chunk(path, list(runs), out)
    return out


_WORKER_JOB: list[_Job] = []  # the job of this worker process (engine="processes")


def _init_worker(job: _Job) -> None:
    _WORKER_JOB[:] = [job]


def _run_in_worker(runs: Sequence[int], path: str | None) -> list[dict[str, Any]]:
    return _run_chunk(_WORKER_JOB[0], runs, path)


def _process_pool(job: _Job, workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes, each holding the job once (its loops built once per
    process): forked where the platform can (nothing to pickle, no re-import), else spawned
    (the job pickled)."""
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    if ctx.get_start_method() != "fork":
        try:
            pickle.loads(pickle.dumps(job))
        except Exception as exc:
            raise ArgumentTypeError(f"engine='processes' needs a picklable plant, controller "
                                    f"and metrics here ({type(exc).__name__}: {exc}); use "
                                    "engine='threads'") from exc
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                               initargs=(job,))


def _dask_client(client: object) -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise DobsymError("engine='dask' needs dask.distributed "
                          "(pip install 'dobsym[dask]')") from exc
    if not isinstance(client, distributed.Client):
        raise ArgumentTypeError(f"client must be a distributed.Client for engine='dask'; got "
                                f"{type(client).__name__}")
    return client


_IN_PROCESS: dict[str, _Job] = {}  # jobs of in-process Dask workers, by token


def _ship(job: _Job, client: Any) -> Any:
    """What the Dask tasks receive: the job scattered once to every worker when it pickles
    (Dask's pickle, which takes lambdas), else (all workers in this process,
    ``LocalCluster(processes=False)``) a token of the in-process registry."""
    from distributed.protocol.pickle import dumps, loads

    try:
        loads(dumps(job))  # a round trip: some objects dump but do not load
    except Exception as exc:
        workers = client.scheduler_info().get("workers", {})
        if not workers or not all(str(a).startswith("inproc://") for a in workers):
            raise ArgumentTypeError(
                "engine='dask' with process workers needs a picklable plant, controller and "
                f"metrics ({type(exc).__name__}: {exc}); use in-process workers "
                "(LocalCluster(processes=False)) or engine='threads'") from exc
        token = uuid.uuid4().hex
        _IN_PROCESS[token] = job
        return token
    return client.scatter(job, broadcast=True, hash=False)


def _run_shipped(job: _Job | str, runs: Sequence[int], path: str | None) -> list[dict]:
    return _run_chunk(_IN_PROCESS[job] if isinstance(job, str) else job, runs, path)


def _execute_dask(job: _Job, todo: list[int], chunks: list[list[int]],
                  paths: list[str | None], client: Any,
                  done: Callable[[int, list], None]) -> None:
    import distributed

    shipped = _ship(job, client)
    futs = {client.submit(_run_shipped, shipped, chunks[c], paths[c], pure=False): c
            for c in todo}
    try:
        for fut in distributed.as_completed(list(futs)):
            done(futs[fut], fut.result())
    finally:
        client.cancel([f for f in futs if not f.done()])
        if isinstance(shipped, str):
            _IN_PROCESS.pop(shipped, None)


def _execute(job: _Job, todo: list[int], chunks: list[list[int]], paths: list[str | None],
             engine: str, client: Any, workers: int, done: Callable[[int, list], None]) -> None:
    """Compute the chunks ``todo``; ``done(c, results)`` as each finishes (in this thread)."""
    if not todo:
        return
    if engine == "dask":
        _execute_dask(job, todo, chunks, paths, client, done)
        return
    pool: Executor
    if engine == "processes":
        pool = _process_pool(job, min(workers, len(todo)))
    else:
        pool = ThreadPoolExecutor(max_workers=workers)
    with pool:
        pending = {(pool.submit(_run_in_worker, chunks[c], paths[c]) if engine == "processes"
                    else pool.submit(_run_chunk, job, chunks[c], paths[c])): c for c in todo}
        try:
            while pending:
                finished, _ = wait_futures(list(pending), return_when=FIRST_COMPLETED)
                for fut in finished:
                    done(pending.pop(fut), fut.result())
        finally:
            for fut in pending:
                fut.cancel()


def _assemble(job: _Job, results: list[dict[str, Any]], diagnostics: dict,
              time_unit: str) -> CampaignResult:
    N = len(results)
    names: list[str] = []
    for r in results:
        names.extend(k for k in r["metrics"] if k not in names)
    metrics = {nm: np.array([r["metrics"].get(nm, np.nan) for r in results], dtype=float)
               for nm in names}
    plant_params = list(getattr(job.plant, "params", None) or {})
    pmat = np.array([r["p"] if len(r["p"]) == len(plant_params) else
                     [np.nan] * len(plant_params) for r in results], dtype=float)
    pmat = pmat.reshape(N, len(plant_params))
    traces = {i: MappingProxyType(dict(r["trace"])) for i, r in enumerate(results)
              if "trace" in r}
    fan: dict[str, Any] = {}
    if job.fan is not None:
        values = np.full((N, len(job.fan.t)), np.nan)
        for i, r in enumerate(results):
            if "fan" in r:
                values[i] = r["fan"]
        fan = {"signal": job.fan.label, "kind": job.fan.signal, "index": job.fan.index,
               "t": np.array(job.fan.t), "values": values, "time_unit": time_unit}
    return CampaignResult(
        metrics=MappingProxyType(metrics),
        status=np.array([r["status"] for r in results]),
        reasons=tuple(r["reason"] for r in results),
        params=MappingProxyType({nm: pmat[:, j] for j, nm in enumerate(plant_params)}),
        index=MappingProxyType({"params": job.idx[:, 0].copy(), "noise": job.idx[:, 1].copy(),
                                "scenarios": job.idx[:, 2].copy()}),
        traces=MappingProxyType(traces), diagnostics=MappingProxyType(diagnostics),
        fan=MappingProxyType(fan))


class _TextProgress:
    """A one-line text bar on ``stream``: runs done / total, elapsed time and ETA."""

    def __init__(self, chunks: list[list[int]], stream: TextIO | None = None) -> None:
        self.sizes = [len(c) for c in chunks]
        self.total = sum(self.sizes)
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.perf_counter()
        self.start_runs: int | None = None

    def __call__(self, runs_done: int) -> None:
        elapsed = time.perf_counter() - self.t0
        if self.start_runs is None:
            self.start_runs = runs_done  # the runs read from the cache take no time
        fresh = runs_done - self.start_runs
        left = self.total - runs_done
        eta = f"{elapsed / fresh * left:.1f} s" if fresh > 0 else "?"
        width = 30
        full = int(width * runs_done / max(self.total, 1))
        end = "\n" if runs_done >= self.total else ""
        self.stream.write(f"\rcampaign [{'#' * full}{'.' * (width - full)}] {runs_done}/"
                          f"{self.total} runs, {elapsed:.1f} s elapsed, ETA {eta}  {end}")
        self.stream.flush()


def _kept(keep_traces: Sequence[int], N: int) -> frozenset[int]:
    keep = set()
    for k in keep_traces:
        kk = check_int("keep_traces", k, minimum=0, error=ModelError)
        if kk >= N:
            raise ModelError(f"keep_traces: run index {kk} out of range (N = {N} runs)")
        keep.add(kk)
    return frozenset(keep)


def _from_cache(job: _Job, chunks: list[list[int]], cache_dir: object, t_final: float,
                results: list[dict[str, Any] | None]
                ) -> tuple[list[str | None], Path | None, list[int]]:
    """With ``cache_dir``: the chunk paths, the folder, and the chunks found on disk (their
    runs filled into ``results``); without: no paths, no folder, nothing cached."""
    paths: list[str | None] = [None] * len(chunks)
    if cache_dir is None:
        return paths, None, []
    keys = chunk_keys(job, chunks, t_final)
    folder = cache_folder(cache_dir, keys)
    cached = []
    for c, runs in enumerate(chunks):
        path = str(folder / f"chunk_{c:05d}_{keys[c][:16]}")
        paths[c] = path
        got = read_chunk(path, runs)
        if got is not None:
            cached.append(c)
            for i, r in zip(runs, got, strict=True):
                results[i] = r
    return paths, folder, cached


def _defaults(**given: Any) -> dict[str, Any]:
    """The integrator options not given (None): :func:`dobsym.simulate`'s defaults."""
    sig = inspect.signature(simulate).parameters
    return {k: (sig[k].default if v is None else v) for k, v in given.items()}


def campaign(
    plant: object,
    controller: SampledController,
    *,
    t_final: float,
    params: Sequence[Mapping[str, float] | None] | None = None,
    noise: Sequence[object] | None = None,
    scenarios: Sequence[Mapping[str, Any]] | None = None,
    grid: bool = False,
    metrics: Callable[[SimulationResult], Mapping[str, float]] | None = None,
    engine: str = "threads",
    client: object = None,
    workers: int | None = None,
    chunk: int = 8,
    cache_dir: str | os.PathLike[str] | None = None,
    keep_traces: Sequence[int] = (),
    fan: str | tuple[str, int | str] | None = None,
    fan_points: int = 400,
    progress: bool | Callable[[int, int], object] | None = None,
    integrator: str | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    substeps: int | None = None,
    compile: bool | str | None = None,
    **simulate_kw: Any,
) -> CampaignResult:
    """Run many closed loops of :func:`dobsym.simulate` (3.17) on one compiled loop.

    Parameters
    ----------
    plant, controller, t_final :
        As for :func:`dobsym.simulate`.
    params : sequence of mappings, optional
        One plant-parameter override per entry (``simulate(params=...)``; None: nominal).
    noise : sequence, optional
        One ``simulate(noise=...)`` per entry (a seeded model, or a list per output).
    scenarios : sequence of mappings, optional
        One mapping of further ``simulate`` keywords per entry (``x0``, ``exogenous``,
        ``bounds``, ...; also ``noise``/``params``, which the entries above override).
    grid : bool
        False (default): the entries are paired, run ``i`` uses entry ``i`` of each of
        ``params``, ``noise``, ``scenarios`` (which then have the same length, or one entry
        or None, shared by all runs). True: every combination (params x noise x scenarios,
        the scenario index varying fastest).
    metrics : callable, optional
        ``metrics(result) -> {name: float}`` of a finished :class:`~dobsym.SimulationResult`;
        default ``result.metrics``.
    engine : {"threads", "processes", "dask"}
        Where the chunks run: a pool of ``workers`` threads (default: the CPU count), a pool
        of ``workers`` processes (forked where the platform can; each builds the loop once;
        the choice for CVODES, whose runs do not scale over threads), or Dask distributed on
        ``client`` (a ``distributed.Client``; ``pip install 'dobsym[dask]'``), the job sent
        once to every worker. All run the same function per chunk and give the same results
        bit for bit. Models, plants, controllers and noise models pickle, so Dask process
        workers take them; a job that does not pickle (a user's object) runs only on
        in-process workers (``LocalCluster(processes=False)``), through a registry of this
        process.
    client : distributed.Client, optional
        The Dask client of ``engine="dask"`` (required there, ignored by the other engines).
    workers : int, optional
        The size of the thread or process pool (default: ``os.cpu_count()``); ignored by
        ``engine="dask"``, whose workers are the cluster's.
    chunk : int
        Runs per chunk (the unit of parallel work and of the cache; default 8).
    cache_dir : path, optional
        Where the finished chunks are kept (see the module docstring); a campaign restarted
        with the same arguments reads them instead of recomputing.
    keep_traces : sequence of int
        Runs whose trajectories (t, x, y, u, z) are kept in ``result.traces``.
    fan : str or (str, int or str), optional
        A signal kept, for every finished run, on a common grid of at most ``fan_points``
        instants (memory N x fan_points; ``result.fan``, ``result.fan_chart()``): ``"z"``
        (column 0), ``("y", 1)``, ``("x", 2)`` or ``("x", state name)``; signals as in
        :class:`~dobsym.SimulationResult`.
    fan_points : int
        The most instants of the common fan grid (>= 2, default 400): evenly spaced over
        [0, t_final], and no more than the instants of the simulation grid.
    progress : bool or callable, optional
        True: a one-line text bar on stderr (runs done / total, elapsed time, ETA). A
        callable: ``progress(chunks_done, chunks_total)`` after each chunk (cached ones
        included); an exception it raises stops the campaign (finished chunks stay in the
        cache). None or False (default): silent.
    integrator, rtol, atol, substeps, compile, **simulate_kw :
        The other keywords of :func:`dobsym.simulate`, shared by all runs (None: simulate's
        defaults).

    Returns
    -------
    CampaignResult
        A run that diverges (or fails) is recorded with its reason; the others complete.

    See Also
    --------
    simulate : One closed loop, the unit every run of the campaign is.
    CampaignResult : The per-run metrics, statuses, traces and fan.
    tune : Gradient tuning of the design over the same kind of scenarios.
    """
    t_start = time.perf_counter()
    check_choice("engine", engine, _ENGINES)
    unknown = set(simulate_kw) - set(_SIM_KEYS)
    if unknown:
        raise OptionError(f"campaign: unknown keyword(s) {', '.join(sorted(unknown))}")
    chunk = check_int("chunk", chunk, minimum=1, error=OptionError)
    n_workers = check_int("workers", workers if workers is not None else (os.cpu_count() or 1),
                          minimum=1, error=OptionError)
    if metrics is not None and not callable(metrics):
        raise ArgumentTypeError(f"metrics must be a callable result -> dict; got "
                                f"{type(metrics).__name__}")
    if progress is not None and not isinstance(progress, bool) and not callable(progress):
        raise ArgumentTypeError(f"progress must be True, False, None or a callable (done, "
                                f"total); got {type(progress).__name__}")
    dask_client = _dask_client(client) if engine == "dask" else None
    P, V, S, idx = _combine(params, noise, scenarios, bool(grid))
    N = idx.shape[0]
    keep = _kept(keep_traces, N)
    d = _defaults(integrator=integrator, rtol=rtol, atol=atol, substeps=substeps,
                  compile=compile)
    opts = IntegratorOptions(method=d["integrator"], rtol=d["rtol"], atol=d["atol"],
                             substeps=d["substeps"], compile=d["compile"])
    # bad shared arguments fail here, before any work (a run's own entries fail that run)
    probe = _Job(plant=plant, controller=controller, opts=opts,
                 base={**simulate_kw, "t_final": t_final}, P=[None], V=[None], S=[{}],
                 idx=np.zeros((1, 3), dtype=int), metrics=None, keep=frozenset()).setup(0)[0]
    spec = probe.spec
    fan_ = fan_spec(fan, fan_points, probe.t_grid,
                    {"x": spec.nx, "y": controller.eso.p, "u": spec.m,
                     "z": spec.output.numel_out(0)}, probe.names)
    job = _Job(plant=plant, controller=controller, opts=opts,
               base={**simulate_kw, "t_final": t_final}, P=P, V=V, S=S, idx=idx,
               metrics=metrics, keep=keep, fan=fan_)
    chunks = [list(range(a, min(a + chunk, N))) for a in range(0, N, chunk)]
    results: list[dict[str, Any] | None] = [None] * N
    paths, folder, cached = _from_cache(job, chunks, cache_dir, float(t_final), results)
    count = [len(cached), sum(len(chunks[c]) for c in cached)]  # chunks, runs done
    bar = _TextProgress(chunks) if progress is True else None

    def report() -> None:
        if bar is not None:
            bar(count[1])
        elif callable(progress):
            progress(count[0], len(chunks))

    def done(c: int, out: list) -> None:
        for i, r in zip(chunks[c], out, strict=True):
            results[i] = r
        count[0] += 1
        count[1] += len(chunks[c])
        report()

    if cached or bar is not None:
        report()
    todo = [c for c in range(len(chunks)) if c not in set(cached)]
    _execute(job, todo, chunks, paths, engine, dask_client, n_workers, done)
    return _assemble(job, [r for r in results if r is not None], {
        "engine": engine, "workers": n_workers if engine != "dask" else None,
        "integrator": opts.describe(), "method": probe.spec.method,
        "substeps": probe.spec.substeps if probe.spec.method == "rk" else None,
        "compiler": _compiler(opts, probe.spec, probe.t_grid.size - 1), "chunks": len(chunks),
        "chunks_computed": len(todo),
        "chunks_cached": len(cached), "run_time": time.perf_counter() - t_start,
        "cache": None if folder is None else str(folder)}, probe.time_unit)
