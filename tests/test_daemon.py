"""The daemon class on a virtual clock: in-process simulator drivers, a real virtual CAN bus, Rerun read back."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import can
import pytest
from seod_drivers.can_codec import CanCodec, RadarScanEncoder

from seod import resources
from seod.adapters.rrd_reader import entity_paths, read_scalars
from seod.adapters.telemetry import RerunTelemetry
from seod.clock import VirtualClock
from seod.config import CanConfig, DriverRef, load_config
from seod.daemon import Seod
from seod.drivers import RadarObject, RadarScan
from seod.runtime import build_drivers, build_loop

INPROCESS = resources.shipped_config("inprocess.yaml")


def test_inprocess_drive_summary_is_consistent_and_the_rrd_holds_the_series(tmp_path: Path) -> None:
    config = load_config(INPROCESS)
    clock = VirtualClock()
    loop = build_loop(config, clock)
    drivers = build_drivers(config, clock)
    rrd = tmp_path / "run.rrd"
    daemon = Seod.from_drivers(loop, drivers, clock, telemetry=RerunTelemetry(rrd, recording_id="test"))
    daemon.run(duration_s=4.0)
    summary = daemon.summary()
    daemon.close()

    ticks = summary["ticks"]
    assert ticks == pytest.approx(4.0 / config.runtime.tau_s, abs=1)
    energy = summary["energy_j"]
    assert energy["seo"] == pytest.approx(sum(m["seo"] for m in energy["per_model"].values()))
    assert energy["baseline"] == pytest.approx(sum(m["baseline"] for m in energy["per_model"].values()))
    for name, account in energy["per_model"].items():
        assert account["seo"] == pytest.approx(account["compute"] + account["sensor"] + account["radio"]), (
            name
        )
        assert 0.0 < summary["gain"]["per_model"][name] < 1.0
    assert summary["collisions"] == 0 and summary["overruns"] == 0

    delta_max = read_scalars(rrd, "seo/delta_max_ticks")
    assert sorted(delta_max) == list(range(ticks))
    cumulative = read_scalars(rrd, "energy/total/seo")
    assert cumulative[ticks - 1] == pytest.approx(energy["seo"])
    assert "/scene/world/ego" in entity_paths(rrd) and "/camera/image" in entity_paths(rrd)


def test_radar_silence_on_a_real_bus_trips_the_fail_safe(tmp_path: Path) -> None:
    """Radar frames over a virtual CAN bus, then none: after stale_after every model runs at full rate."""
    base = load_config(INPROCESS)
    channel = f"seod-test-{tmp_path.name}"
    pipelines = [
        dataclasses.replace(p, driver="can_radar") if p.subset == "critical" else p for p in base.pipelines
    ]
    config = base.replace(
        pipelines=pipelines,
        can=CanConfig("virtual", channel),
        actuator=DriverRef("sim_actuator"),
        ground_truth=None,
    )
    clock = VirtualClock()
    loop = build_loop(config, clock)
    drivers = build_drivers(config, clock)
    daemon = Seod(loop, radar=drivers.radar, sources=drivers.sources, actuator=drivers.actuator, clock=clock)
    sender = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    encoder = RadarScanEncoder(CanCodec(None))
    stale_after_ticks = round(config.runtime.stale_after_ms / config.runtime.tau_ms)
    decisions = []
    try:
        for tick in range(120):
            if tick < 40:  # an obstacle far ahead: large Δmax, the detectors are gated
                scan = RadarScan(clock.now(), tick, (RadarObject(1, 60.0, 3.0, -11.0, 0.0),), 11.0)
                for msg in encoder.encode(scan, clock.now()):
                    sender.send(msg)
            daemon.step()
            decisions.append((loop.critical_stale, daemon.record.decisions if daemon.record else {}))
            daemon.keeper.keep_time()
    finally:
        sender.shutdown()
        daemon.close()
    fresh = [d for stale, d in decisions[5:40]]
    assert any(d.get("camera") == "gate" for d in fresh), "with a fresh radar state the camera is gated"
    silent = decisions[40 + stale_after_ticks + 1 :]
    assert all(stale for stale, _ in silent)
    assert all(d["camera"] == "compute" for _, d in silent), "stale critical state: full rate"
    assert loop.counters.stale_critical_ticks >= len(silent)


class _SlowActuator:
    """The configured actuator, but one tick's send waits 40 ms and another's computes 40 ms of CPU."""

    def __init__(self, inner: object, wait_at: int, work_at: int) -> None:
        self.inner, self.wait_at, self.work_at, self.calls = inner, wait_at, work_at, 0

    def send(self, command: object) -> None:
        import time

        if self.calls == self.wait_at:
            time.sleep(0.04)
        elif self.calls == self.work_at:
            end = time.thread_time() + 0.04
            while time.thread_time() < end:
                pass
        self.calls += 1
        self.inner.send(command)  # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> object:
        return getattr(self.inner, name)


def test_an_overrun_s_log_line_names_its_phase_and_whether_the_loop_worked_or_waited(
    caplog: pytest.LogCaptureFixture,
) -> None:
    import logging
    import re

    from seod.clock import MonotonicClock

    config = load_config(INPROCESS)
    clock = MonotonicClock()
    loop = build_loop(config, clock)
    drivers = build_drivers(config, clock)
    actuator = _SlowActuator(drivers.actuator, wait_at=5, work_at=15)
    daemon = Seod(loop, radar=drivers.radar, sources=drivers.sources, actuator=actuator, clock=clock)  # type: ignore[arg-type]
    with caplog.at_level(logging.WARNING, logger="seod.daemon"):
        try:
            daemon.run(duration_s=0.6)
        finally:
            daemon.close()
    lines = {int(m.group(1)): m for r in caplog.records
             if (m := re.search(r"tick (\d+) overran .*phases ms: (\w+) ([\d.]+).*loop thread CPU ([\d.]+) ms", r.getMessage()))}  # fmt: skip
    # The log counts ticks from 1: the 6th send is tick 6's.
    assert {6, 16} <= set(lines), [r.getMessage() for r in caplog.records]
    for tick in (6, 16):
        assert lines[tick].group(2) == "actuate" and float(lines[tick].group(3)) >= 40.0
    assert float(lines[6].group(4)) < 25.0, "a tick that slept: little CPU on the loop thread"
    assert float(lines[16].group(4)) >= 40.0, "a tick that computed: its CPU time is the overrun"
