"""seo-eval's figures (issue 20 item 9): gains in % with n and spread, histograms per method and control
on a log axis, legends off the data, titles that say what is pooled. Real drives, figures inspected."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("matplotlib")

from seod_experiments.executors import serial_map
from seod_experiments.grid import EvaluationGrid
from seod_experiments.plots import plot
from seod_experiments.report import summarise
from seod_experiments.runs import run_grid

from seod.config import DEFAULT_CONFIG, load_config


@pytest.fixture(scope="module")
def figures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from matplotlib.figure import Figure

    protocol = EvaluationGrid(
        taus_ms=[20.0], controls=["filtered"], obstacles=[2], methods=["gating", "offloading"],
        expirations=["lipschitz", "path"], runs=2, seed=0,
    )  # fmt: skip
    results = run_grid(protocol, load_config(DEFAULT_CONFIG), serial_map)
    cells = summarise(results)
    saved: dict[str, Any] = {}
    original = Figure.savefig

    def keep(self: Any, path: Any, *args: Any, **kwargs: Any) -> None:
        saved[Path(path).name] = self
        original(self, path, *args, **kwargs)

    out = tmp_path_factory.mktemp("plots")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Figure, "savefig", keep)
        written = plot(cells, out, results)
    assert [p.name for p in written] == ["gains_tau20.png", "delta_max_hist_tau20.png"]
    assert all(p.stat().st_size > 10_000 for p in written)
    return {"cells": cells, **saved}


def test_gains_are_percent_with_n_and_the_spread(figures: dict[str, Any]) -> None:
    fig = figures["gains_tau20.png"]
    gain_ax, delta_ax = fig.axes[0], fig.axes[1]
    assert gain_ax.get_ylabel() == "average energy gain (%)" and gain_ax.get_ylim()[1] > 100
    assert "n = 2 drives per bar" in gain_ax.get_title()
    heights = sorted(round(b.get_height(), 6) for b in gain_ax.patches)
    expected = sorted(round(100 * c.gain["average"], 6) for c in figures["cells"])
    assert heights == expected and max(heights) > 50  # percent, not fractions
    from matplotlib.container import BarContainer

    bars = [c for c in gain_ax.containers if isinstance(c, BarContainer)]
    assert len(bars) == 2 and all(c.errorbar is not None for c in bars)  # one per expiration, whiskered
    assert delta_ax.get_ylabel() == "mean δmax (ticks)"
    assert all(ax.get_legend() is None for ax in fig.axes) and len(fig.legends) == 1  # off the data
    assert "min–max over the drives" in fig.legends[0].get_title().get_text()


def test_histograms_per_method_and_control_on_a_log_axis_say_what_is_pooled(figures: dict[str, Any]) -> None:
    fig = figures["delta_max_hist_tau20.png"]
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == [
        "filtered, gating, 2 obst.: windows of 2 drives pooled per line",
        "filtered, offloading, 2 obst.: windows of 2 drives pooled per line",
    ]
    assert all(ax.get_yscale() == "log" for ax in fig.axes)
    assert all(ax.get_legend() is None for ax in fig.axes) and len(fig.legends) == 1
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["lipschitz", "path"]
