"""The aggregate Θ of Algorithm 1 (SEO.md §5): the latest output of every model, each with its age.

Θ ← aggregate(Θ', Θ''): the controller π never sees a bare output, only a `Timed` value that carries
the capture time of the sensor frame it came from. A gated or offloaded model keeps its last output in
Θ, and the age grows tick by tick until a fresh one arrives — a stale output is used *with its age*
(the controller compensates for the ego motion since capture), never silently as fresh.

Detector outputs (the ONNX models under models/, see models/camera_detector.md and lidar_detector.md)
are per angular sector of the sensor's field of view, vehicle frame (x forward, y left, angles
counter-clockwise from x):

    presence     float32[1, K]  probability that an obstacle is in the sector within the sensor's range
    range_m      float32[1, K]  distance to the nearest obstacle in the sector, metres (meaningful where
                                presence ≥ 0.5)
    bearing_rad  float32[1, K]  its bearing, radians (meaningful where presence ≥ 0.5)
    lane         float32[1, 2]  camera only: ego lateral offset from the lane centre (m, left > 0) and
                                heading relative to the lane (rad, counter-clockwise > 0)

`Detections.from_outputs` validates a model's output dictionary into that form.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float32]
V = TypeVar("V")

PRESENCE_THRESHOLD = 0.5


def kinematic_yaw_rate(
    speed_mps: float, steering_rad: float, l_f_m: float = 2.0, l_r_m: float = 2.0
) -> float:
    """ψ̇ = v·sin β / l_r with β = atan(l_r/(l_f+l_r)·tan δ_f): odometry from the commanded steering
    when the vehicle reports no gyro yaw rate (the kinematic bicycle of SEO.md §3)."""
    beta = math.atan(l_r_m / (l_f_m + l_r_m) * math.tan(steering_rad))
    return speed_mps * math.sin(beta) / l_r_m


def _columns(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(x, y) as float64[N, 2] (np.stack's values without its per-call overhead: this runs every tick)."""
    out = np.empty((x.shape[0], 2))
    out[:, 0] = x
    out[:, 1] = y
    return out


def _stamp(point: tuple[float, float, float, float]) -> float:
    return point[0]


class AggregateError(ValueError):
    """A model output or state update that cannot enter Θ (wrong shape, non-finite, unknown model)."""


def _vector(outputs: Mapping[str, np.ndarray], name: str, model: str, length: int | None) -> FloatArray:
    if name not in outputs:
        raise AggregateError(f"{model}: output {name!r} is missing (have {', '.join(sorted(outputs))})")
    value = np.asarray(outputs[name])
    if value.ndim == 2 and value.shape[0] == 1:
        value = value[0]
    if value.ndim != 1 or (length is not None and value.shape[0] != length):
        want = f"[1, {length if length is not None else 'K'}]"
        raise AggregateError(f"{model}: output {name!r}: expected shape {want}, got {list(value.shape)}")
    if not np.isfinite(value).all():
        raise AggregateError(f"{model}: output {name!r} has non-finite values")
    return value.astype(np.float32, copy=False)


@dataclass(frozen=True)
class Lane:
    """The ego's pose relative to the lane centre line."""

    offset_m: float  # lateral offset of the vehicle's reference point, left of the centre > 0
    heading_rad: float  # vehicle yaw minus lane direction, counter-clockwise > 0


@dataclass(frozen=True)
class Detections:
    """One detector output in the vehicle frame at the capture time of its frame."""

    presence: FloatArray
    range_m: FloatArray
    bearing_rad: FloatArray
    lane: Lane | None = None

    @classmethod
    def from_outputs(cls, outputs: Mapping[str, np.ndarray], model: str = "detector") -> Detections:
        presence = _vector(outputs, "presence", model, None)
        sectors = presence.shape[0]
        range_m = _vector(outputs, "range_m", model, sectors)
        bearing = _vector(outputs, "bearing_rad", model, sectors)
        lane = None
        if "lane" in outputs:
            pair = _vector(outputs, "lane", model, 2)
            lane = Lane(float(pair[0]), float(pair[1]))
        return cls(presence, range_m, bearing, lane)

    @property
    def sectors(self) -> int:
        return int(self.presence.shape[0])

    def obstacles(self, threshold: float = PRESENCE_THRESHOLD) -> npt.NDArray[np.float64]:
        """Detected obstacle points, float64[M, 2] of (x, y) in metres, vehicle frame at capture."""
        hit = self.presence >= threshold
        r = self.range_m[hit].astype(np.float64)
        b = self.bearing_rad[hit].astype(np.float64)
        return _columns(r * np.cos(b), r * np.sin(b))


@dataclass(frozen=True)
class RadarState:
    """Θ'' = the critical state x: (r_j, ξ_j) per obstacle (SEO.md §3 convention) and the ego speed."""

    r_m: tuple[float, ...]
    xi_rad: tuple[float, ...]
    speed_mps: float

    def __post_init__(self) -> None:
        if len(self.r_m) != len(self.xi_rad):
            raise AggregateError(f"radar: {len(self.r_m)} ranges but {len(self.xi_rad)} angles")
        values = (*self.r_m, *self.xi_rad, self.speed_mps)
        if not all(math.isfinite(v) for v in values):
            raise AggregateError("radar: non-finite range, angle or speed")

    def obstacles(self) -> npt.NDArray[np.float64]:
        """Obstacle points (x, y) in the vehicle frame; ξ = ±π is dead ahead, so bearing = ξ − π."""
        r = np.asarray(self.r_m, dtype=np.float64)
        xi = np.asarray(self.xi_rad, dtype=np.float64)
        return _columns(-r * np.cos(xi), -r * np.sin(xi))


@dataclass(frozen=True)
class Motion:
    """Ego motion from a past instant to now, in the vehicle frame of that instant."""

    dx_m: float = 0.0
    dy_m: float = 0.0
    dyaw_rad: float = 0.0

    def to_now(self, points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Points (x, y) fixed in the world, seen from the past frame → seen from the current frame."""
        c, s = math.cos(self.dyaw_rad), math.sin(self.dyaw_rad)
        x = points[:, 0] - self.dx_m
        y = points[:, 1] - self.dy_m
        return _columns(c * x + s * y, -s * x + c * y)


@dataclass(frozen=True)
class Timed(Generic[V]):
    """A value with the capture time of its data, its age at the snapshot and the ego motion since."""

    value: V
    stamp_s: float
    age_s: float
    motion: Motion = field(default_factory=Motion)

    def is_stale(self, limit_s: float) -> bool:
        return self.age_s > limit_s


@dataclass(frozen=True)
class Theta:
    """Θ at one tick: what the controller π may use, every part with its age."""

    now_s: float
    detections: Mapping[str, Timed[Detections]]  # only models that have delivered at least once
    radar: Timed[RadarState] | None
    ego_speed_mps: float
    ego_speed_age_s: float
    missing: tuple[str, ...] = field(default=())  # registered models with no output yet

    def lane(self) -> Timed[Lane] | None:
        """The freshest lane estimate among the detectors that give one (the camera)."""
        best: Timed[Lane] | None = None
        for timed in self.detections.values():
            lane = timed.value.lane
            if lane is not None and (best is None or timed.age_s < best.age_s):
                best = Timed(lane, timed.stamp_s, timed.age_s, timed.motion)
        return best


class Aggregate:
    """Keeps the latest output of each model (by capture stamp) and builds Θ at each tick.

    An update older than the one held (a late offload reply, a replayed frame out of order) is ignored
    and counted in `out_of_order`: the held output is fresher. Updates from a model that was not
    registered are an error, so a misspelt pipeline name cannot vanish silently.
    """

    def __init__(self, models: Iterable[str], *, odometry_horizon_s: float = 10.0) -> None:
        self.models = tuple(models)
        self._latest: dict[str, tuple[Detections, float]] = {}
        self._radar: tuple[RadarState, float] | None = None
        self._speed: tuple[float, float] | None = None
        # Dead-reckoned ego poses (t, x, y, yaw) in an arbitrary odometry frame, oldest first.
        self._track: deque[tuple[float, float, float, float]] = deque()
        self._horizon_s = odometry_horizon_s
        self._last_odometry: tuple[float, float] | None = None  # (speed, yaw rate) of the last update
        # Poses already interpolated on the current track (several outputs share `now` and stamps
        # within a tick); emptied whenever the track or the odometry changes.
        self._poses: dict[float, tuple[float, float, float]] = {}
        self.out_of_order = 0

    def update_model(self, name: str, detections: Detections, stamp_s: float) -> bool:
        """Record `name`'s output for the frame captured at `stamp_s`; False if older than the held one."""
        if name not in self.models:
            raise AggregateError(f"unknown model {name!r}: registered are {', '.join(self.models)}")
        if not math.isfinite(stamp_s):
            raise AggregateError(f"{name}: non-finite stamp {stamp_s}")
        held = self._latest.get(name)
        if held is not None and stamp_s < held[1]:
            self.out_of_order += 1
            return False
        self._latest[name] = (detections, stamp_s)
        return True

    def update_outputs(self, name: str, outputs: Mapping[str, np.ndarray], stamp_s: float) -> bool:
        """Validate a raw ONNX output dictionary and record it (see `Detections.from_outputs`)."""
        return self.update_model(name, Detections.from_outputs(outputs, name), stamp_s)

    def update_radar(self, state: RadarState, stamp_s: float) -> None:
        if self._radar is None or stamp_s >= self._radar[1]:
            self._radar = (state, stamp_s)
            self.update_speed(state.speed_mps, stamp_s)

    def update_speed(self, speed_mps: float, stamp_s: float) -> None:
        if not math.isfinite(speed_mps):
            raise AggregateError(f"ego speed: non-finite value {speed_mps}")
        if self._speed is None or stamp_s >= self._speed[1]:
            self._speed = (speed_mps, stamp_s)

    def update_odometry(self, speed_mps: float, yaw_rate_rps: float | None, stamp_s: float) -> None:
        """Wheel speed and gyro yaw rate (None: not measured, taken as 0): dead reckoning for `Motion`."""
        yaw_rate = 0.0 if yaw_rate_rps is None else yaw_rate_rps
        if not (math.isfinite(speed_mps) and math.isfinite(yaw_rate) and math.isfinite(stamp_s)):
            raise AggregateError(f"odometry: non-finite speed {speed_mps}, yaw rate {yaw_rate} or stamp")
        self.update_speed(speed_mps, stamp_s)
        if not self._track:
            self._poses.clear()
            self._track.append((stamp_s, 0.0, 0.0, 0.0))
        else:
            t, x, y, yaw = self._track[-1]
            dt = stamp_s - t
            if dt <= 0:
                return
            self._poses.clear()
            # The motion over [t, stamp] is the one measured at t (a zero-order hold), midpoint yaw.
            v, w = self._last_odometry if self._last_odometry is not None else (speed_mps, yaw_rate)
            mid = yaw + 0.5 * w * dt
            self._track.append(
                (stamp_s, x + v * dt * math.cos(mid), y + v * dt * math.sin(mid), yaw + w * dt)
            )
            while len(self._track) > 2 and self._track[1][0] < stamp_s - self._horizon_s:
                self._track.popleft()
        self._last_odometry = (speed_mps, yaw_rate)

    def motion_since(self, stamp_s: float, now_s: float) -> Motion:
        """Ego motion from `stamp_s` to `now_s` in the frame at `stamp_s`.

        From the odometry track when there is one (extrapolated at the last speed and yaw rate past its
        ends); otherwise straight ahead at the current speed estimate.
        """
        if not self._track:
            speed = self._speed[0] if self._speed is not None else 0.0
            return Motion(speed * (now_s - stamp_s), 0.0, 0.0)
        x0, y0, yaw0 = self._pose_at(stamp_s)
        x1, y1, yaw1 = self._pose_at(now_s)
        c, s = math.cos(yaw0), math.sin(yaw0)
        dx, dy = x1 - x0, y1 - y0
        return Motion(c * dx + s * dy, -s * dx + c * dy, yaw1 - yaw0)

    def _pose_at(self, t: float) -> tuple[float, float, float]:
        pose = self._poses.get(t)
        if pose is None:
            pose = self._poses[t] = self._interpolate(t)
        return pose

    def _interpolate(self, t: float) -> tuple[float, float, float]:
        first, last = self._track[0], self._track[-1]
        if t <= first[0] or t >= last[0]:
            t0, x, y, yaw = first if t <= first[0] else last
            v, w = self._last_odometry if self._last_odometry is not None else (0.0, 0.0)
            dt = t - t0
            mid = yaw + 0.5 * w * dt
            return x + v * dt * math.cos(mid), y + v * dt * math.sin(mid), yaw + w * dt
        i = bisect.bisect_right(self._track, t, key=_stamp)
        a, b = self._track[i - 1], self._track[i]
        f = (t - a[0]) / (b[0] - a[0])
        return a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]), a[3] + f * (b[3] - a[3])

    def age(self, name: str, now_s: float) -> float:
        """Age of `name`'s held output at `now_s`; infinite if it has none."""
        held = self._latest.get(name)
        return math.inf if held is None else now_s - held[1]

    def snapshot(self, now_s: float) -> Theta:
        detections = {
            name: Timed(det, stamp, now_s - stamp, self.motion_since(stamp, now_s))
            for name, (det, stamp) in self._latest.items()
        }
        radar = None
        if self._radar is not None:
            state, stamp = self._radar
            radar = Timed(state, stamp, now_s - stamp, self.motion_since(stamp, now_s))
        speed, speed_stamp = self._speed if self._speed is not None else (0.0, -math.inf)
        return Theta(
            now_s=now_s,
            detections=detections,
            radar=radar,
            ego_speed_mps=speed,
            ego_speed_age_s=now_s - speed_stamp,
            missing=tuple(m for m in self.models if m not in self._latest),
        )
