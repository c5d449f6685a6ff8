"""The result of :func:`dobsym.campaign`: per-run metrics and inputs, quantiles, a table, the
fan of one signal, and plots (metric distributions, a fan chart)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from ..errors import ArgumentTypeError, DobsymError, ModelError, OptionError

__all__ = ["CampaignResult", "FanSpec", "fan_spec"]

_FAN_SIGNALS = ("x", "y", "u", "z")


@dataclass(frozen=True)
class FanSpec:
    """The signal a campaign keeps for its fan chart: ``signal`` (x, y, u or z), the column
    ``index``, its ``label`` and the common time grid ``t`` (at most ``fan_points`` instants)."""

    signal: str
    index: int
    label: str
    t: tuple[float, ...]

    def values(self, result: Any) -> np.ndarray:
        """The signal of a finished :class:`~dobsym.SimulationResult` on the grid ``t``."""
        column = np.asarray(getattr(result, self.signal))[:, self.index]
        return np.interp(np.asarray(self.t), result.t, column)


def fan_spec(fan: object, fan_points: object, t_grid: np.ndarray,
             sizes: Mapping[str, int], state_names: Sequence[str]) -> FanSpec | None:
    """Validate ``fan`` (``"z"``, or ``(signal, index)``, ``(\"x\", state name)``) against the
    run's signal ``sizes`` and build its grid of at most ``fan_points`` instants."""
    if fan is None:
        return None
    if isinstance(fan, str):
        signal, comp = fan, 0
    elif isinstance(fan, tuple) and len(fan) == 2 and isinstance(fan[0], str):
        signal, comp = fan
    else:
        raise ArgumentTypeError(f"fan must be a signal name ('x', 'y', 'u', 'z') or a pair "
                                f"(signal, index or state name); got {fan!r:.60}")
    if signal not in _FAN_SIGNALS:
        raise OptionError(f"fan: signal must be one of {', '.join(_FAN_SIGNALS)}; got "
                         f"{signal!r}")
    if isinstance(comp, str):
        if signal != "x" or comp not in state_names:
            raise ModelError(f"fan: {comp!r} is not a state name (the states are "
                             f"{', '.join(state_names)}); other signals take an index")
        index = list(state_names).index(comp)
    elif isinstance(comp, int | np.integer) and not isinstance(comp, bool):
        index = int(comp)
        if not 0 <= index < sizes[signal]:
            raise ModelError(f"fan: index {index} out of range for {signal} "
                             f"({sizes[signal]} columns)")
    else:
        raise ArgumentTypeError(f"fan: the component must be an int or a state name; got "
                                f"{type(comp).__name__}")
    if isinstance(fan_points, bool) or not isinstance(fan_points, int | np.integer) \
            or fan_points < 2:
        raise OptionError(f"fan_points must be an integer >= 2; got {fan_points!r}")
    n = min(int(fan_points), len(t_grid))
    label = state_names[index] if signal == "x" else f"{signal}[{index}]"
    grid = np.linspace(float(t_grid[0]), float(t_grid[-1]), n)
    return FanSpec(signal, index, label, tuple(grid.tolist()))


@dataclass(frozen=True, eq=False)
class CampaignResult:
    """The runs of a campaign, one entry per run (index ``i`` in ``0..N-1``).

    Attributes
    ----------
    metrics : Mapping[str, ndarray (N,)]
        Per-run metrics (NaN where a run diverged or failed, or did not report the metric).
    status : ndarray (N,) of str
        ``"ok"``, ``"diverged"`` (:class:`~dobsym.SimulationDiverged`) or ``"failed"``.
    reasons : tuple of str
        Why a run did not finish (the exception's message; ``""`` for a finished run).
    params : Mapping[str, ndarray (N,)]
        The plant parameter values of each run (all plant parameters, overrides applied).
    index : Mapping[str, ndarray (N,) of int]
        Which entry of ``params``, ``noise`` and ``scenarios`` each run used.
    traces : Mapping[int, Mapping[str, ndarray]]
        ``t``, ``x``, ``y``, ``u``, ``z`` of the runs in ``keep_traces`` that finished.
    fan : Mapping[str, object]
        With ``campaign(fan=...)``: ``signal`` (its label, e.g. ``"z[0]"``), ``t`` (the common
        grid, at most ``fan_points`` instants), ``values`` (N, len(t): the signal of every
        finished run on that grid, NaN rows for the others) and ``time_unit``; else empty.
    diagnostics : Mapping[str, object]
        ``engine``, ``chunks`` (total), ``chunks_computed``, ``chunks_cached``, ``run_time``
        (wall clock, s), ``cache`` (the chunk folder or None).
    """

    metrics: Mapping[str, np.ndarray]
    status: np.ndarray
    reasons: tuple[str, ...]
    params: Mapping[str, np.ndarray]
    index: Mapping[str, np.ndarray]
    traces: Mapping[int, Mapping[str, np.ndarray]] = field(
        default_factory=lambda: MappingProxyType({}))
    diagnostics: Mapping[str, object] = field(default_factory=lambda: MappingProxyType({}))
    fan: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def __len__(self) -> int:
        return int(self.status.size)

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask of the runs that finished."""
        return self.status == "ok"

    def quantiles(self, q: Sequence[float] = (0.05, 0.5, 0.95), *,
                  metrics: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Quantiles ``q`` (in [0, 1]) of each metric over the finished runs (NaN if none).

        Parameters
        ----------
        q : sequence of float
            The quantile levels, each in [0, 1] (default the 5, 50 and 95 % levels).
        metrics : sequence of str, optional
            The metrics to summarize (default: all of ``self.metrics``).

        Returns
        -------
        dict of str to ndarray (len(q),)
            The quantiles of each metric, in the order of ``q``.
        """
        qs = np.asarray(q, dtype=float).reshape(-1)
        if qs.size == 0 or not np.all((qs >= 0) & (qs <= 1)):
            raise ModelError(f"q must be quantiles in [0, 1]; got {q!r}")
        names = list(self.metrics) if metrics is None else list(metrics)
        out = {}
        for nm in names:
            if nm not in self.metrics:
                raise ModelError(f"metrics: unknown metric {nm!r}; the metrics are "
                                 f"{', '.join(self.metrics)}")
            vals = self.metrics[nm][np.isfinite(self.metrics[nm])]
            out[nm] = np.quantile(vals, qs) if vals.size else np.full(qs.size, np.nan)
        return out

    def to_pandas(self) -> Any:
        """One row per run: the indices, the parameters, the metrics, status and reason."""
        try:
            import pandas as pd
        except ImportError as exc:
            raise DobsymError("to_pandas needs pandas (pip install 'dobsym[pandas]')") from exc
        cols: dict[str, Any] = {}
        cols.update({f"{k}_index": v for k, v in self.index.items()})
        cols.update({f"param:{k}": v for k, v in self.params.items()})
        cols.update(self.metrics)
        cols["status"] = self.status
        cols["reason"] = list(self.reasons)
        return pd.DataFrame(cols)

    def plot(self, metrics: Sequence[str] | None = None, *, bins: int = 30) -> Any:
        """Histograms of the metric distributions over the finished runs; returns the Figure.

        Parameters
        ----------
        metrics : sequence of str, optional
            The metrics to plot, one panel each (default: all of ``self.metrics``).
        bins : int
            The number of histogram bins per panel (default 30).
        """
        import matplotlib.pyplot as plt

        names = list(self.metrics) if metrics is None else list(metrics)
        for nm in names:
            if nm not in self.metrics:
                raise ModelError(f"metrics: unknown metric {nm!r}")
        cols = min(3, max(len(names), 1))
        rows = max(1, -(-len(names) // cols))
        fig, axes = plt.subplots(rows, cols, squeeze=False, figsize=(4 * cols, 3 * rows),
                                 layout="constrained")
        for ax, nm in zip(axes.flat, names, strict=False):
            vals = self.metrics[nm][np.isfinite(self.metrics[nm])]
            ax.hist(vals, bins=bins, color="tab:blue", alpha=0.8)
            if vals.size:
                q05, q50, q95 = np.quantile(vals, [0.05, 0.5, 0.95])
                ax.axvline(q50, color="k", lw=1.5, label=f"median {q50:.4g}")
                ax.axvspan(q05, q95, color="0.5", alpha=0.15, label="5-95 %")
                ax.legend(loc="best", fontsize="small")
            ax.set_title(nm)
            ax.set_xlabel(nm)
            ax.set_ylabel("runs")
            ax.grid(True, alpha=0.3)
        for ax in list(axes.flat)[len(names):]:
            ax.set_visible(False)
        bad = int(np.sum(~self.ok))
        fig.suptitle(f"{len(self)} runs ({bad} not finished)")
        return fig

    def fan_chart(self, *, bands: Sequence[tuple[float, float]] = ((0.05, 0.95), (0.25, 0.75)),
                  traces: int = 3, ax: Any = None) -> Any:
        """The fan chart of ``campaign(fan=...)``: the median over the finished runs of the
        kept signal against time, quantile ``bands`` around it (shaded, the outer ones
        lighter) and up to ``traces`` of the runs in ``keep_traces`` on top; returns the
        Figure.

        Parameters
        ----------
        bands : sequence of (float, float)
            Quantile pairs ``(lo, hi)``, 0 <= lo < hi <= 1, each shaded between the two
            quantiles of the runs at every instant (default the 5-95 % and 25-75 % bands).
        traces : int
            How many of the kept runs (``result.traces``, lowest run index first) to draw on
            top (default 3; 0 draws none).
        ax : matplotlib Axes, optional
            The axes to draw on (default: a new figure).
        """
        import matplotlib.pyplot as plt

        if not self.fan:
            raise ModelError("fan_chart needs the fan of a signal: campaign(..., fan='z') "
                             "(or fan=('x', 0), ...)")
        for lo, hi in bands:
            if not 0 <= lo < hi <= 1:
                raise ModelError(f"bands must be quantile pairs 0 <= lo < hi <= 1; got "
                                 f"{(lo, hi)!r}")
        t, vals = np.asarray(self.fan["t"]), np.asarray(self.fan["values"])
        rows = vals[np.all(np.isfinite(vals), axis=1)]
        if ax is None:
            fig, ax = plt.subplots(figsize=(8, 4.5), layout="constrained")
        else:
            fig = ax.figure
        label, unit = str(self.fan["signal"]), str(self.fan.get("time_unit", "s"))
        widths = sorted(bands, key=lambda b: b[0] - b[1])  # widest first
        for j, (lo, hi) in enumerate(widths):
            if rows.shape[0]:
                qlo, qhi = np.quantile(rows, [lo, hi], axis=0)
                ax.fill_between(t, qlo, qhi, color="tab:blue", alpha=0.15 + 0.2 * j, lw=0,
                                label=f"{100 * lo:g}-{100 * hi:g} % of runs")
        if rows.shape[0]:
            ax.plot(t, np.median(rows, axis=0), color="tab:blue", lw=2, label="median")
        sig, idx = _signal_column(self.fan)
        for k, i in enumerate(sorted(self.traces)[:max(int(traces), 0)]):
            tr = self.traces[i]
            ax.plot(tr["t"], np.asarray(tr[sig])[:, idx], lw=0.8, color=f"C{k + 1}",
                    label=f"run {i}")
        ax.set_xlabel(f"time ({unit})")
        ax.set_ylabel(label)
        ax.set_xlim(t[0], t[-1])
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
        bad = len(self) - rows.shape[0]
        ax.set_title(f"{label}: median and quantile bands over {rows.shape[0]} finished runs"
                     + (f" ({bad} not finished)" if bad else ""))
        return fig


def _signal_column(fan: Mapping[str, Any]) -> tuple[str, int]:
    return str(fan["kind"]), int(fan["index"])

