"""Sampled-data studies of the thesis cases (Secs. 3.5, 3.6, 5.4): designs made for the sample rate.

Three studies, each returning a :class:`StudyTable` (rows of dicts and a Markdown table):

:func:`sample_rate_sweep` (MAGLEV, Sec. 3.5)
    The nonlinear plant (3.22) on the rail slope and sine of Figs. 3.3-3.4 at Ts = 1 ... 40 ms,
    with the r = 2 DOBC and two designs of the sampled controller:

    ``"continuous"``
        Today's: the continuous DOBC (Thm 3.3.1) and the decoupled continuous ESO gain of
        Sec. 3.5.3 (:func:`maglev_study.observer_gain`), discretized exactly with ZOH on y.
    ``"sampled"``
        The sampled-data DOBC ``dobc(..., Ts=)`` (the cost (2.9) over ZOH-held inputs) and the
        discrete Kalman ESO ``ESO.kalman(Q_w, R_v, Ts=)`` (current form) of
        :func:`maglev_kalman_gain`: sensor noise of standard deviation
        :data:`MAGLEV_SENSOR_SD` = (10 mA, 1 mm/s, 10 um) as a *continuous* intensity
        ``R_c = diag(sd^2)`` (1 s), sampled behind an averaging anti-alias filter, so
        ``R_v = R_c / Ts`` (the same sensor at every Ts); ``Q_w = omega^8 R_c`` with omega =
        :data:`MAGLEV_KALMAN_OMEGA` = 20 rad/s, so that each channel's chain x_i, w_i, w_i',
        w_i'' alone would have the Butterworth observer poles of modulus (q_i / r_i)^(1/8) =
        20 rad/s, the scale of the poles of the printed gain (-18 ... -22).
    ``"sampled_placed"`` (optional)
        The sampled-data DOBC with ``eso.place(poles, Ts=Ts, domain="s")``, the 12 poles of
        the decoupled gain mapped by exp(lambda Ts): the generic MIMO placement, whose
        cross-coupled gain — like the continuous ``structure="full"`` one of Sec. 3.5 — loses
        levitation on the nonlinear plant although its sampled loop is certified stable (on
        the sine rail at 1-20 ms; at 40 ms the chaotic outcome moves with round-off).

    Each row: the spectral radius of the sampled loop (``controller.spectral_radius``, the
    certificate; built with ``certify=False`` to see the unstable ones), ``growth`` = radius^N
    over the N samples of the run, levitation kept or lost (the gap bounds
    :data:`maglev_study.GAP_BOUNDS`), the cost (2.9) and the peak gap deviation.

:func:`sampled_prediction_table` (delayed oscillator, Sec. 5.4)
    The sampled DOBP (:func:`dobsym.predictor_controller` with a discrete ESO gain at Ts =
    0.05 s, form "current": the ESO fed u_{k-d}, prediction (5.16) exact on the sample grid)
    under u_k = -[45, 18] x_hat(t_k + Dt) (5.19), on :func:`dobsym.simulate` with w =
    3 sin(Omega t); the prediction error max_k ||x(t_k + Dt) - x_hat(t_k + Dt)|| for the rows
    of Table 5.2 (Dt = h = 0.5), x(t_k + Dt) read from the simulation, x_hat from
    ``ctrl.predict`` along the run. Gains (:func:`sec54_sampled_gain`): ``"lmi"``, the discrete
    Lemma 3.4.1 with K = Psi(Dt) (the DOBP's LMI of Sec. 5.3) in the z-disk
    :data:`SEC54_Z_DISK` |z| < 0.75, which holds exp(lambda Ts) of the printed L's poles
    (largest modulus 0.717); ``"place"``, those images placed exactly.

:func:`glucose_sampled_observers` (glucose, Sec. 3.6)
    The 24 h day of Sec. 3.6 at Ts = 5 min with the r = 2 (and r = 0) DOBC and three ESO
    gains: the thesis' continuous LMI gain (disk |s| < 0.5, discretized by FOH), the discrete
    LMI (Lemma 3.4.1 at Ts) in the z-disk :data:`GLUCOSE_Z_DISK` |z| < 0.95 (it holds
    exp(lambda Ts) of the continuous design's poles, largest modulus 0.923), and the discrete
    Kalman ESO of :func:`glucose_kalman_gain` (CGM noise of 5 mg/dl).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ..errors import ModelError
from ..lmi import Disk

if TYPE_CHECKING:  # pragma: no cover
    from ..controllers import Controller, PredictorController
    from ..observer import ESO, ObserverGain
    from ._base import CaseStudy

__all__ = [
    "GLUCOSE_CGM_SD",
    "GLUCOSE_Z_DISK",
    "MAGLEV_KALMAN_OMEGA",
    "MAGLEV_SENSOR_SD",
    "MAGLEV_SWEEP_TS",
    "SEC54_Z_DISK",
    "StudyTable",
    "glucose_kalman_gain",
    "glucose_sampled_observers",
    "maglev_kalman_gain",
    "maglev_sweep_controller",
    "sample_rate_sweep",
    "sampled_prediction_table",
    "sec54_sampled_gain",
]


@dataclass(frozen=True, eq=False)
class StudyTable:
    """A study's rows (one dict per run) and the same as a Markdown table with its legend."""

    rows: tuple[Mapping[str, Any], ...]
    markdown: str


def _table(rows: list[dict[str, Any]], columns: Sequence[tuple[str, str, str]],
           title: str, legend: str) -> StudyTable:
    from .maglev_study import markdown_table

    def cell(v: Any, fmt: str) -> str:
        if v is None or (isinstance(v, float) and np.isnan(v)):
            return "-"
        return format(v, fmt) if fmt else str(v)

    body = markdown_table([h for _, h, _ in columns],
                          [[cell(r[k], f) for k, _, f in columns] for r in rows])
    return StudyTable(tuple(MappingProxyType(r) for r in rows),
                      f"{title}\n\n{body}\n\n{legend}")


# --- MAGLEV: the sample-rate sweep --------------------------------------------------------------

#: The sample times of the sweep (s).
MAGLEV_SWEEP_TS = (1e-3, 5e-3, 10e-3, 20e-3, 40e-3)
#: Sensor noise standard deviations (current A, velocity m/s, gap m) of the Kalman ESO, as a
#: continuous intensity over 1 s (see the module docstring).
MAGLEV_SENSOR_SD = (1e-2, 1e-3, 1e-5)
#: Per-channel bandwidth (rad/s) of the Kalman ESO: Q_w = omega^8 R_c.
MAGLEV_KALMAN_OMEGA = 20.0
SWEEP_DESIGNS = ("continuous", "sampled", "sampled_placed")


def maglev_kalman_gain(eso: ESO, Ts: float) -> ObserverGain:
    """The discrete Kalman ESO of the MAGLEV sweep (``ESO.kalman``, current form):
    ``R_v = diag(sd^2) / Ts``, ``Q_w = omega^8 diag(sd^2)`` (see the module docstring)."""
    r_c = np.diag(np.square(MAGLEV_SENSOR_SD))
    return eso.kalman(MAGLEV_KALMAN_OMEGA**8 * r_c, r_c / Ts, Ts=Ts, form="current")


def maglev_sweep_controller(design: str, Ts: float, case: CaseStudy | None = None) -> Controller:
    """The r = 2 DOBC controller of the sweep for ``design`` at ``Ts`` (uncertified: read its
    ``spectral_radius``); see the module docstring for the designs."""
    from .._validation import check_choice
    from ..controllers import controller
    from ..feedback import dobc
    from ..observer import ESO
    from .maglev_study import _GAMMA, _R, THESIS_OBSERVER_GAIN, maglev, observer_gain

    check_choice("design", design, SWEEP_DESIGNS)
    model = (maglev() if case is None else case).model
    eso = ESO(model, 2)
    if design == "continuous":
        return controller(dobc(model, _GAMMA, _R, r=2), eso, observer_gain(eso, "decoupled"),
                          Ts=Ts, certify=False)
    sd = dobc(model, _GAMMA, _R, r=2, Ts=Ts)
    if design == "sampled":
        return controller(sd, eso, maglev_kalman_gain(eso, Ts), certify=False)
    poles = np.linalg.eigvals(eso.A - THESIS_OBSERVER_GAIN @ eso.C)
    return controller(sd, eso, eso.place(poles, Ts=Ts, domain="s"), certify=False)


def _maglev_run(case: CaseStudy, ctrl: Controller, scenario: str, *, integrator: str,
                substeps: int) -> dict[str, Any]:
    from ..simulation import SimulationDiverged, simulate
    from .maglev_study import _GAMMA, _R, _RAILS, GAP_BOUNDS, MAGLEV_SCENARIOS, metrics

    T = MAGLEV_SCENARIOS[scenario]
    rho = float(ctrl.spectral_radius)
    out: dict[str, Any] = {"radius": rho, "growth": rho ** (T / float(ctrl.Ts or 0.0))}
    try:
        res = simulate(case, ctrl, t_final=T, exogenous=_RAILS[scenario],
                       bounds={2: GAP_BOUNDS}, gamma=_GAMMA, R=_R, integrator=integrator,
                       substeps=substeps)
    except SimulationDiverged as exc:
        return {**out, "levitation": False, "lost_at_s": float(exc.result.t[-1]),
                "cost": float("nan"), "peak_gap_mm": float("nan")}
    mt = metrics(res)
    return {**out, "levitation": True, "lost_at_s": None, "cost": mt["cost"],
            "peak_gap_mm": mt["peak_gap_mm"]}


def sample_rate_sweep(Ts_values: Sequence[float] = MAGLEV_SWEEP_TS,
                      scenarios: Sequence[str] = ("slope", "sine"),
                      designs: Sequence[str] = ("continuous", "sampled"), *,
                      case: CaseStudy | None = None, integrator: str = "cvodes",
                      substeps: int = 10) -> StudyTable:
    """MAGLEV sample-rate sweep (Sec. 3.5): every scenario x Ts x design.

    Rows: ``scenario``, ``Ts_ms``, ``design``, ``radius`` (spectral radius of the sampled
    loop), ``growth`` (radius^N over the run), ``levitation`` (the gap stayed in
    :data:`~dobsym.examples.maglev_study.GAP_BOUNDS`), ``lost_at_s`` (None when kept),
    ``cost`` (2.9) and ``peak_gap_mm`` (NaN for a lost run).
    """
    from .maglev_study import _check_scenario, maglev

    for s in scenarios:
        _check_scenario(s)
    case = maglev() if case is None else case
    rows: list[dict[str, Any]] = []
    for design in designs:
        for Ts in Ts_values:
            ctrl = maglev_sweep_controller(design, float(Ts), case)
            for scen in scenarios:
                rows.append({"scenario": scen, "Ts_ms": 1e3 * float(Ts), "design": design,
                             **_maglev_run(case, ctrl, scen, integrator=integrator,
                                           substeps=substeps)})
    rows.sort(key=lambda r: (r["scenario"], r["Ts_ms"], designs.index(r["design"])))
    for r in rows:
        r["outcome"] = "kept" if r["levitation"] else f"lost at {r['lost_at_s']:.3g} s"
    cols = (("scenario", "scenario", ""), ("Ts_ms", "Ts [ms]", "g"), ("design", "design", ""),
            ("radius", "radius", ".4f"), ("growth", "radius^N", ".3g"),
            ("outcome", "levitation", ""), ("cost", "cost (2.9)", ".4g"),
            ("peak_gap_mm", "peak dG [mm]", ".4g"))
    legend = "\n".join([
        "- continuous: continuous DOBC (Thm 3.3.1, r = 2) + the decoupled ESO gain of "
        "Sec. 3.5.3, discretized with ZOH on y.",
        "- sampled: sampled-data DOBC dobc(..., Ts=) + discrete Kalman ESO (current form), "
        f"sensor sd {MAGLEV_SENSOR_SD} (A, m/s, m) as R_c, R_v = R_c / Ts, Q_w = "
        f"{MAGLEV_KALMAN_OMEGA:g}^8 R_c.",
        "- sampled_placed: sampled-data DOBC + eso.place(poles of the decoupled gain, Ts=, "
        "domain='s') (generic MIMO placement).",
        "- radius: spectral radius of the sampled loop (certificate); radius^N over the N "
        "samples of the run; levitation: the gap stayed in [1, 50] mm.",
    ])
    return _table(rows, cols, "MAGLEV sample-rate sweep (nonlinear plant (3.22), r = 2)",
                  legend)


# --- Sec. 5.4: the sampled DOBP at Ts = 0.05 s --------------------------------------------------

#: The z-disk of the sampled DOBP's ESO (discrete Lemma 3.4.1): it holds exp(lambda Ts) of the
#: poles of the printed continuous L (largest modulus 0.717 at Ts = 0.05 s).
SEC54_Z_DISK = Disk(0.0, 0.75)
_SEC54_TS, _SEC54_H, _SEC54_R = 0.05, 0.5, 3
_K_FSA = np.array([[-45.0, -18.0]])  # (5.19)


def sec54_sampled_gain(eso: ESO, kind: str = "lmi") -> ObserverGain:
    """Discrete ESO gain (Ts = 0.05 s, current form) of the sampled DOBP of Sec. 5.4.

    ``"lmi"``: :func:`dobsym.lmi_observer_gain` with K = Psi(Dt) (Sec. 5.3) in
    :data:`SEC54_Z_DISK`; ``"place"``: the poles of :data:`SEC54_L` mapped by exp(lambda Ts).
    """
    from .._validation import check_choice
    from ..lmi import lmi_observer_gain
    from ..predictor import dobp
    from .delayed_oscillator_study import SEC54_L

    check_choice("kind", kind, ("lmi", "place"))
    if kind == "place":
        poles = np.linalg.eigvals(eso.A - SEC54_L @ eso.C)
        return eso.place(poles, Ts=_SEC54_TS, domain="s", form="current")
    Psi = dobp(eso.model, _SEC54_H, r=_SEC54_R).Psi
    return lmi_observer_gain(eso, Psi, SEC54_Z_DISK, Ts=_SEC54_TS, form="current")


def _prediction_errors(ctrl: PredictorController, y: np.ndarray, u_cmd: np.ndarray,
                       x: np.ndarray, eta0: np.ndarray) -> tuple[np.ndarray, float]:
    """||x(t_k + Dt) - x_hat(t_k + Dt)|| along a run, replaying ``ctrl.step`` on its samples
    (the carried states), and the largest gap between the replayed and the recorded commands."""
    N = ctrl.horizon_samples
    eta, u_prev = eta0, np.zeros(ctrl.eso.m)
    errs, mismatch = [], 0.0
    for k in range(len(y) - 1 - N):
        x_pred = np.asarray(ctrl.predict(eta, y[k], u_prev), dtype=float).ravel()
        errs.append(float(np.linalg.norm(x[k + N] - x_pred)))
        eta_next, u = ctrl.step(eta, y[k], u_prev)
        u_prev = np.asarray(u, dtype=float).ravel()
        mismatch = max(mismatch, float(np.abs(u_prev - u_cmd[k]).max()))
        eta = np.asarray(eta_next, dtype=float).ravel()
    return np.array(errs), mismatch


def sampled_prediction_table(Omegas: Sequence[float] = (0.5, 2.0, 4.0), *, kind: str = "lmi",
                             T: float = 15.0, reference: bool = False) -> StudyTable:
    """Table 5.2 (Dt = h = 0.5) for the sampled DOBP at Ts = 0.05 s (see the module docstring).

    The ESO starts at the true eta(0) = [0, 0, w, w', w'', w'''](0), as in the thesis' runs;
    the error window is t_k + Dt in [Dt, T]. Rows: ``Omega``, ``radius`` (the sampled loop's
    certificate), ``max_abs_x`` (max |x_i| of the run), ``max_error``, ``thesis_dobp`` (the
    continuous figure of Table 5.2), ``replay_mismatch`` (replayed vs recorded commands) and,
    with ``reference``, ``continuous`` (dobsym's continuous-ESO run of
    :func:`~dobsym.examples.delayed_oscillator_study.predictor_study`).
    """
    from ..controllers import predictor_controller
    from ..observer import ESO
    from ..predictor import dobp
    from ..simulation import simulate
    from .delayed_oscillator_study import THESIS_TABLE_5_2, delayed_oscillator, predictor_study

    thesis = {r["Omega"]: r["dobp"] for r in THESIS_TABLE_5_2}
    model = delayed_oscillator(delay=_SEC54_H).model
    eso = ESO(model, _SEC54_R)
    ctrl = predictor_controller(dobp(model, _SEC54_H, r=_SEC54_R), eso,
                                sec54_sampled_gain(eso, kind), _K_FSA)  # certified
    rows: list[dict[str, Any]] = []
    for Om in Omegas:
        case = delayed_oscillator(delay=_SEC54_H, Omega=Om)
        eta_hat0 = np.concatenate([np.zeros(2), 3.0 * np.array([0.0, Om, 0.0, -Om**3])])
        res = simulate(case, ctrl, t_final=T, exogenous=lambda t, Om=Om: 3.0 * ca.sin(Om * t),
                       eta_hat0=eta_hat0, rtol=1e-12, atol=1e-14)
        errs, mismatch = _prediction_errors(ctrl, res.y, res.u_command, res.x,
                                            ctrl.initial_state(eta_hat0))
        row = {"Omega": float(Om), "radius": float(ctrl.spectral_radius),
               "max_abs_x": float(np.abs(res.x).max()), "max_error": float(errs.max()),
               "thesis_dobp": thesis.get(float(Om)), "replay_mismatch": mismatch,
               "continuous": (predictor_study(Om, _SEC54_H, T=T).max_error["dobp"]
                              if reference else None)}
        rows.append(row)
    cols = [("Omega", "Omega [rad/s]", "g"), ("radius", "radius", ".4f"),
            ("max_abs_x", "max |x_i|", ".3g"), ("max_error", "sampled DOBP error", ".3g"),
            ("thesis_dobp", "thesis (continuous ESO)", "g")]
    if reference:
        cols.insert(4, ("continuous", "dobsym continuous ESO", ".3g"))
    gain = ("discrete LMI (Lemma 3.4.1, K = Psi(Dt)), z-disk |z| < 0.75" if kind == "lmi"
            else "z-plane placement at exp(lambda Ts) of the printed L's poles")
    legend = (f"Sampled DOBP, Ts = {_SEC54_TS:g} s, ESO r = 3 ({gain}, current form), "
              "u = -[45, 18] x_hat(t_k + Dt); error = max_k ||x(t_k + Dt) - x_hat(t_k + Dt)||"
              f" over t_k + Dt in [Dt, {T:g}] s, w = 3 sin(Omega t), Dt = h = 0.5 s.")
    return _table(rows, cols, "Sec. 5.4 / Table 5.2 at Ts = 0.05 s (sampled DOBP)", legend)


# --- glucose: discrete-time ESOs at 5 min -------------------------------------------------------

#: The z-disk of the discrete LMI ESO: holds exp(lambda Ts) of the continuous design's poles
#: (Lemma 3.4.1 in |s| < 0.5; largest image modulus 0.923 at Ts = 5 min).
GLUCOSE_Z_DISK = Disk(0.0, 0.95)
#: CGM noise standard deviation (mg/dl) of the Kalman ESO: R_v = sd^2 per sample.
GLUCOSE_CGM_SD = 5.0
GLUCOSE_OBSERVERS = ("continuous_lmi", "discrete_lmi", "kalman")


def glucose_kalman_gain(eso: ESO, Ts: float | None = None) -> ObserverGain:
    """The discrete Kalman ESO of the glucose study (current form, Ts = 5 min by default).

    ``R_v = GLUCOSE_CGM_SD^2`` (the covariance of a CGM sample); ``Q_w`` = the intensity of
    w''' of the largest meal of the day (90 g), (d_peak / tau_m^3)^2 tau_m: the scale of the
    third derivative of (3.27) over its correlation time tau_m.
    """
    from .glucose_study import GLUCOSE_MEALS, GLUCOSE_PARAMS, GLUCOSE_TS

    p = GLUCOSE_PARAMS
    grams = max(g for _, g in GLUCOSE_MEALS)
    d_peak = grams / (p["V_G"] * p["tau_m"] * math.e)  # peak of (3.27), mg/dl/min
    q = (d_peak / p["tau_m"] ** 3) ** 2 * p["tau_m"]
    return eso.kalman(np.array([[q]]), np.array([[GLUCOSE_CGM_SD**2]]),
                      Ts=GLUCOSE_TS if Ts is None else Ts, form="current")


def glucose_observer(eso: ESO, kind: str) -> ObserverGain | np.ndarray:
    """The ESO gain ``kind`` of :func:`glucose_sampled_observers`."""
    from .._validation import check_choice
    from ..feedback import dobc
    from ..lmi import lmi_observer_gain
    from .glucose_study import _GAMMA, _R, GLUCOSE_TS, observer_gain

    check_choice("kind", kind, GLUCOSE_OBSERVERS)
    if kind == "continuous_lmi":
        return observer_gain(eso, "lmi")
    if kind == "kalman":
        return glucose_kalman_gain(eso)
    K = dobc(eso.model, _GAMMA, _R, r=2).K
    return lmi_observer_gain(eso, K, GLUCOSE_Z_DISK, Ts=GLUCOSE_TS, form="current")


def glucose_sampled_observers(kinds: Sequence[str] = GLUCOSE_OBSERVERS,
                              names: tuple[str, ...] = ("dobc_r2", "dobc_r0")) -> StudyTable:
    """The day of Sec. 3.6 at 5 min with each ESO gain of ``kinds`` and the controllers
    ``names`` (see the module docstring); rows: ``observer``, ``controller``, ``radius`` and
    the metrics of :func:`~dobsym.examples.glucose_study.metrics`."""
    from ..observer import ESO
    from .glucose_study import _METRIC_COLS, controllers, glucose, run_study

    case = glucose()
    eso = ESO(case.model, 2)
    rows: list[dict[str, Any]] = []
    for kind in kinds:
        gain = glucose_observer(eso, kind)
        study = run_study(case=case, names=names, gain=gain)
        ctrls = controllers(case, gain=gain)
        for n in names:
            rows.append({"observer": kind, "controller": n,
                         "radius": float(ctrls[n].spectral_radius), **study.metrics[n]})
    if not rows:
        raise ModelError("no observer kinds given")
    cols = [("observer", "ESO gain", ""), ("controller", "controller", ""),
            ("radius", "radius", ".4f"),
            *[(k, h, ".4g") for k, h in _METRIC_COLS]]
    legend = "\n".join([
        "- continuous_lmi: Lemma 3.4.1 in |s| < 0.5 (the thesis' gain), FOH-discretized at "
        "5 min.",
        "- discrete_lmi: discrete Lemma 3.4.1 at Ts = 5 min in the z-disk |z| < 0.95 (holds "
        "exp(lambda Ts) of the continuous design's poles), current form.",
        f"- kalman: discrete Kalman ESO, R_v = {GLUCOSE_CGM_SD:g}^2 (mg/dl)^2 (CGM noise), "
        "Q_w = the w''' intensity of the 90 g meal, current form.",
        "- radius: spectral radius of the sampled loop; u_I >= 0 for every controller.",
    ])
    return _table(rows, cols, "Glucose, Sec. 3.6, Ts = 5 min: discrete-time ESOs", legend)
