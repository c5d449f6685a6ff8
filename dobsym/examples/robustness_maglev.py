"""MAGLEV robustness study (Sec. 3.5): Table 3.1 uncertainty and sensor noise.

The nonlinear plant (3.22) at 1 kHz on the rail slope and sine of Figs. 3.3-3.4
(:mod:`~dobsym.examples.maglev_study`), the rejection DOBC (3.24) and the DOBC (3.25) with
r = 0 and r = 2 on the decoupled r = 2 ESO of Sec. 3.5.3, run by :func:`dobsym.campaign` in
three conditions: ``"nominal"`` (Table 3.1, one run), ``"parameters"`` (every run draws Table
3.1 entries, the controller stays the nominal one) and ``"parameters+noise"`` (the same draws
and sensor noise).

Assumptions (approximate values chosen here, not measured):

Parameter spreads (:data:`MAGLEV_CV`)
    Independent normal laws around Table 3.1 (Michail 2009; Yang et al. 2011), truncated at
    3 standard deviations, with coefficients of variation: carriage mass m_c 5 % (payload),
    coil resistance R_c 10 % (copper: +0.39 %/K, i.e. about 25 K of coil temperature),
    inductance L_c 10 % (it varies with the gap and saturation), force and flux constants
    k_f, k_b 2 % each (magnet tolerances; the force goes with k_f k_b^2), pole face area A_p
    2 %. N_c (a count), g, the nominal point I_0, G_0 and B_0 are exact. A drawn plant is not
    in equilibrium at the nominal operating point: the ESO must estimate the offset (the mass
    change acts as a constant force disturbance).
Sensor noise (:data:`MAGLEV_NOISE_SD`)
    White Gaussian noise on every 1 ms sample of y = [I, z_dot, G] with standard deviations
    (10 mA, 1 mm/s, 10 um): the sensor assumption of the sampled-data study
    (:data:`~dobsym.examples.sampled_studies.MAGLEV_SENSOR_SD`), read here as the standard
    deviation of one sample. Seeds fixed: run ``i`` uses ``seed + 3 i + j`` for output ``j``.

Metrics per run: the cost (2.9) (gamma = 0.1, R = 1, z = [dI, z_dot, dG], over the run), the
peak air-gap deviation (mm), and whether levitation was lost (the gap left
:data:`~dobsym.examples.maglev_study.GAP_BOUNDS` [1, 50] mm: the campaign records the run as
diverged). The plant is integrated by RK4 with 2 steps per 1 ms sample (differences to CVODES
below 1e-4 relative on the nominal runs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ModelError
from . import maglev_study as ms

if TYPE_CHECKING:  # pragma: no cover
    from ..campaigns import CampaignResult
    from ..controllers import Controller
    from ._base import CaseStudy

__all__ = ["CONDITIONS", "MAGLEV_CV", "MAGLEV_NOISE_SD", "maglev_campaign",
           "maglev_samples", "maglev_summary"]

#: Coefficients of variation of the uncertain Table 3.1 entries (normal, truncated at 3 sd).
MAGLEV_CV: Mapping[str, float] = {"m_c": 0.05, "R_c": 0.10, "L_c": 0.10, "k_f": 0.02,
                                  "k_b": 0.02, "A_p": 0.02}
#: Sensor noise standard deviation per sample (current A, velocity m/s, gap m).
MAGLEV_NOISE_SD = (1e-2, 1e-3, 1e-5)
MAGLEV_SEED = 1000
MAGLEV_NOISE_SEED = 7000
CONDITIONS = ("nominal", "parameters", "parameters+noise")
#: What each MAGLEV metric means (written beside the tables).
METRIC_MEANINGS: Mapping[str, str] = {
    "cost": "cost (2.9) = int z'z + gamma u'Ru dt over the run (gamma = 0.1, R = 1)",
    "peak_gap_mm": "max |G - G_0| over the run (mm)",
    "n_lost": "runs that lost levitation (the gap left [1, 50] mm)",
}


def maglev_samples(n: int, seed: int = MAGLEV_SEED) -> list[dict[str, float]]:
    """``n`` draws of the uncertain Table 3.1 entries (:data:`MAGLEV_CV`), reproducible.

    Examples
    --------
    >>> s = maglev_samples(2)
    >>> sorted(s[0]) == sorted(MAGLEV_CV)
    True
    """
    from .._validation import check_int

    n = check_int("n", n, minimum=1, error=ModelError)
    z = np.clip(np.random.default_rng(seed).standard_normal((n, len(MAGLEV_CV))), -3.0, 3.0)
    return [{k: float(ms.MAGLEV_PARAMS[k] * (1.0 + cv * zj))
             for zj, (k, cv) in zip(row, MAGLEV_CV.items(), strict=True)} for row in z]


def _metrics(result: Any) -> dict[str, float]:
    mt = ms.metrics(result)
    return {"cost": mt["cost"], "peak_gap_mm": mt["peak_gap_mm"]}


def maglev_campaign(ctrl: Controller, scenario: str, samples: Sequence[Mapping[str, float]]
                    | None, *, noise: bool, seed: int = MAGLEV_NOISE_SEED,
                    case: CaseStudy | None = None) -> CampaignResult:
    """The rail ``scenario`` for each parameter draw of ``samples`` (None: one nominal run),
    with sensor noise (:data:`MAGLEV_NOISE_SD`) or without, by :func:`dobsym.campaign`."""
    from ..campaigns import campaign
    from ..noise import White

    ms._check_scenario(scenario)
    case = ms.maglev() if case is None else case
    params: list[Mapping[str, float] | None] = [None] if samples is None else list(samples)
    nz = ([[White(sd, seed=seed + 3 * i + j) for j, sd in enumerate(MAGLEV_NOISE_SD)]
           for i in range(len(params))] if noise else None)
    return campaign(case, ctrl, t_final=ms.MAGLEV_SCENARIOS[scenario], params=params,
                    noise=nz, exogenous=ms._RAILS[scenario], bounds={2: ms.GAP_BOUNDS},
                    gamma=ms._GAMMA, R=ms._R, metrics=_metrics, integrator="rk", substeps=2)


def _row(res: CampaignResult) -> dict[str, Any]:
    ok = res.ok
    out: dict[str, Any] = {"n": len(res), "n_lost": int(np.sum(res.status == "diverged")),
                           "n_failed": int(np.sum(res.status == "failed"))}
    for name in ("cost", "peak_gap_mm"):
        vals = res.metrics[name][ok] if name in res.metrics else np.zeros(0)
        for tag, q in (("p05", 0.05), ("median", 0.5), ("p95", 0.95)):
            out[f"{name}_{tag}"] = float(np.quantile(vals, q)) if vals.size else float("nan")
        out[f"{name}_max"] = float(vals.max()) if vals.size else float("nan")
    return out


def maglev_summary(n: int, *, seed: int = MAGLEV_SEED,
                   scenarios: Sequence[str] = ("slope", "sine"),
                   laws: Sequence[str] = ms.CONTROLLERS
                   ) -> tuple[list[dict[str, Any]], dict[tuple[str, str, str], np.ndarray]]:
    """The MAGLEV study: every scenario x condition x controller (``n`` parameter draws).

    Returns the rows (``scenario``, ``condition``, ``controller`` and the statistics: ``n``,
    ``n_lost``, ``n_failed``, cost and peak gap 5 %/50 %/95 % quantiles and max over the runs
    that kept levitation) and the per-run costs keyed by (scenario, condition, controller).
    """
    case = ms.maglev()
    ctrls = ms.controllers(case)
    samples = maglev_samples(n, seed)
    rows: list[dict[str, Any]] = []
    costs: dict[tuple[str, str, str], np.ndarray] = {}
    for scen in scenarios:
        for cond in CONDITIONS:
            for law in laws:
                res = maglev_campaign(ctrls[law], scen, None if cond == "nominal" else samples,
                                      noise=cond == "parameters+noise", case=case)
                rows.append({"scenario": scen, "condition": cond, "controller": law,
                             **_row(res)})
                costs[(scen, cond, law)] = np.asarray(res.metrics.get("cost", np.zeros(0)))
    return rows, costs
