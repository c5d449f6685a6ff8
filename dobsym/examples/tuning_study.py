"""Differentiable tuning of the MAGLEV design (Sec. 3.5): ``dobsym reproduce tuning``.

The MAGLEV of Sec. 3.5 at 1 kHz on the rail slope, with sensor noise and Table 3.1 spread
(the assumptions of :mod:`~dobsym.examples.robustness_maglev`: white noise of (10 mA, 1 mm/s,
10 um) per sample, normal spreads truncated at 3 sd with the coefficients of variation of
:data:`MAGLEV_CV`). The design space: the sampled-data DOBC (gamma = 0.1, R = 1, r = 2) with the
thesis' decoupled ESO (Sec. 3.5.3, ZOH-sampled), tuned in log gamma, the four row blocks of L
and the three K_w scalings (:func:`dobsym.design_space`). :func:`dobsym.tune` minimizes the mean
cost (2.9) over the training scenarios by IPOPT with the exact gradient; a grid search over the
same parameters gets the same number of batch evaluations; both are evaluated on held-out
scenarios (other parameter draws and noise seeds) beside the thesis' design (Thm 3.3.1 with the
same ESO, :func:`dobsym.examples.maglev_study.controllers`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from . import maglev_study as ms
from ._base import progress_or_silent

__all__ = ["FULL", "GLUCOSE_FULL", "GLUCOSE_REDUCED", "MAGLEV_CV", "MAGLEV_SENSOR_SD",
           "REDUCED", "compare", "glucose_compare", "glucose_scenarios", "maglev_scenarios",
           "maglev_space", "reproduce"]

#: Sensor noise standard deviation per sample (current A, velocity m/s, gap m).
MAGLEV_SENSOR_SD = (1e-2, 1e-3, 1e-5)
#: Coefficients of variation of the uncertain Table 3.1 entries (normal, truncated at 3 sd).
MAGLEV_CV: Mapping[str, float] = {"m_c": 0.05, "R_c": 0.10, "L_c": 0.10, "k_f": 0.02,
                                  "k_b": 0.02, "A_p": 0.02}
#: Sizes: training and held-out scenarios, horizon (s), IPOPT iterations.
REDUCED: Mapping[str, Any] = {"train": 4, "holdout": 8, "t_final": 2.0, "max_iter": 15}
FULL: Mapping[str, Any] = {"train": 8, "holdout": 32, "t_final": 5.0, "max_iter": 30}
#: Glucose sizes: training and held-out patients, IPOPT iterations (24 h days).
GLUCOSE_REDUCED: Mapping[str, Any] = {"train": 4, "holdout": 8, "max_iter": 10}
GLUCOSE_FULL: Mapping[str, Any] = {"train": 8, "holdout": 32, "max_iter": 20}


def maglev_scenarios(n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` MAGLEV scenarios: Table 3.1 drawn and seeded sensor noise (seed ``seed``).

    Examples
    --------
    >>> s = maglev_scenarios(2, 1)
    >>> sorted(s[0])
    ['noise', 'params']
    """
    from ..noise import White

    z = np.clip(np.random.default_rng(seed).standard_normal((n, len(MAGLEV_CV))), -3.0, 3.0)
    return [{"params": {k: ms.MAGLEV_PARAMS[k] * (1 + cv * zj)
                        for zj, (k, cv) in zip(row, MAGLEV_CV.items(), strict=True)},
             "noise": [White(s, seed=1000 * seed + 3 * i + j)
                       for j, s in enumerate(MAGLEV_SENSOR_SD)]} for i, row in enumerate(z)]


def maglev_space(case: Any = None) -> Any:
    """The design space of the study (see the module docstring)."""
    from ..observer import ESO
    from ..tuning import design_space

    case = ms.maglev() if case is None else case
    eso = ESO(case.model, 2)
    return design_space(case.model, r=2, Ts=ms.MAGLEV_TS, gamma=0.1, R=1.0,
                        observer=ms.observer_gain(eso), observer_range=100.0)


def compare(size: Mapping[str, Any] = REDUCED, *, workers: int | None = 1) -> dict[str, Any]:
    """Tune by IPOPT and by a grid search of the same budget; the numbers of both, the start
    and the thesis' design on the training and held-out scenarios."""
    from ..tuning import TuningObjective, tune

    case = ms.maglev()
    sp = maglev_space(case)
    cost = TuningObjective.cost(0.1, 1.0)
    train = maglev_scenarios(int(size["train"]), 1)
    hold = maglev_scenarios(int(size["holdout"]), 2)
    kw: dict[str, Any] = {"exogenous": ms.rail_slope_velocity, "bounds": {2: ms.GAP_BOUNDS},
                          "workers": workers, "t_final": float(size["t_final"]),
                          "holdout": hold}
    res = tune(sp, case, train, cost, baselines={"thesis": ms.controllers(case)["dobc_r2"]},
               max_iter=int(size["max_iter"]), **kw)
    budget = res.evaluations + res.gradient_evaluations
    grid = tune(sp, case, train, cost, solver="grid", grid_points=budget, **kw)
    return {
        "size": dict(size),
        "names": list(sp.names),
        "tuned": {"theta": res.theta.tolist(), "train": res.train, "holdout": res.holdout,
                  "spectral_radius": res.spectral_radius, "status": res.status,
                  "evaluations": res.evaluations,
                  "gradient_evaluations": res.gradient_evaluations,
                  "wall_time": res.wall_time},
        "grid": {"theta": grid.theta.tolist(), "train": grid.train, "holdout": grid.holdout,
                 "spectral_radius": grid.spectral_radius, "points": grid.evaluations,
                 "wall_time": grid.wall_time},
        "start": dict(res.baselines["start"]),
        "thesis": dict(res.baselines["thesis"]),
    }


def glucose_scenarios(n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` virtual patients of the robustness study (Sec. 3.6,
    :func:`~dobsym.examples.robustness_glucose.virtual_population` with ``seed``), each at its
    own steady state with its basal insulin and pump limit, with the study's AR(1) CGM noise
    (seeds ``seed + i``)."""
    from ..noise import AR1
    from . import robustness_glucose as rg

    out = []
    for i, patient in enumerate(rg.virtual_population(n, seed)):
        x, ub = rg.patient_state(patient)
        out.append({"params": patient, "x0": x, "x_op": x, "u_op": [ub],
                    "actuator_min": [-ub], "noise": AR1(rg.CGM_SD, rg.CGM_CORR, seed=seed + i)})
    return out


def glucose_compare(size: Mapping[str, Any] = GLUCOSE_REDUCED, *,
                    workers: int | None = 1) -> dict[str, Any]:
    """The risk index (LBGI + HBGI, with the penalty below 54 mg/dl) of the day of Sec. 3.6
    over virtual patients with CGM noise: :func:`dobsym.tune` from the robustness study's
    Kalman ESO (scale 1, R_v = 5^2) with the sampled DOBC (gamma = 1e-4, r = 2), against the
    r = 2 settings of the robustness study's trade-off search (Kalman scale x gamma, the DOBC
    of Thm 3.3.1), the best of which is chosen on the training patients by the same index;
    per design the held-out index and the patients with a reading below 54 mg/dl."""
    from ..tuning import TuningObjective, design_space, tune
    from . import glucose_study as gs
    from . import robustness_glucose as rg

    case = gs.glucose()
    p = case.params

    def meals(t: Any) -> Any:
        return gs.meal_appearance(t, gs.GLUCOSE_MEALS, V_G=p["V_G"], tau_m=p["tau_m"])

    sp = design_space(case.model, r=2, Ts=gs.GLUCOSE_TS, gamma=1e-4, R=1.0,
                      observer={"Q_w": [[rg.kalman_q()]], "R_v": [[rg.CGM_SD**2]]},
                      u_min=-np.asarray(case.u_op))
    obj = TuningObjective.risk(0, offset=100.0)
    train = glucose_scenarios(int(size["train"]), 1)
    hold = glucose_scenarios(int(size["holdout"]), 2)
    settings = {f"tradeoff scale {s:g}, gamma {g:g}": rg.glucose_controller(
        "dobc_r2", observer="kalman", gamma=g, kalman_scale=s, case=case)
        for s in rg.TRADEOFF_SCALES for g in rg.TRADEOFF_GAMMAS}
    settings = {k: c for k, c in settings.items() if c.spectral_radius < 1.0}
    res = tune(sp, case, train, obj, t_final=gs.GLUCOSE_HORIZON, holdout=hold,
               baselines=settings, max_iter=int(size["max_iter"]), substeps=10,
               exogenous=meals, bounds={3: rg.BOUNDS}, workers=workers)
    hypo = res.diagnostics["hypo_runs"]
    rows = {name: {**dict(b), "hypo_runs": hypo[name]} for name, b in res.baselines.items()}
    trade = [k for k in rows if k.startswith("tradeoff")]
    best = min(trade, key=lambda k: rows[k]["train"]) if trade else None
    return {"size": dict(size), "names": list(sp.names), "theta": res.theta.tolist(),
            "tuned": {"train": res.train, "holdout": res.holdout, "hypo_runs": hypo["tuned"],
                      "spectral_radius": res.spectral_radius, "status": res.status},
            "start": rows["start"], "best_tradeoff": best,
            "tradeoff": {k: rows[k] for k in trade}}


def markdown(out: Mapping[str, Any]) -> str:
    """The table of :func:`compare`."""
    s = out["size"]
    rows = [f"MAGLEV, rail slope, sensor noise and Table 3.1 spread: mean cost (2.9) over "
            f"{s['train']} training and {s['holdout']} held-out scenarios of {s['t_final']:g} s",
            "", "| design | train | held-out | spectral radius |", "| --- | --- | --- | --- |"]
    for name, key in (("tuned (IPOPT, exact gradient)", "tuned"),
                      (f"grid search ({out['grid']['points']} points)", "grid"),
                      ("start (sampled DOBC + thesis ESO)", "start"),
                      ("thesis (Thm 3.3.1 + thesis ESO)", "thesis")):
        v = out[key]
        rho = f"{v['spectral_radius']:.6f}" if "spectral_radius" in v else "-"
        rows.append(f"| {name} | {v['train']:.6g} | {v['holdout']:.6g} | {rho} |")
    return "\n".join(rows)


def glucose_markdown(out: Mapping[str, Any]) -> str:
    """The table of :func:`glucose_compare`."""
    s = out["size"]
    rows = [f"Glucose day of Sec. 3.6, virtual patients with AR(1) CGM noise: mean risk index "
            f"(LBGI + HBGI) over {s['train']} training and {s['holdout']} held-out patients, "
            "patients with a reading < 54 mg/dl", "",
            "| design | train | held-out | < 54 (train) | < 54 (held-out) |",
            "| --- | --- | --- | --- | --- |"]
    best = out["best_tradeoff"]
    items = [("tuned (IPOPT, exact gradient)", out["tuned"]), ("start", out["start"])]
    if best is not None:
        items.append((f"best of the trade-off search ({best[len('tradeoff '):]})",
                      out["tradeoff"][best]))
    for name, v in items:
        h = v["hypo_runs"]
        rows.append(f"| {name} | {v['train']:.6g} | {v['holdout']:.6g} | {h[0]} | {h[1]} |")
    return "\n".join(rows)


def reproduce(out_dir: Path, *, progress: Callable[[float, str], None] | None = None,
              full: bool = False) -> str:
    """Run :func:`compare` and :func:`glucose_compare` (:data:`REDUCED` and
    :data:`GLUCOSE_REDUCED`, or the full sizes) and write ``tuning.md`` and ``tuning.json``
    into ``out_dir``; returns the Markdown."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = progress_or_silent(progress)
    report(0.0, "tuning: MAGLEV, IPOPT and a grid search")
    res = {"maglev": compare(FULL if full else REDUCED)}
    report(0.5, "tuning: glucose population")
    res["glucose"] = glucose_compare(GLUCOSE_FULL if full else GLUCOSE_REDUCED)
    text = markdown(res["maglev"]) + "\n\n" + glucose_markdown(res["glucose"])
    (out / "tuning.md").write_text(text + "\n")
    (out / "tuning.json").write_text(json.dumps(res, indent=2) + "\n")
    report(1.0, "done")
    return text
