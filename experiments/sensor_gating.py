"""Sensor gating (SEO.md §6): its energy gain per sensor over δmax windows, on the real scheduler."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from seod.config import Config
from seod.energy import EnergyLedger, ModelEnergy
from seod.scheduler import ModelSpec, Scheduler


def sensor_gating_gain(config: Config, pipeline: str, period_ticks: int, windows: Iterable[int]) -> float:
    """Gain of sensor gating for one pipeline's sensor at period δ over a sequence of δmax windows.

    Runs the real scheduler and charges the ledger. As in the protocol, a model at p = τ runs beside
    the sensor (it is not accounted): it keeps each window open until δmax, so in a window of W
    ticks the sensor samples ⌈W/δ⌉ times and is measured and computed once (SEO.md §5–§6). The sensor's
    data sheet is the pipeline's `sensor`; the inference power its platform entry (or the first entry
    for a pipeline without a model, e.g. the radar).
    """
    p = config.pipeline(pipeline)
    sheet = config.sensor_sheets.sensors[p.sensor]
    models = config.platform_profile.models
    power = models.get(p.power_entry) or next(iter(models.values()))
    tau = config.runtime.tau_s
    energy = ModelEnergy(
        power.inference_s, power.power_w, period_ticks * tau, sheet.p_meas_w, sheet.p_mech_w, True
    )
    ledger = EnergyLedger({pipeline: energy})
    specs = [ModelSpec(pipeline, period_ticks, "sensor_gating"), ModelSpec("_pace", 1, "gating")]
    scheduler = Scheduler(specs, tau, max_window=10**6)
    for window in windows:
        delta_s = (window + 0.5) * tau  # δmax = ⌊Δmax/τ⌋ = window

        def delta(d: float = delta_s) -> float:
            return d

        while True:
            plan = scheduler.step(delta)
            ledger.record(pipeline, plan.decisions[pipeline])
            if plan.window_ends:
                break
    return ledger.accounts[pipeline].gain


def sensor_gating_table(
    config: Config, window: int, run_windows: Sequence[int] | None = None
) -> list[dict[str, Any]]:
    """One row per pipeline (its sensor) and period τ, 2τ: the gain at δmax = `window` and over runs."""
    rows = []
    for p in config.pipelines:
        for period in (1, 2):
            rows.append(
                {
                    "sensor": p.name,
                    "period_ticks": period,
                    "window": window,
                    "gain_at_window": sensor_gating_gain(config, p.name, period, [window] * 200),
                    "gain_avg": sensor_gating_gain(config, p.name, period, run_windows)
                    if run_windows
                    else None,
                }
            )
    return rows
