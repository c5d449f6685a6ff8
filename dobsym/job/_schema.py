"""The model file of ``dobsym design MODEL.toml``: its format, parsing and validation.

A model file is TOML (Python >= 3.11: ``tomllib``; 3.10 needs the ``tomli`` package)::

    name = "maglev"                      # C identifier of the package (default: file stem)

    [model]                              # the disturbed model (2.8): x' = A x + Bu u + Bw w
    A  = [[-4.76, -634.9, 0.0], ...]     # n x n
    Bu = [[0.476], [0.0], [0.0]]         # n x m
    Bw = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    Cy = [[1, 0, 0], ...]                # optional (identity): y = Cy x
    Cz = [[1, 0, 0], ...]                # optional (identity): cost weight z = Cz x (2.9)
    delay = 0.0                          # optional input delay h (5.1), a whole number of
                                         # sampling.Ts; h > 0: the DOBP design below

    [design]                             # Thm 3.3.1
    gamma = 0.1
    R = [[1.0]]                          # optional (identity)
    r = 2                                # optional (0): derivatives of w fed forward
    law = "dobc"                         # only with delay > 0: "dobc" or "state" (below)

    [observer]                           # exactly one of L, poles, bandwidth, region, kalman
    L = [[...], ...]                     # the l x p gain itself, or
    poles = [-20, -21, [-19, 3], ...]    # l s-plane poles ([re, im] for a complex one), or
    bandwidth = 20.0                     # all poles at -bandwidth (ESO.bandwidth), or
    region = { disk = [0.0, 0.5] }       # LMI region of Lemma 3.4.1 (dobsym.lmi_observer_gain
                                         # with K = [Kx, Kv Phi]); s-plane keys disk = [center,
                                         # radius], half_plane = alpha (Re s < -alpha),
                                         # sector_deg = half-angle (several intersect), or the
                                         # z-plane z_disk = [center, radius] (alone), or
    kalman = { Q_w = [[1e3]], R_v = [[1e-6]] }   # steady-state Kalman ESO (ESO.kalman; Q_x)
    delta = 5.0                          # with region: the decay rate of (3.20a) (default:
                                         # searched)
    structure = "full"                   # with poles: "full" or "decoupled" (ESO.place)

    [sampling]
    Ts = 0.001
    method = "zoh"                       # or "foh" (hold on y of a discretized continuous ESO)
    design = "sampled"                   # or "continuous" (below)

    [saturation]                         # optional, model (deviation) coordinates
    u_min = [-100.0]
    u_max = [100.0]
    rate_limit = [5000.0]                # optional: |du/dt| per time unit

    [operating_point]                    # optional: the C works in absolute units
    x_op = [0.0, 0.0, 0.015]             # n; u_op (m), y_op (p, default Cy x_op)

    [reference]                          # optional: a tracking design, z = Cz x - Sr rho
    track = [0]                          # the z entries that track rho (0-based; default all)
    kind = "filter"                      # the C step takes rho_k, filtered (order design.r,
    bandwidth = 20.0                     # rad per time unit, < pi / Ts), or "derivatives":
                                         # it takes [rho; rho'; ...; rho^(r)] (no bandwidth)

    [codegen]                            # optional
    precision = "double"                 # or "float"

Design chains (``sampling.design``). ``"sampled"`` (the default): the sampled-data DOBC
(``dobsym.dobc(..., Ts=)``, the continuous cost (2.9) minimized over ZOH-held inputs) and a
discrete-time ESO designed on the exactly discretized augmented model, current form, where the
observer specification has a discrete counterpart: ``poles`` (structure "full") mapped by
z = exp(lambda Ts), ``kalman`` (sampled DARE; R_v the covariance of the samples), ``region =
{ z_disk = ... }`` (discrete Lemma 3.4.1). ``L``, ``bandwidth``, ``poles`` with structure
"decoupled" and the s-plane regions have none: the continuous ESO (3.17a) is discretized
(``method``, ZOH/FOH on y) under the sampled-data DOBC. ``"continuous"``: Thm 3.3.1 and the
continuous ESO discretized (``kalman``: the continuous filter ARE with intensity R_v Ts;
``z_disk``: the s-plane disk on the real interval ln(center -+ radius) / Ts). The job designs
both chains, compares them in the report and ships the requested one (refused when its
sampled loop is unstable, naming the other chain if that one is stable).

Every problem is a :class:`ModelFileError` naming the key (``model.Bw``, ``observer.poles``,
``model.A[1][0]``) and the problem. The full reference of the format (every key, its type and
default) is ``codegen/FORMAT.md``, installed with the examples as ``dobsym.model_files``.

Limits (checked before anything is computed; a file beyond them is refused, exit status 2):
the file must be a regular file of at most ``MAX_FILE_BYTES`` = 1 MB of UTF-8 text (at most
that much is read), arrays at most 2-D (a matrix is an array of rows); n, m, q, p and the rows
of Cz at most ``MAX_DIM`` = 200, ``design.r`` at most ``MAX_R`` = 10, the ESO order
l = n + (r+1) q at most ``MAX_ORDER`` = 200 and the delay line (h / Ts) m, the delayed inputs
the controller carries, at most ``MAX_DELAY_INPUTS`` = 2000. ``[reference]``: ``track`` distinct
indices of z (n_rho <= n_z), ``reference.bandwidth`` below pi / Ts, ``reference.order`` =
``design.r``, and no ``[reference]`` with ``model.delay > 0``.

Input delay (``model.delay = h > 0``): the controller (:mod:`dobsym.design_job`) is the
sampled ESO (5.14a), fed u(t - h), + DOBP (5.14b)/(5.16) with horizon Dt = h (Thm 5.2.1,
Sec. 5.3-5.4), :func:`dobsym.predictor_controller`. ``design.law = "dobc"`` (the default)
applies the DOBC gain K = [Kx, Kv Phi] of Thm 3.3.1 to [x_hat; w_hat_r](t + h) (u(t) acts on
the plant at t + h, so the law (3.10) is applied to the prediction); ``"state"`` applies Kx
only, u = Kx x_hat(t + h) (the FSA form of (5.19)). An ``observer.region`` is then Lemma 3.4.1
with K = Psi(Dt) = [Phi(Dt), Gamma_w(Dt)] in (3.20b) (Sec. 5.3). h must be a whole number of
sample times. The stability check is the spectral radius of the sampled loop of the delayed
design model with the controller step (``controller.sampled_loop()``).

:func:`parse_design` validates a parsed file (a mapping) into a :class:`DesignSpec`;
:func:`load_design_file` reads and parses one. The job itself is
:func:`dobsym.design_job.run_design`.
"""

from __future__ import annotations

import math
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from .._validation import as_matrix, samples_of
from ..deploy import Precision, check_c_name
from ..errors import ModelError
from ..model import DisturbedModel

__all__ = ["CHAINS", "LAWS", "MAX_DELAY_INPUTS", "MAX_DIM", "MAX_FILE_BYTES", "MAX_ORDER",
           "MAX_R", "REFERENCE_KINDS", "DesignSpec", "ModelFileError", "load_design_file",
           "parse_design"]

#: Largest model file read (bytes); at most this much + 1 is read.
MAX_FILE_BYTES = 1_000_000
#: Largest n, m, q, p of a model file.
MAX_DIM = 200
#: Largest design.r (derivatives of w fed forward).
MAX_R = 10
#: Largest ESO order l = n + (r+1) q (the ESO construction grows fast with l).
MAX_ORDER = 200
#: Largest delay line of a delayed model: (h / Ts) m delayed inputs carried by the controller.
MAX_DELAY_INPUTS = 2000

#: The laws of a delayed model (``design.law``): the DOBC gain on the prediction, or Kx only.
LAWS = ("dobc", "state")
#: The reference inputs of a tracking design (``reference.kind``): the C step takes the sample
#: rho_k, filtered by ``dobsym.reference_filter``, or the stacked [rho; ...; rho^(r)] itself.
REFERENCE_KINDS = ("filter", "derivatives")
#: The design chains (``sampling.design``): the sampled-data DOBC (``dobc(..., Ts=)``) with a
#: discrete-time ESO where the observer specification has one, or Thm 3.3.1 with the
#: continuous-time ESO (3.17a), discretized.
CHAINS = ("sampled", "continuous")

_KEYS: dict[str, tuple[set[str], set[str]]] = {  # section -> (required, optional)
    "": (set(), {"name", "description", "model", "design", "observer", "sampling",
                 "saturation", "codegen", "operating_point", "reference"}),
    "model": ({"A", "Bu", "Bw"}, {"Cy", "Cz", "delay"}),
    "design": ({"gamma"}, {"R", "r", "law"}),
    "observer": (set(), {"L", "poles", "bandwidth", "structure", "region", "delta", "kalman"}),
    "sampling": ({"Ts"}, {"method", "design"}),
    "saturation": (set(), {"u_min", "u_max", "rate_limit"}),
    "operating_point": (set(), {"x_op", "u_op", "y_op"}),
    "reference": (set(), {"track", "kind", "bandwidth", "order"}),
    "codegen": (set(), {"precision", "name"}),
}
_REQUIRED_SECTIONS = ("model", "design", "observer", "sampling")

class ModelFileError(ModelError):
    """A model file is malformed; ``key`` names the offending entry (``"model.Bw"``)."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}")
        self.key = key
        self.problem = problem


@dataclass(frozen=True, eq=False)
class DesignSpec:
    """A validated design job (from a model file, or the built-in MAGLEV of ``dobsym design``)."""

    name: str
    source: str
    model: DisturbedModel
    gamma: float
    R: np.ndarray | None
    r: int
    observer: Mapping[str, Any]
    Ts: float
    method: str
    u_min: np.ndarray | None
    u_max: np.ndarray | None
    precision: Precision
    description: str = ""
    text: str = ""
    law: str = "dobc"
    chain: str = "sampled"
    rate_limit: np.ndarray | None = None
    operating_point: Mapping[str, np.ndarray] = field(default_factory=dict)
    #: The [reference] table of a tracking design, or None: ``track`` (the z indices that
    #: track rho, 0-based), ``kind`` (REFERENCE_KINDS), ``bandwidth`` (kind "filter"; else
    #: None).
    reference: Mapping[str, Any] | None = None

    def selection(self) -> np.ndarray | None:
        """The selection matrix Sr (n_z, n_rho) of z = Cz x - Sr rho (None: no tracking)."""
        if self.reference is None:
            return None
        return np.eye(self.model.Cz.shape[0])[:, list(self.reference["track"])]


# ----------------------------------------------------------------------------- parsing


def _section(data: Mapping[str, Any], sec: str) -> Mapping[str, Any]:
    val = data.get(sec, {}) if sec else data
    if not isinstance(val, Mapping):
        raise ModelFileError(sec, f"must be a table ([{sec}]); got {type(val).__name__}")
    required, optional = _KEYS[sec]
    unknown = set(val) - required - optional
    for key in sorted(unknown):
        import difflib

        where = f"{sec}.{key}" if sec else key
        known = ", ".join(sorted(required | optional))
        close = difflib.get_close_matches(key, sorted(required | optional), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ModelFileError(where, f"unknown key (known keys: {known}){hint}")
    for key in sorted(required - set(val)):
        raise ModelFileError(f"{sec}.{key}", "missing required key")
    return val


def _check_numbers(key: str, value: Any, depth: int = 0) -> None:
    """Name the first entry of a nested list that is not a number, or a ragged row."""
    if isinstance(value, bool) or isinstance(value, str):
        raise ModelFileError(key, f"expected a number, got {value!r:.60} "
                             f"({type(value).__name__})")
    if isinstance(value, int | float):
        return
    if not isinstance(value, list):
        raise ModelFileError(key, f"expected a number or an array, got {type(value).__name__}")
    if depth >= 2:
        raise ModelFileError(key, "arrays nest at most 2 deep (a matrix is an array of rows)")
    lengths = {len(v) for v in value if isinstance(v, list)}
    if any(isinstance(v, list) for v in value) and (
        len(lengths) > 1 or not all(isinstance(v, list) for v in value)
    ):
        sizes = [len(v) if isinstance(v, list) else "a number" for v in value]
        raise ModelFileError(key, f"rows must all have the same length; got {sizes}")
    for i, v in enumerate(value):
        _check_numbers(f"{key}[{i}]", v, depth + 1)


def _matrix(key: str, value: Any, **kw: Any) -> np.ndarray:
    _check_numbers(key, value)
    try:
        return as_matrix(key, value, error=ModelError, **kw)
    except ModelError as exc:
        raise ModelFileError(key, str(exc).removeprefix(key).strip()) from None


def _number(key: str, value: Any, *, positive: bool = False, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ModelFileError(key, f"expected a number, got {value!r:.60} "
                             f"({type(value).__name__})")
    if integer and (not isinstance(value, int) or value < 0):
        raise ModelFileError(key, f"must be a non-negative integer; got {value!r:.60}")
    if not math.isfinite(value) or (positive and value <= 0):
        raise ModelFileError(key, f"must be finite{' and > 0' if positive else ''}; got "
                             f"{value!r:.60}")
    return value


def _choice(key: str, value: Any, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ModelFileError(key, f"must be one of {', '.join(map(repr, choices))}; got "
                             f"{value!r:.60}")
    return value


def _poles(key: str, value: Any) -> np.ndarray:
    if not isinstance(value, list) or not value:
        raise ModelFileError(key, "must be a non-empty array of poles (numbers or [re, im])")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, list):
            if len(v) != 2:
                raise ModelFileError(f"{key}[{i}]", f"a complex pole is [re, im]; got {v!r}")
            out.append(complex(_number(f"{key}[{i}][0]", v[0]), _number(f"{key}[{i}][1]", v[1])))
        else:
            out.append(complex(_number(f"{key}[{i}]", v)))
    return np.array(out)


def _region(key: str, value: Any) -> dict[str, Any]:
    allowed = ("disk", "half_plane", "sector_deg", "z_disk")
    if not isinstance(value, Mapping) or not value:
        raise ModelFileError(key, f"must be a table with one or more of {', '.join(allowed)}; "
                             f"got {value!r}")
    out: dict[str, Any] = {}
    for k, v in value.items():
        if k not in allowed:
            raise ModelFileError(f"{key}.{k}", f"unknown region (known: {', '.join(allowed)})")
        if k in ("disk", "z_disk"):
            if not isinstance(v, list) or len(v) != 2:
                raise ModelFileError(f"{key}.{k}", f"is [center, radius]; got {v!r}")
            out[k] = (_number(f"{key}.{k}[0]", v[0]),
                      _number(f"{key}.{k}[1]", v[1], positive=True))
            if k == "z_disk" and abs(out[k][0]) + out[k][1] > 1:
                raise ModelFileError(f"{key}.z_disk", f"a disk of the z-plane inside the unit "
                                     f"disk needs |center| + radius <= 1; got {v!r}")
        elif k == "sector_deg":
            t = _number(f"{key}.sector_deg", v, positive=True)
            if t >= 90:
                raise ModelFileError(f"{key}.sector_deg", f"must be in (0, 90); got {v!r}")
            out[k] = t
        else:
            out[k] = _number(f"{key}.{k}", v)
    if "z_disk" in out and len(out) > 1:
        raise ModelFileError(f"{key}.z_disk", "a region of the z-plane; it does not intersect "
                             "with the s-plane keys disk, half_plane, sector_deg")
    return out


def _kalman(key: str, value: Any, model: DisturbedModel) -> dict[str, Any]:
    """observer.kalman = { Q_w = q x q, R_v = p x p, Q_x = n x n (optional) }."""
    sizes = {"Q_w": ("q", model.q), "R_v": ("p", model.p), "Q_x": ("n", model.n)}
    if not isinstance(value, Mapping):
        raise ModelFileError(key, f"must be a table {{ Q_w = ..., R_v = ..., Q_x = ... }}; got "
                             f"{value!r:.60}")
    for k in value:
        if k not in sizes:
            raise ModelFileError(f"{key}.{k}", "unknown key (known keys: Q_w, R_v, Q_x)")
    for k in ("Q_w", "R_v"):
        if k not in value:
            raise ModelFileError(f"{key}.{k}", "missing required key")
    out: dict[str, Any] = {}
    for k, (what, size) in sizes.items():
        if k in value:
            out[k] = _matrix(f"{key}.{k}", value[k], rows=size, cols=size,
                             rows_label=f"{what} = {size}", cols_label=f"{what} = {size}")
    return out


def parse_design(data: Mapping[str, Any], *, source: str = "<dict>", name: str = "controller",
                 text: str = "") -> DesignSpec:
    """Validate the contents of a model file (see the module docstring) into a DesignSpec."""
    top = _section(data, "")
    for req in _REQUIRED_SECTIONS:
        if req not in top:
            raise ModelFileError(req, f"missing required table [{req}]")
    sec = {s: _section(top, s) for s in _KEYS if s}
    model, delay = _model(sec["model"])
    d = sec["design"]
    gamma = _number("design.gamma", d["gamma"], positive=True)
    R = (None if "R" not in d else
         _matrix("design.R", d["R"], rows=model.m, cols=model.m, rows_label=f"m = {model.m}",
                 cols_label=f"m = {model.m}"))
    r = int(_number("design.r", d.get("r", 0), integer=True))
    if r > MAX_R:
        raise ModelFileError("design.r", f"r = {r} is over the limit of {MAX_R} derivatives")
    if "law" in d and delay == 0:
        raise ModelFileError("design.law", "only applies to a delayed model (model.delay > 0)")
    law = _choice("design.law", d.get("law", "dobc"), LAWS)
    observer = _observer(sec["observer"], model, r)
    smp = sec["sampling"]
    Ts = _number("sampling.Ts", smp["Ts"], positive=True)
    method = _choice("sampling.method", smp.get("method", "zoh"), ("zoh", "foh"))
    chain = _choice("sampling.design", smp.get("design", "sampled"), CHAINS)
    if delay > 0:
        _check_delay_on_grid(delay, Ts)
        line = round(delay / Ts) * model.m
        if line > MAX_DELAY_INPUTS:
            raise ModelFileError("model.delay", f"h / Ts = {round(delay / Ts)} samples of m = "
                                 f"{model.m} inputs is a delay line of {line} inputs, over the "
                                 f"limit of {MAX_DELAY_INPUTS}")
    lims = _saturation(sec["saturation"], model)
    op = _operating_point(sec["operating_point"], model)
    ref = (_reference(sec["reference"], model, r, Ts) if "reference" in top else None)
    cg = sec["codegen"]
    precision = cast(Precision, _choice("codegen.precision", cg.get("precision", "double"),
                                        ("double", "float")))
    pkg_name = cg.get("name", top.get("name", name))
    try:
        pkg_name = check_c_name(pkg_name)
    except ValueError as exc:
        raise ModelFileError("name", str(exc)) from None
    return DesignSpec(name=pkg_name, source=source, model=model, gamma=float(gamma), R=R, r=r,
                      observer=observer, Ts=float(Ts), method=method, u_min=lims.get("u_min"),
                      u_max=lims.get("u_max"), precision=precision,
                      description=str(top.get("description", "")), text=text, law=law,
                      chain=chain, rate_limit=lims.get("rate_limit"), operating_point=op,
                      reference=ref)


def _model(mdl: Mapping[str, Any]) -> tuple[DisturbedModel, float]:
    """The [model] table: the DisturbedModel (2.8)/(5.1) and its input delay h >= 0."""
    mats: dict[str, Any] = {k: _matrix(f"model.{k}", mdl[k])
                            for k in ("A", "Bu", "Bw", "Cy", "Cz") if k in mdl}
    _check_sizes(mats)
    delay = _number("model.delay", mdl.get("delay", 0.0))
    if delay < 0:
        raise ModelFileError("model.delay", f"must be >= 0; got {delay!r}")
    mats["delay"] = float(delay)
    try:
        model = DisturbedModel(**mats)
    except ModelError as exc:
        word = str(exc).split()[0]
        raise ModelFileError(f"model.{word}" if word in mats else "model",
                             str(exc).removeprefix(word).strip()) from None
    return model, delay


def _check_sizes(mats: Mapping[str, np.ndarray]) -> None:
    """n, m, q, p (the rows of A, the columns of Bu and Bw, the rows of Cy) and the rows of Cz
    within MAX_DIM."""
    for key, axis, what in (("A", 0, "n"), ("A", 1, "n"), ("Bu", 1, "m"), ("Bw", 1, "q"),
                            ("Cy", 0, "p"), ("Cz", 0, "the rows of Cz")):
        if key in mats and mats[key].shape[axis] > MAX_DIM:
            raise ModelFileError(f"model.{key}", f"{what} = {mats[key].shape[axis]} is over the "
                                 f"limit of {MAX_DIM} (shape {mats[key].shape})")


def _observer(obs: Mapping[str, Any], model: DisturbedModel, r: int) -> dict[str, Any]:
    """The [observer] table: exactly one of L, poles (with structure), bandwidth or region
    (with delta), checked against the augmented order l = n + (r+1) q and p."""
    given = [k for k in ("L", "poles", "bandwidth", "region", "kalman") if k in obs]
    if len(given) != 1:
        raise ModelFileError("observer", "give exactly one of L, poles, bandwidth, region, "
                             f"kalman; got {given or 'none'}")
    if "delta" in obs and "region" not in obs:
        raise ModelFileError("observer.delta", "only applies with observer.region")
    l = model.n + (r + 1) * model.q
    if l > MAX_ORDER:
        raise ModelFileError("observer", f"the ESO order l = n + (r+1) q = {l} is over the limit "
                             f"of {MAX_ORDER}; lower design.r or the size of w")
    observer: dict[str, Any]
    if "L" in obs:
        observer = {"L": _matrix("observer.L", obs["L"], rows=l, cols=model.p,
                                 rows_label=f"l = n + (r+1) q = {l}",
                                 cols_label=f"p = {model.p}")}
    elif "poles" in obs:
        poles = _poles("observer.poles", obs["poles"])
        if len(poles) != l:
            raise ModelFileError("observer.poles", f"needs l = n + (r+1) q = {l} poles; got "
                                 f"{len(poles)}")
        observer = {"poles": poles,
                    "structure": _choice("observer.structure", obs.get("structure", "full"),
                                         ("full", "decoupled"))}
    elif "bandwidth" in obs:
        observer = {"bandwidth": _number("observer.bandwidth", obs["bandwidth"], positive=True)}
    elif "kalman" in obs:
        observer = {"kalman": _kalman("observer.kalman", obs["kalman"], model)}
    else:
        observer = {"region": _region("observer.region", obs["region"]),
                    "delta": (None if "delta" not in obs else
                              _number("observer.delta", obs["delta"], positive=True))}
    if "structure" in obs and "poles" not in obs:
        raise ModelFileError("observer.structure", "only applies with observer.poles")
    return observer


def _saturation(sat: Mapping[str, Any], model: DisturbedModel) -> dict[str, np.ndarray]:
    """The [saturation] table: u_min and u_max (each optional), a number or m entries."""
    lims = {}
    for k in ("u_min", "u_max", "rate_limit"):
        if k in sat:
            v = sat[k]
            _check_numbers(f"saturation.{k}", v)
            arr = np.broadcast_to(np.asarray(v, dtype=float), (model.m,)) if np.ndim(v) == 0 \
                else np.asarray(v, dtype=float)
            if arr.shape != (model.m,):
                raise ModelFileError(f"saturation.{k}", f"must have m = {model.m} entries; got "
                                     f"shape {arr.shape}")
            lims[k] = np.array(arr)
    if "u_min" in lims and "u_max" in lims and np.any(lims["u_min"] > lims["u_max"]):
        raise ModelFileError("saturation", "u_min must not exceed u_max")
    if "rate_limit" in lims and not np.all(lims["rate_limit"] > 0):
        raise ModelFileError("saturation.rate_limit", "must be positive")
    return lims


def _operating_point(op: Mapping[str, Any], model: DisturbedModel) -> dict[str, np.ndarray]:
    """The [operating_point] table: x_op (n), u_op (m), y_op (p), each optional."""
    out = {}
    for k, size, what in (("x_op", model.n, "n"), ("u_op", model.m, "m"),
                          ("y_op", model.p, "p")):
        if k in op:
            _check_numbers(f"operating_point.{k}", op[k])
            arr = np.atleast_1d(np.asarray(op[k], dtype=float))
            if arr.shape != (size,):
                raise ModelFileError(f"operating_point.{k}", f"must have {what} = {size} "
                                     f"entries; got shape {arr.shape}")
            out[k] = arr
    return out


def _reference(ref: Mapping[str, Any], model: DisturbedModel, r: int,
               Ts: float) -> dict[str, Any]:
    """The [reference] table: ``track`` (distinct 0-based indices of z, default all), ``kind``
    ("filter": ``bandwidth`` > 0 below pi / Ts required, ``order`` = design.r; or
    "derivatives"); only for a model without input delay."""
    if model.delay > 0:
        raise ModelFileError("reference", "only for a model without input delay (model.delay "
                             "= 0): the predictor controller has no reference input")
    nz = model.Cz.shape[0]
    track = ref.get("track", list(range(nz)))
    if (not isinstance(track, list) or not track
            or any(isinstance(i, bool) or not isinstance(i, int) for i in track)):
        raise ModelFileError("reference.track", f"must be a non-empty array of integer indices "
                             f"of z (0 ... {nz - 1}); got {track!r:.60}")
    if any(not 0 <= i < nz for i in track) or len(set(track)) != len(track):
        raise ModelFileError("reference.track", f"must be distinct indices of z in 0 ... "
                             f"{nz - 1} (n_z = {nz}, the rows of model.Cz); got {track!r:.60}")
    kind = _choice("reference.kind", ref.get("kind", "filter"), REFERENCE_KINDS)
    bandwidth = None
    if kind == "derivatives":
        for k in ("bandwidth", "order"):
            if k in ref:
                raise ModelFileError(f"reference.{k}", 'only applies with kind = "filter"')
    else:
        if "bandwidth" not in ref:
            raise ModelFileError("reference.bandwidth", 'missing required key (kind = "filter"'
                                 ", the default)")
        bandwidth = _number("reference.bandwidth", ref["bandwidth"], positive=True)
        if bandwidth * Ts >= math.pi:
            raise ModelFileError("reference.bandwidth", f"must be below pi / sampling.Ts = "
                                 f"{math.pi / Ts:.6g}; got {bandwidth!r}")
        order = int(_number("reference.order", ref.get("order", r), integer=True))
        if order != r:
            raise ModelFileError("reference.order", f"must be design.r = {r} (the feedforward "
                                 f"takes rho, ..., rho^(r)); got {order}")
    return {"track": tuple(track), "kind": kind,
            "bandwidth": None if bandwidth is None else float(bandwidth)}


def load_design_file(path: str | os.PathLike[str]) -> DesignSpec:
    """Read and validate a TOML model file; :class:`ModelFileError` names the bad key."""
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        # no-redef when checked as Python >= 3.11; unused when checked as 3.10 (no tomllib)
        import tomli as tomllib  # type: ignore[no-redef, unused-ignore]
    p = Path(path)
    text = _read_text(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError("(file)", f"not valid TOML: {exc}") from None
    except RecursionError:
        raise ModelFileError("(file)", "nested too deeply (arrays and tables of a model file "
                             "nest a few levels at most)") from None
    stem = "".join(c if c.isalnum() or c == "_" else "_" for c in p.stem) or "controller"
    if stem[0].isdigit():
        stem = "m_" + stem
    return parse_design(data, source=str(p), name=stem, text=text)


def _read_text(p: Path) -> str:
    """The text of a regular file of at most MAX_FILE_BYTES (never more is read)."""
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; no effect on a regular file
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise ModelFileError("(file)", f"cannot read {p}: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ModelFileError("(file)", f"{p} is not a regular file (a folder, device or "
                                 "pipe); give a TOML model file")
        if st.st_size > MAX_FILE_BYTES:
            raise ModelFileError("(file)", f"{p} is {st.st_size} bytes, over the limit of "
                                 f"{MAX_FILE_BYTES} bytes for a model file")
        with os.fdopen(os.dup(fd), "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ModelFileError("(file)", f"cannot read {p}: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(raw) > MAX_FILE_BYTES:
        raise ModelFileError("(file)", f"{p} grew over the limit of {MAX_FILE_BYTES} bytes "
                             "while being read")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelFileError("(file)", f"not UTF-8 text (byte {exc.start}: "
                             f"{raw[exc.start:exc.start + 1]!r})") from None


def _check_delay_on_grid(h: float, Ts: float) -> None:
    """The sampled DOBP (Sec. 5.3) needs h = d Ts with d a whole number."""
    if samples_of(h, Ts) is None:
        raise ModelFileError(
            "model.delay", f"the input delay h = {h:g} is not a whole number of sample times "
            f"sampling.Ts = {Ts:g} ({h / Ts:.6g} samples); the sampled DOBP (Sec. 5.3) needs h "
            "on the sample grid")
