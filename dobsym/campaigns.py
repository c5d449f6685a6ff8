"""Campaigns: many closed loops of :func:`dobsym.simulate` (parameter sets x noise seeds x
scenarios) on one compiled loop, in parallel, with an on-disk cache.

Every run is the loop of :func:`dobsym.simulate` (the same validation ``_setup``, the same
``closed_loop_step``, the same ``run_loop``): a campaign run and a ``simulate`` call with the
same arguments give the same trajectory. The step is built once per scenario (and noise
structure) and shared by every run of it: the run's parameter vector ``p`` and its noise
samples ``v_k``/``w_k`` are inputs of the step, not part of it.

Runs are grouped in chunks (``chunk`` runs each); a chunk is the unit of parallel work (a thread
of the pool, or one Dask task) and of the cache: with ``cache_dir`` each finished chunk is
written to ``cache_dir/dobsym_campaign_<key>/chunk_<i>.json`` (+ ``.npz`` for kept traces),
``key`` a hash of the campaign's numeric inputs (each run's serialized loop step, initial
state, grid, drawn noise and parameter vector, the cost weight) and of the ``metrics`` function
(its name and code, not the values it closes over), and a restarted campaign reads the chunks
it finds instead of recomputing them. Only the per-run metrics are kept (memory bounded), the
traces only of the runs in ``keep_traces``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import pickle
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from ._controller_base import SampledController
from ._simloop import Loop, build_loop, run_loop
from ._simulate import (
    IntegratorOptions,
    SimulationDiverged,
    SimulationResult,
    _collect,
    _initial_state,
    _Run,
    _setup,
)
from ._validation import check_choice, check_int
from .errors import ArgumentTypeError, DobsymError, ModelError, OptionError

__all__ = ["CampaignResult", "campaign"]

_ENGINES = ("threads", "dask")
_TRACES = ("t", "x", "y", "u", "z")
_SIM_KEYS = ("x0", "exogenous", "measure", "output", "x_op", "u_op", "eta_hat0", "u_prev",
             "actuator_min", "actuator_max", "bounds", "state_names", "gamma", "R", "dt",
             "time_unit", "process_noise")
_SCENARIO_KEYS = frozenset(_SIM_KEYS) | {"noise", "params"}


@dataclass(frozen=True, eq=False)
class CampaignResult:
    """The runs of a campaign, one entry per run (index ``i`` in ``0..N-1``).

    Attributes
    ----------
    metrics : Mapping[str, ndarray (N,)]
        Per-run metrics (NaN where a run diverged or failed, or did not report the metric).
    status : ndarray (N,) of str
        ``"ok"``, ``"diverged"`` (:class:`~dobsym.SimulationDiverged`) or ``"failed"``.
    reasons : tuple of str
        Why a run did not finish (the exception's message; ``""`` for a finished run).
    params : Mapping[str, ndarray (N,)]
        The plant parameter values of each run (all plant parameters, overrides applied).
    index : Mapping[str, ndarray (N,) of int]
        Which entry of ``params``, ``noise`` and ``scenarios`` each run used.
    traces : Mapping[int, Mapping[str, ndarray]]
        ``t``, ``x``, ``y``, ``u``, ``z`` of the runs in ``keep_traces`` that finished.
    diagnostics : Mapping[str, object]
        ``engine``, ``chunks`` (total), ``chunks_computed``, ``chunks_cached``, ``run_time``
        (wall clock, s), ``cache`` (the chunk folder or None).
    """

    metrics: Mapping[str, np.ndarray]
    status: np.ndarray
    reasons: tuple[str, ...]
    params: Mapping[str, np.ndarray]
    index: Mapping[str, np.ndarray]
    traces: Mapping[int, Mapping[str, np.ndarray]] = field(
        default_factory=lambda: MappingProxyType({}))
    diagnostics: Mapping[str, object] = field(default_factory=lambda: MappingProxyType({}))

    def __len__(self) -> int:
        return int(self.status.size)

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the runs that finished."""
        return self.status == "ok"

    def quantiles(self, q: Sequence[float] = (0.05, 0.5, 0.95), *,
                  metrics: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Quantiles ``q`` (in [0, 1]) of each metric over the finished runs (NaN if none)."""
        qs = np.asarray(q, dtype=float).reshape(-1)
        if qs.size == 0 or not np.all((qs >= 0) & (qs <= 1)):
            raise ModelError(f"q must be quantiles in [0, 1]; got {q!r}")
        names = list(self.metrics) if metrics is None else list(metrics)
        out = {}
        for nm in names:
            if nm not in self.metrics:
                raise ModelError(f"metrics: unknown metric {nm!r}; the metrics are "
                                 f"{', '.join(self.metrics)}")
            vals = self.metrics[nm][np.isfinite(self.metrics[nm])]
            out[nm] = np.quantile(vals, qs) if vals.size else np.full(qs.size, np.nan)
        return out

    def to_pandas(self) -> Any:
        """One row per run: the indices, the parameters, the metrics, status and reason."""
        try:
            import pandas as pd
        except ImportError as exc:
            raise DobsymError("to_pandas needs pandas (pip install 'dobsym[pandas]')") from exc
        cols: dict[str, Any] = {}
        cols.update({f"{k}_index": v for k, v in self.index.items()})
        cols.update({f"param:{k}": v for k, v in self.params.items()})
        cols.update(self.metrics)
        cols["status"] = self.status
        cols["reason"] = list(self.reasons)
        return pd.DataFrame(cols)

    def plot(self, metrics: Sequence[str] | None = None, *, bins: int = 30) -> Any:
        """Histograms of the metric distributions over the finished runs; returns the Figure."""
        import matplotlib.pyplot as plt

        names = list(self.metrics) if metrics is None else list(metrics)
        for nm in names:
            if nm not in self.metrics:
                raise ModelError(f"metrics: unknown metric {nm!r}")
        cols = min(3, max(len(names), 1))
        rows = max(1, -(-len(names) // cols))
        fig, axes = plt.subplots(rows, cols, squeeze=False, figsize=(4 * cols, 3 * rows),
                                 layout="constrained")
        for ax, nm in zip(axes.flat, names, strict=False):
            vals = self.metrics[nm][np.isfinite(self.metrics[nm])]
            ax.hist(vals, bins=bins)
            ax.set_title(nm)
            ax.grid(True, alpha=0.3)
        for ax in list(axes.flat)[len(names):]:
            ax.set_visible(False)
        bad = int(np.sum(~self.ok))
        fig.suptitle(f"{len(self)} runs ({bad} not finished)")
        return fig


def _entries(name: str, value: object) -> list[Any]:
    """A per-run argument as a list (None: one entry, None)."""
    if value is None:
        return [None]
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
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
    loops: dict[tuple, Loop] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __getstate__(self) -> dict[str, Any]:  # for Dask process workers: no lock, no loops
        state = dict(self.__dict__)
        state["loops"], state["lock"] = {}, None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.lock = threading.Lock()

    def setup(self, i: int) -> tuple[_Run, dict[str, Any]]:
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
        return _setup(self.plant, self.controller, self.opts, sim), kw

    def loop(self, i: int, run: _Run) -> Loop:
        """The loop of run ``i``: built once per scenario and noise structure."""
        spec = run.spec
        q = None if spec.quantize is None else tuple(spec.quantize.tolist())
        key = (int(self.idx[i, 2]), spec.noise, spec.process_noise, q)
        with self.lock:
            if key not in self.loops:
                self.loops[key] = build_loop(spec, self.opts.compiler)[0]
            return self.loops[key]


def _one(job: _Job, i: int) -> dict[str, Any]:
    """Run ``i``: its metrics, status, reason, parameter vector (and trace when kept)."""
    out: dict[str, Any] = {"p": [], "status": "ok", "reason": "", "metrics": {}}
    try:
        run, kw = job.setup(i)
        out["p"] = run.inputs.get("p", np.zeros(0)).tolist()
        loop = job.loop(i, run)
        s0 = _initial_state(run, kw.get("eta_hat0"), kw.get("u_prev"))
        raw = run_loop(loop, s0, run.t_grid, run.inputs)
        res = _collect(run, raw, {"compiled": loop.compiled, "run_time": raw.run_time})
        values = res.metrics if job.metrics is None else job.metrics(res)
        out["metrics"] = {str(k): float(v) for k, v in dict(values).items()}
        if i in job.keep:
            out["trace"] = {k: np.asarray(getattr(res, k)) for k in _TRACES}
    except SimulationDiverged as exc:
        out["status"], out["reason"] = "diverged", str(exc)
    except Exception as exc:  # a failed run is recorded, never fatal to the campaign
        out["status"], out["reason"] = "failed", f"{type(exc).__name__}: {exc}"
    return out


def _run_chunk(job: _Job, runs: Sequence[int], path: str | None) -> list[dict[str, Any]]:
    """The runs of one chunk, written to ``path`` (.json + .npz) when caching."""
    out = [_one(job, i) for i in runs]
    if path is not None:
        _write_chunk(path, list(runs), out)
    return out


def _write_chunk(path: str, runs: list[int], out: list[dict[str, Any]]) -> None:
    traces = {f"{i}/{k}": v for i, o in zip(runs, out, strict=True)
              for k, v in o.get("trace", {}).items()}
    if traces:
        tmp = path + ".npz.tmp"
        with open(tmp, "wb") as fh:
            np.savez(fh, **traces)
        os.replace(tmp, path + ".npz")
    doc = {"runs": runs, "results": [{k: v for k, v in o.items() if k != "trace"}
                                     for o in out], "traces": bool(traces)}
    tmp = path + ".json.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(doc, fh)
    os.replace(tmp, path + ".json")  # the .json last: its presence means the chunk is done


def _read_chunk(path: str, runs: list[int]) -> list[dict[str, Any]] | None:
    try:
        with open(path + ".json", encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError):
        return None
    if doc.get("runs") != runs:
        return None
    out = doc["results"]
    if doc.get("traces"):
        with np.load(path + ".npz") as z:
            for i, o in zip(runs, out, strict=True):
                if f"{i}/t" in z:
                    o["trace"] = {k: z[f"{i}/{k}"] for k in _TRACES}
    return list(out)


def _digest(obj: Any, h: Any) -> None:
    """Feed a run's inputs to the hash ``h`` (arrays by their bytes, the rest by repr)."""
    if isinstance(obj, np.ndarray):
        h.update(str((obj.dtype, obj.shape)).encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif isinstance(obj, Mapping):
        for k in sorted(obj, key=str):
            h.update(repr(k).encode())
            _digest(obj[k], h)
    else:
        h.update(repr(obj).encode())


def _chunk_keys(job: _Job, chunks: list[list[int]], t_final: float) -> list[str]:
    """One key per chunk: the hash of the campaign's inputs and of the chunk's runs (their
    loop step, initial state, grid and drawn noise and parameter samples)."""
    head = hashlib.sha256()
    code = getattr(job.metrics, "__code__", None)
    _digest({"t_final": t_final, "metrics": getattr(job.metrics, "__qualname__", None),
             "module": getattr(job.metrics, "__module__", None),
             "code": None if code is None else (code.co_code, repr(code.co_consts),
                                                code.co_names),
             "keep": sorted(job.keep), "opts": repr(job.opts)}, head)
    keys = []
    for c, runs in enumerate(chunks):
        h = head.copy()
        h.update(str(c).encode())
        for i in runs:
            try:
                run, kw = job.setup(i)
            except DobsymError as exc:  # recorded as a failed run; its message is its key
                h.update(str(exc).encode())
                continue
            step = job.loop(i, run).step
            h.update(hashlib.sha256(step.serialize().encode()).digest())
            _digest({"inputs": run.inputs, "t": run.t_grid, "gamma": run.gamma,
                     "names": run.names, "unit": run.time_unit,
                     "s0": _initial_state(run, kw.get("eta_hat0"), kw.get("u_prev"))}, h)
        keys.append(h.hexdigest())
    return keys


def _cache_folder(cache_dir: object, keys: list[str]) -> Path:
    if not isinstance(cache_dir, (str, os.PathLike)):
        raise ArgumentTypeError(f"cache_dir must be a path (str or PathLike); got "
                                f"{type(cache_dir).__name__}")
    root = Path(cache_dir)
    if root.exists() and not root.is_dir():
        raise ModelError(f"cache_dir {str(root)!r} exists and is not a folder")
    folder = root / ("dobsym_campaign_" + hashlib.sha256("".join(keys).encode()).hexdigest()[:20])
    folder.mkdir(parents=True, exist_ok=True)
    return folder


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


def _ship(job: _Job, client: Any) -> _Job | str:
    """What a Dask task receives: the job itself when it pickles, else (all workers in this
    process, ``LocalCluster(processes=False)``) a token of the in-process registry."""
    try:
        pickle.loads(pickle.dumps(job))  # a round trip: some objects dump but do not load
        return job
    except Exception as exc:
        workers = client.scheduler_info().get("workers", {})
        if not workers or not all(str(a).startswith("inproc://") for a in workers):
            raise ArgumentTypeError(
                "engine='dask' with process workers needs a picklable plant and controller "
                f"({type(exc).__name__}: {exc}); use in-process workers "
                "(LocalCluster(processes=False)) or engine='threads'") from exc
    token = uuid.uuid4().hex
    _IN_PROCESS[token] = job
    return token


def _run_shipped(job: _Job | str, runs: Sequence[int], path: str | None) -> list[dict]:
    return _run_chunk(_IN_PROCESS[job] if isinstance(job, str) else job, runs, path)


def _execute(job: _Job, todo: list[int], chunks: list[list[int]], paths: list[str | None],
             engine: str, client: Any, workers: int, done: Callable[[int, list], None]) -> None:
    """Compute the chunks ``todo``; ``done(c, results)`` as each finishes (in this thread)."""
    if not todo:
        return
    if engine == "dask":
        import distributed

        token = _ship(job, client)
        futs = {client.submit(_run_shipped, token, chunks[c], paths[c], pure=False): c
                for c in todo}

        try:
            for fut in distributed.as_completed(list(futs)):
                done(futs[fut], fut.result())
        finally:
            client.cancel([f for f in futs if not f.done()])
            if isinstance(token, str):
                _IN_PROCESS.pop(token, None)
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending = {pool.submit(_run_chunk, job, chunks[c], paths[c]): c for c in todo}
        try:
            while pending:
                finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                for fut in finished:
                    done(pending.pop(fut), fut.result())
        finally:
            for fut in pending:
                fut.cancel()


def _assemble(job: _Job, results: list[dict[str, Any]], diagnostics: dict) -> CampaignResult:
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
    return CampaignResult(
        metrics=MappingProxyType(metrics),
        status=np.array([r["status"] for r in results]),
        reasons=tuple(r["reason"] for r in results),
        params=MappingProxyType({nm: pmat[:, j] for j, nm in enumerate(plant_params)}),
        index=MappingProxyType({"params": job.idx[:, 0].copy(), "noise": job.idx[:, 1].copy(),
                                "scenarios": job.idx[:, 2].copy()}),
        traces=MappingProxyType(traces), diagnostics=MappingProxyType(diagnostics))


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
    progress: Callable[[int, int], object] | None = None,
    integrator: str = "cvodes",
    rtol: float = 1e-8,
    atol: float = 1e-10,
    substeps: int = 10,
    compile: bool | str = False,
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
    engine : {"threads", "dask"}
        A thread pool of ``workers`` threads (default: the CPU count), or Dask distributed on
        ``client`` (a ``distributed.Client``; ``pip install 'dobsym[dask]'``). Both run the
        same function per chunk and give the same results bit for bit. Dask workers in other
        processes need a plant and controller that pickle (today's models and plants do not:
        an ArgumentTypeError says so); in-process workers (``LocalCluster(processes=False)``)
        share them through a registry of this process.
    chunk : int
        Runs per chunk (the unit of parallel work and of the cache).
    cache_dir : path, optional
        Where the finished chunks are kept (see the module docstring); a campaign restarted
        with the same arguments reads them instead of recomputing.
    keep_traces : sequence of int
        Runs whose trajectories (t, x, y, u, z) are kept in ``result.traces``.
    progress : callable, optional
        ``progress(chunks_done, chunks_total)`` after each chunk (cached ones included);
        an exception it raises stops the campaign (finished chunks stay in the cache).
    integrator, rtol, atol, substeps, compile, **simulate_kw :
        The other keywords of :func:`dobsym.simulate`, shared by all runs.

    Returns
    -------
    CampaignResult
        A run that diverges (or fails) is recorded with its reason; the others complete.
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
    if progress is not None and not callable(progress):
        raise ArgumentTypeError(f"progress must be a callable (done, total); got "
                                f"{type(progress).__name__}")
    dask_client = _dask_client(client) if engine == "dask" else None
    P, V, S, idx = _combine(params, noise, scenarios, bool(grid))
    N = idx.shape[0]
    keep = set()
    for k in keep_traces:
        kk = check_int("keep_traces", k, minimum=0, error=ModelError)
        if kk >= N:
            raise ModelError(f"keep_traces: run index {kk} out of range (N = {N} runs)")
        keep.add(kk)
    opts = IntegratorOptions(method=integrator, rtol=rtol, atol=atol, substeps=substeps,
                             compile=compile)
    job = _Job(plant=plant, controller=controller, opts=opts,
               base={**simulate_kw, "t_final": t_final}, P=P, V=V, S=S, idx=idx,
               metrics=metrics, keep=frozenset(keep))
    # bad shared arguments fail here, before any work (a run's own entries fail that run)
    _Job(plant=plant, controller=controller, opts=opts, base=job.base, P=[None], V=[None],
         S=[{}], idx=np.zeros((1, 3), dtype=int), metrics=None, keep=frozenset()).setup(0)
    chunks = [list(range(a, min(a + chunk, N))) for a in range(0, N, chunk)]
    paths: list[str | None] = [None] * len(chunks)
    results: list[dict[str, Any] | None] = [None] * N
    folder = None
    cached: list[int] = []
    if cache_dir is not None:
        keys = _chunk_keys(job, chunks, float(t_final))
        folder = _cache_folder(cache_dir, keys)
        for c, runs in enumerate(chunks):
            paths[c] = str(folder / f"chunk_{c:05d}_{keys[c][:16]}")
            got = _read_chunk(paths[c], runs)  # type: ignore[arg-type]
            if got is not None:
                cached.append(c)
                for i, r in zip(runs, got, strict=True):
                    results[i] = r
    count = [len(cached)]

    def done(c: int, out: list) -> None:
        for i, r in zip(chunks[c], out, strict=True):
            results[i] = r
        count[0] += 1
        if progress is not None:
            progress(count[0], len(chunks))

    if progress is not None and cached:
        progress(count[0], len(chunks))
    todo = [c for c in range(len(chunks)) if c not in set(cached)]
    _execute(job, todo, chunks, paths, engine, dask_client, n_workers, done)
    return _assemble(job, [r for r in results if r is not None], {
        "engine": engine, "chunks": len(chunks), "chunks_computed": len(todo),
        "chunks_cached": len(cached), "run_time": time.perf_counter() - t_start,
        "cache": None if folder is None else str(folder)})
