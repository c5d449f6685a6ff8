"""The saved-design file: versioned JSON with its arrays, a digest, and checks on reading.

A document is one JSON object::

    {"format": "dobsym", "version": 1, "kind": "controller", "dobsym_version": "0.1.0",
     "payload": {...}, "sha256": "..."}

Arrays are ``{"shape": [...], "data": [...]}`` with the entries in row-major order; floats
are written by ``repr`` (the shortest string that reads back to the same double, so a reload
is bit for bit) and non-finite entries as the strings ``"inf"``, ``"-inf"``, ``"nan"``.
``sha256`` is the digest of the canonical JSON of everything else: a file edited after dobsym
wrote it is refused. The digest guards against accidents and naive edits, not against a
forger; the loaders also re-validate everything and re-certify what they rebuild.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._version import __version__
from .errors import ModelError

FORMAT = "dobsym"
VERSION = 1
MAX_BYTES = 64 * 1024 * 1024  #: the largest file :func:`read_document` reads

_NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _float(v: float) -> float | str:
    if math.isfinite(v):
        return float(v)
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def encode_array(a: Any) -> dict[str, Any]:
    """A real or complex array as JSON (complex: ``{"real": ..., "imag": ...}``)."""
    arr = np.asarray(a)
    if np.iscomplexobj(arr):
        return {"complex": True, "real": encode_array(arr.real), "imag": encode_array(arr.imag)}
    flat = arr.astype(float).reshape(-1)
    return {"shape": list(arr.shape), "data": [_float(float(v)) for v in flat]}


def decode_array(obj: object, name: str) -> np.ndarray:
    """The array of :func:`encode_array`; ModelError naming ``name`` when it is malformed."""
    if not isinstance(obj, Mapping):
        raise ModelError(f"{name} must be an encoded array; got {type(obj).__name__}")
    if obj.get("complex") is True:
        re_ = decode_array(obj.get("real"), f"{name}.real")
        im = decode_array(obj.get("imag"), f"{name}.imag")
        if re_.shape != im.shape:
            raise ModelError(f"{name}: real and imaginary parts differ in shape")
        return re_ + 1j * im
    shape, data = obj.get("shape"), obj.get("data")
    if (not isinstance(shape, list) or not all(isinstance(s, int) and not isinstance(s, bool)
                                               and 0 <= s for s in shape)
            or not isinstance(data, list)):
        raise ModelError(f"{name} must have an integer 'shape' and a 'data' list")
    if math.prod(shape) != len(data):
        raise ModelError(f"{name}: shape {shape} needs {math.prod(shape)} entries; "
                         f"got {len(data)}")
    vals = []
    for v in data:
        if isinstance(v, bool) or not isinstance(v, int | float | str):
            raise ModelError(f"{name}: entries must be numbers; got {v!r}")
        if isinstance(v, str):
            if v not in _NONFINITE:
                raise ModelError(f"{name}: a string entry must be 'inf', '-inf' or 'nan'; "
                                 f"got {v!r}")
            v = _NONFINITE[v]
        vals.append(float(v))
    out = np.array(vals, dtype=float).reshape(shape)
    return out


def _digest(doc: Mapping[str, Any]) -> str:
    body = {k: doc[k] for k in ("format", "version", "kind", "dobsym_version", "payload")}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def write_document(path: str | os.PathLike[str], kind: str, payload: Mapping[str, Any], *,
                   overwrite: bool = False) -> Path:
    """Write ``payload`` as a document of ``kind`` at ``path`` (a new file; with ``overwrite``
    only a file that is itself a dobsym document is replaced)."""
    if not isinstance(path, str | os.PathLike):
        raise ModelError(f"path must be a str or os.PathLike; got {type(path).__name__}")
    p = Path(path)
    if p.is_symlink() or (p.exists() and not p.is_file()):
        raise ModelError(f"path {str(p)!r} exists and is not a regular file: not written")
    if p.exists():
        if not overwrite:
            raise ModelError(f"path {str(p)!r} exists: not overwritten (overwrite=True "
                             f"replaces a file that dobsym wrote)")
        try:
            read_document(p)
        except ModelError:
            raise ModelError(f"path {str(p)!r} exists and is not a dobsym design file: "
                             f"not overwritten") from None
    if not p.parent.is_dir():
        raise ModelError(f"path {str(p)!r}: the folder {str(p.parent)!r} does not exist")
    doc: dict[str, Any] = {"format": FORMAT, "version": VERSION, "kind": kind,
                           "dobsym_version": __version__, "payload": dict(payload)}
    doc["sha256"] = _digest(doc)
    text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, p)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ModelError(f"path {str(p)!r} could not be written: {exc.strerror}") from None
    return p


def read_document(path: str | os.PathLike[str],
                  kinds: tuple[str, ...] | None = None) -> tuple[str, dict[str, Any]]:
    """(kind, payload) of the document at ``path``; ModelError naming what is wrong."""
    if not isinstance(path, str | os.PathLike):
        raise ModelError(f"path must be a str or os.PathLike; got {type(path).__name__}")
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise ModelError(f"path {str(p)!r} cannot be read: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ModelError(f"path {str(p)!r} is not a regular file")
    if st.st_mode & stat.S_IWOTH or (hasattr(os, "getuid") and st.st_uid not in
                                     (os.getuid(), 0)):
        raise ModelError(f"path {str(p)!r} is writable by others or owned by another user: "
                         f"not loaded (another user could have planted it)")
    if st.st_size > MAX_BYTES:
        raise ModelError(f"path {str(p)!r} has {st.st_size} bytes, over the limit of "
                         f"{MAX_BYTES}")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"),
                         parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ModelError(f"path {str(p)!r} is not a dobsym design file (not valid JSON: "
                         f"{str(exc)[:80]})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelError(f"path {str(p)!r} is not a dobsym design file (no 'format': "
                         f"'{FORMAT}')")
    if doc.get("version") != VERSION:
        raise ModelError(f"path {str(p)!r} has format version {doc.get('version')!r}; this "
                         f"dobsym reads version {VERSION}")
    if not all(k in doc for k in ("kind", "dobsym_version", "payload", "sha256")):
        raise ModelError(f"path {str(p)!r}: the document misses kind, payload or sha256")
    if not isinstance(doc["payload"], dict) or not isinstance(doc["kind"], str):
        raise ModelError(f"path {str(p)!r}: 'kind' must be a string, 'payload' an object")
    try:
        digest = _digest(doc)
    except (TypeError, ValueError):
        raise ModelError(f"path {str(p)!r}: the document cannot be canonicalised") from None
    if doc["sha256"] != digest:
        raise ModelError(f"path {str(p)!r} was modified after dobsym wrote it (its sha256 "
                         f"does not match its content): not loaded")
    if kinds is not None and doc["kind"] not in kinds:
        raise ModelError(f"path {str(p)!r} holds a {doc['kind']!r}; expected one of {kinds}")
    return doc["kind"], doc["payload"]


def field(payload: Mapping[str, Any], key: str, kind: type | tuple[type, ...],
          where: str) -> Any:
    """``payload[key]`` checked to be of ``kind`` (ModelError naming ``where.key``)."""
    if key not in payload:
        raise ModelError(f"{where}: the field {key!r} is missing")
    v = payload[key]
    if isinstance(v, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise ModelError(f"{where}.{key} must be {kind}; got {v!r}")
    if not isinstance(v, kind):
        raise ModelError(f"{where}.{key} has the wrong type {type(v).__name__}")
    return v
