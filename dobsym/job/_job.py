"""The design job of ``dobsym design MODEL.toml``: DOBC + ESO (+ DOBP) -> JSON, report, C.

:func:`run_design` takes a validated :class:`~dobsym.design_schema.DesignSpec` (from
:func:`dobsym.design_schema.load_design_file`) and

- designs the DOBC of Thm 3.3.1, the ESO gain (3.17a) (given L, poles, bandwidth or the LMI of
  Lemma 3.4.1) and the sampled controller (:func:`dobsym.controller`); for a model with an input
  delay h > 0, the sampled ESO (5.14a) fed u(t - h) + DOBP (5.14b)/(5.16) with Dt = h
  (:func:`dobsym.predictor_controller`, Sec. 5.3-5.4): ``design.law = "dobc"`` applies
  K = [Kx, Kv Phi] to [x_hat; w_hat_r](t_k + h), the disturbance estimate carried h ahead by
  the ESO's model (3.18); ``"state"`` applies Kx only (the FSA form (5.19)); an
  ``observer.region`` is then Lemma 3.4.1 with K = Psi(Dt) = [Phi(Dt), Gamma_w(Dt)];
- for a ``[reference]`` table, designs the tracking DOBC (``dobc(..., reference=Sr)``, z = Cz x -
  Sr rho, the feedforward gains Kr of :mod:`dobsym._dobc_reference`) and gives the controller
  (and so the C step, ``<name>_step(s, y, ref, u)``) the reference input: the samples rho_k
  through ``dobsym.reference_filter(r, bandwidth, Ts)``, or [rho; ...; rho^(r)] ("derivatives");
  the disturbance, cost and response runs of the report keep rho = 0, a separate section
  shows a unit reference step;
- certifies the sampled loop of the design model with the controller step
  (``controller.sampled_loop()``, limits inactive) and refuses a loop of spectral radius >= 1;
- writes ``design.json``, ``report.md`` with its plots and the C package ``c/`` (optionally
  built and verified against the Python step).

The output folder is checked first and the files are written into a temporary sibling folder
(created before the computation, so an unwritable ``--out`` fails at once) that is renamed at
the end, so a failure leaves no output folder; an existing one is replaced only when dobsym
wrote it (:mod:`dobsym.design_io`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .._linalg import zoh
from ..controllers import SampledController, controller, predictor_controller
from ..deploy import CPackage, CVerification, generate_c, record_trace, verify_c
from ..errors import DesignError
from ..feedback import DOBC, ReferenceFilter, dobc, reference_filter
from ..lmi import Disk, HalfPlane, LMIRegion, ObserverLMI, Sector, lmi_observer_gain
from ..observer import ESO
from ..predictor import DOBP, dobp
from ._io import MARKER, commit, prepare_output, staging, write_marker
from ._report import (
    OrderComparison,
    order_comparison,
    report_markdown,
    report_plots,
    response_steps,
    zero_reference,
)
from ._schema import CHAINS, DesignSpec, ModelFileError

__all__ = ["DesignResult", "run_design"]


@dataclass(frozen=True, eq=False)
class Chain:
    """One design chain on the design model (``sampling.design``).

    ``name`` is ``"sampled"`` (the sampled-data DOBC ``dobc(..., Ts=)`` + a discrete-time ESO
    where the observer specification has one, else the continuous ESO discretized) or
    ``"continuous"`` (Thm 3.3.1 + the continuous ESO (3.17a) discretized). ``gain`` is the ESO
    gain (an :class:`~dobsym.ObserverGain` or the given L); ``discrete_eso`` tells whether it
    was designed in discrete time, ``observer_note`` how. ``observer_poles`` are the
    eigenvalues of its error dynamics in its own domain (s-plane: eig(A_bar - L C_bar) of
    (3.19); z-plane for a discrete ESO), ``observer_z`` the same in the z-plane (exp(lambda
    Ts) for a continuous ESO: the eigenvalues of its sampled transition matrix) and ``dobc_z``
    the discrete closed loop of the state feedback under the ZOH, eig(Ad + Bd Kx). ``loop`` is
    the sampled closed loop with the design model (``controller.sampled_loop()``); ``cost``
    the cost (2.9) of the comparison run (:func:`_cost_run`), None when the loop is unstable.
    """

    name: str
    design: DOBC
    gain: Any
    L: np.ndarray
    discrete_eso: bool
    observer_note: str
    observer_poles: np.ndarray
    observer_z: np.ndarray
    dobc_z: np.ndarray
    controller: SampledController
    sampled_eigs: np.ndarray
    spectral_radius: float
    lmi: ObserverLMI | None = None
    cost: float | None = None

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


@dataclass(frozen=True, eq=False)
class DesignResult:
    """What :func:`run_design` computed and wrote.

    ``sampled_eigs`` are the eigenvalues of the sampled closed loop of the design model with
    the controller (``controller.sampled_loop()``, limits inactive; for a delayed model the
    delay is a shift register of the plant's own); ``spectral_radius`` their largest modulus
    (< 1: stable). ``controller`` is a :class:`~dobsym.PredictorController` for a delayed
    model, a :class:`~dobsym.Controller` otherwise. ``observer_poles`` are the ESO's
    eigenvalues in its own domain (z-plane when ``observer_discrete``). ``chains`` holds both
    design chains (:class:`Chain`, or the reason a chain could not be designed), the shipped
    one (``spec.chain``) first; ``cost_steps`` is the length of their comparison run.
    """

    spec: DesignSpec
    design: DOBC
    eso: ESO
    L: np.ndarray
    controller: SampledController
    observer_poles: np.ndarray
    sampled_eigs: np.ndarray
    spectral_radius: float
    out_dir: Path
    package: CPackage
    verification: CVerification | None
    files: tuple[Path, ...]
    observer_lmi: ObserverLMI | None = None
    orders: OrderComparison | None = None
    chains: dict[str, Chain | str] = field(default_factory=dict)
    observer_discrete: bool = False
    cost_steps: int = 0

    @property
    def shipped(self) -> Chain:
        chain = self.chains[self.spec.chain]
        if not isinstance(chain, Chain):  # pragma: no cover - run_design ships a design only
            raise RuntimeError("internal: the shipped chain was not designed")
        return chain


# ----------------------------------------------------------------------------- design


def _region(reg: Mapping[str, Any]) -> LMIRegion:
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
    return region


def s_disk_of(z_disk: tuple[float, float], Ts: float) -> tuple[float, float]:
    """The s-plane disk on the real interval that z = exp(s Ts) maps onto the real interval of
    the z-plane disk ``z_disk`` = (center, radius): (ln(c - rho) + ln(c + rho)) / (2 Ts) and
    (ln(c + rho) - ln(c - rho)) / (2 Ts). The continuous chain's counterpart of a z_disk."""
    c, rho = z_disk
    if c - rho <= 0:
        raise DesignError(f"observer.region.z_disk = [{c:g}, {rho:g}] reaches z <= 0, which no "
                          "s-plane region maps onto: no continuous-time counterpart")
    lo, hi = math.log(c - rho) / Ts, math.log(c + rho) / Ts
    return (lo + hi) / 2.0, (hi - lo) / 2.0


_NO_DISCRETE = {"L": "a given L", "bandwidth": "observer.bandwidth",
                "poles": 'observer.poles with structure = "decoupled"',
                "region": "an s-plane observer.region"}


def _observer_gain(spec: DesignSpec, eso: ESO, K: np.ndarray, chain: str
                   ) -> tuple[Any, ObserverLMI | None, str]:
    """The ESO gain of the file for ``chain`` (see :class:`Chain`), its LMI certificate (for a
    region) and a note on how it was designed. ``K`` is the matrix of (3.20b): [Kx, Kv Phi]
    for the DOBC (Sec. 3.4), Psi(Dt) for the DOBP (Sec. 5.3)."""
    obs, Ts = spec.observer, spec.Ts
    kind = next(k for k in ("L", "poles", "bandwidth", "region", "kalman") if k in obs)
    zreg = kind == "region" and "z_disk" in obs["region"]
    discrete = chain == "sampled" and (kind == "kalman" or zreg or (
        kind == "poles" and obs["structure"] == "full"))
    hold = f"discretized ({spec.method.upper()} on y)"
    if discrete:
        note = {"poles": "discrete-time ESO: the s-plane poles mapped by z = exp(lambda Ts) "
                         "(ESO.place(..., Ts=, domain='s'), current form)",
                "kalman": "discrete-time Kalman ESO (sampled DARE, ESO.kalman(..., Ts=), "
                          "current form)",
                "region": "discrete-time ESO of the discrete Lemma 3.4.1 in the z-plane disk "
                          "(lmi_observer_gain(..., Ts=), current form)"}[kind]
    elif chain == "sampled":
        note = (f"{_NO_DISCRETE[kind]} has no discrete-time counterpart: the continuous ESO "
                f"(3.17a) {hold}, under the sampled-data DOBC")
    else:
        note = f"continuous ESO (3.17a) {hold}"
        if kind == "kalman":
            note += "; continuous Kalman filter ARE with the intensity R_v Ts"
        elif zreg:
            note += "; Lemma 3.4.1 in the s-plane disk on the real interval of the z_disk"
    try:
        if kind == "region":
            reg = obs["region"]
            if zreg and discrete:
                region: LMIRegion = Disk(*reg["z_disk"])
            else:
                region = Disk(*s_disk_of(reg["z_disk"], Ts)) if zreg else _region(reg)
            res = lmi_observer_gain(eso, K, region, delta=obs["delta"],
                                    Ts=Ts if discrete else None)
            return res, res, note
        if kind == "L":
            return np.asarray(obs["L"], dtype=float), None, note
        if kind == "kalman":
            kal = obs["kalman"]
            R_v = kal["R_v"] if discrete else kal["R_v"] * Ts
            return eso.kalman(kal["Q_w"], R_v, Q_x=kal.get("Q_x"),
                              Ts=Ts if discrete else None), None, note
        if kind == "poles":
            if discrete:
                return eso.place(obs["poles"], Ts=Ts, domain="s", form="current"), None, note
            return eso.place(obs["poles"], structure=obs["structure"]), None, note
        return eso.bandwidth(obs["bandwidth"]), None, note
    except (ValueError, DesignError) as exc:
        raise ModelFileError(f"observer.{kind}", str(exc)) from None


def reference_input(spec: DesignSpec) -> str | ReferenceFilter | None:
    """The controller's ``reference=`` of the file's [reference] table: ``"derivatives"``, or
    the filter ``dobsym.reference_filter(r, bandwidth, Ts, channels=n_rho)``; None without
    one."""
    ref = spec.reference
    if ref is None:
        return None
    if ref["kind"] == "derivatives":
        return "derivatives"
    return reference_filter(spec.r, ref["bandwidth"], spec.Ts, channels=len(ref["track"]))


def _sampled_controller(spec: DesignSpec, design: DOBC, eso: ESO, gain: Any, discrete: bool,
                        pred: DOBP | None) -> SampledController:
    # certified by _compute with the job's own message (naming the delay for a DOBP)
    method = None if discrete else spec.method  # a discrete ESO brings its form
    if pred is None:
        return controller(design, eso, gain, Ts=spec.Ts, method=method, u_min=spec.u_min,
                          u_max=spec.u_max, certify=False, rate_limit=spec.rate_limit,
                          reference=reference_input(spec),
                          x_op=spec.operating_point.get("x_op"),
                          u_op=spec.operating_point.get("u_op"),
                          y_op=spec.operating_point.get("y_op"))
    K = design.K if spec.law == "dobc" else design.Kx
    return predictor_controller(pred, eso, gain, K, Ts=spec.Ts, method=method,
                                u_min=spec.u_min, u_max=spec.u_max, certify=False,
                                rate_limit=spec.rate_limit,
                                x_op=spec.operating_point.get("x_op"),
                                u_op=spec.operating_point.get("u_op"),
                                y_op=spec.operating_point.get("y_op"))


def _chain(spec: DesignSpec, name: str, eso: ESO, pred: DOBP | None) -> Chain:
    """Design one chain (see :class:`Chain`); DesignError / ModelFileError when it cannot."""
    m, Ts = spec.model, spec.Ts
    design = dobc(m, spec.gamma, spec.R, r=spec.r, Ts=Ts if name == "sampled" else None,
                  reference=spec.selection())
    gain, lmi, note = _observer_gain(spec, eso, design.K if pred is None else pred.Psi, name)
    discrete = getattr(gain, "Ts", None) is not None
    L = np.asarray(gain)
    if discrete:
        poles = np.asarray(gain.eigenvalues)
        if np.max(np.abs(poles)) >= 1:
            raise DesignError(f"the discrete observer is not Schur (max |z| of its eigenvalues "
                              f"= {np.max(np.abs(poles)):.6g}); choose other observer poles")
        observer_z = poles
    else:
        poles = np.linalg.eigvals(eso.error_matrix(L))
        if np.max(poles.real) >= 0:
            raise DesignError(f"the observer A_bar - L C_bar is not Hurwitz (max Re of its "
                              f"poles = {np.max(poles.real):.4g}); choose other observer poles "
                              "or L")
        observer_z = np.exp(poles * Ts)
    Ad, Bd = zoh(m.A, m.Bu, Ts)
    ctrl = _sampled_controller(spec, design, eso, gain, discrete, pred)
    loop = ctrl.sampled_loop()
    return Chain(name=name, design=design, gain=gain, L=L, discrete_eso=discrete,
                 observer_note=note, observer_poles=poles, observer_z=observer_z,
                 dobc_z=np.linalg.eigvals(Ad + Bd @ design.Kx), controller=ctrl,
                 sampled_eigs=loop.eigenvalues, spectral_radius=float(loop.spectral_radius),
                 lmi=lmi)


def _unstable(spec: DesignSpec, chain: Chain, other: Chain | str) -> DesignError:
    rho, ctrl = chain.spectral_radius, chain.controller
    if spec.model.delay == 0:
        msg = (f"the sampled closed loop of the design model is unstable (spectral radius "
               f"{rho:.6g} >= 1); lower Ts or retune the observer")
    else:
        hold = "discrete ESO" if chain.discrete_eso else spec.method.upper()
        msg = (f"the sampled closed loop of the delayed design model with the DOBP controller "
               f"is unstable (spectral radius {rho:.6g} >= 1; h = {spec.model.delay:g} = "
               f"{ctrl.delay_samples} samples, {hold}); retune the observer (a slower ESO, FOH "
               "on y) or lower Ts")
    if isinstance(other, Chain) and other.stable:
        msg += (f". The {other.name} chain is stable (spectral radius "
                f"{other.spectral_radius:.6g}): set sampling.design = \"{other.name}\" in the "
                "model file to ship it")
    return DesignError(msg)


def _cost_run(chain: Chain, spec: DesignSpec, steps: int) -> float | None:
    """The cost (2.9) of the comparison run: the design model from rest, a unit step in w1 at
    t = 0, the reference (if any) zero, ``steps`` samples; sum_k (z_k'z_k + gamma u_k'R u_k)
    Ts. None if unstable."""
    if not chain.stable:
        return None
    e = np.zeros(spec.model.q)
    e[0] = 1.0
    tr = record_trace(chain.controller, steps, disturbance=lambda t: e,
                      reference=zero_reference(chain.controller, steps))
    z = tr.x @ spec.model.Cz.T
    R = chain.design.R
    u = np.asarray(tr.u)
    return float((np.sum(z * z) + chain.design.gamma * np.einsum("ki,ij,kj->", u, R, u))
                 * spec.Ts)


def _compute(spec: DesignSpec) -> tuple[dict[str, Chain | str], ESO, int]:
    """Both chains, the requested one first; refuses (DesignError) when the requested one
    fails or its sampled loop is unstable. Returns the chains, the ESO and the steps of the
    comparison run."""
    eso = ESO(spec.model, spec.r)
    pred = dobp(spec.model, spec.model.delay, r=spec.r) if spec.model.delay > 0 else None
    other_name = next(c for c in CHAINS if c != spec.chain)
    shipped = _chain(spec, spec.chain, eso, pred)
    other: Chain | str
    try:
        other = _chain(spec, other_name, eso, pred)
    except (DesignError, ModelFileError, ValueError) as exc:
        other = str(exc)
    if not shipped.stable:
        raise _unstable(spec, shipped, other)
    steps = response_steps(spec.Ts, shipped.sampled_eigs)
    chains: dict[str, Chain | str] = {}
    for c in (shipped, other):
        if isinstance(c, Chain):
            chains[c.name] = replace(c, cost=_cost_run(c, spec, steps))
        else:
            chains[other_name] = c
    return chains, eso, steps


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        if np.iscomplexobj(v):
            return [{"re": float(z.real), "im": float(z.imag)} for z in v.ravel()]
        return v.tolist()
    if isinstance(v, tuple | list):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, np.floating | np.integer):
        return v.item()
    return v


def _chain_json(c: Chain | str, shipped: bool, steps: int) -> dict[str, Any]:
    if not isinstance(c, Chain):
        return {"available": False, "reason": c, "shipped": False}
    d = c.design
    return {
        "available": True, "shipped": shipped,
        "dobc": {"Ts": d.Ts, "Kx": d.Kx, "K": d.K, "Kw": list(d.Kw),
                 "reference": ("sampled-data DOBC (continuous cost (2.9) over ZOH-held inputs)"
                               if d.Ts is not None else "Thm 3.3.1, eqs. (3.2), (3.10), (3.12)"),
                 "closed_loop_z": c.dobc_z},
        "observer": {"discrete": c.discrete_eso, "how": c.observer_note, "L": c.L,
                     "domain": "z" if c.discrete_eso else "s",
                     "eigenvalues": c.observer_poles, "eigenvalues_z": c.observer_z,
                     "max_abs_z": float(np.max(np.abs(c.observer_z)))},
        "spectral_radius": c.spectral_radius, "stable": c.stable,
        "sampled_closed_loop_eigs": c.sampled_eigs,
        "cost": c.cost,
        "cost_run": {"reference": "cost (2.9) summed: sum_k (z_k'z_k + gamma u_k'R u_k) Ts",
                     "disturbance": "unit step in w1 at t = 0, design model from rest",
                     "steps": steps},
    }


def _design_json(res: DesignResult) -> dict[str, Any]:
    from .._version import __version__

    spec, des, ctrl = res.spec, res.design, res.controller
    m = spec.model
    dd = ctrl.discrete
    if dd is None:  # run_design builds sampled controllers only
        raise RuntimeError("internal: the design's controller is not sampled")
    sampled = des.Ts is not None
    obs_cert = ({"observer_spectral_radius": float(np.max(np.abs(res.observer_poles)))}
                if res.observer_discrete else
                {"observer_max_real_part": float(np.max(res.observer_poles.real))})
    out: dict[str, Any] = {
        "dobsym_version": __version__,
        "source": spec.source,
        "name": spec.name,
        "model": {"A": m.A, "Bu": m.Bu, "Bw": m.Bw, "Cy": m.Cy, "Cz": m.Cz, "delay": m.delay,
                  "n": m.n, "m": m.m, "q": m.q, "p": m.p},
        "dobc": {"reference": ("sampled-data DOBC: the continuous cost (2.9) minimized over "
                               "ZOH-held inputs (DARE + Stein equation)" if sampled else
                               "Thm 3.3.1, eqs. (3.2), (3.10), (3.12)"),
                 "Ts": des.Ts, "gamma": des.gamma,
                 "R": des.R, "r": des.r, "S": des.S, "Kx": des.Kx, "Kv": des.Kv,
                 "Phi": des.Phi, "Kw": list(des.Kw), "K": des.K,
                 "closed_loop_domain": "z" if sampled else "s",
                 "closed_loop_poles": np.linalg.eigvals(des.Acl)},
        "observer": {"reference": "ESO (3.17a), error dynamics (3.19)", "r": spec.r,
                     "l": res.eso.l, "L": res.L, "poles": res.observer_poles,
                     "discrete": res.observer_discrete,
                     "domain": "z" if res.observer_discrete else "s",
                     "how": res.shipped.observer_note, "given": sorted(spec.observer)},
        "sampling": {"Ts": dd.Ts, "method": dd.method, "design": spec.chain, "Phi": dd.Phi,
                     "Gamma_u": dd.Gamma_u, "Gamma_1": dd.Gamma_1, "Gamma_2": dd.Gamma_2},
        "saturation": {"u_min": ctrl.u_min, "u_max": ctrl.u_max,
                       **({} if ctrl.rate_limit is None else {"rate_limit": ctrl.rate_limit})},
        "certificates": {"are_residual": des.are_residual,
                         "convergence_bandwidth": des.convergence_bandwidth,
                         **obs_cert,
                         "sampled_closed_loop_spectral_radius": res.spectral_radius,
                         "sampled_closed_loop_eigs": res.sampled_eigs},
        "comparison": {"shipped": spec.chain,
                       **{name: _chain_json(c, name == spec.chain, res.cost_steps)
                          for name, c in res.chains.items()}},
        "c_package": {"dir": "c", "name": res.package.name,
                      "precision": res.package.precision,
                      "files": [p.name for p in res.package.files],
                      "function": res.package.function,
                      "n_instructions": res.package.n_instructions},
    }
    if spec.reference is not None:
        ref = spec.reference
        out["reference"] = {"reference": "z = Cz x - Sr rho in the cost (2.9); u += sum_i "
                                         "Kr[i] rho^(i) (dobsym._dobc_reference)",
                            "track": list(ref["track"]), "kind": ref["kind"],
                            "bandwidth": ref["bandwidth"], "Sr": des.Sr, "Kr": list(des.Kr),
                            "c_reference_size": ctrl.reference_size}
    if res.observer_lmi is not None:
        lm = res.observer_lmi
        out["observer"]["lmi"] = {"reference": "Lemma 3.4.1, (3.20a)-(3.20c)" + (
                                      " (discrete, delta-operator form)" if lm.Ts else ""),
                                  "region": dict(spec.observer["region"]), "alpha": lm.alpha,
                                  "delta": lm.delta, "margins": dict(lm.margins),
                                  "status": lm.status, "K": lm.K}
    out.update(ctrl.describe().facts)
    v = res.verification
    if v is not None:
        out["verification"] = {"steps": v.steps, "cflags": v.cflags,
                               "max_abs_diff": v.max_abs_diff, "max_rel_diff": v.max_rel_diff,
                               "bound_rel": v.bound_rel, "tolerance_rel": v.tolerance_rel,
                               "safety": v.safety, "passed": v.passed,
                               "saturated_steps": v.saturated_steps}
    return _jsonable(out)


def run_design(spec: DesignSpec, out_dir: str | os.PathLike[str], *, verify: bool = False,
               force: bool = False) -> DesignResult:
    """Design (Thm 3.3.1 + ESO (3.17)), then write ``design.json``, ``report.md`` with the
    plots, and the C package ``c/`` into ``out_dir``.

    ``out_dir`` is checked first (:func:`dobsym.design_io.prepare_output`); the files are
    written into a temporary sibling folder, with the marker ``.dobsym-design`` last, that is
    renamed to ``out_dir`` at the end (:func:`dobsym.design_io.commit`), so an error, SIGINT or
    SIGTERM leaves no output folder. An existing ``out_dir`` is replaced only with
    ``force=True``, and only when dobsym wrote it and it holds nothing else: never the current
    folder, a parent of it or of the model file (``spec.source``). With ``verify=True`` the C
    package is built and checked by :func:`dobsym.verify_c`; a failed check raises
    :class:`DesignError`. A refused or unwritable ``out_dir`` raises
    :class:`~dobsym.design_io.OutputFolderError` (or ``OutputExistsError``, a
    ``FileExistsError``).
    """
    out = Path(out_dir)
    source = Path(spec.source)
    target = prepare_output(out, force=force,
                            protect=[source] if spec.text and source.is_file() else [])
    with staging(target) as tmp:
        chains, eso, steps = _compute(spec)
        ship = chains[spec.chain]
        if not isinstance(ship, Chain):  # pragma: no cover - _compute raises instead
            raise RuntimeError("internal: the shipped chain was not designed")
        ctrl, eigs = ship.controller, ship.sampled_eigs
        pkg = generate_c(ctrl, tmp / "c", name=spec.name, precision=spec.precision)
        ver = None
        if verify:
            ver = verify_c(ctrl, tmp / "c", name=spec.name, precision=spec.precision)
            for junk in ("harness.c", f"{spec.name}_harness", f"{spec.name}_example"):
                (tmp / "c" / junk).unlink(missing_ok=True)
            if not ver.passed:
                raise DesignError(f"the generated C does not match the Python step: it "
                                  f"differs by more than {ver.safety:g} x its a priori "
                                  f"round-off bound (max relative difference "
                                  f"{ver.max_rel_diff:.3g}, bound x safety "
                                  f"{ver.tolerance_rel:.3g})")
        res = DesignResult(spec=spec, design=ship.design, eso=eso, L=ship.L, controller=ctrl,
                           observer_poles=ship.observer_poles, sampled_eigs=eigs,
                           spectral_radius=float(np.max(np.abs(eigs))), out_dir=out,
                           package=pkg, verification=ver, files=(), observer_lmi=ship.lmi,
                           orders=order_comparison(ctrl, spec.r, min(steps, 1500)),
                           chains=chains, observer_discrete=ship.discrete_eso,
                           cost_steps=steps)
        figs = report_plots(res, tmp)
        (tmp / "design.json").write_text(json.dumps(_design_json(res), indent=2) + "\n",
                                         encoding="utf-8")
        (tmp / "report.md").write_text(report_markdown(res), encoding="utf-8")
        written = [tmp / "design.json", tmp / "report.md", *figs]
        if spec.text:
            (tmp / "model.toml").write_text(spec.text, encoding="utf-8")
            written.append(tmp / "model.toml")
        write_marker(tmp)
        written.append(tmp / MARKER)
        commit(tmp, target)
    files = tuple(out / p.relative_to(tmp) for p in written) + tuple(
        out / "c" / p.name for p in pkg.files)
    pkg_out = CPackage(**{**pkg.__dict__, "out_dir": out / "c",
                          "files": tuple(out / "c" / p.name for p in pkg.files)})
    return DesignResult(**{**res.__dict__, "package": pkg_out, "files": files})
