"""seod, the real-time daemon: SEO.md §5 every τ against the configured drivers.

A small class in the style of openpilot's car daemon: `state_update()` reads the drivers (radar,
camera, LiDAR, ground truth), then the tick itself is `seod.tick.run_tick` — the one sequence
every closed loop runs (state update of the loop, π and Ψ with the command sent to the actuators, the
window logic for Λ') — and `publish()` logs the tick and pets the watchdog; `step()` calls them in that
order. Its drivers, telemetry, notifier and clock are constructor arguments, so tests inject real
in-process buses and replay/evaluation inject a virtual clock.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from seod import strict_json
from seod.clock import Clock, Ratekeeper
from seod.counted_log import due
from seod.drivers import (
    ActuatorSink,
    CameraFrame,
    DriverStatus,
    Frame,
    GroundTruth,
    RadarScan,
    SensorSource,
)
from seod.loop import SeoLoop
from seod.phases import format_phases
from seod.realtime import Realtime
from seod.records import NullTelemetry, RoadGeometry, Scene, Telemetry, TickRecord
from seod.runtime import Drivers
from seod.service import ServiceNotifier, SignalFlags
from seod.tick import run_tick

log = logging.getLogger(__name__)


@dataclass
class DaemonStats:
    ticks: int = 0
    tick_ms: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))  # the most recent ticks
    collisions: int = 0
    off_road: int = 0
    finished: bool = False
    run_s: float = 0.0  # clock seconds the loop ran, from its first tick to its end (0 if it died)
    source_stale_ticks: dict[str, int] = field(default_factory=dict)  # ticks each Λ' sensor was stale


class Seod:
    """One vehicle's SEO runtime. `run()` drives `step()` from the clock until stopped."""

    def __init__(
        self,
        loop: SeoLoop,
        *,
        radar: SensorSource,
        sources: Mapping[str, SensorSource],
        actuator: ActuatorSink,
        clock: Clock,
        telemetry: Telemetry | None = None,
        notifier: ServiceNotifier | None = None,
        ground_truth: SensorSource | None = None,
        road: RoadGeometry | None = None,
    ) -> None:
        self.loop = loop
        self.radar = radar
        self.sources = dict(sources)
        self.actuator = actuator
        self.clock = clock
        self.telemetry: Telemetry = telemetry if telemetry is not None else NullTelemetry()
        self.notifier = notifier
        self.ground_truth = ground_truth
        self.road = road  # for the scene in telemetry; None: not drawn
        self.keeper = Ratekeeper(loop.config.runtime.tau_s, clock)
        self.stats = DaemonStats()
        self._frames: dict[str, Frame] = {}
        self._truth: GroundTruth | None = None
        self._record: TickRecord | None = None
        self._tick_started = clock.now()
        self._radar_errors_seen = 0
        self._was_stale = False
        self._realtime: Realtime | None = None
        self._cpu_mark = (time.process_time(), time.thread_time())
        self.phase_ms: dict[str, float] = {}  # the last tick's wall time per phase (seod.phases)

    @classmethod
    def from_drivers(
        cls,
        loop: SeoLoop,
        drivers: Drivers,
        clock: Clock,
        *,
        telemetry: Telemetry | None = None,
        notifier: ServiceNotifier | None = None,
    ) -> Seod:
        """The daemon over the drivers `seod.runtime.build_drivers` made from the config."""
        return cls(
            loop,
            radar=drivers.radar,
            sources=drivers.sources,
            actuator=drivers.actuator,
            clock=clock,
            telemetry=telemetry,
            notifier=notifier,
            ground_truth=drivers.ground_truth,
            road=drivers.road,
        )

    @property
    def record(self) -> TickRecord | None:
        """What the last tick did."""
        return self._record

    # -- the steps of a tick ------------------------------------------------------------------------------

    def state_update(self) -> tuple[RadarScan | None, bool]:
        """Read every driver; returns the newest radar scan (None: nothing new) and whether the
        critical path reported an error since the last tick."""
        scans = [f for f in self.radar.read() if isinstance(f, RadarScan)]
        radar_status = self.radar.status()
        for name, source in self.sources.items():
            frames = source.read()
            if frames:
                self._frames[name] = frames[-1]
        if self.ground_truth is not None:
            for frame in self.ground_truth.read():
                if isinstance(frame, GroundTruth):
                    self._truth = frame
        # A CAN or decode error on the critical path since the last tick trips the fail-safe (SEO.md §5),
        # and so does the radar driver's own staleness (its `stale_after_ms` option).
        errors = radar_status.error_count
        fault = errors > self._radar_errors_seen or radar_status.stale
        self._radar_errors_seen = errors
        for name, source in self.sources.items():
            if source.status().stale:  # their `stale_after_ms`: how long a frame may be missing
                self.stats.source_stale_ticks[name] = self.stats.source_stale_ticks.get(name, 0) + 1
        return (scans[-1] if scans else None), fault

    def publish(self) -> None:
        record = self._record
        assert record is not None
        record.tick_ms = (self.clock.now() - self._tick_started) * 1000.0
        record.lag_ms = self.keeper.stats.lags_s[-1] * 1000.0 if self.keeper.stats.lags_s else 0.0
        self.stats.tick_ms.append(record.tick_ms)
        scene = None
        if self._truth is not None:
            truth = self._truth
            scene = Scene(
                (truth.x_m, truth.y_m),
                truth.yaw_rad,
                [(o.x_m, o.y_m, o.radius_m) for o in truth.obstacles],
                self.road,
            )
            self.stats.collisions = int(truth.collided)
            self.stats.off_road = int(truth.off_road)
            self.stats.finished = truth.finished
        image = None  # the frame of the first camera pipeline (config order) that was used this tick
        for name, frame in self._frames.items():
            if isinstance(frame, CameraFrame) and record.decisions.get(name) in ("compute", "fallback"):
                image = frame.image
                break
        self.telemetry.log_tick(record, scene, image)
        if record.stale and record.new_window and (record.tick == 0 or not self._was_stale):
            self.telemetry.event(record.tick, "critical state stale: δmax = 0")
        self._was_stale = record.stale
        if self.notifier is not None:
            self.notifier.watchdog(self.clock.now())

    def step(self) -> None:
        self._tick_started = self.clock.now()
        phases = self.loop.phases
        phases.start()
        radar, fault = self.state_update()
        _, self._record = run_tick(
            self.loop, radar, self._frames, self.actuator.send, critical_fault=fault, whole_tick=False
        )
        self.publish()
        phases.lap("telemetry")
        # seod's other threads (telemetry writer, Zenoh, CAN, offload client) since the last tick: the
        # process's CPU time less the loop thread's.
        proc, thread = time.process_time(), time.thread_time()
        other = (proc - self._cpu_mark[0]) - (thread - self._cpu_mark[1])
        self._cpu_mark = (proc, thread)
        self.phase_ms = self.loop.end_tick(other if self.stats.ticks > 0 else 0.0)
        self.stats.ticks += 1

    # -- running -------------------------------------------------------------------------------------

    def run(
        self,
        *,
        duration_s: float | None = None,
        flags: SignalFlags | None = None,
        realtime: Realtime | None = None,
        start_gate: bool = False,
    ) -> None:
        """Tick until `duration_s` of clock time, a stop signal, or the plant says the drive is over.

        `realtime`: the loop thread's real-time settings (seod.realtime), applied here — on the thread
        that runs the loop, after the drivers and sessions have started theirs — and undone at the end.
        `start_gate`: after READY, hold the first tick until `flags.start` (SIGUSR1) or a stop.
        """
        self._realtime = realtime
        if realtime is not None:
            realtime.apply()  # before the gate: locking memory takes seconds on a busy machine
        try:
            if start_gate and not self._wait_at_gate(flags):
                return
            self._run(duration_s, flags, realtime)
        finally:
            if realtime is not None:
                realtime.restore()

    def _wait_at_gate(self, flags: SignalFlags | None) -> bool:
        """READY, then wait for the start signal (watchdog petted); False if a stop came first."""
        if flags is None:
            raise ValueError("a start gate needs the signal flags that open it")
        if self.notifier is not None:
            self.notifier.ready("at the start gate: SIGUSR1 starts the drive")
        log.info("at the start gate: waiting for SIGUSR1")
        while not flags.start.wait(0.1):
            if flags.stop.is_set():
                return False
            if self.notifier is not None:
                self.notifier.watchdog(self.clock.now())
        return not flags.stop.is_set()

    def _run(self, duration_s: float | None, flags: SignalFlags | None, realtime: Realtime | None) -> None:
        # The first deadline is τ after the loop starts, not after construction: the time spent
        # between the two (READY, the real-time settings) is start-up, not an overrun of tick 0.
        self.keeper = Ratekeeper(self.loop.config.runtime.tau_s, self.clock)
        start = self.clock.now()
        if self.notifier is not None:  # READY a second time after a start gate: systemd allows it
            self.notifier.ready(f"running, τ = {self.loop.config.runtime.tau_ms:g} ms")
        last_status = start
        while True:
            self.step()
            if flags is not None and flags.reload.is_set():
                flags.reload.clear()
                log.warning(
                    "SIGHUP: nothing can be reloaded safely mid-drive (models, table and drivers are fixed); restart to apply a new config"
                )
                self.telemetry.event(self.stats.ticks, "SIGHUP ignored: restart to reload")
            if flags is not None and flags.stop.is_set():
                break
            if duration_s is not None and self.clock.now() - start >= duration_s:
                break
            if self._truth is not None and self._truth.done:
                log.info(
                    "plant reports the drive is over (%s)",
                    "collision" if self._truth.collided else "end of road",
                )
                break
            if self.notifier is not None and self.clock.now() - last_status >= 1.0:
                last_status = self.clock.now()
                self.notifier.status(self.status_line())
            if realtime is not None:
                realtime.in_slack(self.keeper.remaining)  # garbage collection only in slack time
            self.telemetry.slack(True)
            overran = self.keeper.keep_time()
            self.telemetry.slack(False)
            if overran:
                overruns = self.keeper.stats.overruns
                self.telemetry.event(
                    self.stats.ticks, f"overrun at tick {self.stats.ticks} ({format_phases(self.phase_ms)} ms)"
                )
                if due(overruns, every=100):  # rate-limited: a slow machine must not flood the log
                    # The loop thread's CPU time beside the wall time: far less means it waited (the GIL,
                    # a lock, a blocking call, or a CPU taken away), not that it worked.
                    cpu = self.loop.phases.tick_cpu_ms
                    log.warning(
                        "tick %d overran τ (%d overruns so far; lag %.2f ms; phases ms: %s; loop thread CPU %.2f ms)",
                        self.stats.ticks,
                        overruns,
                        self.keeper.stats.lags_s[-1] * 1e3 if self.keeper.stats.lags_s else 0.0,
                        format_phases(self.phase_ms),
                        cpu[-1] if cpu else 0.0,
                    )
        self.stats.run_s = self.clock.now() - start  # once, at the end: not another clock read per tick
        if self.notifier is not None:
            self.notifier.stopping()

    def status_line(self) -> str:
        gain = self.loop.ledger.gain
        return f"tick {self.stats.ticks}, gain {gain:.1%}, overruns {self.keeper.stats.overruns}"

    def summary(self) -> dict[str, Any]:
        radar = self.radar.status()
        critical = self.loop.config.critical[0].name  # the config's name for the radar pipeline
        statuses: dict[str, DriverStatus] = {n: s.status() for n, s in self.sources.items()}
        summary: dict[str, Any] = self.loop.summary()
        summary.update(
            {
                "ticks": self.stats.ticks,
                "run_s": self.stats.run_s,
                "overruns": self.keeper.stats.overruns,
                "tick_jitter_p50_ms": self.keeper.stats.percentile_ms(50),
                "tick_jitter_p99_ms": self.keeper.stats.percentile_ms(99),
                "tick_work_p99_ms": _percentile(self.stats.tick_ms, 99),
                "collisions": self.stats.collisions,
                "off_road": self.stats.off_road,
                "finished": self.stats.finished,
                "driver_errors": {critical: radar.errors, **{n: s.errors for n, s in statuses.items()}},
                "source_stale_ticks": dict(self.stats.source_stale_ticks),
                "telemetry": getattr(self.telemetry, "stats", lambda: {})(),
                "realtime": (
                    dict(self._realtime.report) | {"gc_collections_in_slack": str(self._realtime.collections)}
                    if self._realtime is not None
                    else {"applied": "no"}
                ),
            }
        )
        return summary

    def close(self) -> None:
        self.telemetry.close()
        drivers: list[SensorSource | ActuatorSink] = [self.radar, *self.sources.values(), self.actuator]
        for driver in drivers:
            try:
                driver.close()
            except Exception:  # closing must not hide the summary
                log.exception("closing a driver failed")
        if self.ground_truth is not None:
            self.ground_truth.close()


def _percentile(values: Iterable[float], q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


def write_summary(path: Path, summary: Mapping[str, Any]) -> None:
    """Write atomically, so a reader never sees half a summary (SIGTERM mid-write)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(strict_json.dumps(summary, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)



def _pct(fraction: Any) -> str:
    return f"{100.0 * fraction:.1f} %" if isinstance(fraction, (int, float)) and math.isfinite(fraction) else "—"


def format_summary(summary: Mapping[str, Any]) -> str:
    """The summary as a small table for a terminal."""
    energy = summary["energy_j"]
    gains = summary["gain"]
    lines = [
        f"ticks {summary['ticks']}, overruns {summary.get('overruns', 0)}, "
        f"jitter p99 {summary.get('tick_jitter_p99_ms', 0.0):.2f} ms, "
        f"stale critical ticks {summary['stale_critical_ticks']}, filter interventions {summary['filter_interventions']}",
        f"offloads {summary['offloads']} (accepted {summary['accepted_offloads']}, fallbacks {summary['fallbacks']}"
        + (
            ": " + ", ".join(f"{k} {v}" for k, v in summary["fallback_reasons"].items())
            if summary.get("fallback_reasons")
            else ""
        )
        + f"), collisions {summary.get('collisions', 0)}",
        f"{'model':<10}{'baseline J':>12}{'SEO J':>10}{'gain':>8}",
    ]
    for name, account in energy["per_model"].items():
        lines.append(
            f"{name:<10}{account['baseline']:>12.3f}{account['seo']:>10.3f}{_pct(gains['per_model'][name]):>8}"
        )
    lines.append(
        f"{'combined':<10}{energy['baseline']:>12.3f}{energy['seo']:>10.3f}{_pct(gains['combined']):>8}"
    )
    if "net_gain" in summary:
        net = summary["net_gain"]
        cpu = summary.get("runtime_cpu_s", {})
        lines.append(
            f"runtime overhead {summary['overhead_j']:.3f} J (baseline's {summary['baseline_overhead_j']:.3f} J; "
            f"{cpu.get('seo', 0.0):.2f} CPU s at {cpu.get('cpu_power_w', 0.0):g} W), "
            f"net gain {net['combined']:.1%} (gross {gains['combined']:.1%})"
        )
    return "\n".join(lines)
