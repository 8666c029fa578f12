"""The protocol's plots (PNG, matplotlib — the `eval` extra): gains, mean δmax and δmax histograms."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from seod_experiments.grid import EXPIRATIONS
from seod_experiments.report import CellSummary


def plot(cells: Sequence[CellSummary], out: Path) -> list[Path]:
    """PNG plots per τ: average gain and mean δmax per cell with the expirations side by side; δmax
    histograms per obstacle count and expiration (filtered control)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    expirations = [e for e in EXPIRATIONS if any(c.expiration == e for c in cells)]
    width = 0.8 / max(1, len(expirations))
    for tau in sorted({c.tau_ms for c in cells}):
        sel = [c for c in cells if c.tau_ms == tau]
        controls = sorted({c.control for c in sel})
        fig, axes = plt.subplots(2, len(controls), figsize=(6 * len(controls), 7), squeeze=False)
        for col, control in enumerate(controls):
            groups = sorted({(c.method, c.obstacles) for c in sel if c.control == control})
            labels = [f"{m}\n{n} obst." for m, n in groups]
            for k, e in enumerate(expirations):
                by = {(c.method, c.obstacles): c for c in sel if c.control == control and c.expiration == e}
                xs = [i + width * (k - (len(expirations) - 1) / 2) for i in range(len(groups))]
                gains = [by[g].gain.get("average", math.nan) if g in by else math.nan for g in groups]
                deltas = [by[g].mean_delta_max if g in by else math.nan for g in groups]
                axes[0][col].bar(xs, gains, width=width, label=e)
                axes[1][col].bar(xs, deltas, width=width, label=e)
            for row, ylabel in ((0, "average energy gain"), (1, "mean δmax (ticks)")):
                ax = axes[row][col]
                ax.set_xticks(range(len(groups)), labels, fontsize=8)
                ax.set_ylabel(ylabel)
                ax.set_title(f"{control}, τ = {tau:g} ms")
                ax.legend(fontsize=8, ncols=len(expirations))
            axes[0][col].set_ylim(0, 1.15)
        fig.tight_layout()
        path = out / f"gains_tau{tau:g}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

        counts = sorted({c.obstacles for c in sel})
        widest = max((max(c.delta_max_histogram, default=0) for c in sel), default=0)
        fig, axes = plt.subplots(
            len(expirations), len(counts), figsize=(4 * len(counts), 3 * len(expirations)), squeeze=False
        )
        for row, e in enumerate(expirations):
            for col, n in enumerate(counts):
                ax = axes[row][col]
                hist: Counter[int] = Counter()
                for c in sel:
                    if c.obstacles == n and c.control == "filtered" and c.expiration == e:
                        hist.update(c.delta_max_histogram)
                if hist:
                    ax.bar(list(hist), list(hist.values()), width=0.9)
                ax.set_xlim(-1, widest + 1)
                ax.set_xlabel("δmax (ticks)")
                ax.set_ylabel("windows")
                ax.set_title(f"{e}: {n} obstacles, τ = {tau:g} ms", fontsize=9)
        fig.tight_layout()
        path = out / f"delta_max_hist_tau{tau:g}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written
