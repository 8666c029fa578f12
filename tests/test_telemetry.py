"""Rerun telemetry: a real recording written and read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from seod.telemetry import DECISION_CODES, RerunTelemetry, Scene, TickRecord, entity_paths, read_scalars


def record(tick: int) -> TickRecord:
    return TickRecord(
        tick=tick,
        time_s=tick * 0.02,
        window=tick // 4,
        window_tick=tick % 4,
        delta_max_ticks=4,
        new_window=tick % 4 == 0,
        stale=False,
        decisions={"camera": "gate" if tick % 4 < 3 else "compute"},
        delta_max_s=0.09 if tick % 4 == 0 else None,
        barrier_h=[0.1 * tick],
        energy_seo_j={"camera": 0.1 * (tick // 4)},
        energy_baseline_j={"camera": 0.1 * tick},
        tick_ms=0.5,
    )


def test_ticks_are_read_back_from_the_rrd_file(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    telemetry = RerunTelemetry(path, recording_id="test")
    scene = Scene((1.0, 0.0), 0.0, [(80.0, 1.0, 0.5)], 100.0, 3.5)
    for tick in range(8):
        telemetry.log_tick(record(tick), scene, np.zeros((64, 128, 3), np.uint8))
    telemetry.event(3, "radar stale")
    telemetry.close()

    assert read_scalars(path, "seo/delta_max_ticks") == {t: 4.0 for t in range(8)}
    assert read_scalars(path, "seo/delta_max_s") == {0: 0.09, 4: 0.09}
    decisions = read_scalars(path, "decision/camera")
    assert decisions[0] == DECISION_CODES["gate"] and decisions[3] == DECISION_CODES["compute"]
    assert read_scalars(path, "energy/camera/baseline")[7] == 0.1 * 7
    paths = entity_paths(path)
    for entity in (
        "/scene/road",
        "/scene/ego",
        "/scene/obstacles",
        "/camera/image",
        "/events",
        "/safety/h/0",
    ):
        assert entity in paths, entity
