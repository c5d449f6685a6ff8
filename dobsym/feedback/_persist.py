"""A DOBC design (Thm 3.3.1) in a saved-design file (:mod:`dobsym._persist`).

The gains are stored as computed and read back bit for bit; the model is stored with them,
and reading re-checks that the stored gains are the design of that model: the closed loop
``Acl = A + Bu Kx`` must be the stored one (to round-off), so a file whose gains were edited
is refused even when its digest was recomputed.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.linalg

from .._linalg import zoh
from .._persist import decode_array, encode_array, field
from ..errors import ModelError
from ..model import decode_model, encode_model
from ._dobc import DOBC

__all__ = ["decode_dobc", "encode_dobc"]

_ARRAYS = ("R", "S", "Kx", "Kv", "Acl", "Phi", "K")


def encode_dobc(design: DOBC) -> dict[str, Any]:
    """The DOBC's model, weights and computed gains as JSON."""
    out: dict[str, Any] = {"model": encode_model(design.model), "gamma": float(design.gamma),
                           "r": int(design.r), "Ts": design.Ts,
                           "are_residual": float(design.are_residual),
                           "convergence_bandwidth": float(design.convergence_bandwidth)}
    out.update({k: encode_array(getattr(design, k)) for k in _ARRAYS})
    out["Kw"] = [encode_array(k) for k in design.Kw]
    out["Kr"] = [encode_array(k) for k in design.Kr]
    out["Sr"] = None if design.Sr is None else encode_array(design.Sr)
    return out


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def decode_dobc(obj: object, where: str = "design") -> DOBC:
    """The DOBC of :func:`encode_dobc`, its gains re-checked against its model."""
    if not isinstance(obj, Mapping):
        raise ModelError(f"{where} must be an object; got {type(obj).__name__}")
    model = decode_model(field(obj, "model", Mapping, where), f"{where}.model")
    arr = {k: _readonly(decode_array(field(obj, k, Mapping, where), f"{where}.{k}"))
           for k in _ARRAYS}
    gamma = float(field(obj, "gamma", (int, float), where))
    r = field(obj, "r", int, where)
    Ts = obj.get("Ts")
    if Ts is not None and (isinstance(Ts, bool) or not isinstance(Ts, int | float) or Ts <= 0):
        raise ModelError(f"{where}.Ts must be None or a positive number; got {Ts!r}")
    Kw = tuple(_readonly(decode_array(k, f"{where}.Kw[{i}]"))
               for i, k in enumerate(field(obj, "Kw", list, where)))
    Kr = tuple(_readonly(decode_array(k, f"{where}.Kr[{i}]"))
               for i, k in enumerate(field(obj, "Kr", list, where)))
    Sr = None if obj.get("Sr") is None else _readonly(decode_array(obj["Sr"], f"{where}.Sr"))
    n, m, q = model.n, model.m, model.q
    # (Kv, S and Phi differ in shape between the continuous and the sampled design)
    shapes = {"R": (m, m), "Kx": (m, n), "Acl": (n, n), "K": (m, n + (r + 1) * q)}
    for k, shp in shapes.items():
        if arr[k].shape != shp:
            raise ModelError(f"{where}.{k} must have shape {shp}; got {arr[k].shape}")
    if len(Kw) != r + 1 or any(k.shape != (m, q) for k in Kw):
        raise ModelError(f"{where}.Kw must hold r + 1 = {r + 1} gains of shape {(m, q)}")
    if not all(np.all(np.isfinite(a)) for a in (*arr.values(), *Kw, *Kr)):
        raise ModelError(f"{where}: the gains must be finite")
    # the stored gains are the design of the stored model: Acl = A + Bu Kx (sampled:
    # Ad + Bd Kx of the ZOH discretization), K = [Kx, Kw...]
    if Ts is None:
        Ad, Bd = model.A, model.Bu
    else:
        Ad, Bd = zoh(model.A, model.Bu, float(Ts))
    Acl = Ad + Bd @ arr["Kx"]
    scale = max(1.0, float(np.abs(Ad).max()), float(np.abs(Bd @ arr["Kx"]).max()))
    tol = 1e3 * np.finfo(float).eps * scale * max(n, 1)
    if (float(np.abs(Acl - arr["Acl"]).max(initial=0.0)) > tol
            or not np.array_equal(arr["K"][:, :n], arr["Kx"])
            or not np.array_equal(arr["K"][:, n:], np.hstack(Kw))):
        raise ModelError(f"{where}: the stored gains are not a design of the stored model "
                         f"(Acl != A + Bu Kx or K != [Kx, Kw]): the file was edited")
    lu = () if Ts is not None else scipy.linalg.lu_factor(-arr["Acl"].T)
    return DOBC(model=model, gamma=gamma, R=arr["R"], r=r, S=arr["S"], Kx=arr["Kx"],
                Kv=arr["Kv"], Acl=arr["Acl"], Phi=arr["Phi"], Kw=Kw, K=arr["K"],
                are_residual=float(field(obj, "are_residual", (int, float), where)),
                convergence_bandwidth=float(field(obj, "convergence_bandwidth", (int, float),
                                                  where)),
                Ts=None if Ts is None else float(Ts), Sr=Sr, Kr=Kr, _lu=lu)
