"""seo-eval's figures (matplotlib, the `eval` extra): what a reader compares, in the units of the tables.

gains_tau*.png — per τ and control: the average energy gain in % and the mean δmax in ticks per cell
(method × obstacle count), the expirations side by side; each bar is the mean over the cell's n drives,
its whisker the spread (min–max over those drives).
delta_max_hist_tau*.png — per τ: one panel per control × method (rows) and obstacle count (columns),
one line per expiration, the windows' δmax on a log axis (the spikes at 0 and at max_window would
otherwise hide the rest); each title says what is pooled.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

from seod_experiments.grid import EXPIRATIONS, Cell
from seod_experiments.report import CellSummary
from seod_experiments.runs import RunResult
from seod_experiments.runs import mean as _mean


def plot(cells: Sequence[CellSummary], out: Path, results: Sequence[RunResult] = ()) -> list[Path]:
    """PNG plots per τ. gains_tau*.png: the average gain (%) and mean δmax per cell, expirations side by
    side, each bar the mean over its n drives with a whisker for the spread (min–max over the drives,
    from `results`). delta_max_hist_tau*.png: δmax histograms per control × method (rows) and obstacle
    count (columns), one line per expiration, windows on a log axis; each title says what is pooled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per_run: dict[Cell, list[RunResult]] = {}
    for r in results:
        per_run.setdefault(r.spec.cell, []).append(r)

    def spread(cell: CellSummary, value: Callable[[RunResult], float]) -> tuple[float, float]:
        rs = per_run.get((cell.tau_ms, cell.control, cell.obstacles, cell.method, cell.expiration), [])
        vals = [v for v in (value(r) for r in rs) if math.isfinite(v)]
        return (min(vals), max(vals)) if vals else (math.nan, math.nan)

    def run_gain(r: RunResult) -> float:
        return 100.0 * r.gain.get("average", math.nan)

    def cell_gain(c: CellSummary) -> float:
        return 100.0 * c.gain.get("average", math.nan)

    def cell_delta(c: CellSummary) -> float:
        return c.mean_delta_max

    def run_delta(r: RunResult) -> float:
        return _mean(r.window_delta_max) if r.window_delta_max else math.nan

    written = []
    expirations = [e for e in EXPIRATIONS if any(c.expiration == e for c in cells)]
    width = 0.8 / max(1, len(expirations))
    for tau in sorted({c.tau_ms for c in cells}):
        sel = [c for c in cells if c.tau_ms == tau]
        runs = sorted({c.runs for c in sel})
        n_text = f"n = {runs[0]} drives per bar" if len(runs) == 1 else f"n = {runs[0]}–{runs[-1]} drives per bar"
        controls = sorted({c.control for c in sel})
        fig, axes = plt.subplots(2, len(controls), figsize=(6.5 * len(controls), 8), squeeze=False)
        for col, control in enumerate(controls):
            groups = sorted({(c.method, c.obstacles) for c in sel if c.control == control})
            labels = [f"{m}\n{n} obst." for m, n in groups]
            for k, e in enumerate(expirations):
                by = {(c.method, c.obstacles): c for c in sel if c.control == control and c.expiration == e}
                xs = [i + width * (k - (len(expirations) - 1) / 2) for i in range(len(groups))]
                rows: list[tuple[int, Callable[[CellSummary], float], Callable[[RunResult], float]]] = [
                    (0, cell_gain, run_gain),
                    (1, cell_delta, run_delta),
                ]
                for row, mean_of, run_value in rows:
                    means = [mean_of(by[g]) if g in by else math.nan for g in groups]
                    lo_hi = [spread(by[g], run_value) if g in by else (math.nan, math.nan) for g in groups]
                    err = [
                        [max(0.0, m - lo) if math.isfinite(lo) else 0.0 for m, (lo, _) in zip(means, lo_hi, strict=True)],
                        [max(0.0, hi - m) if math.isfinite(hi) else 0.0 for m, (_, hi) in zip(means, lo_hi, strict=True)],
                    ]
                    axes[row][col].bar(xs, means, width=width, label=e, yerr=err if per_run else None, capsize=2)
            for row, ylabel in ((0, "average energy gain (%)"), (1, "mean δmax (ticks)")):
                ax = axes[row][col]
                ax.set_xticks(range(len(groups)), labels, fontsize=8)
                ax.set_ylabel(ylabel)
                ax.set_title(f"{control} control, τ = {tau:g} ms — {n_text}", fontsize=9)
                ax.grid(axis="y", alpha=0.3)
            axes[0][col].set_ylim(0, 105)
        spread_text = "; whiskers: min–max over the drives" if per_run else ""
        handles, names = axes[0][0].get_legend_handles_labels()
        fig.legend(handles, names, loc="lower center", ncols=len(expirations), title=f"expiration{spread_text}")
        fig.tight_layout(rect=(0, 0.07, 1, 1))
        path = out / f"gains_tau{tau:g}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

        counts = sorted({c.obstacles for c in sel})
        panels = sorted({(c.control, c.method) for c in sel})
        widest = max((max(c.delta_max_histogram, default=0) for c in sel), default=0)
        fig, axes = plt.subplots(
            len(panels), len(counts), figsize=(max(6.0, 4.2 * len(counts)), 2.8 * len(panels) + 1.0), squeeze=False
        )
        for row, (control, method) in enumerate(panels):
            for col, n in enumerate(counts):
                ax = axes[row][col]
                pooled = 0
                for k, e in enumerate(expirations):
                    cell = next(
                        (c for c in sel if (c.control, c.method, c.obstacles, c.expiration) == (control, method, n, e)),
                        None,
                    )
                    if cell is None or not cell.delta_max_histogram:
                        continue
                    pooled = cell.runs
                    # stems, not bars: a log axis has no zero, and the expirations stand side by side
                    offset = 0.28 * (k - (len(expirations) - 1) / 2)
                    xs = [x + offset for x in cell.delta_max_histogram]
                    ys = list(cell.delta_max_histogram.values())
                    color = f"C{k}"
                    ax.vlines(xs, 0.7, ys, colors=color, linewidth=1.2)
                    ax.plot(xs, ys, "o", color=color, markersize=3, label=e)
                ax.set_yscale("log")
                ax.set_ylim(bottom=0.7)
                ax.grid(axis="y", alpha=0.3)
                ax.set_xlim(-1, widest + 1)
                ax.set_xlabel("δmax (ticks)")
                ax.set_ylabel("windows")
                ax.set_title(
                    f"{control}, {method}, {n} obst.: windows of {pooled} drive{'s' if pooled != 1 else ''} pooled per line",
                    fontsize=8,
                )
        handles, names = axes[0][0].get_legend_handles_labels()
        fig.legend(handles, names, loc="lower center", ncols=max(1, len(expirations)), title="expiration")
        fig.suptitle(f"δmax per window, τ = {tau:g} ms\n(windows on a log axis; max_window caps the right end)", fontsize=10)
        fig.tight_layout(rect=(0, 0.08, 1, 0.95))
        path = out / f"delta_max_hist_tau{tau:g}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written
