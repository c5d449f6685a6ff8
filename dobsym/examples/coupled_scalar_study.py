"""The coupled scalar system of thesis Sec. 4.4, eqs. (4.12)-(4.14).

True plant (4.12): ``x' = (1 + beta) x + u + w~(t)`` with ``w~ = sin t``; design model (4.13):
``x' = x + u + w`` where the modelling error is moved into the disturbance
``w(x, w~) = beta x + w~`` (coupled to the state). The controller of (4.14) uses the hand-picked
gains ``Kx = -2``, ``K_{w,0} = -1`` and the ESO (r = 0) with ``L = [41, 400]^T``.

The stability study of Sec. 4.4.2 (:func:`stability_study`, :func:`reproduce`) applies Thm 4.2.1
with rho = 1 and the bounds (4.15), solves (4.11) as printed for E_0 (Table 4.1 at the thesis'
delta_0 and alpha), simulates trajectories of the true plant from the boundary of that E_0
(Fig. 4.3), and compares the LMI-certified coupling limit with the true instability threshold
(thesis: 10.04 and 10.17) and with the limit beta < 1 of ``u = -2 x``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ..errors import ModelError
from ._base import CaseStudy, build_case, progress_or_silent

if TYPE_CHECKING:  # pragma: no cover
    from ..stability import CoupledLoop, CouplingBounds, StabilityCertificate

__all__ = [
    "COUPLED_THESIS",
    "CoupledTrajectory",
    "StabilityStudy",
    "coupled_scalar",
    "coupling_bounds",
    "reproduce",
    "simulate_coupled",
    "stability_loop",
    "stability_study",
    "study_markdown",
    "study_table",
]

#: The numbers printed in Sec. 4.4.2 and Table 4.1 (beta = 2). ``alpha_0`` is not printed: it
#: is alpha of (4.11), ``P_0 = alpha P`` with ``lambda_min(P) = 1`` at the optimum, read off the
#: printed P_0 as ``lambda_min(P_0) = 0.1109`` (3 digits, like the table); ``cond_P0`` is the
#: condition number of the printed P_0 (121.19 from its rounded entries; not printed itself).
COUPLED_THESIS = {
    "beta_lmi": 10.04,
    "beta_unstable": 10.17,
    "beta_no_compensation": 1.0,
    "P_inf": [[45.4, -248, 2.95], [-248, 151e3, -3.17e3], [2.95, -3.17e3, 81.7]],
    "delta_inf": 1.33, "tau_inf": 5.57, "gamma_1_inf": 0.0, "gamma_2_inf": 1.33,
    "P_0": [[1, 0.14, -0.052], [0.14, 13.4, -0.70], [-0.052, -0.70, 0.15]],
    "delta_0": 0.5, "tau_0": 0.1, "gamma_1_0": 0.0, "gamma_2_0": 0.5,
    "alpha_0": 0.111, "cond_P0": 121.2,
}


def coupled_scalar(beta: float = 2.0) -> CaseStudy:
    """Design model (4.13) and true plant (4.12) for the coupling level ``beta``.

    ``params`` holds beta, the gains of (4.14), the ESO gain L and the bounds (4.15) with
    rho = 1: ``beta_w = beta + 1``, ``beta_wdot = 1``, ``beta_dx = beta``, ``beta_dw = 1``.
    The plant's exogenous input ``d`` is ``w~(t) = sin t``.
    """
    b = float(beta)
    if not np.isfinite(b):
        raise ModelError(f"beta must be finite; got {beta!r}")
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 1)
    d = ca.SX.sym("d", 1)
    f = ca.Function("coupled_f", [x, u, w], [x + u + w], ["x", "u", "w"], ["xdot"])
    plant = ca.Function("coupled_plant", [x, u, d], [(1 + b) * x + u + d], ["x", "u", "d"],
                        ["xdot"])
    g = ca.Function("coupled_g", [x], [x], ["x"], ["y"])
    h = ca.Function("coupled_h", [x], [x], ["x"], ["z"])
    params = {
        "beta": b,
        "Kx": -2.0,
        "Kw0": -1.0,
        "L1": 41.0,
        "L2": 400.0,
        "rho": 1.0,
        "beta_w": b + 1.0,
        "beta_wdot": 1.0,
        "beta_dx": b,
        "beta_dw": 1.0,
    }
    return build_case(
        "coupled_scalar", params, f, g, h, plant, np.zeros(1), np.zeros(1),
        description="Coupled scalar system (thesis Sec. 4.4): w = beta x + sin t",
    )


# --------------------------------------------------------------------------------------------
# Sec. 4.4.2: Thm 4.2.1 on the example
# --------------------------------------------------------------------------------------------


def coupling_bounds(beta: float) -> CouplingBounds:
    """The bounds (4.15) of ``w = beta x + sin t`` on ``|x| <= 1``: (beta + 1, 1, beta, 1)."""
    from ..stability import CouplingBounds

    return CouplingBounds(beta_w=beta + 1.0, beta_wdot=1.0, beta_dx=beta, beta_dw=1.0)


def stability_loop(Kw0: float = -1.0) -> CoupledLoop:
    """The closed loop (4.6) of the design model (4.13) with the DOBC (4.14) and the ESO."""
    from ..observer import ESO
    from ..stability import coupled_loop

    case = coupled_scalar()
    p = case.params
    return coupled_loop(case.model, p["Kx"], Kw0, ESO(case.model, 0), [[p["L1"]], [p["L2"]]])


@dataclass(frozen=True, eq=False)
class CoupledTrajectory:
    """A simulation of the true plant (4.12) with the DOBC (4.14) (time-major arrays).

    ``x`` (len(t), 1), ``eta_hat`` (len(t), 2) = [x_hat, w_hat], ``u`` (len(t), 1) and
    ``xi`` (len(t), 3) = [x, x - x_hat, w - w_hat] with the true ``w = beta x + sin t``.
    """

    beta: float
    t: np.ndarray
    x: np.ndarray
    eta_hat: np.ndarray
    u: np.ndarray
    xi: np.ndarray


def simulate_coupled(
    beta: float, xi0: ArrayLike, t: ArrayLike, *, Kw0: float = -1.0, rtol: float = 1e-9
) -> CoupledTrajectory:
    """Simulate (4.12) ``x' = (1 + beta) x + u + sin t`` with ``u = -2 x_hat + Kw0 w_hat`` and
    the ESO (3.17a) (r = 0, L = [41, 400]) from ``xi(0) = [x, x - x_hat, w - w_hat]`` (4.3).

    ``t`` is the increasing array of output instants, starting at the initial time.
    """
    import scipy.integrate

    b = float(beta)
    xi0_ = np.asarray(xi0, dtype=float).reshape(-1)
    if xi0_.shape != (3,):
        raise ModelError(f"xi0 must have 3 entries [x, e_x, e_w]; got shape {np.shape(xi0)}")
    t_ = np.asarray(t, dtype=float).reshape(-1)
    if t_.size < 2 or np.any(np.diff(t_) <= 0):
        raise ModelError("t must be an increasing array of at least 2 instants")
    L1, L2, Kx = 41.0, 400.0, -2.0
    x0 = xi0_[0]
    z0 = [x0, x0 - xi0_[1], b * x0 + np.sin(t_[0]) - xi0_[2]]

    def rhs(tt: float, z: np.ndarray) -> list[float]:
        x, xh, wh = z
        u = Kx * xh + Kw0 * wh
        e = x - xh
        return [(1 + b) * x + u + np.sin(tt), xh + wh + u + L1 * e, L2 * e]

    sol = scipy.integrate.solve_ivp(rhs, (t_[0], t_[-1]), z0, t_eval=t_, method="LSODA",
                                    rtol=rtol, atol=1e-12)
    if not sol.success:  # pragma: no cover - a linear ODE
        raise RuntimeError(f"simulation failed: {sol.message}")
    Z = sol.y.T
    x, eh = Z[:, :1], Z[:, 1:]
    u = Kx * eh[:, :1] + Kw0 * eh[:, 1:]
    w = b * x[:, 0] + np.sin(t_)
    xi = np.column_stack([x[:, 0], x[:, 0] - eh[:, 0], w - eh[:, 1]])
    return CoupledTrajectory(b, t_, x, eh, u, xi)


@dataclass(frozen=True, eq=False)
class StabilityStudy:
    """Results of Sec. 4.4.2 (see :func:`stability_study`)."""

    certificate: StabilityCertificate
    table_certificate: StabilityCertificate
    trajectories: tuple[CoupledTrajectory, ...]
    beta_lmi: float
    delta_lmi: float
    beta_lmi_no_ball: float
    delta_lmi_no_ball: float
    beta_unstable: float
    beta_no_compensation: float
    #: (4.11) at the thesis' delta_0 = 0.5 with alpha optimised rather than fixed at 0.111
    alpha_certificate: StabilityCertificate | None = None


def stability_study(
    *, beta: float = 2.0, t_final: float = 10.0,
    progress: Callable[[float, str], None] | None = None,
) -> StabilityStudy:
    """Thm 4.2.1 on Sec. 4.4: certificate at ``beta`` (searched delta and alpha; and delta_inf =
    1.33, delta_0 = 0.5, alpha_0 = 0.111 as in Table 4.1; and delta_0 = 0.5 with alpha
    optimised), three trajectories from the boundary of Table 4.1's E_0 (Fig. 4.3; the searched
    E_0 if that one is not certified), the certified limits with and without (4.9), and the true
    instability thresholds with and without ``K_{w,0} w_hat``."""
    from ..observer import ESO
    from ..stability import (
        certify_coupling,
        instability_threshold,
        max_coupling,
        stability_certificate,
    )

    report = progress_or_silent(progress)
    loop = stability_loop()
    report(0.05, "certificate, beta = 2")
    T = COUPLED_THESIS
    cert = stability_certificate(loop, coupling_bounds(beta), rho=1.0)
    d_inf, d_0 = cast(float, T["delta_inf"]), cast(float, T["delta_0"])
    table = stability_certificate(loop, coupling_bounds(beta), rho=1.0, delta_inf=d_inf,
                                  delta_0=d_0, alpha_0=cast(float, T["alpha_0"]))
    free = stability_certificate(loop, coupling_bounds(beta), rho=1.0, delta_inf=d_inf,
                                 delta_0=d_0)
    report(0.25, "trajectories from E_0")
    trajs: tuple[CoupledTrajectory, ...] = ()
    fig_cert = table if table.feasible else cert
    if fig_cert.feasible and fig_cert.initial is not None:
        e0 = fig_cert.initial
        # the extreme points of E_0 in x (both signs) and a point with a large observer error
        d_x = np.linalg.solve(e0.shape, np.array([1.0, 0.0, 0.0]))
        dirs = (d_x, -d_x, np.array([0.0, 0.0, 1.0]))
        t = np.linspace(0.0, t_final, 2001)
        trajs = tuple(simulate_coupled(beta, e0.boundary_point(d), t) for d in dirs)
    report(0.35, "certified limit with (4.9)")
    lim = max_coupling(loop, coupling_bounds, rho=1.0, bracket=(2.0, 10.3))
    d_lim = certify_coupling(loop, coupling_bounds(lim), rho=1.0).delta
    report(0.7, "certified limit, (4.8) alone")
    lim2 = max_coupling(loop, coupling_bounds, rho=1.0, bracket=(2.0, 10.3),
                        ball_condition=False)
    d_lim2 = certify_coupling(loop, coupling_bounds(lim2), rho=1.0, ball_condition=False).delta
    report(0.9, "instability thresholds")
    case = coupled_scalar()
    eso = ESO(case.model, 0)
    L = [[41.0], [400.0]]
    unstable = instability_threshold(case.model, -2.0, -1.0, eso, L, 1.0, bracket=(0.0, 20.0))
    no_comp = instability_threshold(case.model, -2.0, 0.0, eso, L, 1.0, bracket=(0.0, 20.0))
    return StabilityStudy(cert, table, trajs, lim, d_lim, lim2, d_lim2, unstable, no_comp, free)


def _fmt_matrix(M: object) -> str:
    rows = np.atleast_2d(np.asarray(M, dtype=float))
    return "[" + "; ".join(", ".join(f"{v:.4g}" for v in r) for r in rows) + "]"


def study_table(st: StabilityStudy) -> str:
    """The text table of Sec. 4.4.2 and Table 4.1, ours beside the thesis'."""
    T = COUPLED_THESIS
    c = st.table_certificate
    lines = [
        "Coupled scalar system, thesis Sec. 4.4 (rho = 1, bounds (4.15))",
        "",
        f"{'quantity':<52}{'dobsym':<24}{'thesis':<12}",
        f"{'LMI-certified beta limit, (4.8)+(4.9)':<52}"
        f"{f'{st.beta_lmi:.3f} (delta {st.delta_lmi:.3g})':<24}{T['beta_lmi']:<12}",
        f"{'LMI-certified beta limit, (4.8) alone':<52}"
        f"{f'{st.beta_lmi_no_ball:.3f} (delta {st.delta_lmi_no_ball:.3g})':<24}"
        f"{T['beta_lmi']:<12}",
        f"{'instability threshold (eigenvalues of the loop)':<52}"
        f"{st.beta_unstable:<24.4f}{T['beta_unstable']:<12}",
        f"{'stability limit without K_w0 w_hat (u = -2 x_hat)':<52}"
        f"{st.beta_no_compensation:<24.4f}{T['beta_no_compensation']:<12}",
        "",
        f"Table 4.1 (beta = 2), delta_inf, delta_0 and alpha_0 fixed at the thesis' values; "
        f"certified: {c.feasible}",
    ]
    for tag, sol, key in (("inf", c.attractive, "_inf"), ("0", c.initial, "_0")):
        if sol is None:
            lines.append(f"  E_{tag}: no certified solution")
            continue
        lines.append(f"  P_{tag}      dobsym {_fmt_matrix(sol.P)}")
        lines.append(f"  {'':<9}thesis {_fmt_matrix(T['P' + key])}")
        for name, val in (("delta", sol.delta), ("tau", sol.tau), ("gamma_1", sol.gamma_1),
                          ("gamma_2", sol.gamma_2)):
            lines.append(f"  {name + '_' + tag:<13}{val:<14.4g}thesis {T[name + key]}")
        if tag == "0":
            lines.append(f"  {'cond(P_0)':<13}{np.linalg.cond(sol.P):<14.4g}thesis "
                         f"{T['cond_P0']} (of the printed P_0); alpha {sol.alpha:.4g}, "
                         f"gamma {sol.gamma:.5g}")
        lines.append(f"  radius of E_{tag}^perp (LHS of 4.9): {sol.radius_x:.4g}")
    lines += ["", "(4.11) as printed: min gamma, P_0 = alpha P, I <= P <= gamma I, (4.9) held; "
              "among the P_0 of that gamma, the one with the smallest P_0,xx."]
    for label, cc in (("alpha optimised, delta_0 = 0.5", st.alpha_certificate),
                      ("alpha and delta searched", st.certificate)):
        e0 = None if cc is None else cc.initial
        if e0 is not None:
            lines.append(f"  {label + ':':<33} alpha_0 = {e0.alpha:.4g}, gamma = {e0.gamma:.5g}, "
                         f"delta_0 = {e0.delta:.4g}, tau_0 = {e0.tau:.4g}, P_0 = "
                         f"{_fmt_matrix(e0.P)}")
    lines += ["  Table 4.1's P_0 is (4.11) solved at alpha = 0.111; it is not the optimum over "
              "alpha: gamma falls further, down to the alpha above, (4.9) staying an equality."]
    s = st.certificate
    if s.attractive is not None:
        lines += [f"  delta_inf searched: {s.attractive.delta:.4g} (E_inf^perp radius "
                  f"{s.attractive.radius_x:.4g})"]
    return "\n".join(lines)


def study_figure(st: StabilityStudy):
    """Fig. 4.3: trajectories from Table 4.1's E_0 stay in B_r and approach E_inf^perp."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cert = st.table_certificate if st.table_certificate.feasible else st.certificate
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.5), sharex=True)
    r_inf = cert.attractive.radius_x if cert.attractive is not None else np.nan
    for k, tr in enumerate(st.trajectories):
        ax1.plot(tr.t, tr.x[:, 0], label=f"trajectory {k + 1}, x(0) = {tr.x[0, 0]:.3g}")
        if cert.attractive is not None:
            ax2.semilogy(tr.t, cert.attractive.value(tr.xi), label=f"trajectory {k + 1}")
    t_end = st.trajectories[0].t[-1] if st.trajectories else 10.0
    for sgn in (1, -1):
        ax1.axhline(sgn * cert.rho, color="k", lw=1.2, label="B_r: |x| = rho" if sgn > 0 else None)
        ax1.axhline(sgn * r_inf, color="g", ls=":", lw=1.8,
                    label="E_inf^perp boundary" if sgn > 0 else None)
    ax1.set_ylabel("x (state of (4.12))")
    ax1.set_title(f"Fig. 4.3: trajectories from E_0, beta = {st.trajectories[0].beta:g}"
                  if st.trajectories else "Fig. 4.3")
    ax1.legend(loc="upper right", fontsize=8)
    ax1.set_ylim(-1.15 * cert.rho, 1.15 * cert.rho)
    ax2.axhline(1.0, color="g", ls=":", lw=1.8, label="E_inf: xi^T P_inf xi = 1")
    ax2.set_xlabel("time t (s)")
    ax2.set_ylabel("V_inf = xi^T P_inf xi")
    ax2.set_xlim(0, t_end)
    ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def study_markdown(st: StabilityStudy) -> str:
    """Sec. 4.4.2 and Table 4.1 as Markdown tables, ours beside the thesis' (the content of
    :func:`study_table`)."""
    T = COUPLED_THESIS
    c = st.table_certificate
    lines = [
        "# Sec. 4.4.2: Thm 4.2.1 on the coupled scalar system",
        "",
        "rho = 1, bounds (4.15).",
        "",
        "| quantity | dobsym | thesis |",
        "| --- | --- | --- |",
        f"| LMI-certified beta limit, (4.8)+(4.9) | {st.beta_lmi:.3f} "
        f"(delta {st.delta_lmi:.3g}) | {T['beta_lmi']} |",
        f"| LMI-certified beta limit, (4.8) alone | {st.beta_lmi_no_ball:.3f} "
        f"(delta {st.delta_lmi_no_ball:.3g}) | {T['beta_lmi']} |",
        f"| instability threshold (eigenvalues of the loop) | {st.beta_unstable:.4f} "
        f"| {T['beta_unstable']} |",
        f"| stability limit without K_w0 w_hat (u = -2 x_hat) | "
        f"{st.beta_no_compensation:.4f} | {T['beta_no_compensation']} |",
        "",
        "## Table 4.1 (beta = 2)",
        "",
        f"delta_inf, delta_0 and alpha_0 fixed at the thesis' values; certified: {c.feasible}.",
        "",
        "| quantity | dobsym | thesis |",
        "| --- | --- | --- |",
    ]
    for tag, sol, key in (("inf", c.attractive, "_inf"), ("0", c.initial, "_0")):
        if sol is None:
            lines.append(f"| E_{tag} | no certified solution | |")
            continue
        lines.append(f"| P_{tag} | {_fmt_matrix(sol.P)} | {_fmt_matrix(T['P' + key])} |")
        for name, val in (("delta", sol.delta), ("tau", sol.tau), ("gamma_1", sol.gamma_1),
                          ("gamma_2", sol.gamma_2)):
            lines.append(f"| {name}_{tag} | {val:.4g} | {T[name + key]} |")
        if tag == "0":
            lines.append(f"| cond(P_0) | {np.linalg.cond(sol.P):.4g} | {T['cond_P0']} "
                         f"(of the printed P_0) |")
            lines.append(f"| alpha_0, gamma | {sol.alpha:.4g}, {sol.gamma:.5g} | |")
        lines.append(f"| radius of E_{tag}^perp (LHS of 4.9) | {sol.radius_x:.4g} | |")
    lines += ["", "(4.11) as printed: min gamma, P_0 = alpha P, I <= P <= gamma I, (4.9) held; "
              "among the P_0 of that gamma, the one with the smallest P_0,xx.", "",
              "| search | alpha_0 | gamma | delta_0 | tau_0 | P_0 |",
              "| --- | --- | --- | --- | --- | --- |"]
    for label, cc in (("alpha optimised, delta_0 = 0.5", st.alpha_certificate),
                      ("alpha and delta searched", st.certificate)):
        e0 = None if cc is None else cc.initial
        if e0 is not None:
            lines.append(f"| {label} | {e0.alpha:.4g} | {e0.gamma:.5g} | {e0.delta:.4g} | "
                         f"{e0.tau:.4g} | {_fmt_matrix(e0.P)} |")
    lines += ["", "Table 4.1's P_0 is (4.11) solved at alpha = 0.111; it is not the optimum over "
              "alpha: gamma falls further, down to the alpha above, (4.9) staying an equality."]
    return "\n".join(lines) + "\n"


def reproduce(out_dir: Path, *, progress: Callable[[float, str], None] | None = None) -> str:
    """Reproduce Sec. 4.4.2 into ``out_dir``: ``fig_4_3.png``, ``stability_table.md`` (the
    printed table as Markdown tables) and ``stability.json``; returns the text table (ours
    beside the thesis')."""
    import json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = progress_or_silent(progress)
    st = stability_study(progress=report)
    report(0.95, "figure")
    fig = study_figure(st)
    fig.savefig(out / "fig_4_3.png", dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    text = study_table(st)
    (out / "stability_table.md").write_text(study_markdown(st), encoding="utf-8")
    c = st.table_certificate
    data = {
        "beta_lmi": st.beta_lmi, "delta_lmi": st.delta_lmi,
        "beta_lmi_no_ball": st.beta_lmi_no_ball, "delta_lmi_no_ball": st.delta_lmi_no_ball,
        "beta_unstable": st.beta_unstable, "beta_no_compensation": st.beta_no_compensation,
        "table_4_1": {
            tag: None if sol is None else {
                "P": sol.P.tolist(), "delta": sol.delta, "tau": sol.tau,
                "gamma_1": sol.gamma_1, "gamma_2": sol.gamma_2, "radius_x": sol.radius_x,
                **({"alpha": sol.alpha, "gamma": sol.gamma} if tag == "0" else {})}
            for tag, sol in (("inf", c.attractive), ("0", c.initial))
        },
    }
    (out / "stability.json").write_text(json.dumps(data, indent=2) + "\n")
    report(1.0, "done")
    return text
