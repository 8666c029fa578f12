"""Driver interface, frame types and the driver registry — all the daemon needs to know about I/O.

A *sensor source* delivers frames; an *actuator sink* takes commands. Both are small protocols, so a
driver is any object with these methods; drivers live in their own package (`seod_drivers`) or in a
third party's, and are found by name through the entry-point group ``seod.drivers``::

    [project.entry-points."seod.drivers"]
    my_radar = "my_pkg.radar:create"      # create(context: DriverContext) -> SensorSource | ActuatorSink

`create_driver(name, context)` looks the name up (explicit `register()` calls first, then entry
points) and calls the factory. A driver declares itself as a `DriverSpec`: its kind (what it talks
to: the in-process simulator, CAN, Zenoh, a recording…), the dataclass of its options and its
factory, which gets the options parsed and checked (`build`: an unknown or mistyped key is a
ConfigError naming the file and the key). A plain callable still works (kind `other`, options as
given). The config names drivers in ``pipelines[].driver``; the factory gets
the whole config, the pipeline, the clock and a per-process resource table (`DriverContext.shared`),
so several drivers can share one CAN bus or one in-process simulator.

Frames are plain dataclasses. Timestamps are seconds on the clock the driver was given (virtual or
monotonic), so the daemon compares them with `clock.now()` directly. Angles follow SEO.md §3:
ξ = atan2(y_v − y_o, x_v − x_o) − yaw wrapped to [−π, π] (±π: the obstacle is dead ahead).
"""

from __future__ import annotations

import enum
import importlib.metadata
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar, runtime_checkable

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from seod.clock import Clock
    from seod.config import Config, PipelineConfig

ENTRY_POINT_GROUP = "seod.drivers"

# --- frames -------------------------------------------------------------------------------------------


def wrap_angle(angle: float) -> float:
    """Wrap to [−π, π]."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def xi_from_relative(x_long: float, y_lat: float) -> float:
    """ξ of SEO.md §3 from an obstacle's position (x forward, y left) in the vehicle frame.

    The vector vehicle − obstacle in the vehicle frame is (−x, −y), so ξ = atan2(−y, −x): an obstacle
    dead ahead gives ±π, one straight behind gives 0.
    """
    return math.atan2(-y_lat, -x_long)


@dataclass(frozen=True)
class RadarObject:
    """One radar track, relative to the vehicle's reference point (x forward, y left)."""

    id: int
    x_m: float  # longitudinal distance
    y_m: float  # lateral distance
    v_rel_x_mps: float  # relative velocity, longitudinal
    v_rel_y_mps: float  # relative velocity, lateral

    @property
    def r(self) -> float:
        """Distance r of SEO.md §3."""
        return math.hypot(self.x_m, self.y_m)

    @property
    def xi(self) -> float:
        """Relative angle ξ of SEO.md §3."""
        return xi_from_relative(self.x_m, self.y_m)

    @property
    def azimuth(self) -> float:
        """Bearing from the vehicle's heading, left positive (the radar's angle)."""
        return math.atan2(self.y_m, self.x_m)

    @property
    def range_rate(self) -> float:
        """Radial relative speed (negative: closing)."""
        r = self.r
        return 0.0 if r == 0.0 else (self.x_m * self.v_rel_x_mps + self.y_m * self.v_rel_y_mps) / r


@dataclass(frozen=True)
class RadarScan:
    """One radar measurement cycle: the object list and the ego speed v."""

    timestamp: float
    seq: int
    objects: tuple[RadarObject, ...]
    ego_speed_mps: float

    @property
    def state(self) -> list[tuple[float, float]]:
        """x = {(r_j, ξ_j)} of SEO.md §3."""
        return [(o.r, o.xi) for o in self.objects]


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """An RGB image, shape (height, width, 3), dtype uint8."""

    timestamp: float
    seq: int
    image: npt.NDArray[np.uint8]

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, CameraFrame)
            and (self.timestamp, self.seq) == (other.timestamp, other.seq)
            and np.array_equal(self.image, other.image)
        )


@dataclass(frozen=True, eq=False)
class LidarFrame:
    """A 2-D range scan: beam k points at angle_min + k·angle_increment (vehicle frame, left positive).

    `ranges` is float32, one entry per beam; a beam without a return reads `range_max`.
    """

    timestamp: float
    seq: int
    ranges: npt.NDArray[np.float32]
    angle_min: float
    angle_increment: float
    range_max: float

    @property
    def angles(self) -> npt.NDArray[np.float64]:
        angles: npt.NDArray[np.float64] = self.angle_min + self.angle_increment * np.arange(
            len(self.ranges), dtype=np.float64
        )
        return angles

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, LidarFrame)
            and (self.timestamp, self.seq, self.angle_min, self.angle_increment, self.range_max)
            == (other.timestamp, other.seq, other.angle_min, other.angle_increment, other.range_max)
            and np.array_equal(self.ranges, other.ranges)
        )


@dataclass(frozen=True)
class ObstacleTruth:
    """A static obstacle (a vertical cylinder) and its exact r, ξ relative to the ego vehicle."""

    id: int
    x_m: float
    y_m: float
    radius_m: float
    r: float
    xi: float


@dataclass(frozen=True)
class GroundTruth:
    """The simulator's exact state at `timestamp` (world frame: x along the road, y left, yaw from x)."""

    timestamp: float
    seq: int
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    steering_rad: float
    obstacles: tuple[ObstacleTruth, ...]
    collided: bool
    off_road: bool
    finished: bool

    @property
    def done(self) -> bool:
        return self.collided or self.off_road or self.finished


Frame = RadarScan | CameraFrame | LidarFrame | GroundTruth


@dataclass(frozen=True)
class ActuatorCommand:
    """Front steering angle δ_f (rad, left positive), throttle and brake in [0, 1]."""

    steering_rad: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0


# --- interfaces -------------------------------------------------------------------------------------


@dataclass
class DriverStatus:
    """Health of a driver: when it last delivered, whether that is too long ago, and error counts.

    The daemon's fail-safe (SEO.md §5) treats the critical state as stale when `stale` is true or the
    critical driver's error count grew since the last tick."""

    last_frame_time: float | None = None
    stale: bool = True
    errors: dict[str, int] = field(default_factory=dict)
    detail: str = ""

    @property
    def error_count(self) -> int:
        return sum(self.errors.values())


@runtime_checkable
class SensorSource(Protocol):
    """A source of frames. `read()` never blocks: it returns the frames that arrived since the last
    call, oldest first (possibly none); the last one is the latest."""

    def read(self) -> Sequence[Frame]: ...

    def status(self) -> DriverStatus: ...

    def close(self) -> None: ...


@runtime_checkable
class ActuatorSink(Protocol):
    """A consumer of actuator commands, sent once per tick. `send` never blocks for long."""

    def send(self, command: ActuatorCommand) -> None: ...

    def status(self) -> DriverStatus: ...

    def close(self) -> None: ...


Driver = SensorSource | ActuatorSink
R = TypeVar("R")
O = TypeVar("O")


@dataclass
class DriverContext:
    """What a driver factory gets: the config, the pipeline it serves (None for actuators), the clock,
    its options (`pipelines[].driver_options`, or the caller's) and a per-process resource table."""

    config: Config
    clock: Clock
    pipeline: PipelineConfig | None = None
    options: dict[str, Any] = field(default_factory=dict)
    shared: dict[str, Any] = field(default_factory=dict)
    options_key: str = "driver_options"  # where `options` sit in the config file, for errors

    def resource(self, key: str, make: Callable[[], R]) -> R:
        """The shared resource `key` (a bus, a simulator…), made on first use."""
        if key not in self.shared:
            self.shared[key] = make()
        value: R = self.shared[key]
        return value

    def for_pipeline(self, pipeline: PipelineConfig) -> DriverContext:
        index = next((i for i, p in enumerate(self.config.pipelines) if p.name == pipeline.name), None)
        key = f"pipelines[{index}].driver_options" if index is not None else "driver_options"
        return DriverContext(self.config, self.clock, pipeline, dict(pipeline.driver_options), self.shared, key)

    def parse_options(self, cls: type[O]) -> O:
        """`options` as the dataclass `cls`; ConfigError (file, key, what was expected) if they don't fit."""
        from seod.config.loader import build

        return build(cls, self.options, file=self.config.source, key=self.options_key)


class DriverKind(enum.Enum):
    """What a driver talks to."""

    SIMULATOR = "simulator"  # the in-process simulated world
    CAN = "can"
    ZENOH = "zenoh"
    RECORDING = "recording"
    MEMORY = "memory"  # nothing outside the process (e.g. a replay's command log)
    OTHER = "other"  # a plain factory that declares nothing


@dataclass(frozen=True)
class NoOptions:
    """The options of a driver that takes none."""


@dataclass(frozen=True)
class DriverSpec(Generic[O]):
    """A driver as it declares itself: its kind, its options dataclass and its factory."""

    kind: DriverKind
    options: type[O]
    create: Callable[[DriverContext, O], Driver]

    def __call__(self, context: DriverContext) -> Driver:
        return self.create(context, context.parse_options(self.options))


DriverFactory = Callable[[DriverContext], Driver]  # a DriverSpec, or a plain callable


class DriverError(RuntimeError):
    """A driver name is unknown or a driver could not be created."""


_REGISTRY: dict[str, DriverFactory] = {}


def register(name: str, factory: DriverFactory) -> None:
    """Register a factory under `name` in this process (tests, embedding); overrides entry points."""
    _REGISTRY[name] = factory


def available() -> list[str]:
    names = set(_REGISTRY)
    names.update(ep.name for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))
    return sorted(names)


def lookup(name: str) -> DriverFactory:
    if name in _REGISTRY:
        return _REGISTRY[name]
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP, name=name):
        try:
            factory = ep.load()
        except Exception as exc:  # a broken plugin must name itself
            raise DriverError(f"driver {name!r} ({ep.value}) failed to load: {exc}") from exc
        if not callable(factory):
            raise DriverError(f"driver {name!r} ({ep.value}) is not callable")
        typed: DriverFactory = factory
        return typed
    raise DriverError(f"unknown driver {name!r}; available: {', '.join(available()) or 'none'}")


def create_driver(name: str, context: DriverContext) -> Driver:
    """Create the driver registered as `name` for `context`."""
    return lookup(name)(context)


def driver_kind(name: str) -> DriverKind:
    """The kind the driver registered as `name` declares (`OTHER` for a plain factory)."""
    factory = lookup(name)
    return factory.kind if isinstance(factory, DriverSpec) else DriverKind.OTHER


def is_kind(name: str, kind: DriverKind) -> bool:
    """Whether the driver registered as `name` is of `kind` (False for an unknown name: creating it
    names the problem)."""
    try:
        return driver_kind(name) is kind
    except DriverError:
        return False
