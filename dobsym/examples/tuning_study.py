"""Differentiable tuning of the MAGLEV design (issue 16): ``dobsym reproduce tuning``.

The MAGLEV of Sec. 3.5 at 1 kHz on the rail slope, with sensor noise and Table 3.1 spread
(the assumptions of the robustness study, issue 14: white noise of (10 mA, 1 mm/s, 10 um) per
sample, normal spreads truncated at 3 sd with the coefficients of variation of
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

__all__ = ["FULL", "MAGLEV_CV", "MAGLEV_SENSOR_SD", "REDUCED", "compare", "maglev_scenarios",
           "maglev_space", "reproduce"]

#: Sensor noise standard deviation per sample (current A, velocity m/s, gap m).
MAGLEV_SENSOR_SD = (1e-2, 1e-3, 1e-5)
#: Coefficients of variation of the uncertain Table 3.1 entries (normal, truncated at 3 sd).
MAGLEV_CV: Mapping[str, float] = {"m_c": 0.05, "R_c": 0.10, "L_c": 0.10, "k_f": 0.02,
                                  "k_b": 0.02, "A_p": 0.02}
#: Sizes: training and held-out scenarios, horizon (s), IPOPT iterations.
REDUCED: Mapping[str, Any] = {"train": 4, "holdout": 8, "t_final": 2.0, "max_iter": 15}
FULL: Mapping[str, Any] = {"train": 8, "holdout": 32, "t_final": 5.0, "max_iter": 30}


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
    from .._tuning_space import design_space
    from ..observer import ESO

    case = ms.maglev() if case is None else case
    eso = ESO(case.model, 2)
    return design_space(case.model, r=2, Ts=ms.MAGLEV_TS, gamma=0.1, R=1.0,
                        observer=ms.observer_gain(eso), observer_range=100.0)


def compare(size: Mapping[str, Any] = REDUCED, *, workers: int | None = 1) -> dict[str, Any]:
    """Tune by IPOPT and by a grid search of the same budget; the numbers of both, the start
    and the thesis' design on the training and held-out scenarios."""
    from .._tuning import TuningObjective, tune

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


def reproduce(out_dir: Path, *, progress: Callable[[float, str], None] | None = None,
              full: bool = False) -> str:
    """Run :func:`compare` (:data:`REDUCED`, or :data:`FULL`) and write ``tuning.md`` and
    ``tuning.json`` into ``out_dir``; returns the Markdown."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = progress if progress is not None else (lambda f, m="": None)
    report(0.0, "tuning: IPOPT and a grid search")
    res = compare(FULL if full else REDUCED)
    text = markdown(res)
    (out / "tuning.md").write_text(text + "\n")
    (out / "tuning.json").write_text(json.dumps(res, indent=2) + "\n")
    report(1.0, "done")
    return text
