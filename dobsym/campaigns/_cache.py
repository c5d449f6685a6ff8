"""The on-disk chunk cache of :func:`dobsym.campaign`: chunk keys and chunk files.

A finished chunk is ``<folder>/chunk_<c>_<key>.json`` (the per-run results) and, when it kept
traces or fan signals, ``.npz`` beside it; the ``.json`` is written last (atomically), so its
presence means the chunk is complete. The key of a chunk hashes the campaign's inputs (each
run's serialized loop step, initial state, grid, drawn noise and parameter vector, the cost
weight, the fan signal) and the ``metrics`` function (its name and code, not the values it
closes over).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ArgumentTypeError, DobsymError, ModelError
from ..simulation import initial_loop_state

__all__ = ["cache_folder", "chunk_keys", "read_chunk", "write_chunk"]

_TRACES = ("t", "x", "y", "u", "z")


def write_chunk(path: str, runs: list[int], out: list[dict[str, Any]]) -> None:
    """The results ``out`` of the chunk's ``runs`` as ``path.json`` (+ ``path.npz``)."""
    arrays = {f"{i}/{k}": v for i, o in zip(runs, out, strict=True)
              for k, v in o.get("trace", {}).items()}
    arrays.update({f"{i}/fan": o["fan"] for i, o in zip(runs, out, strict=True) if "fan" in o})
    if arrays:
        tmp = path + ".npz.tmp"
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path + ".npz")
    doc = {"runs": runs, "results": [{k: v for k, v in o.items() if k not in ("trace", "fan")}
                                     for o in out], "arrays": bool(arrays)}
    tmp = path + ".json.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(doc, fh)
    os.replace(tmp, path + ".json")  # the .json last: its presence means the chunk is done


def read_chunk(path: str, runs: list[int]) -> list[dict[str, Any]] | None:
    """The results of a finished chunk, or None when it is not (completely) on disk."""
    try:
        with open(path + ".json", encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError):
        return None
    if doc.get("runs") != runs:
        return None
    out = doc["results"]
    if doc.get("arrays"):
        with np.load(path + ".npz") as z:
            for i, o in zip(runs, out, strict=True):
                if f"{i}/t" in z:
                    o["trace"] = {k: z[f"{i}/{k}"] for k in _TRACES}
                if f"{i}/fan" in z:
                    o["fan"] = z[f"{i}/fan"]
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


def chunk_keys(job: Any, chunks: list[list[int]], t_final: float) -> list[str]:
    """One key per chunk of the campaign ``job`` (a ``campaigns._Job``): the hash of the
    campaign's inputs and of the chunk's runs (their loop step, initial state, grid and drawn
    noise and parameter samples)."""
    head = hashlib.sha256()
    code = getattr(job.metrics, "__code__", None)
    _digest({"t_final": t_final, "metrics": getattr(job.metrics, "__qualname__", None),
             "module": getattr(job.metrics, "__module__", None),
             "code": None if code is None else (code.co_code, repr(code.co_consts),
                                                code.co_names),
             "keep": sorted(job.keep), "opts": repr(job.opts), "fan": repr(job.fan)}, head)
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
                     "s0": initial_loop_state(run, kw.get("eta_hat0"), kw.get("u_prev"))}, h)
        keys.append(h.hexdigest())
    return keys


def cache_folder(cache_dir: object, keys: list[str]) -> Path:
    """The campaign's folder in ``cache_dir`` (created), named by the hash of its keys."""
    if not isinstance(cache_dir, str | os.PathLike):
        raise ArgumentTypeError(f"cache_dir must be a path (str or PathLike); got "
                                f"{type(cache_dir).__name__}")
    root = Path(cache_dir)
    if root.exists() and not root.is_dir():
        raise ModelError(f"cache_dir {str(root)!r} exists and is not a folder")
    folder = root / ("dobsym_campaign_" + hashlib.sha256("".join(keys).encode()).hexdigest()[:20])
    folder.mkdir(parents=True, exist_ok=True)
    return folder
