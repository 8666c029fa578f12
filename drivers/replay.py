"""Replay of a recording directory as sensor sources: ``replay_radar``, ``replay_camera``,
``replay_lidar``, ``replay_truth``.

Radar scans are decoded from can.log with the same decoder as the live CAN radar; camera, LiDAR and
ground truth come from sensors.mcap — frame for frame what was recorded. Deterministic.

Pacing (option ``pace``):
- ``recorded`` (default): a frame is released once the driver clock has advanced by its recorded
  offset from the start of the recording — real time on a MonotonicClock, as fast as the caller's
  loop on a VirtualClock;
- ``asap``: every `read()` releases the next recorded instant (all frames sharing the next
  timestamp), whatever the clock says.

Option ``timestamps``: ``clock`` (default) restamps frames onto the driver clock (clock start +
recorded offset), ``recorded`` keeps the recorded times. A damaged recording replays up to the
damage; `status()` then reports it in ``errors["damaged_log"]`` and ``detail`` (file and byte offset).
Options: ``recording`` (directory, required), ``pace``, ``timestamps``, ``stale_after_ms`` (how long
without a frame before `status().stale`: for the radar a critical fault, for the others counted in
seod's `source_stale_ticks`).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from seod_drivers.recording import Damage, RecordingReader

from seod.clock import Clock
from seod.config import meta
from seod.drivers import DriverContext, DriverError, DriverKind, DriverSpec, DriverStatus, Frame

log = logging.getLogger(__name__)
Pace = Literal["recorded", "asap"]
Stamps = Literal["clock", "recorded"]


class ReplaySource:
    def __init__(
        self,
        directory: Path | str,
        stream: str,
        clock: Clock,
        pace: Pace = "recorded",
        timestamps: Stamps = "clock",
        stale_after_s: float = 0.1,
        reader: RecordingReader | None = None,
    ) -> None:
        if pace not in ("recorded", "asap") or timestamps not in ("clock", "recorded"):
            raise ValueError(
                f"pace {pace!r} / timestamps {timestamps!r}: expected recorded|asap / clock|recorded"
            )
        self.stream = stream
        self.clock = clock
        self.pace = pace
        self.timestamps = timestamps
        self.stale_after_s = stale_after_s
        self.reader = reader or RecordingReader(directory)
        result = self.reader.read(stream)
        self.frames = result.frames
        self.damage: Damage | None = result.damage
        if self.damage is not None:
            log.warning(
                "replay %s: %s; replaying the %d frames before it", stream, self.damage, len(self.frames)
            )
        self.t0_recorded = self._recording_start()
        self.t0_clock = clock.now()
        self.position = 0
        self._last: float | None = None

    def _recording_start(self) -> float:
        # All streams of a recording share its time origin: the simulator starts at 0.
        return 0.0

    @property
    def finished(self) -> bool:
        return self.position >= len(self.frames)

    def _restamp(self, frame: Frame, t_rec: float) -> Frame:
        if self.timestamps == "recorded":
            return frame
        return dataclasses.replace(frame, timestamp=self.t0_clock + (t_rec - self.t0_recorded))

    def read(self) -> list[Frame]:
        out: list[Frame] = []
        if self.finished:
            return out
        if self.pace == "asap":
            t_next = self.frames[self.position][0]
            while self.position < len(self.frames) and self.frames[self.position][0] == t_next:
                t_rec, frame = self.frames[self.position]
                out.append(self._restamp(frame, t_rec))
                self.position += 1
        else:
            elapsed = self.clock.now() - self.t0_clock
            while self.position < len(self.frames):
                t_rec, frame = self.frames[self.position]
                if t_rec - self.t0_recorded > elapsed + 1e-9:
                    break
                out.append(self._restamp(frame, t_rec))
                self.position += 1
        if out:
            self._last = self.clock.now()
        return out

    def status(self) -> DriverStatus:
        stale = self._last is None or self.clock.now() - self._last > self.stale_after_s
        errors = {"damaged_log": 1} if self.damage is not None else {}
        detail = (
            str(self.damage) if self.damage is not None else ("end of recording" if self.finished else "")
        )
        return DriverStatus(self._last, stale, errors, detail)

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class ReplayOptions:
    """Options of the ``replay_*`` drivers."""

    recording: str | None = field(default=None, metadata=meta(doc="the recording directory (required)"))
    pace: Pace = "recorded"
    timestamps: Stamps = "clock"
    stale_after_ms: float | None = field(default=None, metadata=meta(doc="default: runtime.stale_after_ms"))


def _spec(stream: str) -> DriverSpec[ReplayOptions]:
    def create(context: DriverContext, options: ReplayOptions) -> ReplaySource:
        if not options.recording:
            raise DriverError(
                f"replay_{stream}: driver option 'recording' (a recording directory) is required"
            )
        path = Path(options.recording)
        if not path.is_absolute() and context.config.source.parent.exists():
            path = (context.config.source.parent / path).resolve()
        reader = context.resource(f"replay_reader:{path}", lambda: RecordingReader(path))
        stale_ms = (
            options.stale_after_ms if options.stale_after_ms is not None else context.config.runtime.stale_after_ms
        )
        return ReplaySource(path, stream, context.clock, options.pace, options.timestamps, stale_ms / 1000.0, reader)

    return DriverSpec(DriverKind.RECORDING, ReplayOptions, create)


RADAR = _spec("radar")
CAMERA = _spec("camera")
LIDAR = _spec("lidar")
TRUTH = _spec("truth")
