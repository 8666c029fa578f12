"""Telemetry off the loop thread: the writer thread records exactly what the loop thread would have
recorded (read back from real .rrd files), and a full queue drops and counts instead of blocking."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from seod import resources
from seod.adapters.rrd_reader import blueprint_views, entity_paths, read_components, read_scalars
from seod.adapters.telemetry import RerunTelemetry
from seod.clock import VirtualClock
from seod.config import load_config
from seod.daemon import Seod
from seod.records import TickRecord
from seod.runtime import build_drivers, build_loop


def _drive(rrd: Path, threaded: bool, ticks: int = 120) -> None:
    config = load_config(resources.shipped_config("inprocess.yaml"))
    clock = VirtualClock()
    daemon = Seod.from_drivers(
        build_loop(config, clock),
        build_drivers(config, clock),
        clock,
        telemetry=RerunTelemetry(rrd, recording_id="same", threaded=threaded),
    )
    try:
        for _ in range(ticks):
            daemon.step()
            daemon.keeper.keep_time()
        daemon.telemetry.event(ticks, "end of test drive")
    finally:
        daemon.close()


def test_the_writer_thread_records_what_the_loop_thread_recorded(tmp_path: Path) -> None:
    inline, threaded = tmp_path / "inline.rrd", tmp_path / "threaded.rrd"
    _drive(inline, threaded=False)
    _drive(threaded, threaded=True)
    assert blueprint_views(threaded) == blueprint_views(inline)
    paths = entity_paths(inline)
    assert entity_paths(threaded) == paths  # the same entities, the same number of rows each
    assert {
        "/scene/world/ego",
        "/scene/world/decisions",
        "/camera/image",
        "/events",
        "/decision/camera",
    } <= set(paths)
    for entity in (
        "seo/delta_max_ticks",
        "decision/camera",
        "decision/lidar",
        "energy/total/seo",
        "control/steering_rad",
    ):
        assert read_scalars(threaded, entity) == read_scalars(inline, entity), entity
    for entity, component in (
        ("scene/world/ego", "LineStrips2D:strips"),
        ("scene/world/decisions", "Points2D:class_ids"),
        ("events", "TextLog:text"),
    ):
        assert read_components(threaded, entity, component) == read_components(inline, entity, component)


class _SlowWriter(RerunTelemetry):
    """The writer thread blocks on its first tick until released: the queue fills behind it."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.release = threading.Event()
        self.busy = threading.Event()
        super().__init__(*args, **kwargs)

    def _write_tick(self, *args: Any) -> None:
        self.busy.set()
        self.release.wait(10.0)
        super()._write_tick(*args)


def _record(tick: int) -> TickRecord:
    return TickRecord(
        tick=tick, time_s=tick * 0.02, window=0, window_tick=tick, delta_max_ticks=4, new_window=tick == 0,
        stale=False, decisions={"camera": "gate"},
    )  # fmt: skip


def test_a_full_queue_drops_and_counts_and_never_blocks(tmp_path: Path) -> None:
    rrd = tmp_path / "run.rrd"
    telemetry = _SlowWriter(rrd, recording_id="slow", queue_ticks=4)
    telemetry.log_tick(_record(0))
    assert telemetry.busy.wait(10.0)  # the writer holds tick 0; the queue is empty again
    start = time.perf_counter()
    for tick in range(1, 21):
        telemetry.log_tick(_record(tick), image=np.zeros((8, 8, 3), np.uint8))
    assert time.perf_counter() - start < 1.0  # no put waited for the writer
    assert telemetry.dropped == 16  # 4 queued behind the writer, 16 dropped
    telemetry.release.set()
    telemetry.close()
    assert telemetry.stats() == {"written": 5, "dropped": 16, "queued": 0}
    assert sorted(read_scalars(rrd, "seo/window_tick")) == [0, 1, 2, 3, 4]


def test_the_loop_hands_over_a_copy_of_the_image(tmp_path: Path) -> None:
    rrd = tmp_path / "run.rrd"
    telemetry = _SlowWriter(rrd, recording_id="copy")
    image = np.zeros((8, 8, 3), np.uint8)
    telemetry.log_tick(_record(0))
    assert telemetry.busy.wait(10.0)
    telemetry.log_tick(_record(1), image=image)
    image[:] = 255  # the renderer reuses its buffer for the next frame
    telemetry.release.set()
    telemetry.close()
    blobs = read_components(rrd, "camera/image", "Image:buffer")
    assert set(np.asarray(blobs[1][0], dtype=np.uint8).ravel().tolist()) == {0}


def _wait_written(telemetry: RerunTelemetry, n: int, timeout_s: float = 10.0) -> float:
    start = time.perf_counter()
    while telemetry.written < n and time.perf_counter() - start < timeout_s:
        time.sleep(0.005)
    return time.perf_counter() - start


def test_the_writer_works_in_the_loops_slack_time_and_never_starves(tmp_path: Path) -> None:
    telemetry = RerunTelemetry(tmp_path / "run.rrd", recording_id="slack")
    try:
        telemetry.max_hold_s = 30.0
        telemetry.slack(False)  # the loop is working: the record waits
        telemetry.log_tick(_record(0))
        time.sleep(0.3)
        assert telemetry.written == 0
        telemetry.slack(True)  # the loop sleeps: the writer takes it now
        assert _wait_written(telemetry, 1) < 5.0 and telemetry.written == 1
        telemetry.max_hold_s = 0.05
        telemetry.slack(False)  # a loop that never sleeps still gets its recording, late
        telemetry.log_tick(_record(1))
        assert _wait_written(telemetry, 2) < 5.0 and telemetry.written == 2
    finally:
        telemetry.close()
    assert sorted(read_scalars(tmp_path / "run.rrd", "seo/window_tick")) == [0, 1]
