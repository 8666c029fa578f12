"""What a tick produced, and what telemetry is given: plain data, no I/O.

`TickRecord` is the loop's output of one tick (decision logs, telemetry, replay comparisons), `Scene`
and `RoadGeometry` the world for drawing it; `Telemetry` is the port a writer implements (the Rerun
writer is `seod.adapters.telemetry.RerunTelemetry`), `NullTelemetry` the writer that writes nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class RoadGeometry:
    """The road and the ego body, for drawing the scene true to size (from the scenario)."""

    length_m: float
    width_m: float
    lanes: int = 1
    vehicle_length_m: float = 4.6
    vehicle_width_m: float = 1.8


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
    # How each offload concluded on this tick (discrete: a replay compares them exactly): "accepted" (the
    # reply was used), "rejected" (a reply in time whose outputs Θ refused: run locally) or "fallback"
    # (no usable reply), and for "fallback" why (seod.offload.policy.FallbackReason's value).
    offload_outcomes: dict[str, str] = field(default_factory=dict)
    fallback_reasons: dict[str, str] = field(default_factory=dict)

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
    """The world for drawing: ego pose, obstacles (x, y, radius) and, when known, the road."""

    ego_xy: tuple[float, float]
    ego_yaw: float
    obstacles: Sequence[tuple[float, float, float]]
    road: RoadGeometry | None = None


class Telemetry(Protocol):
    def log_tick(
        self, record: TickRecord, scene: Scene | None = None, image: npt.NDArray[np.uint8] | None = None
    ) -> None: ...

    def event(self, tick: int, text: str, level: str = "WARN") -> None: ...

    def slack(self, idle: bool) -> None:
        """The loop is sleeping (`idle`) or working: background writers do their work in its slack time."""
        ...

    def close(self) -> None: ...


class NullTelemetry:
    def log_tick(
        self, record: TickRecord, scene: Scene | None = None, image: npt.NDArray[np.uint8] | None = None
    ) -> None:
        pass

    def event(self, tick: int, text: str, level: str = "WARN") -> None:
        pass

    def slack(self, idle: bool) -> None:
        pass

    def close(self) -> None:
        pass
