"""The simulator as in-process drivers: ``sim_radar``, ``sim_camera``, ``sim_lidar``, ``sim_truth``
(sources) and ``sim_actuator`` (sink), all sharing one `SimWorld` per process.

The world advances lazily to the driver clock, from the first read or send on (the start-up before
it is not driven): every `read()`/`send()` first steps the simulator in
fixed steps of `dt` until it has caught up with `clock.now()` (so on a VirtualClock it runs as fast
as the daemon loop, on a MonotonicClock in real time). Frame timestamps are on the driver clock.
Until an actuator command arrives the built-in ground-truth policy drives (``autopilot``), so a
daemon without an actuator pipeline still gets a moving vehicle.

Options (`SimOptions`; the first driver created in a process sets up the world): ``scenario`` (path
or name; default: config `scenario:`, else straight_0), ``seed``, ``dt_ms`` (default: τ), ``autopilot``
(default true), ``stale_after_ms``, ``world`` (``sim``, the default, or ``highway-env``:
`seod_sim.worlds`; the config's safety parameters must then be highway-env's vehicle's, e.g.
config/highway_env.yaml).

`scenario_road` is the road of a world run elsewhere (a separate plant), for drawing the scene.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

from seod_sim.autopilot import GroundTruthPolicy
from seod_sim.scenario import load_scenario
from seod_sim.world import SENSORS
from seod_sim.worlds import SimulatedWorld, check_config, make_world

from seod.clock import Clock
from seod.config import Config, ConfigError, meta, positive
from seod.drivers import ActuatorCommand, DriverContext, DriverKind, DriverSpec, DriverStatus, Frame
from seod.records import RoadGeometry

log = logging.getLogger(__name__)

WORLD_KEY = "sim_world"
STREAMS = (*SENSORS, "truth")


class SimWorld:
    def __init__(self, sim: SimulatedWorld, clock: Clock, dt: float, autopilot: bool = True) -> None:
        self.sim = sim
        self.clock = clock
        self.dt = dt
        # The drive begins at the first read or send, not here: the daemon's start-up (seconds of
        # mlockall on a busy machine, a start gate) must not be driven by the autopilot unseen.
        self.t0: float | None = None
        self.autopilot = GroundTruthPolicy.for_simulator(sim) if autopilot else None
        self.command: ActuatorCommand | None = None
        self.queues: dict[str, deque[Frame]] = {s: deque(maxlen=256) for s in STREAMS}
        self.truth = sim.ground_truth()
        self._first = sim.observe()

    def _restamp(self, out: Any) -> None:
        assert self.t0 is not None
        for name in SENSORS:
            frame = getattr(out, name)
            if frame is not None:
                self.queues[name].append(dataclasses.replace(frame, timestamp=self.t0 + frame.timestamp))
        self.queues["truth"].append(dataclasses.replace(out.truth, timestamp=self.t0 + out.truth.timestamp))

    def sync(self) -> None:
        """Step the simulator until it has caught up with the clock."""
        if self.t0 is None:
            self.t0 = self.clock.now()
            self._restamp(self._first)
        target = self.clock.now() - self.t0
        while self.sim.t + self.dt <= target + 1e-9:
            if self.command is not None:
                command = self.command
            elif self.autopilot is not None:
                command = self.autopilot.act(self.truth)
            else:
                command = ActuatorCommand()
            out = self.sim.step(command, self.dt)
            self.truth = out.truth
            self._restamp(out)

    def take(self, stream: str) -> list[Frame]:
        self.sync()
        q = self.queues[stream]
        frames = list(q)
        q.clear()
        return frames


class SimSource:
    def __init__(self, world: SimWorld, stream: str, stale_after_s: float) -> None:
        self.world = world
        self.stream = stream
        self.stale_after_s = stale_after_s
        self._last: float | None = None

    @property
    def road(self) -> RoadGeometry:
        return self.world.sim.scenario.road_geometry()

    def read(self) -> list[Frame]:
        frames = self.world.take(self.stream)
        if frames:
            self._last = self.world.clock.now()
        return frames

    def status(self) -> DriverStatus:
        stale = self._last is None or self.world.clock.now() - self._last > self.stale_after_s
        return DriverStatus(self._last, stale, {})

    def close(self) -> None:
        pass


class SimActuator:
    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self._last: float | None = None

    def send(self, command: ActuatorCommand) -> None:
        self.world.sync()  # the previous command held until now
        self.world.command = command
        self._last = self.world.clock.now()

    def status(self) -> DriverStatus:
        return DriverStatus(self._last, self._last is None, {})

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class SimOptions:
    """Options of every ``sim_*`` driver; the first driver created in a process sets up the world."""

    scenario: str | None = field(default=None, metadata=meta(doc="path or name; default: config scenario"))
    seed: int | None = None
    dt_ms: float | None = field(default=None, metadata=meta(check=positive, doc="simulator step; default τ"))
    autopilot: bool = True
    stale_after_ms: float | None = field(default=None, metadata=meta(doc="default: 2.5 periods, ≥ the loop's"))
    world: Literal["sim", "highway-env"] = field(default="sim", metadata=meta(doc="seod_sim.worlds"))


def world(context: DriverContext, options: SimOptions) -> SimWorld:
    def make() -> SimWorld:
        scenario = load_scenario(options.scenario or context.config.scenario or "straight_0")
        dt = (options.dt_ms if options.dt_ms is not None else context.config.runtime.tau_ms) / 1000.0
        sim = make_world(options.world, scenario, seed=options.seed, tau_s=dt)
        check_config(options.world, context.config, sim.scenario)
        return SimWorld(sim, context.clock, dt, options.autopilot)

    return context.resource(WORLD_KEY, make)


def _source(stream: str) -> DriverSpec[SimOptions]:
    def create(context: DriverContext, options: SimOptions) -> SimSource:
        w = world(context, options)
        period = getattr(w.sim.scenario, stream).period_ms if stream in SENSORS else w.dt * 1000
        default_stale = max(context.config.runtime.stale_after_ms, 2.5 * period)
        stale_ms = options.stale_after_ms if options.stale_after_ms is not None else default_stale
        return SimSource(w, stream, stale_ms / 1000.0 if math.isfinite(stale_ms) else math.inf)

    return DriverSpec(DriverKind.SIMULATOR, SimOptions, create)


def _actuator(context: DriverContext, options: SimOptions) -> SimActuator:
    return SimActuator(world(context, options))


RADAR = _source("radar")
CAMERA = _source("camera")
LIDAR = _source("lidar")
TRUTH = _source("truth")
ACTUATOR = DriverSpec(DriverKind.SIMULATOR, SimOptions, _actuator)


def scenario_road(config: Config) -> RoadGeometry | None:
    """The road of the config's scenario, which a separate plant runs; None without one or when it
    cannot be read (only the drawing needs it: the plant reports its own error)."""
    if config.scenario is None:
        return None
    try:
        return load_scenario(config.scenario).road_geometry()
    except (ConfigError, OSError) as exc:
        log.warning("no road in the telemetry scene: %s", exc)
        return None
