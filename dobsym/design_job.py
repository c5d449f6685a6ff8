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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._controller import SampledController, controller, predictor_controller
from ._dobc import DOBC, dobc
from .codegen import CPackage, generate_c
from .design_io import MARKER, commit, prepare_output, staging, write_marker
from .design_report import OrderComparison, order_comparison, order_figure, order_report
from .design_schema import DesignSpec, ModelFileError
from .errors import DesignError
from .lmi import Disk, HalfPlane, LMIRegion, ObserverLMI, Sector, lmi_observer_gain
from .observer import ESO
from .predictor import DOBP, dobp
from .verify import CVerification, record_trace, verify_c

__all__ = ["DesignResult", "run_design"]


@dataclass(frozen=True, eq=False)
class DesignResult:
    """What :func:`run_design` computed and wrote.

    ``sampled_eigs`` are the eigenvalues of the sampled closed loop of the design model with
    the controller (``controller.sampled_loop()``, limits inactive; for a delayed model the
    delay is a shift register of the plant's own); ``spectral_radius`` their largest modulus
    (< 1: stable). ``controller`` is a :class:`~dobsym.PredictorController` for a delayed
    model, a :class:`~dobsym.Controller` otherwise.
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


# ----------------------------------------------------------------------------- design


def _region(spec: DesignSpec) -> LMIRegion:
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
    return region


def _observer_gain(spec: DesignSpec, eso: ESO,
                   K: np.ndarray) -> tuple[np.ndarray, ObserverLMI | None]:
    """The ESO gain of the file and, for an LMI region, its certificate. ``K`` is the matrix
    of (3.20b): [Kx, Kv Phi] for the DOBC (Sec. 3.4), Psi(Dt) for the DOBP (Sec. 5.3)."""
    obs = spec.observer
    if "region" in obs:
        try:
            res = lmi_observer_gain(eso, K, _region(spec), delta=obs["delta"])
        except (ValueError, DesignError) as exc:
            raise ModelFileError("observer.region", str(exc)) from None
        return np.asarray(res.L), res
    if "L" in obs:
        return np.asarray(obs["L"], dtype=float), None
    try:
        if "poles" in obs:
            return np.asarray(eso.place(obs["poles"], structure=obs["structure"])), None
        return np.asarray(eso.bandwidth(obs["bandwidth"])), None
    except (ValueError, DesignError) as exc:
        key = "observer.poles" if "poles" in obs else "observer.bandwidth"
        raise ModelFileError(key, str(exc)) from None


def _sampled_controller(spec: DesignSpec, design: DOBC, eso: ESO, L: np.ndarray,
                        pred: DOBP | None) -> SampledController:
    # certified by _compute with the job's own message (naming the delay for a DOBP)
    if pred is None:
        return controller(design, eso, L, Ts=spec.Ts, method=spec.method, u_min=spec.u_min,
                          u_max=spec.u_max, certify=False)
    K = design.K if spec.law == "dobc" else design.Kx
    return predictor_controller(pred, eso, L, K, Ts=spec.Ts, method=spec.method,
                                u_min=spec.u_min, u_max=spec.u_max, certify=False)


def _compute(spec: DesignSpec) -> tuple[DOBC, ESO, np.ndarray, SampledController, np.ndarray,
                                        np.ndarray, ObserverLMI | None]:
    eso = ESO(spec.model, spec.r)
    design = dobc(spec.model, spec.gamma, spec.R, r=spec.r)
    pred = dobp(spec.model, spec.model.delay, r=spec.r) if spec.model.delay > 0 else None
    L, lmi = _observer_gain(spec, eso, design.K if pred is None else pred.Psi)
    poles = np.linalg.eigvals(eso.error_matrix(L))
    if np.max(poles.real) >= 0:
        raise DesignError(f"the observer A_bar - L C_bar is not Hurwitz (max Re of its poles = "
                          f"{np.max(poles.real):.4g}); choose other observer poles or L")
    ctrl = _sampled_controller(spec, design, eso, L, pred)
    loop = ctrl.sampled_loop()
    if not loop.stable:
        rho = loop.spectral_radius
        if pred is None:
            raise DesignError(f"the sampled closed loop of the design model is unstable "
                              f"(spectral radius {rho:.6g} >= 1); lower Ts or retune the "
                              "observer")
        raise DesignError(
            f"the sampled closed loop of the delayed design model with the DOBP controller is "
            f"unstable (spectral radius {rho:.6g} >= 1; h = {pred.delay:g} = "
            f"{ctrl.delay_samples} samples, {spec.method.upper()}); retune the observer (a "
            "slower ESO, FOH on y) or lower Ts")
    return design, eso, L, ctrl, poles, loop.eigenvalues, lmi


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
    from ._version import __version__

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
    out.update(ctrl.describe().facts)
    v = res.verification
    if v is not None:
        out["verification"] = {"steps": v.steps, "cflags": v.cflags,
                               "max_abs_diff": v.max_abs_diff, "max_rel_diff": v.max_rel_diff,
                               "bound_rel": v.bound_rel, "tolerance_rel": v.tolerance_rel,
                               "passed": v.passed, "saturated_steps": v.saturated_steps}
    return _jsonable(out)


def _constant(e: np.ndarray) -> Callable[[float], np.ndarray]:
    return lambda t: e


def _response_steps(spec: DesignSpec, sampled_eigs: np.ndarray) -> int:
    """Samples of the response plots: 10 time constants of the slowest sampled mode."""
    slow = min(np.min(np.abs(np.log(np.abs(sampled_eigs[np.abs(sampled_eigs) > 0])))),
               1.0) / spec.Ts
    return int(np.clip(np.ceil(10.0 / max(slow, 1e-12) / spec.Ts), 50, 4000))


def _plots(res: DesignResult, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ctrl, spec = res.controller, res.spec
    m = spec.model
    N = _response_steps(spec, res.sampled_eigs)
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
    how = (f"delayed design model (5.1), h = {m.delay:g}" if m.delay else "design model (2.8)")
    fig.suptitle(f"{spec.name}: sampled closed loop, disturbance step response\n({how}, "
                 f"{ctrl.describe().title})")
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
    if res.orders is None:
        return [p1, p2]
    return [p1, p2, order_figure(res.orders, folder / "r_choice.png",
                                 title=f"{spec.name}: the choice of r (design model)")]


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
        *ctrl.describe().notes,
        *order_report(res.orders, spec.r),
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
        design, eso, L, ctrl, poles, eigs, lmi = _compute(spec)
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
                           package=pkg, verification=ver, files=(), observer_lmi=lmi,
                           orders=order_comparison(ctrl, spec.r,
                                                   min(_response_steps(spec, eigs), 1500)))
        figs = _plots(res, tmp)
        (tmp / "design.json").write_text(json.dumps(_design_json(res), indent=2) + "\n",
                                         encoding="utf-8")
        (tmp / "report.md").write_text(_report(res), encoding="utf-8")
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
