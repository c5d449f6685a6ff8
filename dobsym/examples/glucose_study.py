"""Closed-loop glucose control, thesis Sec. 3.6: model (3.26), Table 3.2 (patient 1), (3.28).

States (absolute): ``v = [v1, v2, v3, v4]`` (SC insulin, plasma insulin, insulin effect, glucose
in mg/dl); input: the SC insulin delivery ``u_I``; time in minutes. The design model (3.28) is
the linearization at the exact equilibrium with ``v4 = 100 mg/dl``:

    v3 = (k_egp - k_gezi v4) / v4,   v2 = v1 = v3 / S_I,   u_I = C_l v1,

(the text prints the rounded values 13.68, 0.011 and 2.77e4). One disturbance enters the glucose
equation additively (B_1 = e_4), and so does the meal glucose appearance ``d`` of the simulation
plant (3.27).

Meal convention (3.27): ``d(t) = C_H / (V_G tau_m^2) (t - t_meal) exp(-(t - t_meal)/tau_m)`` with
``C_H`` in grams of CHO, ``V_G = 0.123`` and ``tau_m = 47`` min read literally. The peak, at
``t - t_meal = tau_m``, is ``C_H / (V_G tau_m e)``: about 3.2 mg/dl/min for a 50 g meal.

The closed-loop study of Sec. 3.6 (:func:`run_study`, :func:`reproduce`): a 24 h day from the
steady state with the unannounced meals :data:`GLUCOSE_MEALS`; glucose sampled every 5 min; the
ESO (r = 2) discretized by FOH; insulin through a ZOH and constrained to u_I >= 0 (controller
limit ``u_min = -u_I(0)`` in deviation coordinates, so the observer is fed the applied insulin).
Controllers: the rejection DOBC (3.29), the DOBC (3.30) with r = 0 and r = 2, and the r = 2 run
without the u_I >= 0 limit (to show the negative lobe that the limit clips after each bolus).
Insulin u_I is in uU/min (C_l in ml/min times v1 in uU/ml); totals are reported in U.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ..errors import ArgumentTypeError, ModelError
from ._base import CaseStudy, build_case, comparison_gains, progress_or_silent

if TYPE_CHECKING:  # pragma: no cover
    from ..controllers import Controller
    from ..observer import ESO, ObserverGain
    from ..simulation import SimulationResult

__all__ = [
    "glucose",
    "GLUCOSE_PARAMS",
    "GLUCOSE_MEALS",
    "GLUCOSE_TS",
    "THESIS_OBSERVER_GAIN",
    "GlucoseStudy",
    "controllers",
    "meal_appearance",
    "metrics",
    "observer_gain",
    "reproduce",
    "run_study",
    "study_figure",
]

#: Table 3.2 (Kanderian et al. 2009, patient 1) plus the target glucose and (3.27)'s constants.
GLUCOSE_PARAMS = {
    "tau_1": 49.0,  # min, delay in absorption
    "tau_2": 47.0,  # min, delay in absorption
    "C_l": 2020.0,  # ml/min, insulin clearance
    "p_2": 1.6e-2,  # 1/min, delay in insulin action
    "S_I": 8.11e-4,  # ml/uU, insulin sensitivity
    "k_gezi": 2.20e-3,  # 1/min, effect of glucose to reduce glucose itself
    "k_egp": 1.33,  # mg/dl/min, glucose production rate
    "v4_target": 100.0,  # mg/dl, operating glucose
    "V_G": 0.123,  # (3.27)
    "tau_m": 47.0,  # min, (3.27)
}

#: The meals of Sec. 3.6: (time in minutes, grams of CHO).
GLUCOSE_MEALS: tuple[tuple[float, float], ...] = ((8 * 60.0, 50.0), (14 * 60.0, 90.0),
                                                  (22 * 60.0, 70.0))


def meal_appearance(
    t: float | np.ndarray | ca.SX | ca.MX,
    meals: Sequence[tuple[float, float]] = GLUCOSE_MEALS,
    *,
    V_G: float = GLUCOSE_PARAMS["V_G"],
    tau_m: float = GLUCOSE_PARAMS["tau_m"],
) -> object:
    """Glucose appearance d(t) of (3.27), summed over the meals (mg/dl/min, t in minutes).

    Works on numbers, numpy arrays and CasADi symbols alike.
    """
    total: Any = 0
    for t_meal, grams in meals:
        s: Any = t - t_meal
        on: Any
        if isinstance(t, ca.SX | ca.MX):
            on = ca.if_else(s >= 0, s * ca.exp(-s / tau_m), 0)
        else:
            s_arr = np.asarray(s, dtype=float)
            on = np.where(s_arr >= 0, s_arr * np.exp(-np.maximum(s_arr, 0) / tau_m), 0.0)
        total = total + grams / (V_G * tau_m**2) * on
    return total


def _equilibrium(p: dict) -> tuple[np.ndarray, np.ndarray]:
    v4 = p["v4_target"]
    v3 = (p["k_egp"] - p["k_gezi"] * v4) / v4
    v2 = v3 / p["S_I"]
    v1 = v2
    u = p["C_l"] * v1
    return np.array([v1, v2, v3, v4]), np.array([u])


def _rhs(v: ca.SX, u: ca.SX, dist: ca.SX, p: dict) -> ca.SX:
    return ca.vertcat(
        -v[0] / p["tau_1"] + u / (p["tau_1"] * p["C_l"]),
        (v[0] - v[1]) / p["tau_2"],
        p["p_2"] * p["S_I"] * v[1] - p["p_2"] * v[2],
        -p["k_gezi"] * v[3] - v[2] * v[3] + p["k_egp"] + dist,
    )


def glucose(**overrides: float) -> CaseStudy:
    """Glucose-insulin model (3.26) with Table 3.2 (patient 1) and design model (3.28).

    The operating point is the exact equilibrium of (3.26) at ``v4 = v4_target`` (100 mg/dl).
    Keyword arguments override entries of ``GLUCOSE_PARAMS``.
    """
    p = dict(GLUCOSE_PARAMS)
    unknown = set(overrides) - set(p)
    if unknown:
        raise ArgumentTypeError(f"unknown glucose parameter(s): {', '.join(sorted(unknown))}")
    p.update({k: float(v) for k, v in overrides.items()})
    x = ca.SX.sym("v", 4)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 1)
    d = ca.SX.sym("d", 1)
    f = ca.Function("glucose_f", [x, u, w], [_rhs(x, u, w, p)], ["x", "u", "w"], ["xdot"])
    plant = ca.Function("glucose_plant", [x, u, d], [_rhs(x, u, d, p)], ["x", "u", "d"],
                        ["xdot"])
    P = ca.SX.sym("p", len(p))  # Table 3.2 as symbols, in the order of GLUCOSE_PARAMS
    p_sym = dict(zip(p, ca.vertsplit(P), strict=True))
    plant_p = ca.Function("glucose_plant_p", [x, u, d, P], [_rhs(x, u, d, p_sym)],
                          ["x", "u", "d", "p"], ["xdot"])
    g = ca.Function("glucose_g", [x], [x[3]], ["x"], ["y"])
    h = ca.Function("glucose_h", [x], [x[3]], ["x"], ["z"])
    x_op, u_op = _equilibrium(p)
    return build_case(
        "glucose", p, f, g, h, plant, x_op, u_op,
        description="Glucose (thesis Sec. 3.6, Table 3.2): x = v - v(0), u = u_I - u_I(0), "
        "time in minutes",
        tol=1e-12, parametric=plant_p,
    )


# ---------------------------------------------------------------------------------------------
# Closed-loop study, Sec. 3.6
# ---------------------------------------------------------------------------------------------

#: The ESO gain printed in Sec. 3.6.1 (Lemma 3.4.1 with the disk |s| <= 0.5; r = 2, l = 7).
THESIS_OBSERVER_GAIN = np.array([2.55e-9, -4.34e-9, 1.34e-9, 0.935, 0.497, 0.157,
                                 0.0255]).reshape(7, 1)
THESIS_OBSERVER_GAIN.flags.writeable = False
#: Glucose sampling period (min).
GLUCOSE_TS = 5.0
#: One day (min).
GLUCOSE_HORIZON = 24 * 60.0
STATE_NAMES = ("v1 (SC insulin)", "v2 (plasma insulin)", "v3 (insulin effect)", "v4 (glucose)")
#: Admissible glucose for the divergence check (mg/dl): far outside any physiological value.
GLUCOSE_BOUNDS = (1.0, 2000.0)
CONTROLLERS = ("rejection", "dobc_r0", "dobc_r2", "dobc_r2_unconstrained")
OBSERVERS = ("thesis", "lmi")
_GAMMA, _R = 1e-4, 1.0  # Sec. 3.6.1


def observer_gain(eso: ESO, observer: str = "lmi") -> np.ndarray:
    """The glucose ESO gain: ``"lmi"`` (the default, as in Sec. 3.6.1), Lemma 3.4.1 with the
    disk of radius 0.5 through :func:`dobsym.lmi_observer_gain` for the r = 2 DOBC gain K;
    ``"thesis"``, the L printed in Sec. 3.6.1.
    """
    from .._validation import check_choice

    check_choice("observer", observer, OBSERVERS)
    if eso.l != 7 or eso.p != 1:
        raise ModelError(f"the glucose gains are for the r = 2 ESO (l = 7, p = 1); got {eso!r}")
    if observer == "thesis":
        return np.array(THESIS_OBSERVER_GAIN)
    from ..feedback import dobc
    from ..lmi import Disk, lmi_observer_gain

    K = dobc(eso.model, _GAMMA, _R, r=2).K
    return np.array(lmi_observer_gain(eso, K, Disk(0, 0.5)).L)


def controllers(case: CaseStudy | None = None, *, observer: str = "lmi",
                Ts: float = GLUCOSE_TS,
                gain: ObserverGain | np.ndarray | None = None) -> dict[str, Controller]:
    """The controllers of Fig. 3.6 on one r = 2 ESO (FOH, period ``Ts`` min).

    ``"rejection"``: (3.29); ``"dobc_r0"``, ``"dobc_r2"``: (3.30) with r = 0 and r = 2
    (Thm 3.3.1, gamma = 1e-4, R = 1), all limited to u_I >= 0; ``"dobc_r2_unconstrained"``:
    the r = 2 law without the limit. ``gain`` replaces the ``observer`` gain: a discrete ESO
    gain (``ESO.kalman(..., Ts=)``, ``lmi_observer_gain(..., Ts=)``) brings its own Ts and
    form (then ``Ts`` must agree with it), a continuous one is discretized by FOH.
    """
    from ..controllers import controller
    from ..observer import ESO

    case = glucose() if case is None else case
    model = case.model
    eso = ESO(model, 2)
    L = observer_gain(eso, observer) if gain is None else gain
    meth = "foh" if getattr(L, "Ts", None) is None else None  # a discrete gain: its form
    d2, K_rej, K_r0 = comparison_gains(model, _GAMMA, _R, model.Cz)
    lim = -np.asarray(case.u_op)  # u_I >= 0
    return {
        "rejection": controller(K_rej, eso, L, u_min=lim, Ts=Ts, method=meth),
        "dobc_r0": controller(K_r0, eso, L, u_min=lim, Ts=Ts, method=meth),
        "dobc_r2": controller(d2, eso, L, u_min=lim, Ts=Ts, method=meth),
        "dobc_r2_unconstrained": controller(d2, eso, L, Ts=Ts, method=meth),
    }


def metrics(result: SimulationResult) -> dict[str, float]:
    """Glucose metrics of a run (on the 5-min samples of v4).

    ``peak_glucose``/``min_glucose`` (mg/dl), ``time_in_range_pct`` (70-180 mg/dl, % of the
    samples), ``time_above_250_min``/``time_below_54_min`` (samples x Ts), ``total_insulin_U``
    (int u_I dt of the applied insulin, U), ``min_insulin``/``max_insulin`` (uU/min).
    """
    G = result.x[:, 3]
    Ts = result.Ts if result.Ts is not None else float(result.t[1] - result.t[0])
    horizon = float(result.t[-1])
    total = result.metrics["int_u[0]"] + float(result.u_op[0]) * horizon  # uU
    uI = result.u_abs[:, 0]
    return {
        "peak_glucose": float(G.max()),
        "min_glucose": float(G.min()),
        "time_in_range_pct": float(100.0 * np.mean((G >= 70) & (G <= 180))),
        "time_above_250_min": float(np.sum(G > 250) * Ts),
        "time_below_54_min": float(np.sum(G < 54) * Ts),
        "total_insulin_U": total * 1e-6,
        "min_insulin": float(uI.min()),
        "max_insulin": float(uI.max()),
    }


@dataclass(frozen=True, eq=False)
class GlucoseStudy:
    """The 24 h day of Sec. 3.6 with the controllers of Fig. 3.6 (``results``, ``metrics``)."""

    observer: str
    results: Mapping[str, SimulationResult]
    metrics: Mapping[str, Mapping[str, float]]


def run_study(*, observer: str = "lmi", case: CaseStudy | None = None,
              meals: Sequence[tuple[float, float]] = GLUCOSE_MEALS, integrator: str = "cvodes",
              rtol: float = 1e-8, atol: float = 1e-10, substeps: int = 10,
              names: tuple[str, ...] = CONTROLLERS,
              gain: ObserverGain | np.ndarray | None = None) -> GlucoseStudy:
    """Simulate the day of Sec. 3.6 (nonlinear model (3.26) from steady state, meals (3.27)).

    ``gain``: an ESO gain replacing the ``observer`` one (see :func:`controllers`); the study's
    ``observer`` then reads ``"given (<method>, Ts = ...)"``.
    """
    from ..observer import ObserverGain
    from ..simulation import simulate

    case = glucose() if case is None else case
    ctrls = controllers(case, observer=observer, gain=gain)
    if gain is not None:
        observer = (f"given ({gain.method}, Ts = {gain.Ts})" if isinstance(gain, ObserverGain)
                    else "given (continuous L)")
    unknown = set(names) - set(ctrls)
    if unknown:
        raise ModelError(f"unknown controller(s) {sorted(unknown)}; choose from {CONTROLLERS}")
    p = case.params

    def d(t: Any) -> Any:
        return meal_appearance(t, meals, V_G=p["V_G"], tau_m=p["tau_m"])

    results: dict[str, SimulationResult] = {}
    table: dict[str, Mapping[str, float]] = {}
    for name in names:
        res = simulate(case, ctrls[name], t_final=GLUCOSE_HORIZON, exogenous=d,
                       bounds={3: GLUCOSE_BOUNDS}, state_names=STATE_NAMES, gamma=_GAMMA, R=_R,
                       integrator=integrator, rtol=rtol, atol=atol, substeps=substeps,
                       time_unit="min")
        results[name] = res
        table[name] = MappingProxyType(metrics(res))
    return GlucoseStudy(observer, MappingProxyType(results), MappingProxyType(table))


_LABELS = {"rejection": "rejection DOBC (3.29)", "dobc_r0": "DOBC (3.30), r = 0",
           "dobc_r2": "DOBC (3.30), r = 2",
           "dobc_r2_unconstrained": "DOBC (3.30), r = 2, without u_I >= 0"}
_COLORS = {"rejection": "k", "dobc_r0": "tab:blue", "dobc_r2": "tab:purple",
           "dobc_r2_unconstrained": "tab:orange"}


def study_figure(study: GlucoseStudy, *, names: Sequence[str] | None = None) -> Any:
    """Figure 3.6 (with the meal appearance of Fig. 3.5 on top): glucose and insulin."""
    from matplotlib.figure import Figure

    names = [n for n in study.results if n != "dobc_r2_unconstrained"] if names is None \
        else list(names)
    fig = Figure(figsize=(9, 8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    first = study.results[names[0]]
    th = first.t / 60.0
    axes[0].plot(th, first.d[:, 0], color="tab:red")
    axes[0].set_ylabel("meal appearance d\n[mg/dl/min]")
    axes[0].set_title("Fig. 3.5: unannounced meals (50, 90, 70 g CHO), (3.27)")
    for name in names:
        res = study.results[name]
        kw = {"color": _COLORS.get(name), "label": _LABELS.get(name, name)}
        axes[1].plot(res.t / 60.0, res.x[:, 3], **kw)
        axes[2].step(res.t / 60.0, res.u_abs[:, 0] / 1e3, where="post", **kw)
    for level, style in ((54, ":"), (70, "--"), (180, "--"), (250, ":")):
        axes[1].axhline(level, color="gray", ls=style, lw=0.8)
    axes[1].set_ylabel("glucose v4 [mg/dl]")
    axes[1].set_title("Fig. 3.6: closed-loop glucose (lines at 54, 70, 180, 250 mg/dl)")
    axes[2].set_ylabel("insulin u_I\n[10^3 uU/min]")
    axes[2].set_xlabel("time [h]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[1].legend(loc="best", fontsize="small")
    gain = {"lmi": "L by the LMI of Lemma 3.4.1, disk 0.5",
            "thesis": "the L printed in Sec. 3.6.1"}.get(study.observer, study.observer)
    fig.suptitle(f"Glucose control, thesis Sec. 3.6 (patient 1, ESO r = 2 FOH at 5 min, "
                 f"{gain})")
    return fig


_METRIC_COLS = (("peak_glucose", "peak [mg/dl]"), ("min_glucose", "min [mg/dl]"),
                ("time_in_range_pct", "70-180 [%]"), ("time_above_250_min", ">250 [min]"),
                ("time_below_54_min", "<54 [min]"), ("total_insulin_U", "insulin [U]"),
                ("min_insulin", "min u_I [uU/min]"), ("max_insulin", "max u_I [uU/min]"))


def _legend() -> str:
    """What the columns of the glucose table mean and the conventions used (printed below)."""
    meals = ", ".join(f"{g:g} g at {t / 60:g} h" for t, g in GLUCOSE_MEALS)
    return "\n".join([
        f"Run: 24 h from the steady state of (3.26), plasma glucose v4 sampled every "
        f"{GLUCOSE_TS:g} min; unannounced meals {meals}.",
        "Meal convention (3.27), read literally: d(t) = C_H / (V_G tau_m^2) (t - t_meal) "
        "exp(-(t - t_meal) / tau_m) mg/dl/min with C_H in grams of CHO, V_G = 0.123, tau_m = "
        "47 min (about 3.2 mg/dl/min at the peak of a 50 g meal).",
        "- peak / min: of v4 over the day (mg/dl); 70-180: % of the 5-min samples in range; "
        ">250 / <54: minutes above / below (samples x 5 min).",
        "- insulin [U]: int u_I dt over the day of the applied infusion, basal included "
        "(u_op = the basal rate of the steady state) — not only the correction.",
        "- min / max u_I: of the applied infusion (uU/min), u_I >= 0 except in the run "
        "\"without u_I >= 0\".",
    ])


def reproduce(out_dir: Path, *, progress: Callable[[float, str], None] | None = None) -> str:
    """Reproduce Sec. 3.6: Figs. 3.5-3.6 and the metrics table into ``out_dir``.

    Runs the LMI-designed ESO (the main run) and the printed L (second run). Writes
    ``fig_3_6_glucose.png`` (with Fig. 3.5 on top), ``fig_3_6_r2_without_limit.png``,
    ``glucose_metrics.md`` and ``glucose_metrics.json``; returns the Markdown table.
    """
    from .maglev_study import markdown_table

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = progress_or_silent(progress)
    report(0.0, "simulating the day (LMI observer)")
    st = run_study()
    report(0.45, "simulating the day (printed L)")
    st_thesis = run_study(observer="thesis", names=("rejection", "dobc_r0", "dobc_r2"))
    report(0.8, "figures")
    study_figure(st).savefig(out / "fig_3_6_glucose.png", dpi=110)
    study_figure(st, names=("dobc_r2", "dobc_r2_unconstrained")).savefig(
        out / "fig_3_6_r2_without_limit.png", dpi=110)

    def table_of(study: GlucoseStudy) -> str:
        rows = [[_LABELS[n], *[f"{study.metrics[n][k]:.4g}" for k, _ in _METRIC_COLS]]
                for n in study.results]
        return markdown_table(["controller", *[h for _, h in _METRIC_COLS]], rows)

    text = ("Glucose control, thesis Sec. 3.6 (model (3.26), patient 1, 24 h, meals at 8, 14, "
            "22 h)\n\nESO gain by the LMI of Lemma 3.4.1 (disk of radius 0.5):\n\n"
            + table_of(st) + "\n\nSecond run, with the L printed in Sec. 3.6.1:\n\n"
            + table_of(st_thesis) + "\n\n" + _legend())
    (out / "glucose_metrics.md").write_text(text + "\n")
    data = [{"observer": obs, "controller": n, **dict(study.metrics[n])}
            for obs, study in (("lmi", st), ("thesis_L", st_thesis)) for n in study.results]
    (out / "glucose_metrics.json").write_text(json.dumps(data, indent=2) + "\n")
    report(1.0, "done")
    return text
