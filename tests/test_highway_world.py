"""highway-env as a world (seod_sim.highway_world): the real highway-env, headless, short drives."""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
pytest.importorskip("highway_env", reason="the optional extra `highway` (make test installs it)")

from seod_sim.autopilot import GroundTruthPolicy
from seod_sim.highway_world import (
    ACCELERATION_RANGE,
    STEERING_RANGE,
    ActionMap,
    HighwayWorld,
    highway_scenario,
)
from seod_sim.scenario import ObstacleSpec, load_scenario
from seod_sim.worlds import check_config, make_world

from seod import resources
from seod.config import ConfigError, load_config
from seod.drivers import ActuatorCommand, CameraFrame, LidarFrame, RadarScan
from seod.safety.table import LutError, default_table

TAU = 0.02
HIGHWAY_CONFIG = resources.config_dir() / "highway_env.yaml"


def blocked(x_m: float, y_m: float) -> object:
    """straight_0 with one listed obstacle and no way-through guarantee."""
    return dataclasses.replace(
        load_scenario("straight_0"), obstacles=(ObstacleSpec(x_m, y_m),), way_through=False
    )


def test_env_runs_at_tau_with_highway_vehicle_and_road() -> None:
    world = HighwayWorld(load_scenario("straight_2"), seed=3, tau_s=0.025)
    cfg = world.env.unwrapped.config
    assert cfg["simulation_frequency"] == cfg["policy_frequency"] == pytest.approx(40.0)
    s = world.scenario
    assert (s.vehicle.l_r_m, s.vehicle.length_m, s.vehicle.width_m) == (2.5, 5.0, 2.0)
    assert s.road_width_m == 10.5  # the scenario's 3 lanes of 3.5 m, as highway-env lanes
    lanes = world.env.unwrapped.road.network.lanes_list()
    assert [lane.width for lane in lanes] == [3.5, 3.5, 3.5]
    ego = world.env.unwrapped.vehicle
    assert ego.position[1] == pytest.approx(3.5)  # middle lane (lane 1 at y_env = 3.5) ↔ y = 0
    world.step(ActuatorCommand(0.0, 0.0, 0.0), 0.05)  # two highway-env steps
    assert world.env_steps == 2 and world.t == pytest.approx(0.05)
    with pytest.raises(ValueError, match="multiple"):
        world.step(ActuatorCommand(), 0.03)


def test_state_comes_from_highway_env_and_matches_its_bicycle() -> None:
    world = HighwayWorld(load_scenario("straight_0"), seed=1, tau_s=TAU)
    v0 = world.vehicle.speed_mps
    cmd = ActuatorCommand(steering_rad=0.2, throttle=0.0, brake=0.0)
    for _ in range(10):
        out = world.step(cmd, TAU)
    ego = world.env.unwrapped.vehicle
    truth = out.truth
    assert truth.x_m == pytest.approx(float(ego.position[0]))
    assert truth.y_m == pytest.approx(float(ego.position[1]) - 3.5)
    assert truth.yaw_rad == pytest.approx(float(ego.heading))
    assert truth.steering_rad == pytest.approx(0.2)
    # highway-env's bicycle: ψ̇ = v·sin β / (LENGTH/2), β = atan(½ tan δ): after 10 Euler steps
    beta = math.atan(0.5 * math.tan(0.2))
    assert truth.yaw_rad == pytest.approx(10 * TAU * v0 * math.sin(beta) / 2.5, rel=1e-9)
    assert truth.y_m > 0  # positive steering turns left, as in seod


def test_action_map_scales_clips_and_counts() -> None:
    m = ActionMap(highway_scenario(load_scenario("straight_0")).vehicle)
    a = m.action(ActuatorCommand(steering_rad=STEERING_RANGE[1] / 2, throttle=1.0), speed_mps=10.0, dt=TAU)
    assert a[1] == pytest.approx(0.5) and a[0] == pytest.approx(3.0 / ACCELERATION_RANGE[1])
    assert not m.clipped
    a = m.action(ActuatorCommand(steering_rad=-1.2, brake=1.0), speed_mps=10.0, dt=TAU)
    assert a[1] == -1.0 and a[0] == pytest.approx(-1.0)  # full brake = highway-env's -5 m/s²
    assert m.clipped == {"steering": 1}
    a = m.action(ActuatorCommand(steering_rad=math.nan, brake=1.0), speed_mps=0.01, dt=TAU)
    assert a[1] == 0.0 and a[0] == pytest.approx(-0.5 / ACCELERATION_RANGE[1])  # stops, never reverses
    assert m.clipped["non_finite"] == 1
    wide = ActionMap(dataclasses.replace(m.vehicle, max_brake_mps2=8.0))
    assert wide.action(ActuatorCommand(brake=1.0), 10.0, TAU)[0] == -1.0
    assert wide.clipped == {"acceleration": 1}


def test_crash_is_highway_envs_verdict_and_ends_the_drive() -> None:
    world = HighwayWorld(blocked(40.0, 0.0), seed=0, tau_s=TAU)  # an obstacle on the centre line
    truth = world.ground_truth()
    while not truth.done and world.t < 10:
        truth = world.step(ActuatorCommand(), TAU).truth
    assert truth.collided and not truth.finished
    assert world.env.unwrapped.vehicle.crashed
    # highway-env sees the contact one step ahead (its velocity·dt look-ahead) and its impact puts the
    # body at the box's face: the front touches the obstacle (our circle test: exactly at contact).
    assert truth.x_m + 2.5 == pytest.approx(40.0 - 0.6, abs=0.01)
    x = truth.x_m
    assert world.step(ActuatorCommand(throttle=1.0), TAU).truth.x_m == x  # frozen after the end


def test_off_road_is_highway_envs_on_road() -> None:
    world = HighwayWorld(load_scenario("straight_0"), seed=0, tau_s=TAU)
    truth = world.ground_truth()
    while not truth.done and world.t < 10:
        truth = world.step(ActuatorCommand(steering_rad=0.3), TAU).truth
    assert truth.off_road and not world.env.unwrapped.vehicle.on_road
    # highway-env's road ends where the centre leaves the outer lane (y > 5.25 m); ours when a corner does
    assert truth.y_m > 5.25
    assert world.own_verdict["off_road"]


def test_autopilot_drive_finishes_and_sensors_render_from_highway_state() -> None:
    world = make_world("highway-env", load_scenario("straight_2"), seed=4, tau_s=TAU)
    policy = GroundTruthPolicy.for_simulator(world)
    first = world.observe()
    assert isinstance(first.camera, CameraFrame) and isinstance(first.lidar, LidarFrame)
    truth = first.truth
    radar_seen = 0
    while not truth.done and world.t < 20:
        out = world.step(policy.act(truth), TAU)
        truth = out.truth
        if out.radar is not None:
            assert isinstance(out.radar, RadarScan)
            for obj in out.radar.objects:  # radar model on highway-env's positions (σ 0.1 m)
                o = next(o for o in truth.obstacles if o.id == obj.id)
                assert math.hypot(obj.x_m, obj.y_m) == pytest.approx(o.r, abs=0.6)
                radar_seen += 1
    assert truth.finished and not truth.collided and not truth.off_road
    assert radar_seen > 100
    lidar = world.render("lidar")
    assert isinstance(lidar, LidarFrame) and float(np.min(lidar.ranges)) < lidar.range_max


def test_same_seed_same_drive() -> None:
    def trace(seed: int) -> list[tuple[float, float]]:
        w = HighwayWorld(load_scenario("straight_4"), seed=seed, tau_s=TAU)
        p = GroundTruthPolicy.for_simulator(w)
        t = w.ground_truth()
        out = []
        for _ in range(60):
            step = w.step(p.act(t), TAU)
            t = step.truth
            out.append((t.x_m, t.y_m))
        return out

    assert trace(2) == trace(2)


def test_highway_config_has_its_tables_and_the_default_table_is_refused() -> None:
    config = load_config(HIGHWAY_CONFIG)
    scenario = load_scenario("straight_2")
    check_config("highway-env", config, scenario)  # fits highway-env's vehicle and road
    for method in ("path", "lipschitz"):
        safety = dataclasses.replace(
            config.safety, method=method, lut=resources.models_dir() / "luts" / f"highway_{method}.npz"
        )
        assert default_table(safety).cfg.l_r_m == 2.5
    wrong = dataclasses.replace(config.safety, lut=resources.lut("path"))  # the default table
    with pytest.raises(LutError, match="other safety parameters"):
        default_table(wrong)
    with pytest.raises(ConfigError, match=r"safety\.l_r_m: expected 2\.5"):
        check_config("highway-env", load_config(resources.config_dir() / "default.yaml"), scenario)
