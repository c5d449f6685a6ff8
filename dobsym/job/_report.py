"""The design report of ``dobsym design``: ``report.md`` and its figures, the comparison of
the two design chains, and the choice of r.

:func:`report_markdown` and :func:`report_plots` write what :func:`dobsym.design_job.run_design`
computed (a :class:`~dobsym.design_job.DesignResult`). The comparison of the design chains
(``sampling.design``): the continuous one (Thm 3.3.1 + the continuous ESO discretized) and the
sampled one (the sampled-data DOBC + a discrete ESO where the observer specification has one),
each on the design model: the spectral radius of its sampled loop, the discrete closed-loop
and observer eigenvalues, and the cost (2.9) of the same run (a unit step in w1 from rest).

The choice of r.
The truncation (3.10) of Thm 3.3.1 feeds forward the estimates of w, w', ..., w^{(r)}. It is the
optimal approximation when w is smooth with a bounded (r+1)-th derivative (the bound (3.16)):
for a slowly varying or polynomial disturbance a higher r recovers more of the preview-optimal
control (3.9). For a *step*, the derivatives are impulses: the ESO's estimates of w', w'', ...
spike when the step hits, and a law with r >= 1 feeds that spike forward — a large transient
that r = 0 does not have. :func:`order_comparison` makes the choice visible on the design model:
the shipped controller with the law truncated to r' = 0, ..., r (K = [Kx, K_w,0, ..., K_w,r', 0,
...]: the same observer, the disturbance gains of order > r' set to zero — the gains K_w,i of
(3.12) do not depend on r), fed a unit step and a unit-slope ramp in the first disturbance.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..controllers import SampledController
from ..deploy import record_trace

if TYPE_CHECKING:
    from ._job import Chain, DesignResult

__all__ = ["ASSUMPTION", "OrderComparison", "chains_report", "order_comparison", "order_figure",
           "order_report", "reference_report", "reference_step", "report_markdown",
           "report_plots", "response_steps", "zero_reference"]

#: The assumption behind r, as the report and the DOBC docs state it.
ASSUMPTION = (
    "The law (3.10) with r feeds forward the ESO's estimates of w, ..., w^(r); it assumes w "
    "smooth, with a bounded (r+1)-th derivative (bound (3.16)). A step disturbance has impulses "
    "as derivatives: with r >= 1 the estimated impulse is fed forward, a transient that r = 0 "
    "does not have, while a ramp (or any polynomial of degree <= r) is rejected without a "
    "steady error only with r >= its degree."
)


@dataclass(frozen=True, eq=False)
class OrderComparison:
    """Responses of the design model to a step and a ramp in w_1 for each truncation r'.

    ``t`` (N,); ``step`` / ``ramp`` (r + 1, N): ||z_k|| = ||Cz x_k|| for r' = 0, ..., r;
    ``peak_step`` / ``peak_ramp`` (r + 1,): their maxima; ``final_ramp`` (r + 1,): ||z|| at
    the end of the ramp run (the steady error a ramp leaves).
    """

    orders: tuple[int, ...]
    t: np.ndarray
    step: np.ndarray
    ramp: np.ndarray
    peak_step: np.ndarray
    peak_ramp: np.ndarray
    final_ramp: np.ndarray
    t_on: float
    channel: int = 0


def _signal(kind: str, q: int, t_on: float, slope_time: float) -> Callable[[float], np.ndarray]:
    e = np.zeros(q)
    e[0] = 1.0
    if kind == "step":
        return lambda t: e * float(t >= t_on)
    return lambda t: e * max(t - t_on, 0.0) / slope_time


def order_comparison(ctrl: SampledController, r: int, steps: int) -> OrderComparison | None:
    """The responses of :class:`OrderComparison`, or None when the law has no disturbance
    feedforward to truncate (``K`` acts on the state only, e.g. the FSA law (5.19))."""
    model, eso = ctrl.model, ctrl.eso
    n, q = model.n, model.q
    if ctrl.K.shape[1] != eso.l:
        return None
    Ts = ctrl.sampled_parts("order_comparison")[2]
    t_on = 0.1 * steps * Ts
    out: dict[str, list[np.ndarray]] = {"step": [], "ramp": []}
    t = np.zeros(0)
    for i in range(r + 1):
        K = np.array(ctrl.K)
        K[:, n + (i + 1) * q:] = 0.0
        ctrl_i = ctrl.with_gain(K)
        for kind in out:
            tr = record_trace(ctrl_i, steps,
                              disturbance=_signal(kind, q, t_on, slope_time=steps * Ts))
            out[kind].append(np.linalg.norm(tr.x @ model.Cz.T, axis=1))
            t = tr.t
    step, ramp = np.array(out["step"]), np.array(out["ramp"])
    return OrderComparison(orders=tuple(range(r + 1)), t=t, step=step, ramp=ramp,
                           peak_step=step.max(axis=1), peak_ramp=ramp.max(axis=1),
                           final_ramp=ramp[:, -1], t_on=t_on)


def order_figure(cmp: OrderComparison, path: Path, *, title: str) -> Path:
    """Step and ramp responses side by side, one line per r' (written to ``path``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True, layout="constrained")
    for ax, data, what in ((axes[0], cmp.step, "unit step"),
                           (axes[1], cmp.ramp, "ramp of slope 1 / horizon")):
        for i, row in zip(cmp.orders, data, strict=True):
            ax.plot(cmp.t, row, label=f"r = {i}" + (" (shipped)" if i == cmp.orders[-1]
                                                     else ""))
        ax.axvline(cmp.t_on, color="k", lw=0.6, ls=":")
        ax.set_title(f"{what} in w1 at t = {cmp.t_on:g}")
        ax.set_xlabel("t (time unit of A)")
        ax.set_ylabel("||z|| = ||Cz x|| (model units)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def order_report(cmp: OrderComparison | None, r: int) -> list[str]:
    """The report section on the choice of r (Markdown lines)."""
    lines = ["## The choice of r", "", ASSUMPTION, ""]
    if cmp is None:
        return [*lines, "This law acts on the (predicted) state only: r sets the ESO's order, "
                "no disturbance derivative is fed forward.", ""]
    lines += [
        f"Design model, the shipped observer, the law truncated to r' = 0..{r} "
        "(K_w,i of order > r' set to 0), a unit step and a unit-slope ramp in w1:",
        "",
        "| law | peak ||z||, step | peak ||z||, ramp | ||z|| at the end, ramp |",
        "| --- | --- | --- | --- |",
    ]
    lines += [f"| r' = {i}{' (shipped)' if i == r else ''} | {a:.4g} | {b:.4g} | {c:.4g} |"
              for i, a, b, c in zip(cmp.orders, cmp.peak_step, cmp.peak_ramp, cmp.final_ramp,
                                    strict=True)]
    return [*lines, "", "![step and ramp responses for each r](r_choice.png)", ""]


def _constant(e: np.ndarray) -> Callable[[float], np.ndarray]:
    return lambda t: e


def zero_reference(ctrl: SampledController, steps: int) -> np.ndarray | None:
    """The reference argument rho = 0 over ``steps`` samples for a controller with a reference
    input (None without one): the disturbance runs of the report are regulation runs."""
    nr = ctrl.reference_size
    return None if nr == 0 else np.zeros((steps, nr))


def reference_step(ctrl: SampledController, channel: int, steps: int) -> Any:
    """The design model from rest, no disturbance, a unit step at t = 0 in the reference
    channel ``channel`` (rho_channel = 1; "derivatives": the derivatives stay 0):
    the :class:`~dobsym.verify.ClosedLoopTrace` of :func:`~dobsym.verify.record_trace`."""
    ref = np.zeros((steps, ctrl.reference_size))
    ref[:, channel] = 1.0
    q = ctrl.model.q
    return record_trace(ctrl, steps, disturbance=_constant(np.zeros(q)), reference=ref)


def response_steps(Ts: float, sampled_eigs: np.ndarray) -> int:
    """Samples of the response plots and of the chains' comparison run: 10 time constants of
    the slowest sampled mode (50 to 4000)."""
    slow = min(np.min(np.abs(np.log(np.abs(sampled_eigs[np.abs(sampled_eigs) > 0])))),
               1.0) / Ts
    return int(np.clip(np.ceil(10.0 / max(slow, 1e-12) / Ts), 50, 4000))


def _s_equivalent(z: np.ndarray, Ts: float) -> np.ndarray:
    """ln(z) / Ts: the continuous-time modes of discrete eigenvalues (z = 0 dropped)."""
    z = np.asarray(z, dtype=complex)
    return np.log(z[np.abs(z) > 1e-300]) / Ts


def _response_column(axes: Any, tr: Any, model: Any, title: str, *,
                     rho: float | None = None) -> None:
    """One column of a response figure: z = Cz x above (with the reference ``rho``), the
    applied inputs below."""
    z = tr.x @ model.Cz.T
    for i in range(z.shape[1]):
        axes[0].plot(tr.t, z[:, i], label=f"z{i + 1}")
    if rho is not None:
        axes[0].axhline(rho, color="k", lw=0.6, ls=":", label="rho")
    for i in range(model.m):
        axes[1].step(tr.t, tr.u[:, i], where="post", label=f"u{i + 1}")
    axes[0].set_title(title)
    axes[0].set_ylabel("z = Cz x (model units)")
    axes[1].set_ylabel("u (model units)")
    axes[1].set_xlabel("t (time unit of A)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)


def _response_figure(res: DesignResult, path: Path) -> Path:
    import matplotlib.pyplot as plt

    ctrl, spec = res.controller, res.spec
    m = spec.model
    N = response_steps(spec.Ts, res.sampled_eigs)
    q_shown = min(m.q, 4)
    fig, axes = plt.subplots(2, q_shown, figsize=(4.2 * q_shown, 6), squeeze=False,
                             sharex=True)
    for j in range(q_shown):
        e = np.zeros(m.q)
        e[j] = 1.0
        tr = record_trace(ctrl, N, disturbance=_constant(e), reference=zero_reference(ctrl, N))
        _response_column(axes[:, j], tr, m, f"unit step in w{j + 1}")
    how = (f"delayed design model (5.1), h = {m.delay:g}" if m.delay else "design model (2.8)")
    fig.suptitle(f"{spec.name}: sampled closed loop ({spec.chain} chain), disturbance step "
                 f"response\n({how}, {ctrl.describe().title})")
    return _save(fig, (), path)


def _pole_figure(res: DesignResult, path: Path) -> Path:
    import matplotlib.pyplot as plt

    spec, ship = res.spec, res.shipped
    Ts = spec.Ts
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5))
    cl = np.linalg.eigvals(res.design.Acl)
    if res.design.Ts is not None:
        cl = _s_equivalent(cl, Ts)
    obs = _s_equivalent(ship.observer_z, Ts) if ship.discrete_eso else res.observer_poles
    a1.plot(cl.real, cl.imag, "x", ms=9, label="DOBC closed loop" + (
        " (sampled-data, ln z / Ts)" if res.design.Ts is not None else ", eig(A + Bu Kx)"))
    a1.plot(obs.real, obs.imag, "o", mfc="none", label="ESO error dynamics (3.19)" + (
        " (discrete, ln z / Ts)" if ship.discrete_eso else ""))
    a1.axvline(0, color="k", lw=0.8)
    a1.set_xlabel("Re s (1 / time unit)")
    a1.set_ylabel("Im s")
    a1.set_title(f"shipped chain ({spec.chain}): continuous-time modes")
    th = np.linspace(0, 2 * np.pi, 400)
    a2.plot(np.cos(th), np.sin(th), "k-", lw=0.8, label="unit circle")
    shown = [res.sampled_eigs]
    for name, c in res.chains.items():
        if isinstance(c, str):
            continue
        mark = "+" if name == spec.chain else "x"
        a2.plot(c.sampled_eigs.real, c.sampled_eigs.imag, mark, ms=9,
                label=f"{name} chain{' (shipped)' if name == spec.chain else ''}, "
                      f"rho = {c.spectral_radius:.6f}")
        if c.stable:
            shown.append(c.sampled_eigs)
    z = np.concatenate(shown)
    z = z[np.abs(z) > 1e-6]
    if z.size and np.min(z.real) > 0.5:  # fast sampling: zoom on the cluster near z = 1
        pad = max(0.2 * (1.0 - np.min(z.real)), 1e-3)
        a2.set_xlim(np.min(z.real) - pad, 1.0 + pad)
        half = max(np.max(np.abs(z.imag)), 1.0 - np.min(z.real)) + pad
        a2.set_ylim(-half, half)
    else:
        a2.set_aspect("equal")
    a2.set_xlabel("Re z")
    a2.set_ylabel("Im z")
    a2.set_title(f"sampled closed loop (Ts = {Ts:g})")
    return _save(fig, (a1, a2), path)


def _chains_figure(res: DesignResult, path: Path) -> Path:
    """The comparison run of each stable chain: ||z|| and u, the cost in the legend."""
    import matplotlib.pyplot as plt

    spec = res.spec
    m = spec.model
    e = np.zeros(m.q)
    e[0] = 1.0
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, c in res.chains.items():
        if isinstance(c, str) or not c.stable:
            continue
        tr = record_trace(c.controller, res.cost_steps, disturbance=_constant(e),
                          reference=zero_reference(c.controller, res.cost_steps))
        ls = "-" if name == spec.chain else "--"
        lab = f"{name}{' (shipped)' if name == spec.chain else ''}: cost {c.cost:.6g}"
        a1.plot(tr.t, np.linalg.norm(tr.x @ m.Cz.T, axis=1), ls, label=lab)
        a2.step(tr.t, tr.u[:, 0], ls, where="post", label=name)
    a1.set_ylabel("||z|| = ||Cz x||")
    a2.set_ylabel("u1")
    a2.set_xlabel("t (time unit of A)")
    a1.set_title(f"{spec.name}: the design chains on the design model, unit step in w1 "
                 f"(Ts = {spec.Ts:g})")
    return _save(fig, (a1, a2), path)


def report_plots(res: DesignResult, folder: Path) -> list[Path]:
    """The figures of the report, written to ``folder``: ``response.png``, ``poles.png``,
    ``chains.png``, (a tracking design) ``reference.png`` and (with a disturbance
    feedforward) ``r_choice.png``."""
    import matplotlib

    matplotlib.use("Agg")
    out = [_response_figure(res, folder / "response.png"),
           _pole_figure(res, folder / "poles.png"),
           _chains_figure(res, folder / "chains.png")]
    if res.spec.reference is not None:
        out.append(_reference_figure(res, folder / "reference.png"))
    if res.orders is not None:
        out.append(order_figure(res.orders, folder / "r_choice.png",
                                title=f"{res.spec.name}: the choice of r (design model)"))
    return out


def _fmt(a: np.ndarray) -> str:
    return "[" + "; ".join(", ".join(f"{v:.6g}" for v in row) for row in np.atleast_2d(a)) + "]"


def _chain_row(name: str, c: Chain | str, shipped: str) -> str:
    mark = " (shipped)" if name == shipped else ""
    if isinstance(c, str):
        return f"| {name}{mark} | not available: {c} | | | | | |"
    dobc_how = ("sampled-data DOBC (dobc(..., Ts=))" if c.design.Ts is not None
                else "Thm 3.3.1 (continuous)")
    cost = f"{c.cost:.6g}" if c.cost is not None else "unstable"
    verdict = "stable" if c.stable else "**unstable**"
    return (f"| {name}{mark} | {dobc_how}; {c.observer_note} | {c.spectral_radius:.8f} "
            f"({verdict}) | {np.max(np.abs(c.dobc_z)):.6f} | "
            f"{np.max(np.abs(c.observer_z)):.6f} | {cost} | {_fmt(c.design.Kx)} |")


def chains_report(res: DesignResult) -> list[str]:
    """The report section comparing the design chains (Markdown lines)."""
    spec = res.spec
    lines = [
        "## Sampled-data vs continuous design",
        "",
        f"Both chains on the design model at Ts = {spec.Ts:g}: the continuous one (Thm 3.3.1 "
        "gains + the continuous ESO (3.17a) discretized) and the sampled one (the sampled-data "
        "DOBC minimizing the continuous cost (2.9) over ZOH-held inputs + a discrete-time ESO "
        "where the observer specification has one). Radius: of the sampled closed loop "
        "(plant, observer, law); max |z| of the state feedback's discrete closed loop "
        "eig(Ad + Bd Kx) and of the observer (its discrete error matrix, or exp(lambda Ts) "
        "of a continuous ESO); cost (2.9) of the same run, the design model from rest with a "
        f"unit step in w1, {res.cost_steps} samples: sum_k (z_k'z_k + gamma u_k'R u_k) Ts.",
        "",
        "| chain | DOBC; ESO | spectral radius | DOBC max abs z | observer max abs z | cost "
        "(2.9) | Kx |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    lines += [_chain_row(name, c, spec.chain) for name, c in res.chains.items()]
    lines += ["", f"Shipped: the **{spec.chain}** chain (`sampling.design = \"{spec.chain}\"`"
              + (", the default" if spec.chain == "sampled" else "") + "); "
              f"{res.shipped.observer_note}.", ""]
    other = next(c for n, c in res.chains.items() if n != spec.chain)
    ship = res.shipped
    if (not isinstance(other, str) and other.cost is not None and ship.cost is not None
            and other.cost < ship.cost):
        lines += [f"The {other.name} chain has the lower cost on this run "
                  f"({other.cost:.6g} < {ship.cost:.6g}); `sampling.design = "
                  f"\"{other.name}\"` ships it.", ""]
    return [*lines, "![the chains on the design model](chains.png)", ""]


def report_markdown(res: DesignResult) -> str:
    """``report.md``: the gains, certificates, the chains' comparison, the choice of r, the
    figures and the C package."""
    spec, des, ctrl, pkg = res.spec, res.design, res.controller, res.package
    m = spec.model
    which = f"(5.1), input delay h = {m.delay:g}" if m.delay else "(2.8)"
    obs = (f"- observer (discrete-time ESO): max |z| of its eigenvalues = "
           f"{np.max(np.abs(res.observer_poles)):.6g} (Schur)" if res.observer_discrete else
           f"- observer poles: max Re = {np.max(res.observer_poles.real):.6g} (Hurwitz)")
    title = ("Gains (sampled-data DOBC, the continuous cost (2.9) over ZOH-held inputs)"
             if des.Ts is not None else "Gains (Thm 3.3.1)")
    lines = [
        f"# dobsym design: {spec.name}",
        "",
        f"Source: `{spec.source}`" + (f" — {spec.description}" if spec.description else ""),
        "",
        f"Model {which}: n = {m.n}, m = {m.m}, q = {m.q}, p = {m.p}; gamma = {spec.gamma:g}, "
        f"r = {spec.r}; ESO (3.17a) with l = {res.eso.l}; Ts = {spec.Ts:g} "
        f"({spec.method.upper()}); design chain: {spec.chain}; limits u_min = {ctrl.u_min}, "
        f"u_max = {ctrl.u_max}.",
        "",
        f"## {title}",
        "",
        "| gain | value |",
        "| --- | --- |",
        f"| Kx | {_fmt(des.Kx)} |",
    ]
    lines += [f"| K_w,{i} | {_fmt(k)} |" for i, k in enumerate(des.Kw)]
    lines += [
        "",
        "## Certificates",
        "",
        f"- {'DARE' if des.Ts is not None else 'ARE (3.2)'} relative residual: "
        f"{des.are_residual:.2e}",
        f"- convergence bandwidth: {des.convergence_bandwidth:.6g}",
        obs,
        f"- sampled closed loop with the design model"
        f"{' (delay as a shift register, DOBP controller)' if spec.model.delay else ''}: "
        f"spectral radius {res.spectral_radius:.8f} (< 1: stable)",
        "",
        *ctrl.describe().notes,
        *chains_report(res),
        *order_report(res.orders, spec.r),
        *reference_report(res),
        "## Responses",
        "",
        "![disturbance step response](response.png)",
        "",
        "![pole map](poles.png)",
        "",
        "## C package",
        "",
        f"Folder `c/`: `{pkg.name}.h`, `{pkg.name}.c`, `{pkg.name}_casadi.c` (generated from "
        f"the CasADi Function `{pkg.function}`, {pkg.n_instructions} instructions), `main.c`, "
        f"`Makefile`, `README.md`; precision `{pkg.precision}`.",
        "",
        "```sh",
        "make -C c CFLAGS='-std=c99 -Wall -Wextra -pedantic -Werror -O2'",
        "```",
        "",
    ]
    v = res.verification
    if v is None:
        lines.append("Not verified here: run `dobsym design ... --verify` (needs gcc and make).")
    else:
        lines.append(f"Verified against the Python step over {v.steps} closed-loop steps with "
                     f"`{v.cflags}`: max relative difference {v.max_rel_diff:.3g}, tolerance "
                     f"{v.tolerance_rel:.3g} (the a priori round-off bound of the step on this "
                     f"trace, {v.bound_rel:.3g} relative, x safety {v.safety:g}), "
                     f"{'passed' if v.passed else 'FAILED'}.")
    lines.append("")
    return "\n".join(lines)


def _reference_runs(res: DesignResult) -> list[tuple[int, Any]]:
    """(z index, reference-step trace) for the first 4 tracked channels."""
    ref = res.spec.reference
    if ref is None:
        return []
    N = response_steps(res.spec.Ts, res.sampled_eigs)
    return [(int(i), reference_step(res.controller, j, N))
            for j, i in enumerate(ref["track"][:4])]


def _reference_figure(res: DesignResult, path: Path) -> Path:
    import matplotlib.pyplot as plt

    runs = _reference_runs(res)
    m = res.spec.model
    fig, axes = plt.subplots(2, len(runs), figsize=(4.2 * len(runs), 6), squeeze=False,
                             sharex=True)
    for j, (i, tr) in enumerate(runs):
        _response_column(axes[:, j], tr, m, f"unit reference step, z{i + 1} tracks", rho=1.0)
    fig.suptitle(f"{res.spec.name}: reference step response\n(design model (2.8), w = 0, "
                 f"reference {res.spec.reference['kind']})")  # type: ignore[index]
    return _save(fig, (), path)


def reference_report(res: DesignResult) -> list[str]:
    """The report section on the reference input of a tracking design (Markdown lines; none
    without a [reference] table): the gains Kr, the C step's reference argument, and a unit
    reference step on the design model (peak, overshoot, error at the end of the run)."""
    ref = res.spec.reference
    if ref is None:
        return []
    des, r = res.design, res.spec.r
    nr = len(ref["track"])
    what = (f"the samples rho_k ({nr} per step), filtered by "
            f"dobsym.reference_filter({r}, {ref['bandwidth']:g}, Ts) (lag (r + 1) / bandwidth "
            f"= {(r + 1) / ref['bandwidth']:.4g} behind a ramp)" if ref["kind"] == "filter"
            else f"[rho; rho'; ...; rho^({r})] ({(r + 1) * nr} per step), supplied by "
            "the caller")
    lines = ["## Reference tracking", "",
             f"The cost (2.9) weighs z = Cz x - Sr rho, tracked entries of z: "
             f"{', '.join(f'z{i + 1}' for i in ref['track'])}; the law adds the feedforward "
             f"sum_i Kr[i] rho^(i) (dobsym._dobc_reference). The C step takes {what}.", "",
             "| gain | value |", "| --- | --- |"]
    lines += [f"| K_r,{i} | {_fmt(k)} |" for i, k in enumerate(des.Kr)]
    lines += ["", "Unit reference step at t = 0 on the design model (w = 0, from rest):", "",
              "| tracked | peak z | overshoot | abs(z - rho) at the end |",
              "| --- | --- | --- | --- |"]
    for i, tr in _reference_runs(res):
        z = (tr.x @ res.spec.model.Cz.T)[:, i]
        lines.append(f"| z{i + 1} | {np.max(z):.6g} | {max(np.max(z) - 1.0, 0.0):.4g} | "
                     f"{abs(z[-1] - 1.0):.3g} |")
    return [*lines, "", "![reference step response](reference.png)", ""]


def _save(fig: Any, axes: Any, path: Path) -> Path:
    """Grid and legend on ``axes``, tight layout, write ``path`` (110 dpi), close the figure."""
    import matplotlib.pyplot as plt

    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
