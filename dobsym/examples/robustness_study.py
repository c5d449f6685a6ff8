"""Robustness studies (Secs. 3.5-3.6): ``dobsym reproduce robustness``.

Three studies on :func:`dobsym.campaign`, written as figures (PNG) and tables (Markdown and
JSON) into one output folder by :func:`reproduce`:

* MAGLEV (:mod:`~dobsym.examples.robustness_maglev`): Table 3.1 uncertainty and sensor noise on
  the rail slope and sine; distributions of the cost (2.9), the peak gap and the count of runs
  that lost levitation, for the rejection DOBC (3.24) and the DOBC (3.25) with r = 0, 2;
* glucose (:mod:`~dobsym.examples.robustness_glucose`): a virtual population around Table 3.2
  with and without CGM noise, the day of Sec. 3.6, r = 0 / r = 2 / rejection, with the thesis'
  LMI ESO and with the discrete Kalman ESO;
* the trade-off search (:func:`~dobsym.examples.robustness_glucose.tradeoff_search`): over the
  Kalman ESO's Q_w scale, r and gamma, the Pareto front of the population means of time < 70
  and time > 180 with noise, and the settings that keep every patient above 54 mg/dl with a
  median peak below the r = 0 reference.

Every spread and noise level is an assumption documented, with its source, in the module
docstrings and in the Markdown files. All seeds are fixed: the study reproduces run for run.
Sizes: :data:`REDUCED` (the default, part of ``dobsym reproduce all``) and :data:`FULL`
(``dobsym reproduce robustness --full``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import robustness_glucose as rg
from . import robustness_maglev as rm
from ._base import progress_or_silent

__all__ = ["FULL", "REDUCED", "reproduce", "study_tables"]

#: Study sizes: MAGLEV parameter draws, glucose patients, patients of the trade-off search.
REDUCED: Mapping[str, int] = {"maglev": 8, "glucose": 16, "tradeoff": 16}
FULL: Mapping[str, int] = {"maglev": 64, "glucose": 100, "tradeoff": 100}
_LABELS = {"rejection": "rejection", "dobc_r0": "r = 0", "dobc_r1": "r = 1",
           "dobc_r2": "r = 2"}

MAGLEV_ASSUMPTIONS = [
    "Parameter spreads (normal around Table 3.1, truncated at 3 sd; assumptions): "
    + ", ".join(f"{k} {100 * v:g} %" for k, v in rm.MAGLEV_CV.items())
    + " (payload; copper resistance +0.39 %/K; inductance with gap and saturation; magnet "
    "tolerances). The controller stays the nominal design.",
    "Sensor noise: white, per 1 ms sample, sd (10 mA, 1 mm/s, 10 um) on y = [I, z_dot, G] "
    "(the sensor assumption of the sampled-data study, read per sample).",
    "Rails: the slope (5 s) and the sine (20 s) of Figs. 3.3-3.4; ESO r = 2 with the decoupled "
    "gain of Sec. 3.5.3; RK4, 2 steps per sample.",
]
GLUCOSE_ASSUMPTIONS = [
    f"CGM noise: stationary AR(1), sd {rg.CGM_SD:g} mg/dl, lag-1 correlation {rg.CGM_CORR:g} "
    "at 5 min (the correlation of the Breton & Kovatchev 2008 sensor model of the UVA/Padova "
    "simulator; a Gaussian marginal of a few mg/dl as in Facchinetti et al. 2014) - an "
    "assumption, not a sensor identification.",
    "Virtual population: log-normal around Table 3.2 (median = Table 3.2), coefficients of "
    "variation " + ", ".join(f"{k} {100 * v:g} %" for k, v in rg.POPULATION_CV.items())
    + " (the order of the spreads of Hovorka et al. 2004 and Dalla Man et al. 2007; "
    "independent draws; assumptions).",
    "Each patient's basal is titrated to 100 mg/dl: the day starts at its steady state and the "
    "nominal controller acts in deviations from it; pump u_I >= 0. Meals 50, 90, 70 g at 8, "
    "14, 22 h (Sec. 3.6), 24 h, Ts = 5 min.",
    "ESO gains: lmi = the thesis' Lemma 3.4.1 gain (disk |s| < 0.5, FOH); kalman = the "
    "discrete Kalman ESO of the sampled-data study (R_v = 5^2, Q_w = the w''' intensity of the "
    "90 g meal), scaled by kalman_scale in the search.",
    "Metrics on the true plasma glucose at the 5-min samples (not on the CGM readings).",
]


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "-" if np.isnan(v) else f"{v:.4g}"
    return str(v)


def _md(rows: Sequence[Mapping[str, Any]], cols: Sequence[tuple[str, str]]) -> str:
    from .maglev_study import markdown_table

    return markdown_table([h for _, h in cols], [[_fmt(r[k]) for k, _ in cols] for r in rows])


def study_tables(sizes: Mapping[str, int] = REDUCED) -> dict[str, Any]:
    """Run the three studies at ``sizes``; returns the JSON-ready tables (``maglev``,
    ``glucose``, ``tradeoff``) and the data of the figures (``_costs``, ``_traces``)."""
    m_rows, costs = rm.maglev_summary(int(sizes["maglev"]))
    g_rows, traces = rg.population_summary(int(sizes["glucose"]))
    search = rg.tradeoff_search(int(sizes["tradeoff"]))
    return {
        "maglev": {"assumptions": MAGLEV_ASSUMPTIONS, "metrics": dict(rm.METRIC_MEANINGS),
                   "n": int(sizes["maglev"]), "rows": m_rows},
        "glucose": {"assumptions": GLUCOSE_ASSUMPTIONS, "metrics": _glucose_meanings(),
                    "n": int(sizes["glucose"]), "rows": g_rows},
        "tradeoff": {"assumptions": GLUCOSE_ASSUMPTIONS, "metrics": _glucose_meanings(),
                     "grid": {"kalman_scale": list(rg.TRADEOFF_SCALES),
                              "r": list(rg.TRADEOFF_RS), "gamma": list(rg.TRADEOFF_GAMMAS)},
                     "reference": dict(rg.BASELINE),
                     "pareto_axes": "population means of pct_below_70 and pct_above_180",
                     "criterion": ("n_below_54 == 0 and peak_glucose_median < the reference's - "
                                   f"{rg.PEAK_MARGIN:g} mg/dl"),
                     **search},
        "_costs": costs, "_traces": traces,
    }


def _glucose_meanings() -> dict[str, str]:
    out = {f"{k}_median / _p05 / _p95 / _mean": v for k, v in rg.METRIC_MEANINGS.items()}
    out["n_below_54"] = ("patients with any 5-min sample of plasma glucose < 54 mg/dl (a run "
                         "that did not finish counts as one)")
    out["n_failed"] = "runs that did not finish (left the safeguard bounds [0.001, 5000])"
    out["radius"] = "spectral radius of the sampled linear loop (nominal patient)"
    return out


def _legend(meanings: Mapping[str, str], assumptions: Sequence[str]) -> str:
    return "\n".join(["Assumptions:", *[f"- {a}" for a in assumptions], "", "Columns:",
                      *[f"- {k}: {v}" for k, v in meanings.items()]])


def markdown(tables: Mapping[str, Any]) -> dict[str, str]:
    """The Markdown files of :func:`study_tables` (name -> text)."""
    mag = tables["maglev"]
    mcols = [("scenario", "scenario"), ("condition", "condition"), ("controller", "controller"),
             ("n", "runs"), ("n_lost", "levitation lost"), ("cost_median", "cost median"),
             ("cost_p05", "cost 5 %"), ("cost_p95", "cost 95 %"),
             ("peak_gap_mm_median", "peak dG median [mm]"),
             ("peak_gap_mm_max", "peak dG max [mm]")]
    glu = tables["glucose"]
    gcols = [("observer", "ESO"), ("controller", "controller"), ("noise", "CGM noise"),
             ("pct_70_180_median", "70-180 [%]"), ("pct_below_70_median", "<70 [%]"),
             ("pct_below_54_median", "<54 [%]"), ("pct_above_250_median", ">250 [%]"),
             ("peak_glucose_median", "peak"), ("min_glucose_median", "min"),
             ("min_glucose_p05", "min 5 %"),
             ("min_glucose_fasting_median", "fasting min"),
             ("total_insulin_U_median", "insulin [U]"),
             ("n_below_54", "patients < 54")]
    tr = tables["tradeoff"]
    tcols = [("kalman_scale", "Q_w scale"), ("r", "r"), ("gamma", "gamma"),
             ("pct_below_70_mean", "<70 mean [%]"), ("pct_above_180_mean", ">180 mean [%]"),
             ("peak_glucose_median", "peak median"), ("min_glucose_p05", "min 5 %"),
             ("n_below_54", "patients < 54"), ("pareto", "Pareto"), ("meets", "meets")]
    trows = [{**r, "pareto": i in tr["pareto"], "meets": i in tr["meeting"]}
             for i, r in enumerate(tr["rows"])]
    base = tr["baseline"]
    if tr["meeting"]:
        best = min(tr["meeting"], key=lambda i: trows[i]["peak_glucose_median"])
        b = trows[best]
        verdict = (f"{len(tr['meeting'])} of {len(trows)} settings keep every patient above "
                   f"54 mg/dl with a median peak more than {rg.PEAK_MARGIN:g} mg/dl below the "
                   f"reference's {base['peak_glucose_median']:.4g} mg/dl; the lowest median "
                   f"peak among them, {b['peak_glucose_median']:.4g} mg/dl, at Q_w scale "
                   f"{b['kalman_scale']:g}, r = {b['r']}, gamma = {b['gamma']:g}.")
    else:
        verdict = ("No setting keeps every patient above 54 mg/dl with a median peak more "
                   f"than {rg.PEAK_MARGIN:g} mg/dl below the reference's "
                   f"{base['peak_glucose_median']:.4g} mg/dl: see the "
                   "columns 'patients < 54' and 'peak median' for the evidence.")
    return {
        "robustness_maglev.md": (
            f"MAGLEV robustness ({mag['n']} parameter draws; statistics over the runs that "
            "kept levitation)\n\n" + _md(mag["rows"], mcols) + "\n\n"
            + _legend(mag["metrics"], mag["assumptions"])),
        "robustness_glucose.md": (
            f"Glucose virtual population ({glu['n']} patients; medians over the patients "
            "unless stated)\n\n" + _md(glu["rows"], gcols) + "\n\n"
            + _legend(glu["metrics"], glu["assumptions"])),
        "robustness_tradeoff.md": (
            f"Trade-off search ({tr['n']} patients with CGM noise; Kalman ESO; DOBC (3.30))\n\n"
            + _md(trows, tcols) + "\n\n" + verdict + "\n\n"
            + f"Reference: r = {base['r']}, gamma = {base['gamma']:g}, Q_w scale "
            f"{base['kalman_scale']:g}. Pareto: not dominated in ({tr['pareto_axes']}). "
            f"Meets: {tr['criterion']}.\n\n" + _legend(tr["metrics"], tr["assumptions"])),
    }


def _fan_figure(traces: Mapping[tuple[str, str, bool], Any], out: Path) -> None:
    """Percentile bands of the population's glucose: one column per (ESO, law), noise-free on
    top, with CGM noise below."""
    from matplotlib.figure import Figure

    cases = sorted({(obs, law) for obs, law, _ in traces})
    fig = Figure(figsize=(3.6 * max(len(cases), 1), 7), layout="constrained")
    axes = fig.subplots(2, max(len(cases), 1), sharex=True, sharey=True, squeeze=False)
    for j, (obs, law) in enumerate(cases):
        for i, noisy in enumerate((False, True)):
            t, G = traces[(obs, law, noisy)]
            ax = axes[i, j]
            if t is None:
                continue
            lo, q1, med, q3, hi = np.percentile(G, [5, 25, 50, 75, 95], axis=0)
            ax.fill_between(t, lo, hi, alpha=0.2, color="tab:blue", label="5-95 %")
            ax.fill_between(t, q1, q3, alpha=0.4, color="tab:blue", label="25-75 %")
            ax.plot(t, med, color="k", lw=1, label="median")
            for level in (54, 70, 180):
                ax.axhline(level, color="gray", ls="--", lw=0.7)
            ax.set_title(f"{obs} ESO, {_LABELS[law]}, "
                         f"{'CGM noise' if noisy else 'noise-free'}", fontsize="small")
            ax.grid(True, alpha=0.3)
        axes[1, j].set_xlabel("time [h]")
    for i in range(2):
        axes[i, 0].set_ylabel("plasma glucose [mg/dl]")
    axes[0, 0].legend(fontsize="x-small")
    fig.suptitle(f"Virtual population ({len(next(iter(traces.values()))[1])} patients): "
                 "percentiles of plasma glucose")
    fig.savefig(out / "fig_robustness_glucose_fan.png", dpi=100)


def _figures(tables: Mapping[str, Any], out: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 6), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, scen in zip(axes, ("slope", "sine"), strict=True):
        keys = [k for k in tables["_costs"] if k[0] == scen and k[1] != "nominal"]
        data = [tables["_costs"][k][np.isfinite(tables["_costs"][k])] for k in keys]
        ax.boxplot(data, orientation="horizontal")
        ax.set_yticks(range(1, len(keys) + 1), [f"{_LABELS[k[2]]}, {k[1]}" for k in keys])
        ax.set_xscale("log")
        ax.set_xlabel("cost (2.9)")
        ax.set_title(f"MAGLEV, rail {scen}")
        ax.tick_params(axis="y", labelsize="x-small")
        ax.grid(True, alpha=0.3)
    fig.savefig(out / "fig_robustness_maglev.png", dpi=100)

    _fan_figure(tables["_traces"], out)

    fig = Figure(figsize=(10, 4.5), layout="constrained")
    axes = fig.subplots(1, 3)
    rows = tables["glucose"]["rows"]
    for ax, key in zip(axes, ("pct_below_70", "pct_above_180", "total_insulin_U"),
                       strict=True):
        for j, r in enumerate(rows):
            ax.errorbar([j], [r[f"{key}_median"]], yerr=[[r[f"{key}_median"] - r[f"{key}_p05"]],
                        [r[f"{key}_p95"] - r[f"{key}_median"]]], fmt="o",
                        color="tab:red" if r["noise"] else "tab:blue")
        ax.set_xticks(range(len(rows)), [f"{r['observer']} {_LABELS[r['controller']]}"
                                         f"{' +n' if r['noise'] else ''}" for r in rows],
                      rotation=90, fontsize="x-small")
        ax.set_title(f"{key} (median, 5-95 %; red: CGM noise)", fontsize="small")
        ax.grid(True, alpha=0.3)
    axes[2].set_yscale("log")
    fig.savefig(out / "fig_robustness_glucose.png", dpi=100)

    fig = Figure(figsize=(6, 5), layout="constrained")
    ax = fig.subplots()
    tr = tables["tradeoff"]
    for r_val, marker in zip(rg.TRADEOFF_RS, "osD", strict=False):
        pts = [(row["pct_below_70_mean"], row["pct_above_180_mean"]) for row in tr["rows"]
               if row["r"] == r_val]
        ax.scatter(*zip(*pts, strict=True), marker=marker, label=f"r = {r_val}", alpha=0.6)
    front = sorted((tr["rows"][i]["pct_below_70_mean"], tr["rows"][i]["pct_above_180_mean"])
                   for i in tr["pareto"])
    if front:
        ax.plot(*zip(*front, strict=True), "k-", lw=1, label="Pareto front")
    for i in tr["meeting"]:
        row = tr["rows"][i]
        ax.scatter([row["pct_below_70_mean"]], [row["pct_above_180_mean"]], s=120,
                   facecolors="none", edgecolors="tab:green")
    ax.set_xlabel("time < 70 mg/dl [%] (population mean)")
    ax.set_ylabel("time > 180 mg/dl [%] (population mean)")
    ax.set_title("Trade-off search (green rings: meet the criterion)", fontsize="small")
    ax.legend(fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.savefig(out / "fig_robustness_pareto.png", dpi=100)


def reproduce(out_dir: Path, *, progress: Callable[[float, str], None] | None = None,
              full: bool = False) -> str:
    """Run the robustness studies (:data:`REDUCED`, or :data:`FULL` with ``full``) and write
    into ``out_dir`` only: ``robustness_{maglev,glucose,tradeoff}.{md,json}`` and the figures
    ``fig_robustness_{maglev,glucose,glucose_fan,pareto}.png``; returns the Markdown."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = progress_or_silent(progress)
    report(0.0, "robustness: full size" if full else "robustness: reduced size")
    tables = study_tables(FULL if full else REDUCED)
    report(0.9, "figures and tables")
    _figures(tables, out)
    texts = markdown(tables)
    for name, text in texts.items():
        (out / name).write_text(text + "\n")
        key = name[len("robustness_"):-3]
        (out / f"robustness_{key}.json").write_text(json.dumps(tables[key], indent=2) + "\n")
    report(1.0, "done")
    return "\n\n".join(texts.values())
