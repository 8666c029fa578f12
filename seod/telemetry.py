"""Telemetry: one Rerun recording per run — timing, decisions, safety, energy and the scene.

Entity paths (all scalars are `rr.Scalars`, on the timelines `tick` (sequence) and `time` (duration)):

    seo/delta_max_ticks           δmax of the current window (ticks)
    seo/delta_max_s               Δmax sampled at a window's start (s; capped at max_window·τ when ∞)
    seo/window_tick               n, the tick inside the window
    seo/stale                     1 when the fail-safe forced δmax = 0
    decision/<model>              the model's decision code (see DECISION_CODES; -1 idle)
    energy/<model>/seo            cumulative SEO energy (J)
    energy/<model>/baseline       cumulative baseline energy (J)
    energy/total/seo, energy/total/baseline, energy/gain
    timing/tick_ms                work time of the tick;  timing/lag_ms: wake-up lateness
    timing/inference_ms/<model>   local inference latency, when it ran
    timing/offload_ms/<model>     offload round trip, when a reply arrived
    safety/h/<j>                  barrier value h per obstacle j (radar order)
    safety/intervention           1 when Ψ changed the controller's steering
    control/steering_rad          Ψ's output;  control/steering_desired_rad: the controller's
    control/throttle, control/brake   the command sent
    scene/road, scene/ego, scene/obstacles   the 2-D scene (world frame, m), when a ground truth exists
    camera/image                  the camera frame, when one was computed or offloaded this tick
    events                        text log: stale critical state, overruns, dropped frames
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import rerun as rr

from seod.scheduler import Decision

DECISION_CODES: dict[str, int] = {d.value: i - 1 for i, d in enumerate(Decision)}  # idle = -1


@dataclass
class TickRecord:
    """What one tick did: the loop's output for telemetry and decision logs."""

    tick: int
    time_s: float
    window: int
    window_tick: int
    delta_max_ticks: int
    new_window: bool
    stale: bool
    decisions: dict[str, str]
    delta_max_s: float | None = None  # set on ticks where a window started
    steering_desired_rad: float = 0.0
    steering_rad: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0
    intervened: bool = False
    barrier_h: list[float] = field(default_factory=list)
    energy_seo_j: dict[str, float] = field(default_factory=dict)  # cumulative
    energy_baseline_j: dict[str, float] = field(default_factory=dict)  # cumulative
    inference_ms: dict[str, float] = field(default_factory=dict)
    offload_ms: dict[str, float] = field(default_factory=dict)
    tick_ms: float = 0.0
    lag_ms: float = 0.0

    # Fields that depend on wall time: a replay comparison ignores them (like openpilot's process replay).
    TIMING_FIELDS = ("tick_ms", "lag_ms", "inference_ms", "offload_ms", "time_s")

    def as_dict(self, *, timing: bool = True) -> dict[str, Any]:
        data = {k: v for k, v in self.__dict__.items()}
        if not timing:
            for key in self.TIMING_FIELDS:
                data.pop(key, None)
        return data


@dataclass(frozen=True)
class Scene:
    """The world for drawing: ego pose, obstacles (x, y, radius), road extent."""

    ego_xy: tuple[float, float]
    ego_yaw: float
    obstacles: Sequence[tuple[float, float, float]]
    road_length_m: float
    road_half_width_m: float


class Telemetry(Protocol):
    def log_tick(
        self, record: TickRecord, scene: Scene | None = None, image: npt.NDArray[np.uint8] | None = None
    ) -> None: ...

    def event(self, tick: int, text: str, level: str = "WARN") -> None: ...

    def close(self) -> None: ...


class NullTelemetry:
    def log_tick(
        self, record: TickRecord, scene: Scene | None = None, image: npt.NDArray[np.uint8] | None = None
    ) -> None:
        pass

    def event(self, tick: int, text: str, level: str = "WARN") -> None:
        pass

    def close(self) -> None:
        pass


@dataclass
class _Series:
    """Rows of one scalar entity not yet sent, and its flush slot among the `batch_ticks`."""

    slot: int
    ticks: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    values: list[float] = field(default_factory=list)


class RerunTelemetry:
    """Logs each tick to a Rerun recording saved to `path` (or streamed, when `path` is None).

    Scalars are buffered and sent column-wise, each series every `batch_ticks` ticks on a slot of its
    own: a per-row `log` costs ~70 µs in the loop, ~25 of them per tick; staggered column sends keep
    the cost per tick low and flat. `close()` sends what is left.
    """

    def __init__(
        self, path: Path | None, *, recording_id: str, app_id: str = "seod", batch_ticks: int = 10
    ) -> None:
        self.stream = rr.RecordingStream(app_id, recording_id=recording_id)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.stream.save(str(path))
        self.batch_ticks = max(1, batch_ticks)
        self._series: dict[str, _Series] = {}
        self._tick = 0
        self._time = 0.0
        self._road_logged = False
        self._obstacles: Sequence[tuple[float, float, float]] | None = None

    def _scalar(self, path: str, value: float) -> None:
        series = self._series.get(path)
        if series is None:
            series = self._series[path] = _Series(slot=len(self._series) % self.batch_ticks)
        series.ticks.append(self._tick)
        series.times.append(self._time)
        series.values.append(float(value))

    def _send(self, path: str, series: _Series) -> None:
        self.stream.send_columns(
            path,
            indexes=[
                rr.TimeColumn("tick", sequence=series.ticks),
                rr.TimeColumn("time", duration=series.times),
            ],
            columns=rr.Scalars.columns(scalars=series.values),
        )
        series.ticks, series.times, series.values = [], [], []

    def _send_due(self) -> None:
        slot = self._tick % self.batch_ticks
        for path, series in self._series.items():
            if series.slot == slot and series.values:
                self._send(path, series)

    def log_tick(
        self, record: TickRecord, scene: Scene | None = None, image: npt.NDArray[np.uint8] | None = None
    ) -> None:
        s = self.stream
        self._tick, self._time = record.tick, record.time_s
        s.set_time("tick", sequence=record.tick)  # for the row-wise logs: scene, image
        s.set_time("time", duration=record.time_s)
        self._scalar("seo/delta_max_ticks", record.delta_max_ticks)
        self._scalar("seo/window_tick", record.window_tick)
        self._scalar("seo/stale", 1.0 if record.stale else 0.0)
        if record.delta_max_s is not None and math.isfinite(record.delta_max_s):
            self._scalar("seo/delta_max_s", record.delta_max_s)
        for model, decision in record.decisions.items():
            self._scalar(f"decision/{model}", DECISION_CODES[decision])
        for model, energy in record.energy_seo_j.items():
            self._scalar(f"energy/{model}/seo", energy)
            self._scalar(f"energy/{model}/baseline", record.energy_baseline_j[model])
        total_seo = sum(record.energy_seo_j.values())
        total_base = sum(record.energy_baseline_j.values())
        self._scalar("energy/total/seo", total_seo)
        self._scalar("energy/total/baseline", total_base)
        if total_base > 0:
            self._scalar("energy/gain", 1.0 - total_seo / total_base)
        self._scalar("timing/tick_ms", record.tick_ms)
        self._scalar("timing/lag_ms", record.lag_ms)
        for model, ms in record.inference_ms.items():
            self._scalar(f"timing/inference_ms/{model}", ms)
        for model, ms in record.offload_ms.items():
            self._scalar(f"timing/offload_ms/{model}", ms)
        for j, h in enumerate(record.barrier_h):
            self._scalar(f"safety/h/{j}", h)
        self._scalar("safety/intervention", 1.0 if record.intervened else 0.0)
        self._scalar("control/steering_rad", record.steering_rad)
        self._scalar("control/steering_desired_rad", record.steering_desired_rad)
        self._scalar("control/throttle", record.throttle)
        self._scalar("control/brake", record.brake)
        if scene is not None:
            self._log_scene(scene)
        if image is not None:
            s.log("camera/image", rr.Image(image))
        self._send_due()

    def _log_scene(self, scene: Scene) -> None:
        s = self.stream
        if not self._road_logged:
            w, length = scene.road_half_width_m, scene.road_length_m
            s.log(
                "scene/road", rr.LineStrips2D([[[0, -w], [length, -w]], [[0, w], [length, w]]]), static=True
            )
            self._road_logged = True
        x, y = scene.ego_xy
        s.log("scene/ego", rr.Boxes2D(centers=[[x, y]], half_sizes=[[2.0, 0.9]]))
        if scene.obstacles and scene.obstacles != self._obstacles:  # static: log when they change
            self._obstacles = scene.obstacles
            s.log(
                "scene/obstacles",
                rr.Points2D(
                    [[ox, oy] for ox, oy, _ in scene.obstacles], radii=[r for *_, r in scene.obstacles]
                ),
            )

    def event(self, tick: int, text: str, level: str = "WARN") -> None:
        self.stream.set_time("tick", sequence=tick)
        self.stream.log("events", rr.TextLog(text, level=level))

    def close(self) -> None:
        for path, series in self._series.items():
            if series.values:
                self._send(path, series)
        self.stream.flush()
        self.stream.disconnect()


def read_scalars(path: Path, entity: str) -> dict[int, float]:
    """Read one scalar series back from a `.rrd` file: tick → value (for tests and tools)."""
    from rerun.chunk import RrdReader

    wanted = "/" + entity.strip("/")
    series: dict[int, float] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if chunk.entity_path != wanted:
            continue
        batch = chunk.to_record_batch()
        ticks = batch.column("tick").to_pylist()
        values = batch.column("Scalars:scalars").to_pylist()
        for t, v in zip(ticks, values, strict=True):
            series[int(t)] = float(v[0] if isinstance(v, list) else v)
    return series


def entity_paths(path: Path) -> Mapping[str, int]:
    """Entity path → number of rows logged, for a `.rrd` file."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.to_record_batch().num_rows
    return counts
