"""Glucose robustness study (Sec. 3.6): a virtual population with CGM noise.

The day of Sec. 3.6 (model (3.26), the meals :data:`~dobsym.examples.GLUCOSE_MEALS` of 50, 90
and 70 g at 8, 14 and 22 h, glucose sampled every 5 min, insulin u_I >= 0) run by
:func:`dobsym.campaign` over a virtual population, with and without sensor noise.

Assumptions (approximate values chosen here, not measured; the sources give their order):

CGM noise (:data:`CGM_SD`, :data:`CGM_CORR`)
    Stationary AR(1) noise added to every 5-min glucose sample: marginal standard deviation
    5 mg/dl, lag-1 correlation 0.7. The correlation 0.7 at 5 min is the coefficient of the
    sensor error model of Breton & Kovatchev 2008 (J Diabetes Sci Technol 2(5), the sensor of
    the UVA/Padova simulator, Kovatchev et al. 2009); its Johnson-SU marginal is replaced by a
    Gaussian of a few mg/dl, the order of the error standard deviations that Facchinetti et al.
    2014 (IEEE Trans Biomed Eng 61(3)) identify for a Dexcom G4 sensor. The noise seeds are
    fixed (patient ``i`` gets seed ``seed + i``), so the study is reproducible run for run.
Virtual population (:data:`POPULATION_CV`)
    Every patient draws the Table 3.2 entries S_I, p_2, tau_1, tau_2, C_l, k_egp, k_gezi
    independently from log-normal laws whose median is the Table 3.2 value (Kanderian et al.
    2009, patient 1) and whose coefficients of variation are 40 % (S_I), 30 % (p_2, k_gezi),
    20 % (tau_1, tau_2, C_l, k_egp): the order of the inter-patient spreads of insulin
    sensitivity and glucose effectiveness in the populations of Hovorka et al. 2004 (Physiol
    Meas 25) and Dalla Man et al. 2007 (IEEE Trans Biomed Eng 54(10)); no correlation between
    the parameters is modelled. Each patient's basal insulin u_b is titrated to hold it at
    100 mg/dl (standard practice for pump basal rates): the run starts at the patient's own
    steady state and the controller acts in deviations from it (``x_op``, ``u_op`` of the
    patient), estimates at zero. The controllers are the nominal patient's (the design model
    (3.28) is not re-identified). The pump clips at u_I = 0 (``actuator_min = -u_b``); the
    controller's own limit, fed to its ESO, stays the nominal u >= -u_I(0) (one controller
    serves the whole campaign), so for a patient with u_b < u_I(0) the ESO is fed the
    unclipped command while the pump is at zero, and one with u_b > u_I(0) keeps at least
    u_b - u_I(0) of insulin.

Controllers: the rejection DOBC (3.29) and the DOBC (3.30) with r = 0, 1, 2 (Thm 3.3.1,
gamma = 1e-4, R = 1 unless varied), all on one r = 2 ESO with u_I >= 0; the ESO gain is the
thesis' LMI (Lemma 3.4.1, disk |s| < 0.5, FOH at 5 min; ``observer="lmi"``) or the discrete
Kalman ESO of the sampled-data study (``observer="kalman"``,
:func:`~dobsym.examples.sampled_studies.glucose_kalman_gain`: R_v = 5^2 (mg/dl)^2, Q_w the
w''' intensity of the 90 g meal, times ``kalman_scale``: the noise/speed setting of the
trade-off search of :mod:`~dobsym.examples.robustness_study`).

Metrics (:func:`day_metrics`, on the true plasma glucose v4 at the 5-min samples, not on the
noisy CGM readings): % of the samples in 70-180, < 70, < 54, > 180, > 250 mg/dl, peak and
minimum glucose, total insulin over the day (U, basal included).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ModelError
from . import glucose_study as gs

if TYPE_CHECKING:  # pragma: no cover
    from ..campaigns import CampaignResult
    from ..controllers import Controller
    from ..simulation import SimulationResult
    from ._base import CaseStudy

__all__ = [
    "CGM_CORR",
    "CGM_SD",
    "LAWS",
    "POPULATION_CV",
    "POPULATION_SEED",
    "day_metrics",
    "glucose_controller",
    "patient_state",
    "population_campaign",
    "population_summary",
    "virtual_population",
]

#: CGM noise: marginal standard deviation (mg/dl) and lag-1 correlation at 5 min (AR(1)).
CGM_SD = 5.0
CGM_CORR = 0.7
#: Inter-patient coefficients of variation of the Table 3.2 entries (log-normal, median at
#: Table 3.2; see the module docstring for the sources and why these are assumptions).
POPULATION_CV: Mapping[str, float] = {"S_I": 0.40, "p_2": 0.30, "tau_1": 0.20, "tau_2": 0.20,
                                      "C_l": 0.20, "k_egp": 0.20, "k_gezi": 0.30}
#: Seed of the virtual population and base seed of the CGM noise.
POPULATION_SEED = 2014
NOISE_SEED = 5000
#: The control laws: the rejection DOBC (3.29) and the DOBC (3.30) with r = 0, 1, 2.
LAWS = ("rejection", "dobc_r0", "dobc_r1", "dobc_r2")
OBSERVERS = ("lmi", "kalman")
#: Glucose bounds of the divergence check (mg/dl): a numerical safeguard only.
BOUNDS = (1e-3, 5000.0)
_GAMMA, _R = 1e-4, 1.0  # Sec. 3.6.1
#: What each metric of :func:`day_metrics` means (written beside the tables).
METRIC_MEANINGS: Mapping[str, str] = {
    "pct_70_180": "% of the 5-min samples of plasma glucose in 70-180 mg/dl (time in range)",
    "pct_below_70": "% of the samples below 70 mg/dl (time < 70)",
    "pct_below_54": "% of the samples below 54 mg/dl (time < 54, clinically significant)",
    "pct_above_180": "% of the samples above 180 mg/dl (time > 180)",
    "pct_above_250": "% of the samples above 250 mg/dl (time > 250)",
    "peak_glucose": "maximum plasma glucose over the day (mg/dl)",
    "min_glucose": "minimum plasma glucose over the day (mg/dl)",
    "min_glucose_fasting": "minimum plasma glucose before the first meal (0-8 h, the fasting "
                           "night: any fall there comes from the noise, mg/dl)",
    "total_insulin_U": "int u_I dt over the day of the applied insulin, basal included (U)",
}


def virtual_population(n: int, seed: int = POPULATION_SEED) -> list[dict[str, float]]:
    """``n`` virtual patients: Table 3.2 entries drawn log-normally (median at Table 3.2,
    coefficients of variation :data:`POPULATION_CV`), reproducible from ``seed``.

    Examples
    --------
    >>> pop = virtual_population(3)
    >>> sorted(pop[0]) == sorted(POPULATION_CV)
    True
    """
    from .._validation import check_int

    n = check_int("n", n, minimum=1, error=ModelError)
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((n, len(POPULATION_CV)))
    out = []
    for row in z:
        patient = {}
        for zj, (name, cv) in zip(row, POPULATION_CV.items(), strict=True):
            sigma = math.sqrt(math.log1p(cv * cv))
            patient[name] = float(gs.GLUCOSE_PARAMS[name] * math.exp(sigma * zj))
        out.append(patient)
    return out


def patient_state(patient: Mapping[str, float]) -> tuple[np.ndarray, float]:
    """The patient's steady state of (3.26) at 100 mg/dl and its basal insulin (uU/min)."""
    p = {**gs.GLUCOSE_PARAMS, **patient}
    x, u = gs._equilibrium(p)
    if not np.all(x > 0):
        raise ModelError(f"patient {dict(patient)}: no positive steady state at "
                         f"{p['v4_target']:g} mg/dl (k_egp <= k_gezi v4)")
    return x, float(u[0])


def _scenario(patient: Mapping[str, float]) -> dict[str, Any]:
    """simulate keywords of one patient: its steady state, basal and pump limit u_I >= 0."""
    x, ub = patient_state(patient)
    return {"x0": x, "x_op": x, "u_op": [ub], "actuator_min": [-ub]}


def day_metrics(result: SimulationResult) -> dict[str, float]:
    """The metrics of one day (see :data:`METRIC_MEANINGS`), on the true plasma glucose."""
    G = result.x[:, 3]
    base = gs.metrics(result)
    return {
        "pct_70_180": float(100.0 * np.mean((G >= 70) & (G <= 180))),
        "pct_below_70": float(100.0 * np.mean(G < 70)),
        "pct_below_54": float(100.0 * np.mean(G < 54)),
        "pct_above_180": float(100.0 * np.mean(G > 180)),
        "pct_above_250": float(100.0 * np.mean(G > 250)),
        "peak_glucose": base["peak_glucose"],
        "min_glucose": base["min_glucose"],
        "min_glucose_fasting": float(G[result.t < gs.GLUCOSE_MEALS[0][0]].min()),
        "total_insulin_U": base["total_insulin_U"],
    }


_GAINS: dict[tuple[str, float], Any] = {}


def kalman_q() -> float:
    """Q_w of :func:`~dobsym.examples.sampled_studies.glucose_kalman_gain` (scale 1): the
    intensity of w^(3) of the 90 g meal, (d_peak / tau_m^3)^2 tau_m."""
    p = gs.GLUCOSE_PARAMS
    grams = max(g for _, g in gs.GLUCOSE_MEALS)
    d_peak = grams / (p["V_G"] * p["tau_m"] * math.e)  # peak of (3.27), mg/dl/min
    return float((d_peak / p["tau_m"] ** 3) ** 2 * p["tau_m"])


def _observer(eso: Any, observer: str, kalman_scale: float) -> Any:
    """The ESO gain (cached: the LMI is a cvxpy solve)."""
    from .sampled_studies import GLUCOSE_CGM_SD

    key = (observer, float(kalman_scale))
    if key not in _GAINS:
        _GAINS[key] = (gs.observer_gain(eso, "lmi") if observer == "lmi" else
                       eso.kalman(np.array([[kalman_q() * kalman_scale]]),
                                  np.array([[GLUCOSE_CGM_SD**2]]), Ts=gs.GLUCOSE_TS,
                                  form="current"))
    return _GAINS[key]


def glucose_controller(law: str, *, observer: str = "lmi", gamma: float = _GAMMA,
                       kalman_scale: float = 1.0, case: CaseStudy | None = None) -> Controller:
    """One controller of the study at Ts = 5 min, u_I >= 0, on the r = 2 ESO (3.17).

    ``law``: ``"rejection"`` (3.29) or ``"dobc_r0"``/``"dobc_r1"``/``"dobc_r2"`` (3.30,
    Thm 3.3.1 with ``gamma``, R = 1; the gain padded with zeros on the ESO's higher derivative
    estimates); ``observer``: ``"lmi"`` (the thesis' gain, independent of ``gamma``) or
    ``"kalman"`` (``Q_w`` scaled by ``kalman_scale``). Built with ``certify=False``: read its
    ``spectral_radius``.
    """
    from .._validation import check_choice, check_positive
    from ..controllers import controller
    from ..feedback import dobc, rejection_gain
    from ..observer import ESO

    check_choice("law", law, LAWS)
    check_choice("observer", observer, OBSERVERS)
    gamma = check_positive("gamma", gamma, error=ModelError)
    kalman_scale = check_positive("kalman_scale", kalman_scale, error=ModelError)
    case = gs.glucose() if case is None else case
    model = case.model
    eso = ESO(model, 2)
    L = _observer(eso, observer, kalman_scale)
    if law == "rejection":
        d2 = dobc(model, gamma, _R, r=2)
        K = np.hstack([d2.Kx, rejection_gain(model, d2.Kx, model.Cz),
                       np.zeros((model.m, 2 * model.q))])
    else:
        K = dobc(model, gamma, _R, r=int(law[-1])).K
        K = np.hstack([K, np.zeros((model.m, eso.l - K.shape[1]))])
    meth = "foh" if observer == "lmi" else None
    return controller(K, eso, L, u_min=-np.asarray(case.u_op), Ts=gs.GLUCOSE_TS, method=meth,
                      certify=False)


def population_campaign(ctrl: Controller, patients: Sequence[Mapping[str, float]], *,
                        noise: bool, seed: int = NOISE_SEED, keep_traces: bool = False,
                        case: CaseStudy | None = None) -> CampaignResult:
    """The day of Sec. 3.6 for every patient (:func:`dobsym.campaign`), with CGM noise
    (AR(1), :data:`CGM_SD`, :data:`CGM_CORR`, patient ``i``'s seed ``seed + i``) or without.
    Metrics: :func:`day_metrics`; ``keep_traces``: the trajectories of every patient."""
    from ..campaigns import campaign
    from ..noise import AR1

    case = gs.glucose() if case is None else case
    p = case.params

    def d(t: Any) -> Any:
        return gs.meal_appearance(t, gs.GLUCOSE_MEALS, V_G=p["V_G"], tau_m=p["tau_m"])

    n = len(patients)
    nz = [AR1(CGM_SD, CGM_CORR, seed=seed + i) for i in range(n)] if noise else None
    return campaign(case, ctrl, t_final=gs.GLUCOSE_HORIZON, params=list(patients), noise=nz,
                    scenarios=[_scenario(pt) for pt in patients], exogenous=d,
                    bounds={3: BOUNDS}, gamma=_GAMMA, R=_R, metrics=day_metrics,
                    integrator="cvodes", time_unit="min",
                    keep_traces=range(n) if keep_traces else ())


def summarize(res: CampaignResult) -> dict[str, Any]:
    """Population statistics of a campaign: per metric the median, 5 % and 95 % quantiles and
    the mean over the finished runs; ``n_below_54`` counts the patients with any sample
    < 54 mg/dl (a run that did not finish counts as one), ``n_failed`` the unfinished runs."""
    q = res.quantiles((0.05, 0.5, 0.95), metrics=list(METRIC_MEANINGS))
    out: dict[str, Any] = {"n": len(res), "n_failed": int(np.sum(~res.ok))}
    for name, (lo, med, hi) in q.items():
        vals = res.metrics[name][res.ok]
        out[f"{name}_median"] = float(med)
        out[f"{name}_p05"] = float(lo)
        out[f"{name}_p95"] = float(hi)
        out[f"{name}_mean"] = float(np.mean(vals)) if vals.size else float("nan")
    low = res.metrics["min_glucose"]
    out["n_below_54"] = int(np.sum(~res.ok | (np.nan_to_num(low, nan=0.0) < 54.0)))
    return out


def population_summary(n: int, *, seed: int = POPULATION_SEED,
                       observers: Sequence[str] = OBSERVERS,
                       laws: Sequence[str] = ("rejection", "dobc_r0", "dobc_r2"),
                       traces: Sequence[tuple[str, str]] = (("lmi", "dobc_r0"),
                                                            ("lmi", "dobc_r2"),
                                                            ("kalman", "dobc_r2"))
                       ) -> tuple[list[dict[str, Any]], dict[tuple[str, str, bool], Any]]:
    """The population study: every observer x law, noise-free and with CGM noise.

    Returns the rows (``observer``, ``controller``, ``noise``, ``radius`` and
    :func:`summarize`) and the glucose traces (t in h, (N, n_t) glucose) of the campaigns in
    ``traces`` (both noise conditions), keyed by (observer, law, noise).
    """
    case = gs.glucose()
    patients = virtual_population(n, seed)
    rows: list[dict[str, Any]] = []
    kept: dict[tuple[str, str, bool], Any] = {}
    for obs in observers:
        for law in laws:
            ctrl = glucose_controller(law, observer=obs, case=case)
            for noisy in (False, True):
                keep = (obs, law) in set(traces)
                res = population_campaign(ctrl, patients, noise=noisy, keep_traces=keep,
                                          case=case)
                rows.append({"observer": obs, "controller": law, "noise": noisy,
                             "radius": float(ctrl.spectral_radius), **summarize(res)})
                if keep:
                    tr = [res.traces[i] for i in sorted(res.traces)]
                    kept[(obs, law, noisy)] = (tr[0]["t"] / 60.0 if tr else None,
                                               np.array([t["x"][:, 3] for t in tr]))
    return rows, kept


# --- the trade-off search ------------------------------------------------------------------

#: The grid of the trade-off search: Kalman Q_w scale (Q_w / R_v over decades), r, gamma.
TRADEOFF_SCALES = (1e-4, 1e-2, 1.0, 1e2)
TRADEOFF_RS = (0, 1, 2)
TRADEOFF_GAMMAS = (1e-5, 1e-4, 1e-3)
#: The reference of the search: r = 0, the thesis' gamma, the Kalman ESO at scale 1.
BASELINE: Mapping[str, float] = {"kalman_scale": 1.0, "r": 0, "gamma": _GAMMA}
#: How much lower (mg/dl) a setting's median peak must be than the reference's to count as
#: lowering it (twice the CGM noise sd: smaller differences are within the sensor's error).
PEAK_MARGIN = 10.0


def tradeoff_point(patients: Sequence[Mapping[str, float]], *, kalman_scale: float, r: int,
                   gamma: float, case: CaseStudy | None = None) -> dict[str, Any]:
    """One setting of the search: the DOBC (3.30) with ``r``, ``gamma`` on the Kalman ESO at
    ``kalman_scale``, over ``patients`` with CGM noise; the row of :func:`summarize`."""
    if r not in (0, 1, 2):
        raise ModelError(f"r must be 0, 1 or 2 (the r = 2 ESO); got {r!r}")
    ctrl = glucose_controller(f"dobc_r{r}", observer="kalman", gamma=gamma,
                              kalman_scale=kalman_scale, case=case)
    res = population_campaign(ctrl, patients, noise=True, case=case)
    return {"kalman_scale": float(kalman_scale), "r": int(r), "gamma": float(gamma),
            "radius": float(ctrl.spectral_radius), **summarize(res)}


def pareto_front(rows: Sequence[Mapping[str, Any]],
                 keys: tuple[str, str] = ("pct_below_70_mean", "pct_above_180_mean")
                 ) -> list[int]:
    """Indices of the rows not dominated in both ``keys`` (smaller is better); rows with an
    unfinished run are left out."""
    pts = [(i, float(r[keys[0]]), float(r[keys[1]])) for i, r in enumerate(rows)
           if r["n_failed"] == 0]
    return [i for i, a, b in pts
            if not any((a2 <= a and b2 <= b) and (a2 < a or b2 < b) for _, a2, b2 in pts)]


def tradeoff_search(n: int, *, seed: int = POPULATION_SEED,
                    scales: Sequence[float] = TRADEOFF_SCALES,
                    rs: Sequence[int] = TRADEOFF_RS,
                    gammas: Sequence[float] = TRADEOFF_GAMMAS) -> dict[str, Any]:
    """The trade-off search over the Kalman ESO's Q_w scale, r and gamma (each a campaign over
    ``n`` patients with CGM noise).

    Returns ``rows`` (one per setting, :func:`tradeoff_point`), ``baseline`` (the row of
    :data:`BASELINE`), ``pareto`` (indices of the Pareto front of the population *means* of
    time < 70 and time > 180) and ``meeting`` (indices of the settings with no patient below
    54 mg/dl and a median peak below the baseline's).
    """
    case = gs.glucose()
    patients = virtual_population(n, seed)
    rows = [tradeoff_point(patients, kalman_scale=s, r=r, gamma=g, case=case)
            for s in scales for r in rs for g in gammas]
    base = next((row for row in rows if all(row[k] == v for k, v in BASELINE.items())),
                None)
    if base is None:
        base = tradeoff_point(patients, kalman_scale=float(BASELINE["kalman_scale"]),
                              r=int(BASELINE["r"]), gamma=float(BASELINE["gamma"]), case=case)
    meeting = [i for i, row in enumerate(rows)
               if row["n_failed"] == 0 and row["n_below_54"] == 0
               and row["peak_glucose_median"] < base["peak_glucose_median"] - PEAK_MARGIN]
    return {"rows": rows, "baseline": base, "pareto": pareto_front(rows), "meeting": meeting,
            "n": n, "seed": seed}
