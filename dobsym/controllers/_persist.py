"""Controllers in a saved-design file (:mod:`dobsym._persist`): ``save`` and ``dobsym.load``.

A controller is stored as what builds it: the DOBC design with its computed gains (or the
gain K), the ESO order and the observer gain L with its sample time and form, the limits, the
reference input and the operating point; a predictor controller stores its DOBP's model,
horizon and r (Thm 5.2.1) and the gains. Reading rebuilds the controller through
:func:`dobsym.controller` / :func:`dobsym.predictor_controller` from those numbers, so every
check of those functions runs again, and a sampled loop that was certified is certified
again: an edited gain that breaks the loop is refused.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .._persist import decode_array, encode_array, field, read_document, write_document
from ..errors import DobsymError, ModelError
from ..feedback import DOBC, ReferenceFilter, decode_dobc, encode_dobc
from ..model import decode_model, encode_model
from ..observer import ESO, ObserverGain
from ..predictor import dobp
from ._controller import Controller, PredictorController, controller, predictor_controller

__all__ = ["load", "save"]

KINDS = ("dobc", "controller", "predictor_controller")
_FORMS = ("current", "predictor")


def _opt(a: np.ndarray | None) -> dict[str, Any] | None:
    return None if a is None else encode_array(a)


def _dec_opt(obj: Mapping[str, Any], key: str, where: str) -> np.ndarray | None:
    v = obj.get(key)
    return None if v is None else decode_array(v, f"{where}.{key}")


def _encode_gain(L: np.ndarray, Ts: float | None, form: str | None) -> dict[str, Any]:
    return {"L": encode_array(L), "Ts": Ts, "form": form}


def _common(ctrl: Any) -> dict[str, Any]:
    op = ctrl.operating_point
    ref = getattr(ctrl, "reference", None)
    return {
        "eso_r": int(ctrl.eso.r),
        "model": encode_model(ctrl.eso.model),
        # a discrete ESO gain brings its form as the controller's method
        "gain": _encode_gain(ctrl.L, ctrl.Ts if ctrl.method in _FORMS else None,
                             ctrl.method if ctrl.method in _FORMS else None),
        "K": encode_array(ctrl.K),
        "Ts": ctrl.Ts,
        "method": ctrl.method,
        "u_min": _opt(ctrl.u_min),
        "u_max": _opt(ctrl.u_max),
        "rate_limit": _opt(ctrl.rate_limit),
        # ref_op as the reference rho at rest (what controller(ref_op=) takes)
        "operating_point": None if op is None else {
            **{k: encode_array(getattr(op, k)) for k in ("x_op", "u_op", "y_op")},
            "ref_op": encode_array(op.ref_op[:ref.channels] if ref is not None
                                   else op.ref_op)},
        "certified": bool(ctrl.Ts is not None and ctrl.spectral_radius < 1.0),
    }


def encode(obj: object) -> tuple[str, dict[str, Any]]:
    """(kind, payload) of a DOBC design or a controller."""
    if isinstance(obj, DOBC):
        return "dobc", encode_dobc(obj)
    if isinstance(obj, PredictorController):
        out = _common(obj)
        out["predictor"] = {"model": encode_model(obj.predictor.model),
                            "horizon": float(obj.predictor.horizon), "r": int(obj.predictor.r)}
        return "predictor_controller", out
    if isinstance(obj, Controller):
        out = _common(obj)
        out["design"] = None if obj.design is None else encode_dobc(obj.design)
        ref = obj.reference
        if ref is None:
            out["reference"] = None
        elif ref.filter is None:
            out["reference"] = "derivatives"
        else:
            f = ref.filter
            out["reference"] = {"order": int(f.order), "bandwidth": float(f.bandwidth),
                                "Ts": float(f.Ts), "channels": int(f.channels),
                                **{k: encode_array(getattr(f, k)) for k in "ABCD"},
                                "lag": float(f.lag)}
        return "controller", out
    raise ModelError(f"save: only a DOBC design, a Controller or a PredictorController can be "
                     f"saved; got {type(obj).__name__}")


def save(obj: object, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Write a design or controller to ``path`` (JSON, :mod:`dobsym._persist`).

    Parameters
    ----------
    obj : DOBC, Controller or PredictorController
        What to save.
    path : str or os.PathLike
        The file to write (a new file: an existing one is replaced only with ``overwrite``,
        and only when dobsym wrote it).
    overwrite : bool
        Replace an existing dobsym design file at ``path``.

    Returns
    -------
    pathlib.Path
        The file written.

    See Also
    --------
    load : read it back.
    """
    kind, payload = encode(obj)
    return write_document(path, kind, payload, overwrite=overwrite)


def _decode_gain(obj: object, where: str) -> tuple[np.ndarray, float | None, str | None]:
    if not isinstance(obj, Mapping):
        raise ModelError(f"{where} must be an object")
    L = decode_array(field(obj, "L", Mapping, where), f"{where}.L")
    Ts, form = obj.get("Ts"), obj.get("form")
    if Ts is not None and (isinstance(Ts, bool) or not isinstance(Ts, int | float)):
        raise ModelError(f"{where}.Ts must be None or a number")
    if form is not None and not isinstance(form, str):
        raise ModelError(f"{where}.form must be None or a string")
    return L, None if Ts is None else float(Ts), form


def _options(p: Mapping[str, Any], where: str) -> dict[str, Any]:
    op = p.get("operating_point")
    ops: dict[str, Any] = {}
    if op is not None:
        if not isinstance(op, Mapping):
            raise ModelError(f"{where}.operating_point must be an object")
        ops = {k: decode_array(field(op, k, Mapping, f"{where}.operating_point"),
                               f"{where}.operating_point.{k}")
               for k in ("x_op", "u_op", "y_op", "ref_op")}
        if ops["ref_op"].size == 0:
            del ops["ref_op"]
    method = p.get("method")
    if method is not None and not isinstance(method, str):
        raise ModelError(f"{where}.method must be a string")
    return {"u_min": _dec_opt(p, "u_min", where), "u_max": _dec_opt(p, "u_max", where),
            "rate_limit": _dec_opt(p, "rate_limit", where), "method": method,
            "certify": bool(field(p, "certified", bool, where)), **ops}


def decode(kind: str, p: Mapping[str, Any]) -> Any:
    """The design or controller of :func:`encode`."""
    where = kind
    if kind == "dobc":
        return decode_dobc(p, "dobc")
    model = decode_model(field(p, "model", Mapping, where), f"{where}.model")
    eso = ESO(model, field(p, "eso_r", int, where))
    L, Ts_gain, form = _decode_gain(field(p, "gain", Mapping, where), f"{where}.gain")
    K = decode_array(field(p, "K", Mapping, where), f"{where}.K")
    Ts = p.get("Ts")
    if Ts is not None and (isinstance(Ts, bool) or not isinstance(Ts, int | float) or Ts <= 0):
        raise ModelError(f"{where}.Ts must be None or a positive number")
    opts = _options(p, where)
    if form is not None:  # a discrete gain: its form is the method
        opts["method"] = None
        gain: Any = ObserverGain(L=L, eigenvalues=np.zeros(0), requested=None,
                                 method="loaded", Ts=Ts_gain, form=form)
    else:
        gain = L
    if kind == "predictor_controller":
        pr = field(p, "predictor", Mapping, where)
        pmodel = decode_model(field(pr, "model", Mapping, f"{where}.predictor"),
                              f"{where}.predictor.model")
        predictor = dobp(pmodel, float(field(pr, "horizon", (int, float), f"{where}.predictor")),
                         r=field(pr, "r", int, f"{where}.predictor"))
        opts.pop("ref_op", None)
        return predictor_controller(predictor, eso, gain, K, Ts=Ts, **opts)
    d = p.get("design")
    design: Any = K if d is None else decode_dobc(d, f"{where}.design")
    ref = p.get("reference")
    reference: Any = None
    if ref == "derivatives":
        reference = "derivatives"
    elif isinstance(ref, Mapping):
        w = f"{where}.reference"
        reference = ReferenceFilter(
            **{k: decode_array(field(ref, k, Mapping, w), f"{w}.{k}") for k in "ABCD"},
            Ts=float(field(ref, "Ts", (int, float), w)),
            bandwidth=float(field(ref, "bandwidth", (int, float), w)),
            order=field(ref, "order", int, w), channels=field(ref, "channels", int, w),
            lag=float(field(ref, "lag", (int, float), w)))
    elif ref is not None:
        raise ModelError(f"{where}.reference must be None, 'derivatives' or a filter")
    ctrl = controller(design, eso, gain, Ts=Ts, reference=reference, **opts)
    if not np.array_equal(ctrl.K, K):
        raise ModelError(f"{where}: the stored K is not the design's [Kx, Kw]: the file was "
                         f"edited")
    return ctrl


def load(path: str | os.PathLike[str]) -> Any:
    """Read a design or controller written by ``save`` (``DOBC.save``, ``Controller.save``).

    Parameters
    ----------
    path : str or os.PathLike
        A file written by dobsym (JSON, versioned, with a digest of its content).

    Returns
    -------
    DOBC, Controller or PredictorController
        Equal to the saved object: the same gains bit for bit, the same step.

    Raises
    ------
    ModelError
        The file is not a dobsym design file, of another format version, edited after dobsym
        wrote it, malformed, or writable by another user.
    DesignError
        A sampled loop that was certified when saved fails its certificate on reload.

    See Also
    --------
    save : write one.
    controller, predictor_controller : what the loaded controller is rebuilt by.
    """
    kind, payload = read_document(path, KINDS)
    try:
        return decode(kind, payload)
    except DobsymError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError) as exc:  # defensive
        raise ModelError(f"path {str(path)!r}: malformed {kind}: {exc}") from None
