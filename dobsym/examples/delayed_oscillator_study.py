"""The delayed oscillator of thesis Sec. 5.4, eq. (5.18) (Léchappé et al. 2015; Sanz et al. 2016).

``x' = [[0, 1], [-9, 3]] x + [0, 1]^T u(t - h) + [0, 1]^T w(t)``, ``w = 3 sin(Omega t)``,
``x(0) = 0``, full-state measurement, controlled by ``u = -[45, 18] x_hat(t + Dt)`` (5.19) with
``Dt = h`` through a ZOH of period 0.05 s.

:func:`predictor_study` runs the comparison of Sec. 5.4 (DOBP (5.16) against Léchappé et al.
2015 and Sanz et al. 2016, Table 5.1) and :func:`reproduce` writes Tables 5.2-5.3 and Fig. 5.1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._linalg import zoh
from .._validation import samples_of
from ..errors import ModelError
from ._base import CaseStudy, build_case, progress_or_silent

if TYPE_CHECKING:
    from ..model import DisturbedModel
    from ..observer import ESO
    from ..predictor import DOBP, ControlHistory, LechappePredictor, SanzPredictor

__all__ = [
    "PREDICTORS",
    "PredictorStudy",
    "SEC54_L",
    "THESIS_TABLE_5_2",
    "THESIS_TABLE_5_3",
    "delayed_oscillator",
    "predictor_study",
    "reproduce",
]


def delayed_oscillator(delay: float = 0.5, Omega: float = 0.5) -> CaseStudy:
    """Model (5.18) with input delay ``h = delay`` and disturbance frequency ``Omega`` (rad/s).

    ``params`` holds h, Omega, the amplitude 3 of w, the FSA gain [45, 18] of (5.19), the ZOH
    period 0.05 s and the ESO order r = 3 of Sec. 5.4. The plant's exogenous input ``d`` is
    ``w(t) = 3 sin(Omega t)`` (the plant itself is the linear model; the delay is applied by the
    simulator).
    """
    h = float(delay)
    if not np.isfinite(h) or h < 0:
        raise ModelError(f"delay must be finite and >= 0; got {delay!r}")
    A = ca.DM([[0, 1], [-9, 3]])
    B = ca.DM([[0], [1]])
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 1)
    d = ca.SX.sym("d", 1)
    rhs = ca.mtimes(A, x) + ca.mtimes(B, u)
    f = ca.Function("oscillator_f", [x, u, w], [rhs + B * w], ["x", "u", "w"], ["xdot"])
    plant = ca.Function("oscillator_plant", [x, u, d], [rhs + B * d], ["x", "u", "d"],
                        ["xdot"])
    g = ca.Function("oscillator_g", [x], [x], ["x"], ["y"])
    h_fun = ca.Function("oscillator_h", [x], [x], ["x"], ["z"])
    params = {
        "h": h,
        "Omega": float(Omega),
        "amplitude": 3.0,
        "K_fsa_1": 45.0,
        "K_fsa_2": 18.0,
        "Ts": 0.05,
        "r": 3,
    }
    return build_case(
        "delayed_oscillator", params, f, g, h_fun, plant, np.zeros(2), np.zeros(1),
        delay=h,
        description="Delayed oscillator (thesis Sec. 5.4, eq. 5.18)",
    )


# --- the comparative study of Sec. 5.4 (Tables 5.2-5.3, Fig. 5.1) ------------------------------

#: The ESO gain printed in Sec. 5.4 (LMI of Lemma 3.4.1, r = 3, disk of radius 40). The thesis
#: prints it as a 2 x 6 array, i.e. L^T; L itself is 6 x 2 (l = 6, p = 2). Its observer poles
#: lie in the disk (max |lambda| = 38.3).
SEC54_L = np.array(
    [[10.28, 4.32, 512.0, 9680.0, 1.16e05, 7.96e05],
     [0.22, 58.8, 2960.0, 83900.0, 1.5e06, 1.38e07]]
).T
SEC54_L.flags.writeable = False

#: Tables 5.2 (Dt = h = 0.5) and 5.3 (Omega = 0.5) as printed in the thesis.
THESIS_TABLE_5_2 = (
    {"Omega": 0.5, "Dt": 0.5, "dobp": 1.7e-4, "lechappe": 0.60, "sanz": 8.9e-4},
    {"Omega": 2.0, "Dt": 0.5, "dobp": 0.043, "lechappe": 2.23, "sanz": 0.21},
    {"Omega": 4.0, "Dt": 0.5, "dobp": 0.66, "lechappe": 3.47, "sanz": 2.82},
)
THESIS_TABLE_5_3 = (
    {"Omega": 0.5, "Dt": 0.5, "dobp": 1.7e-4, "lechappe": 0.60, "sanz": 8.9e-4},
    {"Omega": 0.5, "Dt": 1.0, "dobp": 3.8e-3, "lechappe": 1.66, "sanz": 0.013},
    {"Omega": 0.5, "Dt": 2.0, "dobp": 0.072, "lechappe": 21.03, "sanz": 1.12},
)

PREDICTORS = ("dobp", "lechappe", "sanz")


@dataclass(frozen=True, eq=False)
class PredictorStudy:
    """One run of the Sec. 5.4 comparison (a row of Tables 5.2-5.3).

    Attributes
    ----------
    Omega, horizon : float
        Disturbance frequency (rad/s) and Dt = h (s).
    loop : str
        The predictor whose prediction drives u = -[45, 18] x_hat(t + Dt) (5.19).
    L : ndarray (6, 2)
        ESO gain.
    t : ndarray (N,)
        Prediction instants t in [0, T - Dt] (grid of Ts / substeps).
    x, x_future : ndarray (N, 2)
        x(t) and the true x(t + Dt).
    predictions : Mapping[str, ndarray (N, 2)]
        x_hat(t + Dt) of each predictor ("dobp", "lechappe", "sanz").
    errors : Mapping[str, ndarray (N,)]
        ||x(t + Dt) - x_hat(t + Dt)||_2.
    max_error : Mapping[str, float]
        max of ``errors`` over t + Dt in [Dt, T]: the figures of Tables 5.2-5.3.
    t_samples : ndarray (K,)
        Sampling instants k Ts.
    u : ndarray (K, 1)
        Control samples u_k (applied at the plant over [t_k + h, t_{k+1} + h)).
    """

    Omega: float
    horizon: float
    loop: str
    L: np.ndarray
    t: np.ndarray
    x: np.ndarray
    x_future: np.ndarray
    predictions: Mapping[str, np.ndarray]
    errors: Mapping[str, np.ndarray]
    max_error: Mapping[str, float]
    t_samples: np.ndarray
    u: np.ndarray


def predictor_study(
    Omega: float = 0.5,
    horizon: float = 0.5,
    *,
    L: ArrayLike | None = None,
    T: float = 15.0,
    loop: Literal["dobp", "lechappe", "sanz"] = "dobp",
    substeps: int = 10,
    intervals: int = 100,
    eso_start: Literal["exact", "zero"] = "exact",
    sanz_prehistory: Literal["eso", "zero"] = "eso",
) -> PredictorStudy:
    """Simulate the comparison of Sec. 5.4 and measure the prediction errors of Tables 5.2-5.3.

    The plant (5.18) with h = Dt = ``horizon``, w = 3 sin(Omega t), x(0) = 0, is controlled by
    u_k = -[45, 18] x_hat(t_k + Dt) (5.19) through a ZOH of period Ts = 0.05 s, the prediction
    coming from the ``loop`` predictor. The high-order ESO (5.14a) (r = 3, gain ``L``, the
    printed :data:`SEC54_L` by default) runs in continuous time on y = x, started at
    eta_hat(0) = eta(0) = [0, 0, w(0), w'(0), w''(0), w'''(0)] (``eso_start="exact"``).

    Plant, disturbance generator and ESO are one LTI system between input switches and are
    propagated by its matrix exponential on a grid of Ts / ``substeps``, so the figures carry no
    integration error. On that grid the three predictors of Table 5.1 are evaluated:

    * DOBP (5.16): Psi(Dt) eta_hat(t) + Gamma_u u_{0-N};
    * Léchappé et al. 2015 with the plant at rest before t = 0 (x = 0, u = 0 for t < 0);
    * Sanz et al. 2016 with w_bar = sum_i Dt^i/i! w_hat^{(i)} from the same ESO and the
      trapezoidal rule on ``intervals`` intervals. Before t = 0 the window needs w_bar(s),
      s in [t - Dt, 0): ``sanz_prehistory="eso"`` extends the ESO's disturbance model backwards
      from its initial state (w_hat_r(s) = e^{Upsilon s} w_hat_r(0), causal); ``"zero"`` uses 0.

    The error windows are t + Dt in [Dt, T] (Table 5.3 states T = 15; Table 5.2's window
    "[Dt, inf)" reproduces with the same T = 15 s).
    """
    from ..observer import ESO
    from ..predictor import dobp, lechappe_predictor, sanz_predictor

    Dt, Om, T_end, sub = _check_study_args(loop, eso_start, sanz_prehistory, horizon, Omega, T,
                                           substeps)
    case = delayed_oscillator(delay=Dt, Omega=Om)
    model, prm = case.model, case.params
    Ts, r, amp = prm["Ts"], int(prm["r"]), prm["amplitude"]
    Kfsa = np.array([[prm["K_fsa_1"], prm["K_fsa_2"]]])
    d, delta, ns, step = _study_grid(Dt, Ts, sub, intervals)

    eso = ESO(model, r)
    L_ = SEC54_L if L is None else L
    F = eso.error_matrix(L_)
    L_ = np.array(L_, dtype=float).reshape(eso.l, eso.p)
    pred = dobp(model, Dt, r=r)
    lech = lechappe_predictor(model, Dt)
    sanz = sanz_predictor(model, Dt, r=r, intervals=intervals)

    # joint LTI system z = [x (2); ws = (w, w') (2); eta_hat (6)], input v = u(t - h)
    n, l = model.n, eso.l
    Ed, Gd = _joint_exponential(model, eso, F, L_, Om, delta)

    w_r0 = amp * np.array([0.0, Om, 0.0, -Om**3])  # w, w', w'', w''' at t = 0
    eta0 = np.concatenate([np.zeros(n), w_r0]) if eso_start == "exact" else np.zeros(l)
    K = int(round(T_end / Ts))
    n_grid = K * sub + 1
    Z = np.zeros((n_grid, n + 2 + l))
    Z[0, n : n + 2] = [0.0, amp * Om]
    Z[0, n + 2 :] = eta0

    # w_bar on the grid, prepended with the pre-history at s = -ns*delta .. -delta
    wbar = np.zeros((n_grid + ns, 1))
    wbar[:ns] = _sanz_prehistory(sanz_prehistory, eta0, Dt, delta, ns=ns, n=n, r=r)
    offs = -step * np.arange(intervals, -1, -1)  # grid offsets of the nodes, oldest first
    predict = _study_predictors(pred, lech, sanz, Z, wbar, offs, n=n, ns=ns, delta=delta)
    u, history = _run_loop(predict, loop, sanz, Z, wbar, Ed, Gd, Kfsa, K=K, sub=sub, d=d,
                           ns=ns, n=n, Ts=Ts, Dt=Dt)

    n_eval = n_grid - ns
    t = delta * np.arange(n_eval)
    x = Z[:n_eval, :n]
    x_future = Z[ns:, :n]
    predictions = {name: np.array([predict(name, i, history) for i in range(n_eval)])
                   for name in PREDICTORS}
    errors = {k: np.linalg.norm(x_future - v, axis=1) for k, v in predictions.items()}
    for a in (t, x, x_future, u, *predictions.values(), *errors.values()):
        a.flags.writeable = False
    return PredictorStudy(
        Omega=Om, horizon=Dt, loop=loop, L=L_, t=t, x=x, x_future=x_future,
        predictions=MappingProxyType(predictions), errors=MappingProxyType(errors),
        max_error=MappingProxyType({k: float(np.max(v)) for k, v in errors.items()}),
        t_samples=Ts * np.arange(K), u=u,
    )


def _check_study_args(loop: str, eso_start: str, sanz_prehistory: str, horizon: float,
                      Omega: float, T: float, substeps: int) -> tuple[float, float, float, int]:
    """The option checks of :func:`predictor_study` and its (Dt, Omega, T, substeps)."""
    from .._validation import check_choice, check_int, check_positive

    check_choice("loop", loop, PREDICTORS)
    check_choice("eso_start", eso_start, ("exact", "zero"))
    check_choice("sanz_prehistory", sanz_prehistory, ("eso", "zero"))
    Dt = check_positive("horizon", horizon)
    Om = float(Omega)
    T_end = check_positive("T", T)
    sub = check_int("substeps", substeps)
    if sub < 1:
        raise ModelError(f"substeps must be >= 1; got {substeps!r}")
    return Dt, Om, T_end, sub


def _study_grid(Dt: float, Ts: float, sub: int, intervals: int) -> tuple[int, float, int, int]:
    """The delay in ZOH periods d, the grid step Ts / substeps, the grid steps per horizon and
    per trapezoid interval of Sanz et al.; ModelError when Dt or Dt / intervals is off grid."""
    d = samples_of(Dt, Ts)
    if d is None:
        raise ModelError(f"the study needs Dt = h on the ZOH grid Ts = {Ts:g}; got {Dt:g}")
    delta = Ts / sub
    ns = int(round(Dt / delta))  # grid steps per horizon
    step = (Dt / intervals) / delta  # grid steps per trapezoid interval
    if abs(step - round(step)) > 1e-9 or round(step) < 1:
        raise ModelError(
            f"the trapezoid step Dt / intervals = {Dt / intervals:g} must be a whole number of "
            f"grid steps Ts / substeps = {delta:g}"
        )
    return d, delta, ns, int(round(step))


def _joint_exponential(model: DisturbedModel, eso: ESO, F: np.ndarray, L_: np.ndarray,
                       Om: float, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ed, Gd): one grid step delta of the joint LTI system z = [x; (w, w'); eta_hat] with
    input v = u(t - h) held, z+ = Ed z + Gd v, by one matrix exponential."""
    n, l = model.n, eso.l
    nz = n + 2 + l
    Az = np.zeros((nz, nz))
    Az[:n, :n] = model.A
    Az[:n, n : n + 1] = model.Bw
    Az[n : n + 2, n : n + 2] = [[0.0, 1.0], [-Om * Om, 0.0]]
    Az[n + 2 :, n + 2 :] = F
    Az[n + 2 :, :n] = L_ @ model.Cy
    Bz = np.zeros((nz, 1))
    Bz[:n] = model.Bu
    Bz[n + 2 :] = eso.Bu
    Ed, Gd = zoh(Az, Bz, delta, what="the joint plant, disturbance and ESO system")
    return Ed, Gd[:, 0]


def _sanz_prehistory(kind: str, eta0: np.ndarray, Dt: float, delta: float, *, ns: int, n: int,
                     r: int) -> np.ndarray:
    """w_bar of Sanz et al. at s = -ns*delta .. -delta, before t = 0: from the ESO's
    disturbance model run backwards from eta0 (``"eso"``) or zero (``"zero"``)."""
    s_pre = -delta * np.arange(ns, 0, -1)
    if kind == "eso":
        # w_hat_r(s) = e^{Upsilon s} w_hat_r(0) (Upsilon nilpotent), so that the Taylor estimate
        # w_bar(s) = sum_i Dt^i/i! w_hat^{(i)}(s) is sum_j (s + Dt)^j/j! w_hat^{(j)}(0), exactly
        return np.stack([sum((s + Dt) ** j / math.factorial(j) * eta0[n + j]
                             for j in range(r + 1)) for s in s_pre]).reshape(-1, 1)
    return np.zeros((ns, 1))


def _study_predictors(pred: DOBP, lech: LechappePredictor, sanz: SanzPredictor, Z: np.ndarray,
                      wbar: np.ndarray, offs: np.ndarray, *, n: int, ns: int,
                      delta: float) -> Callable[[str, int, ControlHistory], np.ndarray]:
    """``predict(name, i, history)``: the prediction x_hat(t_i + Dt) of the predictor ``name``
    of Table 5.1 at grid point i, read from the grid Z and the w_bar record (both filled in by
    the loop)."""

    def predict(name: str, i: int, hist: ControlHistory) -> np.ndarray:
        t_i = i * delta
        z = Z[i]
        if name == "dobp":
            return pred.predict_eso(z[n + 2 :], hist, t_i)
        if name == "lechappe":
            x_past = Z[i - ns, :n] if i >= ns else np.zeros(n)
            return lech.predict(z[:n], x_past, hist, t_i)
        return sanz.predict(z[:n], wbar[ns + i + offs], hist, t_i)

    return predict


def _run_loop(predict: Callable[[str, int, ControlHistory], np.ndarray], loop: str,
              sanz: SanzPredictor, Z: np.ndarray, wbar: np.ndarray, Ed: np.ndarray,
              Gd: np.ndarray, Kfsa: np.ndarray, *, K: int, sub: int, d: int, ns: int, n: int,
              Ts: float, Dt: float) -> tuple[np.ndarray, ControlHistory]:
    """Run the loop u_k = -Kfsa x_hat(t_k + Dt) (5.19) with the ``loop`` predictor over K ZOH
    periods, filling in the grid Z and the w_bar record in place; (u, the control history)."""
    from ..predictor import ControlHistory

    history = ControlHistory(np.array([-(Dt + Dt)]), np.zeros((1, 1)), end=0.0)
    u = np.zeros((K, 1))
    for k in range(K):
        i = k * sub
        wbar[ns + i] = sanz.w_bar(Z[i, n + 2 + n :])
        u[k] = -Kfsa @ predict(loop, i, history)
        history = history.append(k * Ts, u[k], end=(k + 1) * Ts)
        v = u[k - d, 0] if k >= d else 0.0
        for j in range(sub):
            Z[i + j + 1] = Ed @ Z[i + j] + Gd * v
            if j < sub - 1:
                wbar[ns + i + j + 1] = sanz.w_bar(Z[i + j + 1, n + 2 + n :])
    wbar[ns + Z.shape[0] - 1] = sanz.w_bar(Z[-1, n + 2 + n :])
    return u, history


def _table_text(title: str, key: str, rows: list[dict], thesis: tuple[dict, ...]) -> str:
    """A Markdown table of dobsym's errors beside the thesis' (printed as in the thesis)."""
    from .maglev_study import markdown_table

    cells = [[f"{row[key]:g}", *[f"{row[p]:.4g} / {ref[p]:g}" for p in PREDICTORS]]
             for row, ref in zip(rows, thesis, strict=True)]
    return f"{title}\n\n" + markdown_table(
        [key, *[f"{_PREDICTOR_LABELS[p]} (dobsym / thesis)" for p in PREDICTORS]], cells)


_PREDICTOR_LABELS = {"dobp": "DOBP (5.16)", "lechappe": "Léchappé et al. 2015",
                     "sanz": "Sanz et al. 2016"}


def reproduce(out_dir: Path, *, progress: Callable[[float, str], None] | None = None) -> str:
    """Reproduce Tables 5.2-5.3 and Fig. 5.1 of Sec. 5.4 into ``out_dir``.

    Writes ``tables.md`` (the printed tables, Markdown), ``tables.json`` ({"table_5_2": [...],
    "table_5_3": [...]}, computed values only),
    ``fig_5_1.png`` and, when the LMI module is available, ``lmi_design.json`` (the ESO gain
    designed here with the disk of radius 40 and its table figures). Returns the printed tables
    beside the thesis' values.
    """
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = progress_or_silent(progress)
    cases = [(0.5, 0.5), (2.0, 0.5), (4.0, 0.5), (0.5, 1.0), (0.5, 2.0)]
    runs: dict[tuple[float, float], PredictorStudy] = {}
    for j, (Om, Dt) in enumerate(cases):
        report(j / (len(cases) + 2), f"Omega = {Om:g}, Dt = {Dt:g}")
        runs[(Om, Dt)] = predictor_study(Om, Dt)

    def row(Om: float, Dt: float) -> dict:
        s = runs[(Om, Dt)]
        return {"Omega": Om, "Dt": Dt, **{p: s.max_error[p] for p in PREDICTORS}}

    t52 = [row(r["Omega"], r["Dt"]) for r in THESIS_TABLE_5_2]
    t53 = [row(r["Omega"], r["Dt"]) for r in THESIS_TABLE_5_3]
    (out / "tables.json").write_text(json.dumps({"table_5_2": t52, "table_5_3": t53}, indent=2))
    text = ["Prediction errors max ||x(t + Dt) - x_hat(t + Dt)||_2 over t + Dt in [Dt, 15] s, "
            "the loop u = -[45, 18] x_hat(t + Dt) (5.19) driven by the DOBP, ZOH of 0.05 s, "
            "continuous ESO (r = 3, the L printed in Sec. 5.4).",
            "",
        _table_text("Table 5.2: max ||x(t+Dt) - x_hat(t+Dt)||, Dt = h = 0.5", "Omega", t52,
                    THESIS_TABLE_5_2),
        "",
        _table_text("Table 5.3: max ||x(t') - x_hat(t')||, t' in [Dt, 15], Omega = 0.5", "Dt",
                    t53, THESIS_TABLE_5_3),
    ]

    report(len(cases) / (len(cases) + 2), "Fig. 5.1")
    s = runs[(2.0, 0.5)]
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    labels = {"dobp": "this approach (DOBP, 5.16)", "lechappe": "Léchappé et al. 2015",
              "sanz": "Sanz et al. 2016"}
    for p in PREDICTORS:
        axes[0].semilogy(s.t + s.horizon, s.errors[p], label=labels[p])
    axes[0].set_ylabel("||x(t+Δt) − x̂(t+Δt)||")
    axes[0].set_ylim(bottom=1e-6)
    axes[0].legend(loc="lower center", ncol=3, fontsize=8)
    axes[0].grid(True, which="both", alpha=0.3)
    axes[0].set_title("Fig. 5.1: prediction errors for Ω = 2 rad/s and Δt = h = 0.5 s")
    axes[1].plot(s.t + s.horizon, s.x_future[:, 0], label="x₁")
    axes[1].plot(s.t + s.horizon, s.x_future[:, 1], label="x₂ = dx₁/dt")
    axes[1].set_xlabel("t + Δt (s)")
    axes[1].set_ylabel("state x(t+Δt)")
    axes[1].legend(loc="upper right")
    axes[1].grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "fig_5_1.png", dpi=120)
    plt.close(fig)

    report((len(cases) + 1) / (len(cases) + 2), "LMI design (disk of radius 40)")
    lmi_text = _lmi_design(out)
    if lmi_text:
        text += ["", lmi_text]
    (out / "tables.md").write_text("\n".join(text) + "\n", encoding="utf-8")
    report(1.0, "done")
    return "\n".join(text)


def _lmi_design(out: Path) -> str:
    """Own LMI design of the ESO gain (Sec. 5.3, disk of radius 40) and its Table 5.2 row."""
    import json

    try:
        from .. import lmi  # noqa: F401
        from ..lmi import Disk
    except ImportError:
        return ""
    from ..predictor import dobp, dobp_observer_gain

    model = delayed_oscillator(delay=0.5).model
    res = dobp_observer_gain(dobp(model, 0.5, r=3), Disk(0.0, 40.0))
    L = np.asarray(res.L, dtype=float)
    s = predictor_study(0.5, 0.5, L=L)
    data = {"L": L.tolist(), "table_5_2_row": {"Omega": 0.5, "Dt": 0.5,
                                               **{p: s.max_error[p] for p in PREDICTORS}}}
    (out / "lmi_design.json").write_text(json.dumps(data, indent=2))
    return (f"Own LMI design (Sec. 5.3, disk radius 40): DOBP error {s.max_error['dobp']:.3g} "
            f"for Omega = 0.5, Dt = 0.5 (printed L: 1.7e-4)")
