"""What the design report of ``dobsym design`` shows beyond the gains: the choice of r.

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

import numpy as np

from ._controller_base import SampledController
from .verify import record_trace

__all__ = ["ASSUMPTION", "OrderComparison", "order_comparison", "order_figure",
           "order_report"]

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
