"""The design job of ``dobsym design MODEL.toml``: model file -> DOBC + ESO -> JSON, report, C.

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

    [observer]                           # exactly one of L, poles, bandwidth, region
    L = [[...], ...]                     # the l x p gain itself, or
    poles = [-20, -21, [-19, 3], ...]    # l poles ([re, im] for a complex one), or
    bandwidth = 20.0                     # all poles at -bandwidth (ESO.bandwidth), or
    region = { disk = [0.0, 0.5] }       # LMI region of Lemma 3.4.1 (dobsym.lmi_observer_gain
                                         # with K = [Kx, Kv Phi]); keys disk = [center, radius],
                                         # half_plane = alpha (Re z < -alpha), sector_deg =
                                         # half-angle; several keys intersect
    delta = 5.0                          # with region: the decay rate of (3.20a) (default:
                                         # searched)
    structure = "full"                   # with poles: "full" or "decoupled" (ESO.place)

    [sampling]
    Ts = 0.001
    method = "zoh"                       # or "foh" (hold on y)

    [saturation]                         # optional, model (deviation) coordinates
    u_min = [-100.0]
    u_max = [100.0]

    [codegen]                            # optional
    precision = "double"                 # or "float"

Every problem is a :class:`ModelFileError` naming the key (``model.Bw``, ``observer.poles``,
``model.A[1][0]``) and the problem.

Input delay (``model.delay = h > 0``, :mod:`dobsym.design_delay`): the controller is the
sampled ESO (5.14a), fed u(t - h), + DOBP (5.14b)/(5.16) with horizon Dt = h (Thm 5.2.1,
Sec. 5.3-5.4), :func:`dobsym.predictor_controller`. ``design.law = "dobc"`` (the default)
applies the DOBC gain K = [Kx, Kv Phi] of Thm 3.3.1 to [x_hat; w_hat_r](t + h) (u(t) acts on
the plant at t + h, so the law (3.10) is applied to the prediction); ``"state"`` applies Kx
only, u = Kx x_hat(t + h) (the FSA form of (5.19)). An ``observer.region`` is then Lemma 3.4.1
with K = Psi(Dt) = [Phi(Dt), Gamma_w(Dt)] in (3.20b) (Sec. 5.3). h must be a whole number of
sample times. The stability check is the spectral radius of the sampled loop of the delayed
design model with the controller step (:func:`dobsym.design_delay.predictor_closed_loop`).

:func:`run_design` computes everything before it writes,
then writes into a temporary folder and renames it, so a failure leaves no output folder.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from . import design_delay as _dd
from ._controller import Controller, PredictorController, controller
from ._dobc import DOBC, dobc
from ._validation import as_matrix
from .codegen import (
    CPackage,
    CVerification,
    Precision,
    _zoh,
    generate_c,
    record_trace,
    verify_c,
)
from .errors import DesignError, ModelError, SolverError
from .model import DisturbedModel
from .observer import ESO

if TYPE_CHECKING:
    from .lmi import LMIRegion

__all__ = ["DesignSpec", "DesignResult", "ModelFileError", "builtin_maglev", "load_design_file",
           "parse_design", "run_design", "sampled_closed_loop"]

_KEYS: dict[str, tuple[set[str], set[str]]] = {  # section -> (required, optional)
    "": (set(), {"name", "description", "model", "design", "observer", "sampling",
                 "saturation", "codegen"}),
    "model": ({"A", "Bu", "Bw"}, {"Cy", "Cz", "delay"}),
    "design": ({"gamma"}, {"R", "r", "law"}),
    "observer": (set(), {"L", "poles", "bandwidth", "structure", "region", "delta"}),
    "sampling": ({"Ts"}, {"method"}),
    "saturation": (set(), {"u_min", "u_max"}),
    "codegen": (set(), {"precision", "name"}),
}
_REQUIRED_SECTIONS = ("model", "design", "observer", "sampling")

# thesis Sec. 3.5.3: the ESO gain of the MAGLEV study (poles approximately at s = -20)
_MAGLEV_L = [
    [75.98, -634.9, 9.207e-4], [-1.96, 80.75, 1308], [0.001644, -0.9928, 80.7],
    [2464, -0.1201, 0.05615], [0.1273, 2464, -0.8936], [0.09981, 0.5729, 2461],
    [33670, -2.195, 1.155], [2.875, 33680, -15.43], [2.044, 14.36, 33620],
    [1.739e05, -13.21, 8.021], [21.61, 1.74e05, -86.04], [14.13, 117, 1.735e05],
]


class ModelFileError(ModelError):
    """A model file is malformed; ``key`` names the offending entry (``"model.Bw"``)."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}")
        self.key = key
        self.problem = problem


@dataclass(frozen=True, eq=False)
class DesignSpec:
    """A validated design job (from a model file, or :func:`builtin_maglev`)."""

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


@dataclass(frozen=True, eq=False)
class DesignResult:
    """What :func:`run_design` computed and wrote.

    ``sampled_eigs`` are the eigenvalues of the sampled closed loop of the design model with
    the controller (:func:`sampled_closed_loop`, limits inactive; for a delayed model
    :func:`dobsym.design_delay.predictor_closed_loop`); ``spectral_radius`` their largest
    modulus (< 1: stable). ``controller`` is a :class:`~dobsym.PredictorController`
    for a delayed model.
    """

    spec: DesignSpec
    design: DOBC
    eso: ESO
    L: np.ndarray
    controller: Controller | PredictorController
    observer_poles: np.ndarray
    sampled_eigs: np.ndarray
    spectral_radius: float
    out_dir: Path
    package: CPackage
    verification: CVerification | None
    files: tuple[Path, ...]
    observer_lmi: Any = None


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


def _check_numbers(key: str, value: Any) -> None:
    """Name the first entry of a nested list that is not a number, or a ragged row."""
    if isinstance(value, bool) or isinstance(value, str):
        raise ModelFileError(key, f"expected a number, got {value!r} ({type(value).__name__})")
    if isinstance(value, (int, float)):
        return
    if not isinstance(value, list):
        raise ModelFileError(key, f"expected a number or an array, got {type(value).__name__}")
    lengths = {len(v) for v in value if isinstance(v, list)}
    if any(isinstance(v, list) for v in value) and (
        len(lengths) > 1 or not all(isinstance(v, list) for v in value)
    ):
        sizes = [len(v) if isinstance(v, list) else "a number" for v in value]
        raise ModelFileError(key, f"rows must all have the same length; got {sizes}")
    for i, v in enumerate(value):
        _check_numbers(f"{key}[{i}]", v)


def _matrix(key: str, value: Any, **kw: Any) -> np.ndarray:
    _check_numbers(key, value)
    try:
        return as_matrix(key, value, error=ModelError, **kw)
    except ModelError as exc:
        raise ModelFileError(key, str(exc).removeprefix(key).strip()) from None


def _number(key: str, value: Any, *, positive: bool = False, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelFileError(key, f"expected a number, got {value!r} ({type(value).__name__})")
    if integer and (not isinstance(value, int) or value < 0):
        raise ModelFileError(key, f"must be a non-negative integer; got {value!r}")
    if not math.isfinite(value) or (positive and value <= 0):
        raise ModelFileError(key, f"must be finite{' and > 0' if positive else ''}; got {value!r}")
    return value


def _choice(key: str, value: Any, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ModelFileError(key, f"must be one of {', '.join(map(repr, choices))}; got {value!r}")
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
    allowed = ("disk", "half_plane", "sector_deg")
    if not isinstance(value, Mapping) or not value:
        raise ModelFileError(key, f"must be a table with one or more of {', '.join(allowed)}; "
                             f"got {value!r}")
    out: dict[str, Any] = {}
    for k, v in value.items():
        if k not in allowed:
            raise ModelFileError(f"{key}.{k}", f"unknown region (known: {', '.join(allowed)})")
        if k == "disk":
            if not isinstance(v, list) or len(v) != 2:
                raise ModelFileError(f"{key}.disk", f"is [center, radius]; got {v!r}")
            out[k] = (_number(f"{key}.disk[0]", v[0]),
                      _number(f"{key}.disk[1]", v[1], positive=True))
        elif k == "sector_deg":
            t = _number(f"{key}.sector_deg", v, positive=True)
            if t >= 90:
                raise ModelFileError(f"{key}.sector_deg", f"must be in (0, 90); got {v!r}")
            out[k] = t
        else:
            out[k] = _number(f"{key}.{k}", v)
    return out


def parse_design(data: Mapping[str, Any], *, source: str = "<dict>", name: str = "controller",
                 text: str = "") -> DesignSpec:
    """Validate the contents of a model file (see the module docstring) into a DesignSpec."""
    top = _section(data, "")
    for req in _REQUIRED_SECTIONS:
        if req not in top:
            raise ModelFileError(req, f"missing required table [{req}]")
    sec = {s: _section(top, s) for s in _KEYS if s}
    mdl = sec["model"]
    mats: dict[str, Any] = {k: _matrix(f"model.{k}", mdl[k])
                            for k in ("A", "Bu", "Bw", "Cy", "Cz") if k in mdl}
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
    d = sec["design"]
    gamma = _number("design.gamma", d["gamma"], positive=True)
    R = (None if "R" not in d else
         _matrix("design.R", d["R"], rows=model.m, cols=model.m, rows_label=f"m = {model.m}",
                 cols_label=f"m = {model.m}"))
    r = int(_number("design.r", d.get("r", 0), integer=True))
    if "law" in d and delay == 0:
        raise ModelFileError("design.law", "only applies to a delayed model (model.delay > 0)")
    law = _choice("design.law", d.get("law", "dobc"), _dd.LAWS)
    obs = sec["observer"]
    given = [k for k in ("L", "poles", "bandwidth", "region") if k in obs]
    if len(given) != 1:
        raise ModelFileError("observer", "give exactly one of L, poles, bandwidth, region; got "
                             f"{given or 'none'}")
    if "delta" in obs and "region" not in obs:
        raise ModelFileError("observer.delta", "only applies with observer.region")
    l = model.n + (r + 1) * model.q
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
    else:
        observer = {"region": _region("observer.region", obs["region"]),
                    "delta": (None if "delta" not in obs else
                              _number("observer.delta", obs["delta"], positive=True))}
    if "structure" in obs and "poles" not in obs:
        raise ModelFileError("observer.structure", "only applies with observer.poles")
    smp = sec["sampling"]
    Ts = _number("sampling.Ts", smp["Ts"], positive=True)
    method = _choice("sampling.method", smp.get("method", "zoh"), ("zoh", "foh"))
    if delay > 0:
        try:
            _dd.delay_samples(delay, Ts)
        except ValueError as exc:
            raise ModelFileError("model.delay", str(exc)) from None
    lims = {}
    for k in ("u_min", "u_max"):
        if k in sec["saturation"]:
            v = sec["saturation"][k]
            _check_numbers(f"saturation.{k}", v)
            arr = np.broadcast_to(np.asarray(v, dtype=float), (model.m,)) if np.ndim(v) == 0 \
                else np.asarray(v, dtype=float)
            if arr.shape != (model.m,):
                raise ModelFileError(f"saturation.{k}", f"must have m = {model.m} entries; got "
                                     f"shape {arr.shape}")
            lims[k] = np.array(arr)
    if "u_min" in lims and "u_max" in lims and np.any(lims["u_min"] > lims["u_max"]):
        raise ModelFileError("saturation", "u_min must not exceed u_max")
    cg = sec["codegen"]
    precision = cast(Precision, _choice("codegen.precision", cg.get("precision", "double"),
                                        ("double", "float")))
    pkg_name = cg.get("name", top.get("name", name))
    from .codegen import _check_name

    try:
        pkg_name = _check_name(pkg_name)
    except ValueError as exc:
        raise ModelFileError("name", str(exc)) from None
    return DesignSpec(name=pkg_name, source=source, model=model, gamma=float(gamma), R=R, r=r,
                      observer=observer, Ts=float(Ts), method=method, u_min=lims.get("u_min"),
                      u_max=lims.get("u_max"), precision=precision,
                      description=str(top.get("description", "")), text=text, law=law)


def load_design_file(path: str | os.PathLike[str]) -> DesignSpec:
    """Read and validate a TOML model file; :class:`ModelFileError` names the bad key."""
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        # no-redef when checked as Python >= 3.11; unused when checked as 3.10 (no tomllib)
        import tomli as tomllib  # type: ignore[no-redef, unused-ignore]
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ModelFileError("(file)", f"cannot read {p}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError("(file)", f"not valid TOML: {exc}") from None
    stem = "".join(c if c.isalnum() or c == "_" else "_" for c in p.stem) or "controller"
    if stem[0].isdigit():
        stem = "m_" + stem
    return parse_design(data, source=str(p), name=stem, text=text)


def builtin_maglev() -> DesignSpec:
    """The embedded default: MAGLEV of Sec. 3.5 (gamma = 0.1, R = 1, r = 2), the ESO gain of
    Sec. 3.5.3, sampled at 1 kHz (ZOH)."""
    from .examples import maglev

    return DesignSpec(name="maglev", source="built-in MAGLEV (thesis Sec. 3.5)",
                      model=maglev().model, gamma=0.1, R=np.eye(1), r=2,
                      observer={"L": np.array(_MAGLEV_L)}, Ts=1e-3, method="zoh", u_min=None,
                      u_max=None, precision="double",
                      description="MAGLEV, thesis Sec. 3.5 (Table 3.1, model (3.23))")


# ----------------------------------------------------------------------------- design


def sampled_closed_loop(ctrl: Controller) -> np.ndarray:
    """Matrix of the sampled loop of the design model (ZOH on u) with the controller step.

    State ``[x_k; eta_k; u_{k-1}]``; limits inactive. Its eigenvalues certify the sampled-data
    closed loop of the design model (2.8) with the ESO (3.17a) and the law (3.17b).
    """
    model = ctrl.eso.model
    d = ctrl.discrete
    if d is None:
        raise ModelError("sampled_closed_loop needs a sampled controller (built with Ts=...)")
    Ad, Bd = _zoh(model.A, model.Bu, d.Ts)
    K, Phi, Gu, G2, Cy = ctrl.K, d.Phi, d.Gamma_u, d.Gamma_2, model.Cy
    Gy = d.Gamma_1 - d.Gamma_2
    return np.block([
        [Ad + Bd @ K @ G2 @ Cy, Bd @ K, Bd @ K @ Gu],
        [Phi @ G2 @ Cy + Gy @ Cy, Phi, Phi @ Gu],
        [K @ G2 @ Cy, K, K @ Gu],
    ])


def _lmi_gain(spec: DesignSpec, eso: ESO, K: np.ndarray) -> tuple[np.ndarray, Any]:
    # K = [Kx, Kv Phi] for the DOBC (Sec. 3.4), Psi(Dt) for the DOBP (Sec. 5.3)
    try:
        from .lmi import Disk, HalfPlane, Sector, lmi_observer_gain
    except ImportError:  # pragma: no cover - the LMI module ships with dobsym
        raise ModelFileError("observer.region", "LMI regions need dobsym.lmi, which is not "
                             "available in this installation") from None
    reg = spec.observer["region"]
    parts: list[LMIRegion] = []
    if "disk" in reg:
        parts.append(Disk(*reg["disk"]))
    if "half_plane" in reg:
        parts.append(HalfPlane(reg["half_plane"]))
    if "sector_deg" in reg:
        parts.append(Sector(math.radians(reg["sector_deg"])))
    region = parts[0]
    for extra in parts[1:]:
        region = region & extra
    res = lmi_observer_gain(eso, K, region, delta=spec.observer["delta"])
    return res.L, res


def _gain(spec: DesignSpec, eso: ESO) -> np.ndarray:
    obs = spec.observer
    try:
        if "L" in obs:
            return np.asarray(obs["L"], dtype=float)
        if "poles" in obs:
            return eso.place(obs["poles"], structure=obs["structure"])
        return eso.bandwidth(obs["bandwidth"])
    except (ValueError, DesignError) as exc:
        key = "observer.poles" if "poles" in obs else "observer.bandwidth"
        raise ModelFileError(key, str(exc)) from None


def _compute(spec: DesignSpec) -> tuple[DOBC, ESO, np.ndarray, Controller | PredictorController,
                                        np.ndarray, np.ndarray, Any]:
    eso = ESO(spec.model, spec.r)
    design = dobc(spec.model, spec.gamma, spec.R, r=spec.r)
    pred = _dd.make_predictor(spec) if spec.model.delay > 0 else None
    lmi = None
    if "region" in spec.observer:
        try:
            L, lmi = _lmi_gain(spec, eso, design.K if pred is None else pred.Psi)
        except (ValueError, DesignError) as exc:
            raise ModelFileError("observer.region", str(exc)) from None
    else:
        L = _gain(spec, eso)
    poles = np.linalg.eigvals(eso.A - L @ eso.C)
    if np.max(poles.real) >= 0:
        raise DesignError(f"the observer A_bar - L C_bar is not Hurwitz (max Re of its poles = "
                          f"{np.max(poles.real):.4g}); choose other observer poles or L")
    if pred is not None:
        pctrl, eigs = _dd.predictor_design(spec, design, eso, L, pred)
        return design, eso, L, pctrl, poles, eigs, lmi
    ctrl = controller(design, eso, L, Ts=spec.Ts, method=spec.method, u_min=spec.u_min,
                      u_max=spec.u_max)
    eigs = np.linalg.eigvals(sampled_closed_loop(ctrl))
    rho = float(np.max(np.abs(eigs)))
    if rho >= 1:
        raise DesignError(f"the sampled closed loop of the design model is unstable (spectral "
                          f"radius {rho:.6g} >= 1); lower Ts or retune the observer")
    return design, eso, L, ctrl, poles, eigs, lmi


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        if np.iscomplexobj(v):
            return [{"re": float(z.real), "im": float(z.imag)} for z in v.ravel()]
        return v.tolist()
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _design_json(res: DesignResult) -> dict[str, Any]:
    from . import __version__

    spec, des, ctrl = res.spec, res.design, res.controller
    m = spec.model
    dd = ctrl.discrete
    if dd is None:  # run_design builds sampled controllers only
        raise RuntimeError("internal: the design's controller is not sampled")
    out: dict[str, Any] = {
        "dobsym_version": __version__,
        "source": spec.source,
        "name": spec.name,
        "model": {"A": m.A, "Bu": m.Bu, "Bw": m.Bw, "Cy": m.Cy, "Cz": m.Cz, "delay": m.delay,
                  "n": m.n, "m": m.m, "q": m.q, "p": m.p},
        "dobc": {"reference": "Thm 3.3.1, eqs. (3.2), (3.10), (3.12)", "gamma": des.gamma,
                 "R": des.R, "r": des.r, "S": des.S, "Kx": des.Kx, "Kv": des.Kv,
                 "Phi": des.Phi, "Kw": list(des.Kw), "K": des.K,
                 "closed_loop_poles": np.linalg.eigvals(des.Acl)},
        "observer": {"reference": "ESO (3.17a), error dynamics (3.19)", "r": spec.r,
                     "l": res.eso.l, "L": res.L, "poles": res.observer_poles,
                     "given": sorted(spec.observer)},
        "sampling": {"Ts": dd.Ts, "method": dd.method, "Phi": dd.Phi, "Gamma_u": dd.Gamma_u,
                     "Gamma_1": dd.Gamma_1, "Gamma_2": dd.Gamma_2},
        "saturation": {"u_min": ctrl.u_min, "u_max": ctrl.u_max},
        "certificates": {"are_residual": des.are_residual,
                         "convergence_bandwidth": des.convergence_bandwidth,
                         "observer_max_real_part": float(np.max(res.observer_poles.real)),
                         "sampled_closed_loop_spectral_radius": res.spectral_radius,
                         "sampled_closed_loop_eigs": res.sampled_eigs},
        "c_package": {"dir": "c", "name": res.package.name,
                      "precision": res.package.precision,
                      "files": [p.name for p in res.package.files],
                      "function": res.package.function,
                      "n_instructions": res.package.n_instructions},
    }
    if res.observer_lmi is not None:
        lm = res.observer_lmi
        out["observer"]["lmi"] = {"reference": "Lemma 3.4.1, (3.20a)-(3.20c)",
                                  "region": dict(spec.observer["region"]), "alpha": lm.alpha,
                                  "delta": lm.delta, "margins": dict(lm.margins),
                                  "status": lm.status, "K": lm.K}
    if isinstance(ctrl, PredictorController):
        out["predictor"] = _dd.predictor_json(res)
    v = res.verification
    if v is not None:
        out["verification"] = {"steps": v.steps, "cflags": v.cflags,
                               "max_abs_diff": v.max_abs_diff, "max_rel_diff": v.max_rel_diff,
                               "bound_rel": v.bound_rel, "tolerance_rel": v.tolerance_rel,
                               "passed": v.passed, "saturated_steps": v.saturated_steps}
    return _jsonable(out)


def _constant(e: np.ndarray) -> Callable[[float], np.ndarray]:
    return lambda t: e


def _plots(res: DesignResult, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ctrl, spec = res.controller, res.spec
    m = spec.model
    slow = min(np.min(np.abs(np.log(np.abs(res.sampled_eigs[np.abs(res.sampled_eigs) > 0])))),
               1.0) / spec.Ts
    N = int(np.clip(np.ceil(10.0 / max(slow, 1e-12) / spec.Ts), 50, 4000))
    q_shown = min(m.q, 4)
    fig, axes = plt.subplots(2, q_shown, figsize=(4.2 * q_shown, 6), squeeze=False,
                             sharex=True)
    for j in range(q_shown):
        e = np.zeros(m.q)
        e[j] = 1.0
        tr = record_trace(ctrl, N, disturbance=_constant(e))
        z = tr.x @ m.Cz.T
        for i in range(z.shape[1]):
            axes[0, j].plot(tr.t, z[:, i], label=f"z{i + 1}")
        for i in range(m.m):
            axes[1, j].step(tr.t, tr.u[:, i], where="post", label=f"u{i + 1}")
        axes[0, j].set_title(f"unit step in w{j + 1}")
        axes[0, j].set_ylabel("z = Cz x (model units)")
        axes[1, j].set_ylabel("u (model units)")
        axes[1, j].set_xlabel("t (time unit of A)")
        for ax in axes[:, j]:
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
    how = ("delayed design model (5.1), ESO (5.14a) + DOBP (5.16)"
           if isinstance(ctrl, PredictorController) else "design model, ESO (3.17) + DOBC (3.10)")
    fig.suptitle(f"{spec.name}: sampled closed loop, disturbance step response\n({how})")
    fig.tight_layout()
    p1 = folder / "response.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    cl = np.linalg.eigvals(res.design.Acl)
    a1.plot(cl.real, cl.imag, "x", ms=9, label="eig(A + Bu Kx) (DOBC)")
    a1.plot(res.observer_poles.real, res.observer_poles.imag, "o", mfc="none",
            label="eig(A_bar - L C_bar) (ESO (3.19))")
    a1.axvline(0, color="k", lw=0.8)
    a1.set_xlabel("Re s (1 / time unit)")
    a1.set_ylabel("Im s")
    a1.set_title("continuous-time poles")
    th = np.linspace(0, 2 * np.pi, 400)
    a2.plot(np.cos(th), np.sin(th), "k-", lw=0.8, label="unit circle")
    a2.plot(res.sampled_eigs.real, res.sampled_eigs.imag, "+", ms=9,
            label=f"sampled loop, rho = {res.spectral_radius:.6f}")
    z = res.sampled_eigs[np.abs(res.sampled_eigs) > 1e-6]
    if z.size and np.min(z.real) > 0.5:  # fast sampling: zoom on the cluster near z = 1
        pad = max(0.2 * (1.0 - np.min(z.real)), 1e-3)
        a2.set_xlim(np.min(z.real) - pad, 1.0 + pad)
        half = max(np.max(np.abs(z.imag)), 1.0 - np.min(z.real)) + pad
        a2.set_ylim(-half, half)
    else:
        a2.set_aspect("equal")
    a2.set_xlabel("Re z")
    a2.set_ylabel("Im z")
    a2.set_title(f"sampled closed loop (Ts = {spec.Ts:g}, {spec.method.upper()})")
    for ax in (a1, a2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    p2 = folder / "poles.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]


def _fmt(a: np.ndarray) -> str:
    return "[" + "; ".join(", ".join(f"{v:.6g}" for v in row) for row in np.atleast_2d(a)) + "]"


def _report(res: DesignResult) -> str:
    spec, des, ctrl, pkg = res.spec, res.design, res.controller, res.package
    m = spec.model
    which = f"(5.1), input delay h = {m.delay:g}" if m.delay else "(2.8)"
    lines = [
        f"# dobsym design: {spec.name}",
        "",
        f"Source: `{spec.source}`" + (f" — {spec.description}" if spec.description else ""),
        "",
        f"Model {which}: n = {m.n}, m = {m.m}, q = {m.q}, p = {m.p}; gamma = {spec.gamma:g}, "
        f"r = {spec.r}; ESO (3.17a) with l = {res.eso.l}; Ts = {spec.Ts:g} "
        f"({spec.method.upper()}); limits u_min = {ctrl.u_min}, u_max = {ctrl.u_max}.",
        "",
        "## Gains (Thm 3.3.1)",
        "",
        "| gain | value |",
        "| --- | --- |",
        f"| Kx | {_fmt(des.Kx)} |",
    ]
    lines += [f"| K_w,{i} | {_fmt(k)} |" for i, k in enumerate(des.Kw)]
    lines += [
        "",
        "## Certificates",
        "",
        f"- ARE (3.2) relative residual: {des.are_residual:.2e}",
        f"- convergence bandwidth min|eig(A + Bu Kx)|: {des.convergence_bandwidth:.6g}",
        f"- observer poles: max Re = {np.max(res.observer_poles.real):.6g} (Hurwitz)",
        f"- sampled closed loop with the design model"
        f"{' (delay as a shift register, DOBP controller)' if spec.model.delay else ''}: "
        f"spectral radius {res.spectral_radius:.8f} (< 1: stable)",
        "",
        *(_dd.predictor_report(res) if isinstance(ctrl, PredictorController) else []),
        "## Responses",
        "",
        "![disturbance step response](response.png)",
        "",
        "![pole map](poles.png)",
        "",
        "## C package",
        "",
        f"Folder `c/`: `{pkg.name}.h`, `{pkg.name}.c`, `{pkg.name}_casadi.c` (generated from "
        f"the CasADi Function `{pkg.function}`, {pkg.n_instructions} instructions), `main.c`, "
        f"`Makefile`, `README.md`; precision `{pkg.precision}`.",
        "",
        "```sh",
        "make -C c CFLAGS='-std=c99 -Wall -Wextra -pedantic -Werror -O2'",
        "```",
        "",
    ]
    v = res.verification
    if v is None:
        lines.append("Not verified here: run `dobsym design ... --verify` (needs gcc and make).")
    else:
        lines.append(f"Verified against the Python step over {v.steps} closed-loop steps with "
                     f"`{v.cflags}`: max relative difference {v.max_rel_diff:.3g} (tolerance "
                     f"{v.tolerance_rel:.3g}), {'passed' if v.passed else 'FAILED'}.")
    lines.append("")
    return "\n".join(lines)


def run_design(spec: DesignSpec, out_dir: str | os.PathLike[str], *, verify: bool = False,
               force: bool = False) -> DesignResult:
    """Design (Thm 3.3.1 + ESO (3.17)), then write ``design.json``, ``report.md`` with the
    plots, and the C package ``c/`` into ``out_dir``.

    All computations happen first; the files are written into a temporary sibling folder that
    is renamed to ``out_dir`` at the end, so an error leaves no output folder. An existing
    ``out_dir`` is replaced only with ``force=True``. With ``verify=True`` the C package is
    built and checked by :func:`dobsym.verify_c`; a failed check raises :class:`DesignError`.
    """
    out = Path(out_dir)
    if out.exists() and not force:
        raise FileExistsError(f"{out} already exists (pass force=True / --force to replace it)")
    design, eso, L, ctrl, poles, eigs, lmi = _compute(spec)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # mkdtemp creates 0700; the result is an ordinary folder
    try:
        pkg = generate_c(ctrl, tmp / "c", name=spec.name, precision=spec.precision)
        ver = None
        if verify:
            ver = verify_c(ctrl, tmp / "c", name=spec.name, precision=spec.precision)
            for junk in ("harness.c", f"{spec.name}_harness", f"{spec.name}_example"):
                (tmp / "c" / junk).unlink(missing_ok=True)
            if not ver.passed:
                raise DesignError(f"the generated C does not match the Python step "
                                  f"(max relative difference {ver.max_rel_diff:.3g} > "
                                  f"{ver.tolerance_rel:.3g})")
        res = DesignResult(spec=spec, design=design, eso=eso, L=L, controller=ctrl,
                           observer_poles=poles, sampled_eigs=eigs,
                           spectral_radius=float(np.max(np.abs(eigs))), out_dir=out,
                           package=pkg, verification=ver, files=(), observer_lmi=lmi)
        figs = _plots(res, tmp)
        (tmp / "design.json").write_text(json.dumps(_design_json(res), indent=2) + "\n",
                                         encoding="utf-8")
        (tmp / "report.md").write_text(_report(res), encoding="utf-8")
        written = [tmp / "design.json", tmp / "report.md", *figs]
        if spec.text:
            (tmp / "model.toml").write_text(spec.text, encoding="utf-8")
            written.append(tmp / "model.toml")
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, old / out.name)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    files = tuple(out / p.relative_to(tmp) for p in written) + tuple(
        out / "c" / p.name for p in pkg.files)
    pkg_out = CPackage(**{**pkg.__dict__, "out_dir": out / "c",
                          "files": tuple(out / "c" / p.name for p in pkg.files)})
    return DesignResult(**{**res.__dict__, "package": pkg_out, "files": files})


def cli_design(model_file: str | None, out_dir: str, *, verify: bool = False,
               force: bool = False, stdout: Any = None, stderr: Any = None) -> int:
    """Body of ``dobsym design [MODEL.toml] --out DIR``; returns the exit status.

    2: a bad model file (the message names the key), a violated design assumption, or an
    existing output folder without ``--force``; 1: the C build or its verification failed.
    """
    import sys

    from .codegen import CBuildError

    out = stdout if stdout is not None else sys.stdout
    err = stderr if stderr is not None else sys.stderr

    def say(stream: Any, text: str) -> None:
        stream.write(text + "\n")

    try:
        spec = builtin_maglev() if model_file is None else load_design_file(model_file)
        res = run_design(spec, out_dir, verify=verify, force=force)
    except ModelFileError as exc:
        say(err, f"dobsym design: {model_file}: {exc}")
        return 2
    except (DesignError, FileExistsError, ValueError) as exc:
        say(err, f"dobsym design: {exc}")
        return 2
    except (CBuildError, SolverError) as exc:
        say(err, f"dobsym design: {exc}")
        return 1
    d = res.design
    say(out, f"{spec.name}: {spec.source}")
    say(out, f"  Kx = {_fmt(d.Kx)}")
    for i, k in enumerate(d.Kw):
        say(out, f"  K_w,{i} = {_fmt(k)}")
    if isinstance(res.controller, PredictorController):
        c = res.controller
        say(out, f"  DOBP (Thm 5.2.1): Dt = h = {c.predictor.horizon:g} ({c.delay_samples} "
              f"samples), law {spec.law!r}: u = {_fmt(c.K)} on the prediction")
    say(out, f"  observer poles: max Re = {np.max(res.observer_poles.real):.6g}; sampled closed "
          f"loop spectral radius = {res.spectral_radius:.8f}")
    if res.verification is not None:
        v = res.verification
        say(out, f"  C verified over {v.steps} steps: max relative difference "
              f"{v.max_rel_diff:.3g} (tolerance {v.tolerance_rel:.3g})")
    say(out, f"  wrote {res.out_dir}/ (design.json, report.md, response.png, poles.png, c/)")
    return 0
