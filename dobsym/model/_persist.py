"""The model in a saved-design file (:mod:`dobsym._persist`): its matrices and delay."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .._persist import decode_array, encode_array, field
from ..errors import ModelError
from ._lti import DisturbedModel

__all__ = ["decode_model", "encode_model"]


def encode_model(model: DisturbedModel) -> dict[str, Any]:
    """The DisturbedModel (2.7)/(2.8)/(5.1) as JSON: A, Bu, Bw, Cy, Cz and the input delay."""
    return {"A": encode_array(model.A), "Bu": encode_array(model.Bu),
            "Bw": encode_array(model.Bw), "Cy": encode_array(model.Cy),
            "Cz": encode_array(model.Cz), "delay": float(model.delay)}


def decode_model(obj: object, where: str = "model") -> DisturbedModel:
    """The DisturbedModel of :func:`encode_model`, validated by its constructor."""
    if not isinstance(obj, Mapping):
        raise ModelError(f"{where} must be an object; got {type(obj).__name__}")
    mats = {k: decode_array(field(obj, k, Mapping, where), f"{where}.{k}")
            for k in ("A", "Bu", "Bw", "Cy", "Cz")}
    delay = field(obj, "delay", (int, float), where)
    return DisturbedModel(**mats, delay=float(delay))
