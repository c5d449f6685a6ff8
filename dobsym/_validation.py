"""The validation helpers of dobsym: one per kind of check, each naming the argument.

``as_matrix`` / ``as_vector`` (shapes, finiteness: :class:`ModelError`, naming the matrix and both
shapes), ``check_finite`` / ``check_positive`` (real numbers), ``check_int`` (integers),
``check_choice`` (closed option sets: :class:`OptionError` listing the choices),
``check_instance`` (argument kinds: :class:`ArgumentTypeError`) and ``samples_of`` (a duration
on the sample grid).
Every error is a :class:`~dobsym.DobsymError` (see :mod:`dobsym.errors`).
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable
from typing import Any, Literal, TypeVar, cast, overload

import numpy as np
from numpy.typing import ArrayLike

from .errors import ArgumentTypeError, DesignError, ModelError, OptionError

_T = TypeVar("_T")

__all__ = ["as_array", "as_estimates", "as_matrix", "as_vector", "check_all_finite",
           "check_choice", "check_finite", "check_instance", "check_int", "check_positive",
           "samples_of"]


def as_array(name: str, value: object, *, error: type[Exception] = ModelError,
             what: str = "array") -> np.ndarray:
    """Return ``value`` as a real float array of any shape (finiteness not checked), or raise
    ``error`` naming it: strings, ragged or object input and complex entries are refused
    (never a numpy conversion error, never a ``ComplexWarning`` that drops the imaginary part).
    """
    if isinstance(value, str | bytes):
        raise error(f"{name} must be a real {what} of numbers; got the string {value!r:.60}")
    try:
        arr = np.asarray(value)
    except Exception as exc:  # numpy raises many things on ragged input
        raise error(f"{name} must be a real {what}; could not convert it ({exc})") from None
    if arr.dtype == object:
        flat = arr.ravel().tolist()
        if not all(isinstance(v, numbers.Number | np.number) for v in flat):
            raise error(f"{name} must be a real {what} of numbers; got an object array "
                        "(ragged?, or entries that are not numbers)")
        arr = np.asarray(flat, dtype=complex).reshape(arr.shape)
    if np.iscomplexobj(arr):
        if np.any(np.imag(arr) != 0):
            raise error(f"{name} must be real; got complex entries")
        arr = np.real(arr)
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise error(f"{name} must be a real {what} of numbers; got dtype {arr.dtype}")
    return arr.astype(float)


def as_matrix(
    name: str,
    value: object,
    *,
    rows: int | None = None,
    cols: int | None = None,
    rows_label: str = "",
    cols_label: str = "",
    vector: Literal["column", "row"] = "column",
    error: type[Exception] = ModelError,
) -> np.ndarray:
    """Return ``value`` as a finite real 2-D float array, or raise ``error`` naming it.

    A scalar becomes 1 x 1.  A 1-D vector is accepted where its orientation is unambiguous:
    with ``vector="column"`` a vector whose length matches ``rows`` becomes a column (and, when
    ``rows == 1``, any vector becomes a row); with ``vector="row"`` the roles are swapped.
    """
    arr = as_array(name, value, error=error, what="matrix")
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        k = arr.shape[0]
        if vector == "column":
            if rows is not None and k == rows:
                arr = arr.reshape(k, 1)
            elif rows == 1:
                arr = arr.reshape(1, k)
            elif rows is None:
                arr = arr.reshape(k, 1)
            else:
                raise error(
                    f"{name} must have {rows} rows{_lbl(rows_label)}; got a 1-D vector of "
                    f"length {k}"
                )
        else:
            if cols is not None and k == cols:
                arr = arr.reshape(1, k)
            elif cols == 1:
                arr = arr.reshape(k, 1)
            elif cols is None:
                arr = arr.reshape(1, k)
            else:
                raise error(
                    f"{name} must have {cols} columns{_lbl(cols_label)}; got a 1-D vector of "
                    f"length {k}"
                )
    elif arr.ndim != 2:
        raise error(f"{name} must be 2-D; got an array of shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise error(f"{name} must have {rows} rows{_lbl(rows_label)}; got shape {arr.shape}")
    if cols is not None and arr.shape[1] != cols:
        raise error(f"{name} must have {cols} columns{_lbl(cols_label)}; got shape {arr.shape}")
    if arr.size and not np.all(np.isfinite(arr)):
        raise error(f"{name} must be finite; got NaN or Inf entries (shape {arr.shape})")
    return arr


def as_vector(
    name: str, value: object, *, size: int | None = None, error: type[Exception] = ModelError
) -> np.ndarray:
    """Return ``value`` as a finite real 1-D float array of length ``size``."""
    arr = as_array(name, value, error=error, what="vector")
    arr = arr.reshape(-1) if arr.ndim <= 1 else arr
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    shape = np.shape(cast(ArrayLike, value)) if not isinstance(value, np.ndarray) else value.shape
    if arr.ndim != 1:
        raise error(f"{name} must be a vector; got shape {shape}")
    if size is not None and arr.shape[0] != size:
        raise error(f"{name} must have {size} entries; got shape {shape}")
    if not np.all(np.isfinite(arr)):
        raise error(f"{name} must be finite; got NaN or Inf entries")
    return arr.astype(float)


def as_estimates(
    x_hat: object, w_hat_r: object, *, n: int, q: int, r: int,
    error: type[Exception] = ModelError,
) -> tuple[np.ndarray, np.ndarray]:
    """Validate the estimates (x_hat, w_hat_r) fed to (3.10) and (5.11).

    ``w_hat_r`` stacks [w, w', ..., w^{(r)}] ((r+1) q entries) or is an (r+1, q) array whose
    row i is the i-th derivative; it is returned stacked.
    """
    x = as_vector("x_hat", x_hat, size=n, error=error)
    w_arr = as_array("w_hat_r", w_hat_r, error=error, what="vector")
    if w_arr.ndim == 2 and w_arr.shape == (r + 1, q):
        w_arr = w_arr.reshape(-1)
    return x, as_vector("w_hat_r", w_arr, size=(r + 1) * q, error=error)


def check_choice(name: str, value: object, choices: Iterable[str], *,
                 error: type[Exception] = OptionError) -> str:
    """Exact membership check for a closed option set, listing the choices on failure."""
    choices = tuple(choices)
    if not isinstance(value, str) or value not in choices:
        listed = ", ".join(repr(c) for c in choices)
        raise error(f"{name} must be one of {listed}; got {value!r}")
    return value


@overload
def check_instance(name: str, value: object, kind: type[_T], *, what: str | None = None) -> _T:
    ...


@overload
def check_instance(name: str, value: object, kind: tuple[type, ...], *,
                   what: str | None = None) -> Any:
    ...


def check_instance(name: str, value: object, kind: type | tuple[type, ...], *,
                   what: str | None = None) -> Any:
    """Return ``value``, or raise :class:`ArgumentTypeError` unless it is a ``kind``.

    ``what`` names the expected kind in the message (default: the class names).
    """
    if not isinstance(value, kind):
        kinds = kind if isinstance(kind, tuple) else (kind,)
        expected = what or " or ".join(k.__name__ for k in kinds)
        article = "an" if expected[:1].lower() in "aeiou" else "a"
        raise ArgumentTypeError(f"{name} must be {article} {expected}; got "
                                f"{type(value).__name__}")
    return value


def check_int(name: str, value: object, *, minimum: int = 0,
              error: type[Exception] = ModelError) -> int:
    """Return ``value`` as an int >= ``minimum`` (bools and non-integral floats are refused)."""
    if (isinstance(value, bool) or not isinstance(value, int | np.integer)
            or value < minimum):
        what = {0: "a non-negative integer", 1: "a positive integer"}.get(
            minimum, f"an integer >= {minimum}")
        raise error(f"{name} must be {what}; got {value!r}")
    return int(value)


def _real_number(name: str, value: object, error: type[Exception]) -> float:
    """``value`` as a float: a real number (a Python or numpy scalar, or a 0-d array); strings,
    complex numbers and arrays of more than one dimension are refused naming ``name``."""
    v = cast(ArrayLike, value)
    if (isinstance(value, str | bytes | complex | np.complexfloating) or np.iscomplexobj(v)
            or np.ndim(v) != 0):
        raise error(f"{name} must be a real number; got {value!r:.60}")
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise error(f"{name} must be a real number; got {value!r:.60}") from None


def check_finite(name: str, value: object, *, error: type[Exception] = ModelError) -> float:
    """Return ``value`` as a finite float (any sign), or raise ``error`` naming it."""
    v = _real_number(name, value, error)
    if not np.isfinite(v):
        raise error(f"{name} must be finite; got {value!r}")
    return v


def check_positive(
    name: str, value: object, *, error: type[Exception] = ModelError, allow_zero: bool = False
) -> float:
    """Return ``value`` as a float that is finite and > 0 (or >= 0 with ``allow_zero``)."""
    v = _real_number(name, value, error)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise error(f"{name} must be finite and {rel}; got {value!r}")
    return v


def check_all_finite(what: str, **arrays: object) -> None:
    """Raise :class:`DesignError` naming the first designed quantity (keyword name) with a NaN
    or Inf entry, and ``what`` produced it: the designs never hand on non-finite matrices."""
    for name, a in arrays.items():
        arr = np.asarray(a)
        if arr.size and not np.all(np.isfinite(arr)):
            raise DesignError(f"{what}: the designed {name} is not finite (NaN or Inf entries, "
                              "an overflow of a badly scaled or unstable design); rescale the "
                              "model or change the design parameters")


def samples_of(value: float, Ts: float) -> int | None:
    """``value / Ts`` when ``value`` is a whole number of sample times (to 1e-9 relative), else
    None: the one test of "on the sample grid" (input delays, prediction horizons)."""
    k = int(round(value / Ts))
    return k if abs(k * Ts - value) <= 1e-9 * max(Ts, value) else None


def _lbl(label: str) -> str:
    return f" ({label})" if label else ""
