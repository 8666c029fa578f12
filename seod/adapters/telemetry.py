"""Telemetry: one Rerun recording per run — timing, decisions, safety, energy and the scene.

Entity paths (all scalars are `rr.Scalars`, on the timelines `tick` (sequence) and `time` (duration)):

    seo/delta_max_ticks           δmax of the current window (ticks)
    seo/delta_max_s               Δmax sampled at a window's start (s; capped at max_window·τ when ∞)
    seo/window_tick               n, the tick inside the window
    seo/stale                     1 when the fail-safe forced δmax = 0; also a state lane: fresh / stale
    decision/<model>              the model's decision code (DECISION_CODES; labels in the annotation context)
                                  and a state lane (`rr.StateChange`, sent when it changes): the decision
                                  on the model's latest frame, named and coloured (idle ticks continue it)
    energy/<model>/seo            cumulative SEO energy (J)
    energy/<model>/baseline       cumulative baseline energy (J)
    energy/total/seo, energy/total/baseline;  energy/gain: 1 − SEO/baseline so far
    timing/tick_ms                work time of the tick;  timing/lag_ms: wake-up lateness
    timing/inference_ms/<model>   local inference latency, when it ran
    timing/offload_ms/<model>     offload round trip, when a reply arrived
    safety/h/<j>                  barrier value h per obstacle j (radar order)
    safety/intervention           1 when Ψ changed the controller's steering; a state lane: passed / intervened
    control/steering_rad          Ψ's output;  control/steering_desired_rad: the controller's
    control/throttle, control/brake   the command sent
    scene/world/road              road edges, lane lines and the finish line, true to size (static)
    scene/world/ego               the vehicle's body outline, rotated by its yaw
    scene/world/obstacles         obstacles as discs of their true radius
    scene/world/decisions         one marker per model, beside the road level with the ego, coloured
                                  by its decision; scene/world/decision_labels: its label, in white
    camera/image                  the camera frame, when one was computed or offloaded this tick
    events                        text log: stale critical state, overruns, dropped frames

`scene/world` is in the world frame (x along the road, y to the left, metres); its transform, logged
every tick, shifts it by the ego's x (the view follows the ego) and flips y for the 2-D view, whose y
axis points down, so the picture is not mirrored. Every recording carries a default blueprint
(`seod.adapters.telemetry_layout.blueprint`: the decisions as state lanes, then one panel per unit,
each legend in a corner the data leave free or none; a model keeps one hue in every panel) and, at the
root, the annotation context that names and colours the decision codes. The codes are fixed here, not
derived from the enum's order: a recording keeps its meaning when `Decision` is reordered or extended.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

from seod.adapters.telemetry_layout import DECISION_CODES as DECISION_CODES
from seod.adapters.telemetry_layout import (
    DECISION_COLORS,
    FLAG_COLORS,
    FLAG_STATES,
    blueprint,
    decision_annotations,
    decision_legend,
    series_color,
    series_name,
)
from seod.records import RoadGeometry, Scene, TickRecord
from seod.scheduler import Decision

log = logging.getLogger(__name__)

@dataclass
class _Series:
    """Rows of one scalar entity not yet sent, and its flush slot among the `batch_ticks`."""

    slot: int
    ticks: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)  # floats (Scalars) or state names (StateChange)
    state: bool = False
    last: Any = None  # a state series keeps only changes


def _warm_up(batch_ticks: int) -> None:
    """Run the writer's code once on a throwaway in-memory stream, before the loop's first tick: the
    first use of each Rerun archetype builds its Arrow types (tens of ms, holding the GIL), which the
    writer would otherwise do during the loop's first ticks (an overrun at tick 1 beside two hogs)."""
    scratch = RerunTelemetry(None, recording_id="seod-warm-up", batch_ticks=batch_ticks, threaded=False)
    image = np.zeros((4, 4, 3), np.uint8)
    for tick in range(batch_ticks + 1):
        record = TickRecord(
            tick=tick, time_s=0.02 * tick, window=0, window_tick=tick, delta_max_ticks=4,
            new_window=tick == 0, stale=tick == 1, decisions={"warm-up": "gate" if tick else "compute"},
            delta_max_s=0.1, barrier_h=[0.1], energy_seo_j={"warm-up": 0.0},
            energy_baseline_j={"warm-up": 0.0}, inference_ms={"warm-up": 0.1}, offload_ms={"warm-up": 0.1},
        )  # fmt: skip
        scene = Scene((0.0, 0.0), 0.0, [(10.0, 0.0, 1.0)], RoadGeometry(100.0, 10.5, lanes=3))
        scratch._write_tick(record, scene, image)
    scratch._write_event(0, "warm-up", "WARN")
    scratch.close()


class RerunTelemetry:
    """Logs each tick to a Rerun recording saved to `path` (or streamed, when `path` is None).

    Off the loop thread (`threaded`, the default): `log_tick` and `event` only put the tick's record on
    a bounded queue (`queue_ticks`) and return; a writer thread turns the records into Rerun calls. A
    full queue drops the tick and counts it (`dropped`): the loop never waits for the recording. The
    records handed over are not touched again by the loop (a camera image is copied).

    Scalars are buffered and sent column-wise, each series every `batch_ticks` ticks on a slot of its
    own: a per-row `log` costs ~70 µs, ~25 of them per tick; staggered column sends keep the cost per
    tick low and flat. `close()` drains the queue, sends what is left and stops the writer.
    """

    def __init__(
        self,
        path: Path | None,
        *,
        recording_id: str,
        app_id: str = "seod",
        batch_ticks: int = 10,
        layout: rrb.Blueprint | None = None,
        threaded: bool = True,
        queue_ticks: int = 512,
        warm_up: bool = True,
    ) -> None:
        if threaded and warm_up:
            _warm_up(batch_ticks)
        self.stream = rr.RecordingStream(app_id, recording_id=recording_id)
        default_blueprint = layout if layout is not None else blueprint()
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.stream.save(str(path), default_blueprint=default_blueprint)
        else:
            self.stream.send_blueprint(default_blueprint)
        self.batch_ticks = max(1, batch_ticks)
        self._series: dict[str, _Series] = {}
        self._models: list[str] = []  # in order of appearance: their colours
        self._tick = 0
        self._time = 0.0
        self._road: RoadGeometry | None = None
        self._obstacles: Sequence[tuple[float, float, float]] | None = None
        self.stream.log("/", decision_annotations(), static=True)
        self.stream.log("legend", decision_legend(), static=True)
        self.dropped = 0  # ticks (and events) the writer could not take: the queue was full
        self.written = 0
        self.error: BaseException | None = None  # the writer's failure, if any (logged once)
        self._queue: queue.Queue[tuple[Any, ...] | None] | None = None
        self._writer: threading.Thread | None = None
        self._closed = False
        # Set while the loop sleeps (`slack`): the writer takes a record only then, or after
        # `max_hold_s` at most, so it never contends for the GIL with a working loop thread and a loop
        # that is always busy still gets its recording. Set by default: a caller that never reports
        # its slack (replay, tests) is not slowed down.
        self._loop_idle = threading.Event()
        self._loop_idle.set()
        self.max_hold_s = 0.05
        if threaded:
            self._queue = queue.Queue(maxsize=max(1, queue_ticks))
            self._writer = threading.Thread(target=self._write_loop, name="seod-telemetry", daemon=True)
            self._writer.start()

    # -- the loop's side ---------------------------------------------------------------------------------

    def log_tick(
        self, record: TickRecord, scene: Scene | None = None, image: npt.NDArray[np.uint8] | None = None
    ) -> None:
        if self._queue is None:
            self._write_tick(record, scene, image)
            return
        self._put(("tick", record, scene, None if image is None else image.copy()))

    def event(self, tick: int, text: str, level: str = "WARN") -> None:
        if self._queue is None:
            self._write_event(tick, text, level)
            return
        self._put(("event", tick, text, level))

    def slack(self, idle: bool) -> None:
        if idle:
            self._loop_idle.set()
        else:
            self._loop_idle.clear()

    def _put(self, item: tuple[Any, ...]) -> None:
        if self._closed or self.error is not None:
            self.dropped += 1
            return
        assert self._queue is not None
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def stats(self) -> dict[str, int]:
        """What the recording kept and lost (for the summary)."""
        return {
            "written": self.written,
            "dropped": self.dropped,
            "queued": self._queue.qsize() if self._queue else 0,
        }

    # -- the writer's side -------------------------------------------------------------------------------

    def _write_loop(self) -> None:
        assert self._queue is not None
        q = self._queue
        while True:
            item = q.get()
            if item is None:
                return
            self._loop_idle.wait(self.max_hold_s)
            try:
                if item[0] == "tick":
                    self._write_tick(item[1], item[2], item[3])
                else:
                    self._write_event(item[1], item[2], item[3])
            except Exception as exc:  # a broken recording must not take the loop down: stop writing
                self.error = exc
                log.exception("telemetry writer failed; the rest of the run is not recorded")
                return
            # Hand the GIL over between records: a loop thread waking for its tick gets it now, not at
            # the end of the switch interval.
            time.sleep(0)

    def _scalar(self, path: str, value: float, *, stepped: bool = False) -> None:
        series = self._series.get(path)
        if series is None:
            series = self._series[path] = _Series(slot=len(self._series) % self.batch_ticks)
            mode = rr.components.InterpolationMode.StepAfter if stepped else None
            color = series_color(path, self._models)
            style = rr.SeriesLines(
                names=series_name(path), interpolation_mode=mode, colors=None if color is None else [color]
            )
            self.stream.log(path, style, static=True)
        series.ticks.append(self._tick)
        series.times.append(self._time)
        series.values.append(float(value))

    def _state(self, path: str, state: str, colors: Mapping[str, tuple[int, int, int]]) -> None:
        """A lane of the state timeline: `state` from this tick on (sent only when it changes)."""
        key = path + "#state"
        series = self._series.get(key)
        if series is None:
            series = self._series[key] = _Series(slot=len(self._series) % self.batch_ticks, state=True)
            self.stream.log(
                path,
                rr.StateConfiguration(values=list(colors), labels=list(colors), colors=list(colors.values())),
                static=True,
            )
        if state != series.last:
            series.last = state
            series.ticks.append(self._tick)
            series.times.append(self._time)
            series.values.append(state)

    def _send(self, key: str, series: _Series) -> None:
        path, _, _ = key.partition("#")
        columns = (
            rr.StateChange.columns(state=series.values)
            if series.state
            else rr.Scalars.columns(scalars=series.values)
        )
        self.stream.send_columns(
            path,
            indexes=[
                rr.TimeColumn("tick", sequence=series.ticks),
                rr.TimeColumn("time", duration=series.times),
            ],
            columns=columns,
        )
        series.ticks, series.times, series.values = [], [], []

    def _send_due(self) -> None:
        slot = self._tick % self.batch_ticks
        for path, series in self._series.items():
            if series.slot == slot and series.values:
                self._send(path, series)

    def _write_tick(
        self, record: TickRecord, scene: Scene | None, image: npt.NDArray[np.uint8] | None
    ) -> None:
        s = self.stream
        self.written += 1
        self._tick, self._time = record.tick, record.time_s
        s.set_time("tick", sequence=record.tick)  # for the row-wise logs: scene, image
        s.set_time("time", duration=record.time_s)
        self._scalar("seo/delta_max_ticks", record.delta_max_ticks, stepped=True)
        self._scalar("seo/window_tick", record.window_tick, stepped=True)
        self._scalar("seo/stale", 1.0 if record.stale else 0.0, stepped=True)
        if record.delta_max_s is not None and math.isfinite(record.delta_max_s):
            self._scalar("seo/delta_max_s", record.delta_max_s, stepped=True)
        self._models.extend(m for m in record.decisions if m not in self._models)
        for model, decision in record.decisions.items():
            self._scalar(f"decision/{model}", DECISION_CODES[decision], stepped=True)
            if decision != Decision.IDLE.value or f"decision/{model}#state" not in self._series:
                # the lane shows what the model did with its latest frame: a tick with no frame due
                # (idle) continues it, or a 40 ms sensor's lane would flicker at every 20 ms tick
                self._state(f"decision/{model}", decision, DECISION_COLORS)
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
        self._scalar("safety/intervention", 1.0 if record.intervened else 0.0, stepped=True)
        for path, flag in (("seo/stale", record.stale), ("safety/intervention", record.intervened)):
            self._state(path, FLAG_STATES[path][flag], FLAG_COLORS)
        self._scalar("control/steering_rad", record.steering_rad)
        self._scalar("control/steering_desired_rad", record.steering_desired_rad)
        self._scalar("control/throttle", record.throttle)
        self._scalar("control/brake", record.brake)
        if scene is not None:
            self._log_scene(scene, record.decisions)
        if image is not None:
            s.log("camera/image", rr.Image(image))
        self._send_due()

    def _log_road(self, road: RoadGeometry) -> None:
        half, length = road.width_m / 2.0, road.length_m
        lane_ys = [-half + k * road.width_m / road.lanes for k in range(1, road.lanes)]
        self.stream.log(
            "scene/world/road",
            rr.LineStrips2D(
                [[[0.0, -half], [length, -half]], [[0.0, half], [length, half]]]
                + [[[0.0, y], [length, y]] for y in lane_ys]
                + [[[length, -half], [length, half]]],
                radii=[0.12, 0.12] + [0.04] * len(lane_ys) + [0.25],
                colors=[(230, 230, 230)] * 2 + [(150, 150, 150)] * len(lane_ys) + [(240, 240, 240)],
            ),
            static=True,
        )

    def _log_scene(self, scene: Scene, decisions: Mapping[str, str]) -> None:
        s = self.stream
        road = scene.road
        if road is not None and road != self._road:
            self._log_road(road)
            self._road = road
        half_l = (road.vehicle_length_m if road else 4.6) / 2.0
        half_w = (road.vehicle_width_m if road else 1.8) / 2.0
        x, y = scene.ego_xy
        # The view follows the ego: the world shifted by its x (and y flipped: the view's y points down).
        # (one transform with both: a temporal translation beside a static scale loses the flip)
        s.log("scene/world", rr.Transform3D(translation=[-x, 0.0, 0.0], scale=[1.0, -1.0, 1.0]))
        c, sn = math.cos(scene.ego_yaw), math.sin(scene.ego_yaw)
        corners = [
            (half_l, half_w),
            (-half_l, half_w),
            (-half_l, -half_w),
            (half_l, -half_w),
            (half_l, half_w),
        ]
        outline = [[x + dx * c - dy * sn, y + dx * sn + dy * c] for dx, dy in corners]
        nose = [[x, y], [x + half_l * c, y + half_l * sn]]
        s.log(
            "scene/world/ego",
            rr.LineStrips2D([outline, nose], radii=0.08, colors=(90, 200, 250)),
        )
        if decisions:
            # One marker per model beside the road (left of it), level with the ego: coloured and
            # labelled by the decision through the annotation context, clear of the ego and obstacles.
            # The label is a white point of its own: a label takes its point's colour, and the
            # decision colours read poorly on the viewer's grey label box.
            names = list(decisions)
            base = (road.width_m / 2.0 if road else 5.0) + 2.0
            spots = [[x - 10.0 + 14.0 * k, base] for k in range(len(names))]
            labels = [f"{n}: {decisions[n]}" for n in names]
            s.log(
                "scene/world/decisions",
                rr.Points2D(
                    spots,
                    radii=0.6,
                    class_ids=[DECISION_CODES[decisions[n]] for n in names],
                    labels=labels,  # on hover; shown, they would be drawn in the marker's colour
                    show_labels=False,
                ),
            )
            s.log(
                "scene/world/decision_labels",
                rr.Points2D(spots, radii=0.01, colors=(235, 235, 235), labels=labels, show_labels=True),
            )
        if scene.obstacles and scene.obstacles != self._obstacles:  # static: log when they change
            self._obstacles = scene.obstacles
            s.log(
                "scene/world/obstacles",
                rr.Points2D(
                    [[ox, oy] for ox, oy, _ in scene.obstacles],
                    radii=[r for *_, r in scene.obstacles],
                    colors=(235, 80, 60),
                ),
            )

    def _write_event(self, tick: int, text: str, level: str) -> None:
        self.stream.set_time("tick", sequence=tick)
        self.stream.log("events", rr.TextLog(text, level=level))

    def close(self, timeout_s: float = 10.0) -> None:
        """Drain the queue (the writer takes what is left), send the buffered columns, flush."""
        if self._closed:
            return
        self._closed = True
        if self._writer is not None and self._queue is not None:
            with contextlib.suppress(queue.Full):  # the writer is stuck or gone: join below times out
                self._queue.put(None, timeout=timeout_s)  # after every record already queued
            self._writer.join(timeout_s)
            if self._writer.is_alive():
                log.error(
                    "telemetry writer did not finish within %.0f s; the recording may be cut", timeout_s
                )
                return
        for path, series in self._series.items():
            if series.values:
                self._send(path, series)
        self.stream.flush()
        self.stream.disconnect()
