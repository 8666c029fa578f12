"""highway-env as seod's world: its vehicle, its road, its collision check and its verdict.

`HighwayWorld` has the interface of `seod_sim.world.Simulator` (`step`, `observe`, `render`,
`ground_truth`, `t`, `done`, `scenario`, `obstacles`, `vehicle`, `target_speed_mps`), so every caller
of the simulator — the in-process drivers, the closed loop of the evaluation, seo-plant, seo-record —
drives it unchanged::

    from seod_sim.highway_world import HighwayWorld
    world = HighwayWorld(load_scenario("straight_2"), seed=7, tau_s=0.02)
    out = world.step(ActuatorCommand(0.0, 0.2, 0.0), 0.02)   # one highway-env step
    out.truth.collided   # highway-env's `vehicle.crashed`; out.truth.off_road: `not vehicle.on_road`
    world.own_verdict    # our simulator's geometric test of the same state, for comparison

What comes from where:

* **Motion**: `highway-v0` with `ContinuousAction`, `simulation_frequency = policy_frequency = 1/τ`,
  no other traffic. Its `Vehicle` is a kinematic bicycle with β = arctan(½·tan δ) about the centre
  (l_f = l_r = LENGTH/2 = 2.5 m, body 5 × 2 m), integrated by explicit Euler at τ. The scenario's
  vehicle is replaced by that one (`highway_scenario`), so the safety parameters of
  `config/highway_env.yaml` are highway-env's.
* **Road**: highway-env's straight road (`StraightLane`s, its lane lines, its `on_road` test) with the
  scenario's lanes: `lanes` of road_width/lanes each (3.5 m in the shipped scenarios), the road both
  worlds drive. Not highway-v0's fixed 4 m: seod's camera lane detector is trained on 3.5-m lanes, and on
  4-m lanes its lane estimate is off by up to 0.9 m and 0.037 rad (the same in `sim` on a 12-m road),
  which misleads the braking fallback (README, "Results in both worlds"). A scenario with
  `road_width_m: 12` drives highway-v0's 4-m lanes in both worlds.
* **Obstacles**: the scenario's (seeded by the same rule as in the simulator, on highway-env's road,
  or listed in the file) become `highway_env.vehicle.objects.Obstacle`s, squares of side 2·radius
  (the box around the cylinder the sensors see), checked by highway-env's polygon test.
* **Actuator**: seod's (steering, throttle, brake) → acceleration = throttle·a_max − brake·b_max of the
  vehicle, then both mapped linearly to [-1, 1] over the action's `steering_range` /
  `acceleration_range`; a command outside them is clipped and counted (`clipped`, by kind). Braking
  never reverses: at most the speed is removed in one step (highway-env's vehicle would reverse).
* **Sensors**: seod's own sensor models (`seod_sim.render`: radar field of view, range and angle
  noise, scan period; camera and LiDAR images) from highway-env's ego state and its obstacles, on the
  same noise streams and schedule as the simulator (an inner `Simulator` is the sensor rig; its
  physics never runs).
* **Ground truth** (h, r, ξ, freshness measures): highway-env's ego position, heading, speed and
  steering after every step; `collided` = `vehicle.crashed`, `off_road` = `not vehicle.on_road` (its
  test: the centre on a lane), `finished` = the centre past the scenario's road length.

Coordinates: highway-env's lane i has its centre at y = w·i (w the lane width); our y is measured from
the road's centre line, positive to the left, as in highway-env's (right-handed) frame:
y_env = y + w·(lanes − 1)/2, x_env = x. After the episode ends the vehicle stands still and the sensors
keep sampling, as in the simulator. `view()` is highway-env's own top-down rendering
(`render_mode="rgb_array"`).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections import Counter
from collections.abc import Collection
from typing import Any

import numpy as np
from seod_sim.render import Pose
from seod_sim.scenario import Scenario, VehicleSpec, check_scenario
from seod_sim.world import NS, SENSORS, Obstacle, SimOutput, Simulator, VehicleState

from seod.drivers import ActuatorCommand, CameraFrame, GroundTruth, LidarFrame, RadarScan

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless: highway-env's renderer is pygame

import gymnasium as gym
import highway_env  # type: ignore[import-untyped]  # noqa: F401  (registers highway-v0)
from highway_env.road.lane import LineType, StraightLane  # type: ignore[import-untyped]
from highway_env.road.road import RoadNetwork  # type: ignore[import-untyped]
from highway_env.vehicle.kinematics import Vehicle  # type: ignore[import-untyped]
from highway_env.vehicle.objects import Obstacle as HighwayObstacle  # type: ignore[import-untyped]

ENV_ID = "highway-v0"
ROAD_LENGTH_M = 10_000.0  # highway-v0's straight road; the scenario's end is a line on it (`finished`)
SPEED_LIMIT_MPS = 30.0  # highway-v0's
STEERING_RANGE = (-math.pi / 4, math.pi / 4)  # ContinuousAction's default, rad
ACCELERATION_RANGE = (-5.0, 5.0)  # ContinuousAction's default, m/s²


def highway_vehicle(base: VehicleSpec) -> VehicleSpec:
    """highway-env's `Vehicle` in seod's terms; the throttle/brake scale is kept within its range."""
    half = float(Vehicle.LENGTH) / 2
    return dataclasses.replace(
        base,
        l_f_m=half,
        l_r_m=half,
        length_m=float(Vehicle.LENGTH),
        width_m=float(Vehicle.WIDTH),
        max_steer_rad=STEERING_RANGE[1],
        max_accel_mps2=min(base.max_accel_mps2, ACCELERATION_RANGE[1]),
        max_brake_mps2=min(base.max_brake_mps2, -ACCELERATION_RANGE[0]),
    )


def highway_scenario(scenario: Scenario) -> Scenario:
    """The scenario with highway-env's vehicle (its road: the scenario's lanes, `straight_road`);
    checked again, so a layout without a way through for that body is refused (ConfigError)."""
    s = dataclasses.replace(scenario, vehicle=highway_vehicle(scenario.vehicle))
    check_scenario(s, s.source or "<scenario>")
    return s


def straight_road(scenario: Scenario) -> Any:
    """highway-env's straight road network (as `RoadNetwork.straight_road_network` builds it: lane 0
    on the right, a solid line at each edge, dashed lines between) with the scenario's lane width."""
    width = scenario.lane_width_m
    net = RoadNetwork()
    for i in range(scenario.lanes):
        lines = [
            LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
            LineType.CONTINUOUS_LINE if i == scenario.lanes - 1 else LineType.NONE,
        ]
        lane = StraightLane(
            [0.0, i * width],
            [ROAD_LENGTH_M, i * width],
            width=width,
            line_types=lines,
            speed_limit=SPEED_LIMIT_MPS,
        )
        net.add_lane("0", "1", lane)
    return net


class ActionMap:
    """seod's ActuatorCommand → highway-env's ContinuousAction in [-1, 1]² ([acceleration, steering])."""

    def __init__(self, vehicle: VehicleSpec) -> None:
        self.vehicle = vehicle
        self.clipped: Counter[str] = Counter()  # commands outside the action's ranges, by kind

    def action(self, command: ActuatorCommand, speed_mps: float, dt: float) -> np.ndarray:
        v = self.vehicle
        values = (command.steering_rad, command.throttle, command.brake)
        if not all(math.isfinite(x) for x in values):
            self.clipped["non_finite"] += 1
        steer, throttle, brake = (x if math.isfinite(x) else 0.0 for x in values)
        accel = min(max(throttle, 0.0), 1.0) * v.max_accel_mps2 - min(max(brake, 0.0), 1.0) * v.max_brake_mps2
        accel = max(accel, -speed_mps / dt)  # stop, do not reverse (highway-env's speed may go negative)
        lo, hi = STEERING_RANGE
        if not lo <= steer <= hi:
            self.clipped["steering"] += 1
        alo, ahi = ACCELERATION_RANGE
        if not alo <= accel <= ahi:
            self.clipped["acceleration"] += 1
        return np.array(
            [_to_unit(accel, alo, ahi), _to_unit(steer, lo, hi)],
            dtype=np.float64,
        )


def _to_unit(x: float, lo: float, hi: float) -> float:
    return min(max(2.0 * (x - lo) / (hi - lo) - 1.0, -1.0), 1.0)


def env_config(scenario: Scenario, tau_s: float) -> dict[str, Any]:
    hz = 1.0 / tau_s
    return {
        "action": {
            "type": "ContinuousAction",
            "steering_range": list(STEERING_RANGE),
            "acceleration_range": list(ACCELERATION_RANGE),
            "speed_range": [0.0, scenario.vehicle.max_speed_mps],
        },
        # Unused by seod (its sensors are its own): the cheapest observation highway-env computes.
        "observation": {"type": "LidarObservation", "cells": 4, "maximum_range": 1e-3},
        "lanes_count": scenario.lanes,
        "vehicles_count": 0,
        "controlled_vehicles": 1,
        "simulation_frequency": hz,
        "policy_frequency": hz,
        "duration": 1e9,
        "offroad_terminal": True,
    }


class HighwayWorld:
    """One scenario run in highway-env, stepped at τ (`tau_s`; `step(dt)` takes whole multiples of it)."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int | None = None,
        sensors: Collection[str] = SENSORS,
        *,
        tau_s: float = 0.02,
        render_mode: str | None = None,
    ) -> None:
        if not tau_s > 0 or not math.isfinite(tau_s):
            raise ValueError(f"tau_s must be a positive number of seconds, got {tau_s!r}")
        self.scenario = highway_scenario(scenario)
        self.tau_s = tau_s
        self.rig = Simulator(self.scenario, seed=seed, sensors=sensors)  # sensors, placement, our verdict
        self.seed = self.rig.seed
        self.sensors = self.rig.sensors
        self.obstacles: tuple[Obstacle, ...] = self.rig.obstacles
        self.actions = ActionMap(self.scenario.vehicle)
        self.env = gym.make(ENV_ID, render_mode=render_mode, config=env_config(self.scenario, tau_s))
        self.y_offset = self.scenario.lane_width_m * (self.scenario.lanes - 1) / 2
        self.reset()

    def reset(self) -> None:
        self.rig.reset()
        self.env.reset(seed=self.seed)
        env: Any = self.env.unwrapped
        env.road.network = straight_road(self.scenario)  # before anything is placed on it
        st = self.rig.vehicle
        ego = env.vehicle
        ego.position = np.array([st.x_m, st.y_m + self.y_offset], dtype=np.float64)
        ego.heading = st.yaw_rad
        ego.speed = st.speed_mps
        ego.on_state_update()
        for o in self.obstacles:
            box = HighwayObstacle(env.road, [o.x_m, o.y_m + self.y_offset])
            box.LENGTH = box.WIDTH = 2.0 * o.radius_m
            box.diagonal = math.sqrt(2.0) * 2.0 * o.radius_m
            env.road.objects.append(box)
        self.own_verdict = {"collided": False, "off_road": False}
        self.env_steps = 0

    # --- the Simulator interface ------------------------------------------------------------------

    @property
    def vehicle(self) -> VehicleState:
        return self.rig.vehicle

    @property
    def target_speed_mps(self) -> float:
        return self.rig.target_speed_mps

    @property
    def start_lane(self) -> int:
        return self.rig.start_lane

    @property
    def t(self) -> float:
        return self.rig.t

    @property
    def steps(self) -> int:
        return self.rig.steps

    @property
    def done(self) -> bool:
        return self.rig.done

    @property
    def pose(self) -> Pose:
        return self.rig.pose

    @property
    def collided(self) -> bool:
        return self.rig.collided

    @property
    def off_road(self) -> bool:
        return self.rig.off_road

    @property
    def finished(self) -> bool:
        return self.rig.finished

    def step(self, command: ActuatorCommand, dt: float) -> SimOutput:
        """Hold `command` for `dt` (a whole number of highway-env steps of τ), then sample due sensors."""
        n = round(dt / self.tau_s) if dt > 0 and math.isfinite(dt) else 0
        if n < 1 or abs(n * self.tau_s - dt) > 1e-9:
            raise ValueError(f"dt must be a whole multiple of τ = {self.tau_s:g} s, got {dt!r}")
        for _ in range(n):
            if not self.rig.done:
                action = self.actions.action(command, self.rig.vehicle.speed_mps, self.tau_s)
                self.env.step(action)
                self.env_steps += 1
                self._take_state()
        return self.rig.advance_clock(round(dt * NS))

    def observe(self) -> SimOutput:
        return self.rig.observe()

    def render(self, name: str) -> CameraFrame | LidarFrame | RadarScan:
        return self.rig.render(name)

    def ground_truth(self) -> GroundTruth:
        return self.rig.ground_truth()

    def view(self) -> np.ndarray | None:
        """highway-env's own top-down frame (RGB), with `render_mode="rgb_array"`; else None."""
        frame = self.env.render()
        return None if frame is None else np.asarray(frame)

    def close(self) -> None:
        self.env.close()

    # --- highway-env's state → ours -------------------------------------------------------------------

    def _take_state(self) -> None:
        ego: Any = self.env.unwrapped.vehicle  # type: ignore[attr-defined]
        st = self.rig.vehicle
        st.x_m = float(ego.position[0])
        st.y_m = float(ego.position[1]) - self.y_offset
        st.yaw_rad = math.remainder(float(ego.heading), 2 * math.pi)
        st.speed_mps = max(float(ego.speed), 0.0)
        st.steering_rad = float(ego.action["steering"])
        rig = self.rig
        # Our geometric test on the same state, for comparison only (it never ends the drive here).
        rig.collided = rig.off_road = rig.finished = False
        rig.check_events()
        self.own_verdict["collided"] |= rig.collided
        self.own_verdict["off_road"] |= rig.off_road
        # highway-env's verdict decides.
        rig.collided = bool(ego.crashed)
        rig.off_road = not bool(ego.on_road)
        rig.finished = st.x_m >= self.scenario.road_length_m
        st.speed_mps = 0.0 if rig.done else max(float(ego.speed), 0.0)
