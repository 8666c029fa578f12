"""World selection: the project's simulator (`sim`) or highway-env (`highway-env`), one interface.

Every command that drives a world (`seo-eval`, `seo-plant`, `seo-record`, the in-process `sim_*`
drivers with `driver_options: {world: highway-env}`) picks it here, so the choice lives in one place::

    world = make_world("highway-env", load_scenario("straight_2"), seed=3, tau_s=0.02)
    check_config("highway-env", config, world.scenario)   # the config's safety parameters fit its vehicle

highway-env is the optional extra `highway` (`pip install -e '.[highway]'`); asking for it without the
extra installed is a clear error, and `sim` never imports it.

A scenario whose lanes are not 3.5 m wide drives in either world, with a warning: the camera's lane
detector is trained on 3.5-m lanes only (models/camera_detector.md) and its lane estimate, which the
controller and the braking fallback use, is off by up to 0.9 m / 0.037 rad on 4-m lanes (README,
highway-env).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Collection
from typing import TYPE_CHECKING, Any, Literal, Protocol

from seod_sim.scenario import Scenario
from seod_sim.world import SENSORS, Obstacle, SimOutput, Simulator, VehicleState

from seod.config import Config, ConfigError
from seod.drivers import ActuatorCommand, GroundTruth

if TYPE_CHECKING:
    from seod_sim.highway_world import HighwayWorld

WorldName = Literal["sim", "highway-env"]
WORLDS: tuple[WorldName, ...] = ("sim", "highway-env")
TRAINED_LANE_WIDTH_M = 3.5  # the lanes of the camera detector's training data (models/camera_detector.md)

log = logging.getLogger(__name__)
_warned: set[float] = set()


class SimulatedWorld(Protocol):
    """What the drivers, the plant, the recorder and the autopilot use of a world."""

    @property
    def scenario(self) -> Scenario: ...

    @property
    def seed(self) -> int: ...

    @property
    def obstacles(self) -> tuple[Obstacle, ...]: ...

    @property
    def vehicle(self) -> VehicleState: ...

    @property
    def target_speed_mps(self) -> float: ...

    @property
    def t(self) -> float: ...

    @property
    def done(self) -> bool: ...

    def step(self, command: ActuatorCommand, dt: float) -> SimOutput: ...

    def observe(self) -> SimOutput: ...

    def render(self, name: str) -> Any: ...

    def ground_truth(self) -> GroundTruth: ...


def make_world(
    world: str,
    scenario: Scenario,
    seed: int | None = None,
    sensors: Collection[str] = SENSORS,
    *,
    tau_s: float = 0.02,
    render_mode: str | None = None,
) -> Simulator | HighwayWorld:
    """The world named `world` on `scenario`; highway-env steps at `tau_s` (its frequencies = 1/τ)."""
    warn_lane_width(scenario)
    if world == "sim":
        return Simulator(scenario, seed=seed, sensors=sensors)
    if world == "highway-env":
        made: HighwayWorld = _highway().HighwayWorld(scenario, seed, sensors, tau_s=tau_s, render_mode=render_mode)
        return made
    raise ValueError(f"unknown world {world!r}; known: {', '.join(WORLDS)}")


def warn_lane_width(scenario: Scenario) -> None:
    """Log (once per lane width and process) that the camera's lane estimate is not trained for these lanes."""
    width = scenario.lane_width_m
    if math.isclose(width, TRAINED_LANE_WIDTH_M, rel_tol=1e-9) or width in _warned:
        return
    _warned.add(width)
    log.warning(
        "%s: lanes of %.3g m; the camera's lane detector is trained on %.3g-m lanes only, its lane estimate "
        "(lane keeping, the braking fallback's road check) may be off by tenths of a metre",
        scenario.source or scenario.name,
        width,
        TRAINED_LANE_WIDTH_M,
    )


def world_scenario(world: str, scenario: Scenario) -> Scenario:
    """The scenario as `world` drives it (highway-env: its road and vehicle)."""
    if world != "highway-env":
        return scenario
    on_highway: Scenario = _highway().highway_scenario(scenario)
    return on_highway


def check_config(world: str, config: Config, scenario: Scenario | None = None) -> None:
    """Raise ConfigError unless `config`'s safety parameters are those of `world`'s vehicle (and road,
    given the scenario): Ψ and T must be about the car that drives. For `sim` nothing is required."""
    if world != "highway-env":
        return
    hw = _highway()
    vehicle = hw.highway_vehicle(Scenario().vehicle)
    safety = config.safety
    source = config.source or "<config>"
    hint = "(highway-env's vehicle; use config/highway_env.yaml)"
    wanted: list[tuple[str, float, float]] = [
        ("safety.l_r_m", safety.l_r_m, vehicle.l_r_m),
        ("safety.delta_f_max_rad", safety.delta_f_max_rad, vehicle.max_steer_rad),
        ("safety.fallback.body_length_m", safety.fallback.body_length_m, vehicle.length_m),
        ("safety.fallback.body_width_m", safety.fallback.body_width_m, vehicle.width_m),
    ]
    if scenario is not None:
        road = hw.highway_scenario(scenario).road_width_m / 2
        wanted.append(("safety.fallback.road_half_width_m", safety.fallback.road_half_width_m, road))
    for key, got, expected in wanted:
        if not math.isclose(got, expected, rel_tol=1e-9, abs_tol=1e-9):
            raise ConfigError(source, key, f"{expected:.12g} {hint}", got)


def _highway() -> Any:
    try:
        import seod_sim.highway_world as hw
    except ImportError as exc:  # the optional extra is missing
        raise ConfigError(
            "<world>", "world", f"highway-env installed (pip install -e '.[highway]'): {exc}", "highway-env"
        ) from exc
    return hw
