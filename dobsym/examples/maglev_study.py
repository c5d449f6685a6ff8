"""MAGLEV case study, thesis Sec. 3.5: plant (3.22), Table 3.1, design model (3.23).

States (absolute): ``x = [I, z_dot, G]`` with ``G = z_t - z`` the air gap (Table 3.1 lists the
nominal gap as z_{t,0} - z_0 = 0.015 m); the design state is ``[dI, z_dot, dG]`` as in (3.23).
Input: the coil voltage ``V_c``. The magnetic force is ``k_f B^2`` with ``B = k_b I / G``; (3.22)
prints ``k_f (I / (z - z_t))^2``, but only ``k_f B^2`` balances gravity at Table 3.1's operating
point (k_f k_b^2 I_0^2 / (m_c G_0^2) = 9.81) and reproduces the matrix A of (3.23), whose entries
carry k_b^2. The coil equation ``V_c = R_c I + L_c I' + N_c A_p B'`` gives, with
``B' = k_b (I' / G - I G' / G^2)`` and ``G' = z_t' - z'``,

    I' = (V_c - R_c I + N_c A_p k_b I G' / G^2) / (L_c + N_c A_p k_b / G).

The design model adds one unknown disturbance to each state equation (B_w = I_3). The simulation
plant's exogenous input is the rail velocity ``d = z_t'`` (it enters G' and, through B', I').

The closed-loop study of Sec. 3.5.1/3.5.3 (:func:`run_study`, :func:`reproduce`) compares the
rejection DOBC (3.24) with the DOBC (3.25) for r = 0 and r = 2, all on the same high-order ESO
(r = 2, l = 12) and the same 1 kHz sampled loop, in two rail scenarios:

``"slope"`` (Fig. 3.1)
    The slope change of Michail 2009 / Yang et al. 2011 as we read it: a 5 % gradient met at
    15 m/s, i.e. the rail's vertical velocity rises from 0 to 0.75 m/s with acceleration limited
    to 0.5 m/s^2 and jerk to 1 m/s^3 (jerk 0.5 s, constant acceleration 1 s, jerk 0.5 s), from
    t = 0.5 s; 5 s run.
``"sine"`` (Fig. 3.2)
    A 0.2 Hz sinusoidal rail position of amplitude 0.5 (m) through a third-order Butterworth
    low-pass filter with 1 Hz cut-off (the filter type is not given in the text; Butterworth is
    our choice), started at rest at t = 0; 20 s run. The rail velocity is the exact derivative
    of the filtered signal (partial fractions).

The observer gain is the per-channel (decoupled) placement ``ESO.place(poles,
structure="decoupled")`` at the 12 poles of the L printed in Sec. 3.5.3 (all near -20; see
:data:`THESIS_OBSERVER_GAIN`), or that printed L itself, or the generic ``structure="full"``
placement at the same poles (with which the magnet loses levitation in some runs: the divergence
check stops them and the study reports it).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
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
    from ..observer import ESO
    from ..simulation import SimulationResult

__all__ = [
    "maglev",
    "MAGLEV_PARAMS",
    "MAGLEV_SCENARIOS",
    "MAGLEV_TS",
    "THESIS_OBSERVER_GAIN",
    "MaglevStudy",
    "controllers",
    "metrics",
    "observer_gain",
    "rail_slope_velocity",
    "rail_sine_velocity",
    "reproduce",
    "run_study",
    "study_figure",
]

#: Table 3.1 (Michail 2009; Yang et al. 2011).
MAGLEV_PARAMS = {
    "m_c": 1000.0,  # carriage mass, kg
    "g": 9.81,  # gravity, m/s^2
    "k_f": 9810.0,  # force constant, N/T^2
    "k_b": 0.0015,  # flux constant, T m/A
    "R_c": 10.0,  # coil resistance, Ohm
    "L_c": 0.1,  # coil inductance, H
    "N_c": 2000.0,  # number of turns
    "A_p": 0.01,  # pole face area, m^2
    "B_0": 1.0,  # nominal flux density, T
    "I_0": 10.0,  # nominal current, A
    "G_0": 0.015,  # nominal air gap z_t0 - z_0, m
    "V_c0": 100.0,  # nominal voltage, V
}


def _rhs(x: ca.SX, V: ca.SX, zt_dot: ca.SX | float, p: dict) -> ca.SX:
    current, zdot, gap = x[0], x[1], x[2]
    gap_dot = zt_dot - zdot
    leff = p["L_c"] + p["N_c"] * p["A_p"] * p["k_b"] / gap
    i_dot = (V - p["R_c"] * current + p["N_c"] * p["A_p"] * p["k_b"] * current * gap_dot
             / gap**2) / leff
    z_ddot = p["g"] - p["k_f"] / p["m_c"] * (p["k_b"] * current / gap) ** 2
    return ca.vertcat(i_dot, z_ddot, gap_dot)


def maglev(**overrides: float) -> CaseStudy:
    """The MAGLEV of Sec. 3.5: nonlinear plant (3.22) with Table 3.1, linear model (3.23).

    Keyword arguments override entries of Table 3.1 (e.g. ``maglev(m_c=1200.0)``); the
    operating point is recomputed (V_c0 = R_c I_0 balances the coil, the gap G_0 and the
    current I_0 are the nominal ones; gravity balance needs k_f k_b^2 I_0^2 = m_c g G_0^2).
    """
    p = dict(MAGLEV_PARAMS)
    unknown = set(overrides) - set(p)
    if unknown:
        raise ArgumentTypeError(f"unknown MAGLEV parameter(s): {', '.join(sorted(unknown))}")
    p.update({k: float(v) for k, v in overrides.items()})
    p["V_c0"] = p["R_c"] * p["I_0"]
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 3)
    d = ca.SX.sym("d", 1)
    f = ca.Function("maglev_f", [x, u, w], [_rhs(x, u, 0, p) + w], ["x", "u", "w"], ["xdot"])
    plant = ca.Function("maglev_plant", [x, u, d], [_rhs(x, u, d, p)], ["x", "u", "d"], ["xdot"])
    P = ca.SX.sym("p", len(p))  # Table 3.1 as symbols, in the order of MAGLEV_PARAMS
    p_sym = dict(zip(p, ca.vertsplit(P), strict=True))
    plant_p = ca.Function("maglev_plant_p", [x, u, d, P], [_rhs(x, u, d, p_sym)],
                          ["x", "u", "d", "p"], ["xdot"])
    g = ca.Function("maglev_g", [x], [x], ["x"], ["y"])  # y = [I, z_dot, gap]
    h = ca.Function("maglev_h", [x], [x], ["x"], ["z"])  # z = x (Cz = I_3)
    x_op = np.array([p["I_0"], 0.0, p["G_0"]])
    u_op = np.array([p["V_c0"]])
    return build_case(
        "maglev", p, f, g, h, plant, x_op, u_op,
        description="MAGLEV (thesis Sec. 3.5, Table 3.1): x = [dI, z_dot, d(gap)], u = dV_c",
        tol=1e-9, parametric=plant_p,
    )


# ---------------------------------------------------------------------------------------------
# Closed-loop study, Sec. 3.5.1 / 3.5.3
# ---------------------------------------------------------------------------------------------

#: The observer gain printed in Sec. 3.5.3 (r = 2, l = 12, p = 3). The text runs its first two
#: rows together ("75.98, -634.9, 9.207e-4, -1.96, 80.75, 1308; ..."); they are split here into
#: rows of three. Its first block is A + diag(~80.7), the others ~diag(2464), diag(33670),
#: diag(1.74e5): the per-channel (decoupled) structure.
THESIS_OBSERVER_GAIN = np.array([
    [75.98, -634.9, 9.207e-4],
    [-1.96, 80.75, 1308.0],
    [0.001644, -0.9928, 80.7],
    [2464.0, -0.1201, 0.05615],
    [0.1273, 2464.0, -0.8936],
    [0.09981, 0.5729, 2461.0],
    [33670.0, -2.195, 1.155],
    [2.875, 33680.0, -15.43],
    [2.044, 14.36, 33620.0],
    [1.739e5, -13.21, 8.021],
    [21.61, 1.74e5, -86.04],
    [14.13, 117.0, 1.735e5],
])
THESIS_OBSERVER_GAIN.flags.writeable = False

#: Sample time of the discrete controller (1 kHz).
MAGLEV_TS = 1e-3
#: Scenario name -> horizon in seconds.
MAGLEV_SCENARIOS: Mapping[str, float] = MappingProxyType({"slope": 5.0, "sine": 20.0})
#: Admissible air gap (m): the magnet touches the rail below 1 mm or has dropped above 50 mm.
GAP_BOUNDS = (0.001, 0.05)
STATE_NAMES = ("current I", "velocity z_dot", "air gap")
#: Controllers compared in Figs. 3.3-3.4.
CONTROLLERS = ("rejection", "dobc_r0", "dobc_r2")
OBSERVERS = ("decoupled", "thesis", "full")
_GAMMA, _R = 0.1, 1.0  # Sec. 3.5.2: gamma = 0.1, R = 1, C1 = I3


def rail_slope_velocity(t: Any, *, start: float = 0.5, v_max: float = 0.75,
                        a_max: float = 0.5, j_max: float = 1.0) -> Any:
    """Rail vertical velocity (m/s) of the slope change of Fig. 3.1 (jerk-limited ramp).

    Rises from 0 at ``start`` to ``v_max`` with |acceleration| <= ``a_max`` and |jerk| <=
    ``j_max``. Works on CasADi symbols and numbers (returns a CasADi expression / DM).
    """
    tj = a_max / j_max
    ta = v_max / a_max - tj
    if ta < 0:
        raise ModelError("v_max is too small for a_max/j_max: the ramp never reaches a_max")
    tau = t - start
    v1 = 0.5 * j_max * tau**2
    v2 = 0.5 * j_max * tj**2 + a_max * (tau - tj)
    t3 = tau - tj - ta
    v3 = 0.5 * j_max * tj**2 + a_max * ta + a_max * t3 - 0.5 * j_max * t3**2
    return ca.if_else(tau < 0, 0, ca.if_else(tau < tj, v1, ca.if_else(
        tau < tj + ta, v2, ca.if_else(tau < 2 * tj + ta, v3, v_max))))


def _sine_residues(amplitude: float, frequency: float, cutoff: float,
                   order: int) -> tuple[np.ndarray, np.ndarray]:
    import scipy.signal

    b, a = scipy.signal.butter(order, 2 * np.pi * cutoff, analog=True)
    w = 2 * np.pi * frequency
    # velocity: s H(s) A w / (s^2 + w^2)  (zero initial conditions)
    num = np.polymul(b, [amplitude * w, 0.0])
    den = np.polymul(a, [1.0, 0.0, w**2])
    res, poles, _ = scipy.signal.residue(num, den)
    return res, poles


def rail_sine_velocity(t: Any, *, amplitude: float = 0.5, frequency: float = 0.2,
                       cutoff: float = 1.0, order: int = 3) -> Any:
    """Rail vertical velocity (m/s) of Fig. 3.2: d/dt of a filtered sinusoid.

    The rail position ``amplitude sin(2 pi frequency t)`` (t >= 0) passes through an
    ``order``-th order Butterworth low-pass with cut-off ``cutoff`` Hz; the derivative of its
    output is summed exactly from the partial fractions. Works on CasADi symbols and numbers.
    """
    res, poles = _sine_residues(amplitude, frequency, cutoff, order)
    out = 0
    for ri, pi in zip(res, poles, strict=True):
        out = out + ca.exp(pi.real * t) * (ri.real * ca.cos(pi.imag * t)
                                           - ri.imag * ca.sin(pi.imag * t))
    return out


_RAILS: dict[str, Callable[[Any], Any]] = {"slope": rail_slope_velocity,
                                           "sine": rail_sine_velocity}


def _check_scenario(scenario: str) -> None:
    from .._validation import check_choice

    check_choice("scenario", scenario, tuple(MAGLEV_SCENARIOS))


def observer_gain(eso: ESO, observer: str = "decoupled") -> np.ndarray:
    """MAGLEV observer gain of Sec. 3.5.3 for the r = 2 ESO.

    ``"decoupled"``: ``eso.place(poles, structure="decoupled")`` at the 12 eigenvalues of the
    printed gain (all between -18.3 and -22.5); ``"thesis"``: the printed gain itself;
    ``"full"``: the generic MIMO placement ``eso.place(poles)`` at the same poles.
    """
    from .._validation import check_choice

    check_choice("observer", observer, OBSERVERS)
    if eso.l != 12 or eso.p != 3:
        raise ModelError(f"the MAGLEV gains are for the r = 2 ESO (l = 12, p = 3); got {eso!r}")
    if observer == "thesis":
        return np.array(THESIS_OBSERVER_GAIN)
    poles = np.linalg.eigvals(eso.A - THESIS_OBSERVER_GAIN @ eso.C)
    return eso.place(poles, structure="decoupled" if observer == "decoupled" else "full").L


def controllers(case: CaseStudy | None = None, *, observer: str = "decoupled",
                Ts: float = MAGLEV_TS) -> dict[str, Controller]:
    """The three controllers of Figs. 3.3-3.4 on one r = 2 ESO, sampled at ``Ts``.

    ``"rejection"``: (3.24), ``u = Kx x_hat + K~w w_hat`` (Theta = [0, 0, 1]);
    ``"dobc_r0"``, ``"dobc_r2"``: (3.25) with r = 0 and r = 2 (Thm 3.3.1, gamma = 0.1, R = 1).
    The r = 0 and rejection laws ignore the ESO's derivative estimates (zero gain on them).
    """
    from ..controllers import controller
    from ..observer import ESO

    case = maglev() if case is None else case
    model = case.model
    eso = ESO(model, 2)
    L = observer_gain(eso, observer)
    d2, K_rej, K_r0 = comparison_gains(model, _GAMMA, _R, [0, 0, 1])
    return {
        "rejection": controller(K_rej, eso, L, Ts=Ts),
        "dobc_r0": controller(K_r0, eso, L, Ts=Ts),
        "dobc_r2": controller(d2, eso, L, Ts=Ts),
    }


def metrics(result: SimulationResult) -> dict[str, float]:
    """MAGLEV metrics of a run: air-gap and voltage deviations and the cost (2.9).

    ``peak_gap_mm``/``rms_gap_mm``: max and RMS of |G - G_0| (mm); ``peak_voltage_V``/
    ``rms_voltage_V``: of the applied |V_c - V_c0| (V); ``cost``: int z'z + gamma u'Ru dt with
    z = [dI, z_dot, dG], gamma = 0.1, R = 1 (Sec. 3.5.2), integrated with the plant.
    """
    mt = result.metrics
    return {
        "peak_gap_mm": 1e3 * mt["peak_z[2]"],
        "rms_gap_mm": 1e3 * mt["rms_z[2]"],
        "peak_voltage_V": mt["peak_u[0]"],
        "rms_voltage_V": mt["rms_u[0]"],
        "cost": mt["cost"],
    }


@dataclass(frozen=True, eq=False)
class MaglevStudy:
    """One MAGLEV scenario run with the three controllers of Figs. 3.3-3.4.

    ``results`` maps controller name to its run (for a run that lost levitation, the part up
    to the stop); ``diverged`` maps the names of such runs to the divergence message;
    ``metrics`` maps every name to :func:`metrics` (NaN for a diverged run).
    """

    scenario: str
    observer: str
    Ts: float
    results: Mapping[str, SimulationResult]
    diverged: Mapping[str, str]
    metrics: Mapping[str, Mapping[str, float]]


def run_study(scenario: str, *, observer: str = "decoupled", Ts: float = MAGLEV_TS,
              case: CaseStudy | None = None, integrator: str = "cvodes", rtol: float = 1e-8,
              atol: float = 1e-10, substeps: int = 10,
              names: tuple[str, ...] = CONTROLLERS) -> MaglevStudy:
    """Run a rail ``scenario`` ("slope" or "sine") with the controllers ``names``.

    The nonlinear plant (3.22) starts at the operating point with the estimates at zero;
    y = [dI, z_dot, d(gap)] is sampled at ``Ts`` (ZOH ESO), the voltage held (ZOH).
    """
    from ..simulation import SimulationDiverged, simulate

    _check_scenario(scenario)
    case = maglev() if case is None else case
    ctrls = controllers(case, observer=observer, Ts=Ts)
    unknown = set(names) - set(ctrls)
    if unknown:
        raise ModelError(f"unknown controller(s) {sorted(unknown)}; choose from {CONTROLLERS}")
    results: dict[str, SimulationResult] = {}
    diverged: dict[str, str] = {}
    table: dict[str, Mapping[str, float]] = {}
    for name in names:
        try:
            res = simulate(case, ctrls[name], t_final=MAGLEV_SCENARIOS[scenario],
                           exogenous=_RAILS[scenario], bounds={2: GAP_BOUNDS},
                           state_names=STATE_NAMES, gamma=_GAMMA, R=_R,
                           integrator=integrator, rtol=rtol, atol=atol, substeps=substeps)
            table[name] = MappingProxyType(metrics(res))
        except SimulationDiverged as exc:
            res = exc.result
            diverged[name] = str(exc)
            table[name] = MappingProxyType({k: float("nan") for k in
                                            ("peak_gap_mm", "rms_gap_mm", "peak_voltage_V",
                                             "rms_voltage_V", "cost")})
        results[name] = res
    return MaglevStudy(scenario, observer, float(Ts), MappingProxyType(results),
                       MappingProxyType(diverged), MappingProxyType(table))


_LABELS = {"rejection": "rejection DOBC (3.24)", "dobc_r0": "DOBC (3.25), r = 0",
           "dobc_r2": "DOBC (3.25), r = 2"}
_COLORS = {"rejection": "tab:green", "dobc_r0": "tab:blue", "dobc_r2": "tab:purple"}


def study_figure(study: MaglevStudy) -> Any:
    """Figure 3.3 (slope) or 3.4 (sine): rail velocity, air-gap, current and voltage deviations."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 9), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    number = "3.3" if study.scenario == "slope" else "3.4"
    what = ("change of the rail's slope" if study.scenario == "slope"
            else "sinusoidal variation of the rail's position")
    first = next(iter(study.results.values()))
    axes[0].plot(first.t, first.d[:, 0], color="k")
    axes[0].set_ylabel("rail velocity\n$\\dot z_t$ [m/s]")
    for name, res in study.results.items():
        lab = _LABELS.get(name, name)
        if name in study.diverged:
            lab += f" (lost levitation, t = {res.t[-1]:.3g} s)"
        kw = {"color": _COLORS.get(name), "label": lab}
        axes[1].plot(res.t, 1e3 * res.z[:, 2], **kw)
        axes[2].plot(res.t, res.z[:, 0], **kw)
        axes[3].step(res.t, res.u[:, 0], where="post", **kw)
    axes[1].set_ylabel("air-gap deviation\n$\\Delta G$ [mm]")
    axes[2].set_ylabel("current deviation\n$\\Delta I$ [A]")
    axes[3].set_ylabel("voltage deviation\n$\\Delta V_c$ [V]")
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[1].legend(loc="best", fontsize="small")
    fig.suptitle(f"MAGLEV, thesis Fig. {number}: {what}\n(ESO r = 2, {study.observer} gain, "
                 f"Ts = {study.Ts * 1e3:g} ms)")
    return fig


_METRIC_COLS = (("peak_gap_mm", "peak dG [mm]"), ("rms_gap_mm", "RMS dG [mm]"),
                ("peak_voltage_V", "peak dV [V]"), ("rms_voltage_V", "RMS dV [V]"),
                ("cost", "cost (2.9)"))


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table (used by the study reproducers)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _legend() -> str:
    """What the columns of the MAGLEV table mean (printed below it)."""
    horizons = ", ".join(f"{k} {v:g} s" for k, v in MAGLEV_SCENARIOS.items())
    return "\n".join([
        "Metrics (nonlinear plant, every 1 ms sample of the run):",
        "- dG: air-gap deviation |G - G_0| from the operating gap G_0; dV: applied voltage "
        "deviation |V_c - V_c0|.",
        f"- peak = max over the run; RMS = sqrt((1/T) int x^2 dt) over the whole run length T "
        f"({horizons}).",
        "- cost (2.9) = int z'z + gamma u'Ru dt over the run, z = [dI, dz_dot, dG], gamma = "
        "0.1, R = 1 (Sec. 3.5.2).",
        "- observer L: \"decoupled\" = ESO.place(structure=\"decoupled\") at the 12 poles of the "
        "printed L (the structure of Sec. 3.5.3); \"thesis\" = the L printed in Sec. 3.5.3; "
        "\"full\" = the generic MIMO placement of the same poles.",
        f"- \"lost levitation\": the gap left [{1e3 * GAP_BOUNDS[0]:g}, {1e3 * GAP_BOUNDS[1]:g}] "
        "mm (the ball hit the magnet, gap < 1 mm, or fell); the run stops there.",
    ])


def reproduce(out_dir: Path, *, progress: Callable[[float, str], None] | None = None) -> str:
    """Reproduce Sec. 3.5.3: Figs. 3.3-3.4 and the metrics table into ``out_dir``.

    Writes ``fig_3_3_maglev_slope.png``, ``fig_3_4_maglev_sine.png`` (decoupled gain), the
    same with the printed gain (``*_thesis_L.png``), ``maglev_metrics.md`` and
    ``maglev_metrics.json`` (all scenarios x observers x controllers); returns the Markdown table.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = progress_or_silent(progress)
    case = maglev()
    runs = [(s, o) for o in OBSERVERS for s in MAGLEV_SCENARIOS]
    data: list[dict[str, Any]] = []
    rows: list[list[str]] = []
    for i, (scen, obs) in enumerate(runs):
        report(i / len(runs), f"{scen}, {obs} gain")
        st = run_study(scen, observer=obs, case=case)
        if obs in ("decoupled", "thesis"):
            num = "3_3" if scen == "slope" else "3_4"
            tag = "" if obs == "decoupled" else "_thesis_L"
            study_figure(st).savefig(out / f"fig_{num}_maglev_{scen}{tag}.png", dpi=110)
        for name in st.results:
            mt = dict(st.metrics[name])
            entry = {"scenario": scen, "observer": obs, "controller": name,
                     **{k: (None if np.isnan(v) else v) for k, v in mt.items()},
                     "diverged": st.diverged.get(name)}
            data.append(entry)
            if name in st.diverged:
                cells = ["lost levitation at t = "
                         f"{st.results[name].t[-1]:.3g} s"] + ["-"] * (len(_METRIC_COLS) - 1)
            else:
                cells = [f"{mt[k]:.4g}" for k, _ in _METRIC_COLS]
            rows.append([scen, obs, _LABELS[name], *cells])
    table = markdown_table(["scenario", "observer L", "controller",
                            *[h for _, h in _METRIC_COLS]], rows)
    text = ("MAGLEV, thesis Sec. 3.5.3 (nonlinear plant (3.22), ESO r = 2, Ts = 1 ms)\n\n"
            + table + "\n\n" + _legend())
    (out / "maglev_metrics.md").write_text(text + "\n")
    (out / "maglev_metrics.json").write_text(json.dumps(data, indent=2) + "\n")
    report(1.0, "done")
    return text
