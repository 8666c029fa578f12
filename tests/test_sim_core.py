"""Simulator: determinism, bicycle-model physics, events, sensors, ground truth, scenario files."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from seod_sim.autopilot import GroundTruthPolicy, run_closed_loop
from seod_sim.scenario import Scenario, load_scenario
from seod_sim.world import Obstacle, Simulator, slip_angle

from seod.config import ConfigError
from seod.drivers import ActuatorCommand, CameraFrame, LidarFrame, RadarScan, wrap_angle

DT = 0.02


def no_obstacles(**changes: object) -> Scenario:
    return dataclasses.replace(load_scenario("straight_0"), **changes)  # type: ignore[arg-type]


def drive(sim: Simulator, command: ActuatorCommand, seconds: float, dt: float = DT) -> list:
    return [sim.step(command, dt) for _ in range(round(seconds / dt))]


def test_same_seed_same_trajectory_and_frames() -> None:
    scenario = load_scenario("straight_4")
    runs = []
    for _ in range(2):
        sim = Simulator(scenario, seed=11)
        policy = GroundTruthPolicy.for_simulator(sim)
        truth = sim.ground_truth()
        outs = []
        for _ in range(200):
            out = sim.step(policy.act(truth), DT)
            truth = out.truth
            outs.append(out)
        runs.append(outs)
    for a, b in zip(*runs, strict=True):
        assert a.truth == b.truth
        assert a.camera == b.camera and a.lidar == b.lidar and a.radar == b.radar


def test_different_seeds_place_obstacles_differently() -> None:
    scenario = load_scenario("straight_4")
    assert Simulator(scenario, seed=1).obstacles != Simulator(scenario, seed=2).obstacles


@pytest.mark.parametrize("speed", [5.0, 10.0, 12.5])
def test_stopping_distance_is_v_squared_over_2b(speed: float) -> None:
    scenario = no_obstacles()
    sim = Simulator(scenario, sensors=())
    sim.vehicle.speed_mps = speed
    x0 = sim.vehicle.x_m
    drive(sim, ActuatorCommand(brake=1.0), 3.0)
    assert sim.vehicle.speed_mps == 0.0
    expected = speed**2 / (2 * scenario.vehicle.max_brake_mps2)
    assert sim.vehicle.x_m - x0 == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("steer", [0.05, 0.2, -0.4, math.pi / 4])
def test_constant_steering_drives_a_circle_of_radius_lr_over_sin_beta(steer: float) -> None:
    scenario = no_obstacles(road_width_m=1000.0, lanes=1)  # room to turn: no road departure
    sim = Simulator(scenario, sensors=())
    sim.vehicle.speed_mps = 5.0
    points = [(o.truth.x_m, o.truth.y_m) for o in drive(sim, ActuatorCommand(steering_rad=steer), 4.0)]
    beta = slip_angle(steer, 2.0, 2.0)
    radius = 2.0 / abs(math.sin(beta))
    # The circle's centre lies at distance R from the start, perpendicular to the direction of travel β.
    signed = 2.0 / math.sin(beta)  # negative: a right turn
    cx = 0.0 - signed * math.sin(beta)
    cy = sim.scenario.lane_center_y(sim.start_lane) + signed * math.cos(beta)
    for x, y in points:
        assert math.hypot(x - cx, y - cy) == pytest.approx(radius, rel=1e-9)
    # Heading rate ψ̇ = v·sin β / l_r.
    assert sim.vehicle.yaw_rad == pytest.approx(wrap_angle(4.0 * 5.0 * math.sin(beta) / 2.0), abs=1e-9)


def test_acceleration_is_bounded_by_the_throttle_limit() -> None:
    scenario = no_obstacles()
    sim = Simulator(scenario, sensors=())
    v0 = sim.vehicle.speed_mps
    drive(sim, ActuatorCommand(throttle=1.0), 1.0)
    assert sim.vehicle.speed_mps == pytest.approx(min(v0 + scenario.vehicle.max_accel_mps2, 20.0))
    sim = Simulator(scenario, sensors=())
    drive(sim, ActuatorCommand(throttle=7.0, steering_rad=math.nan), 1.0)  # clamped, NaN ignored
    assert sim.vehicle.speed_mps == pytest.approx(v0 + scenario.vehicle.max_accel_mps2)
    assert sim.vehicle.steering_rad == 0.0


def test_driving_straight_into_an_obstacle_is_a_collision_and_freezes() -> None:
    scenario = load_scenario("straight_2")
    sim = Simulator(scenario, seed=3)
    first = min(sim.obstacles, key=lambda o: o.x_m)
    sim.vehicle.y_m = first.y_m
    outs = drive(sim, ActuatorCommand(), 10.0)
    hit = next(o for o in outs if o.truth.collided)
    assert hit.truth.x_m + 2.3 + first.radius_m >= first.x_m - 0.25  # front bumper at the obstacle
    assert hit.truth.x_m < first.x_m
    assert outs[-1].truth.x_m == hit.truth.x_m and outs[-1].truth.speed_mps == 0.0


def test_steering_off_the_road_is_a_departure() -> None:
    sim = Simulator(no_obstacles(), sensors=())
    outs = drive(sim, ActuatorCommand(steering_rad=0.3), 5.0)
    gone = next(o for o in outs if o.truth.off_road)
    # departure when a body corner crosses the edge: the reference point is within half a diagonal
    assert abs(gone.truth.y_m) > sim.scenario.road_width_m / 2 - math.hypot(2.3, 0.9)
    assert not gone.truth.collided and not gone.truth.finished


def test_finish_at_road_length() -> None:
    sim = Simulator(no_obstacles(), sensors=())
    outs = drive(sim, ActuatorCommand(), 15.0)
    end = next(o for o in outs if o.truth.finished)
    assert end.truth.x_m >= 100.0 and end.truth.x_m < 100.0 + sim.vehicle.speed_mps + 0.3


@pytest.mark.parametrize("scenario_name", ["straight_2", "straight_4"])
@pytest.mark.parametrize("seed", range(6))
def test_obstacles_lie_in_the_final_third_on_the_road(scenario_name: str, seed: int) -> None:
    scenario = load_scenario(scenario_name)
    obstacles = Simulator(scenario, seed=seed, sensors=()).obstacles
    assert len(obstacles) == scenario.obstacles
    xs = [o.x_m for o in obstacles]
    assert all(100 * 2 / 3 <= x <= 100 for x in xs)
    assert all(b - a >= scenario.obstacle_min_gap_m - 1e-9 for a, b in itertools.pairwise(xs))
    assert all(abs(o.y_m) + o.radius_m <= scenario.road_width_m / 2 for o in obstacles)


def test_start_speed_in_band() -> None:
    for seed in range(20):
        sim = Simulator(load_scenario("straight_0"), seed=seed, sensors=())
        assert 35 / 3.6 <= sim.vehicle.speed_mps <= 45 / 3.6


def test_sensor_periods_and_shapes() -> None:
    sim = Simulator(load_scenario("straight_2"), seed=0)
    outs = drive(sim, ActuatorCommand(), 0.2)
    cams = [o.camera for o in outs if o.camera is not None]
    lidars = [o.lidar for o in outs if o.lidar is not None]
    radars = [o.radar for o in outs if o.radar is not None]
    assert len(cams) == 10 and len(lidars) == 5 and len(radars) == 10
    assert [round(f.timestamp, 9) for f in lidars] == [0.04, 0.08, 0.12, 0.16, 0.2]
    assert [f.seq for f in cams] == list(range(10))
    assert isinstance(cams[0], CameraFrame) and cams[0].image.shape == (64, 128, 3)
    assert cams[0].image.dtype == np.uint8
    assert isinstance(lidars[0], LidarFrame) and lidars[0].ranges.shape == (180,)
    assert lidars[0].ranges.dtype == np.float32
    assert isinstance(radars[0], RadarScan)


def test_ground_truth_xi_matches_the_definition() -> None:
    sim = Simulator(load_scenario("straight_4"), seed=5)
    sim.vehicle.yaw_rad = 0.3
    truth = sim.ground_truth()
    for o in truth.obstacles:
        xi = math.atan2(truth.y_m - o.y_m, truth.x_m - o.x_m) - truth.yaw_rad
        xi = (xi + math.pi) % (2 * math.pi) - math.pi
        assert o.xi == pytest.approx(xi)
        assert o.r == pytest.approx(math.hypot(truth.x_m - o.x_m, truth.y_m - o.y_m))


def test_obstacle_dead_ahead_has_xi_pi() -> None:
    sim = Simulator(load_scenario("straight_2"), seed=1)
    first = min(sim.obstacles, key=lambda o: o.x_m)
    sim.vehicle.y_m = first.y_m
    o = next(o for o in sim.ground_truth().obstacles if o.id == first.id)
    assert abs(o.xi) == pytest.approx(math.pi)


def test_radar_objects_are_noisy_ground_truth_within_the_field_of_view() -> None:
    scenario = load_scenario("straight_4")
    sim = Simulator(scenario, seed=2)
    sim.vehicle.x_m = 60.0
    out = sim.observe()
    assert out.radar is not None and out.radar.objects
    truth = {o.id: o for o in out.truth.obstacles}
    for obj in out.radar.objects:
        t = truth[obj.id]
        assert obj.r == pytest.approx(t.r, abs=0.6)
        assert wrap_angle(obj.xi - t.xi) == pytest.approx(0.0, abs=0.05)
        assert obj.v_rel_x_mps == pytest.approx(-sim.vehicle.speed_mps, abs=0.6)
        assert obj.azimuth == pytest.approx(wrap_angle(t.xi + math.pi), abs=0.05)
        assert obj.range_rate == pytest.approx(-sim.vehicle.speed_mps * math.cos(obj.azimuth), abs=0.6)
    # Behind the vehicle (outside ±75°): not reported.
    sim.vehicle.x_m = 99.0
    assert sim.observe().radar.objects == ()  # type: ignore[union-attr]


def test_lidar_sees_an_obstacle_straight_ahead_at_its_distance() -> None:
    scenario = dataclasses.replace(
        load_scenario("straight_2"), lidar=dataclasses.replace(Scenario().lidar, noise_std_m=0.0)
    )
    sim = Simulator(scenario, seed=4)
    first = min(sim.obstacles, key=lambda o: o.x_m)
    sim.vehicle.y_m = first.y_m
    sim.vehicle.x_m = first.x_m - 20.0
    lidar = sim.observe().lidar
    assert lidar is not None
    centre = int(np.argmin(np.abs(lidar.angles)))
    assert lidar.ranges[centre] == pytest.approx(20.0 - first.radius_m, abs=0.05)
    # Straight left, the curb at the road edge.
    left = int(np.argmin(np.abs(lidar.angles - math.pi / 2)))
    assert lidar.ranges[left] == pytest.approx(scenario.road_width_m / 2 - first.y_m, abs=0.05)


def test_camera_shows_an_obstacle_ahead_in_orange() -> None:
    sim = Simulator(load_scenario("straight_2"), seed=4)
    first = min(sim.obstacles, key=lambda o: o.x_m)
    sim.vehicle.y_m = first.y_m
    sim.vehicle.x_m = first.x_m - 8.0
    image = sim.observe().camera.image  # type: ignore[union-attr]
    centre = image[:, 54:74].astype(int)
    orange = (centre[..., 0] > 200) & (centre[..., 1] > 90) & (centre[..., 1] < 150) & (centre[..., 2] < 70)
    assert orange.sum() > 50  # about 10 × 10 px at 8 m
    sim.vehicle.x_m = max(o.x_m for o in sim.obstacles) + 3.0  # all behind us now
    image = sim.observe().camera.image.astype(int)  # type: ignore[union-attr]
    orange = (image[..., 0] > 200) & (image[..., 1] > 90) & (image[..., 1] < 150) & (image[..., 2] < 70)
    assert orange.sum() == 0


@pytest.mark.parametrize("scenario_name", ["straight_0", "straight_2", "straight_4"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_builtin_policy_reaches_the_end_without_collision(scenario_name: str, seed: int) -> None:
    sim = Simulator(load_scenario(scenario_name), seed=seed, sensors=())
    result = run_closed_loop(sim, max_time_s=30.0)
    assert result.finished and not result.collided and not result.off_road
    assert 30 <= 100 / result.t * 3.6 <= 46  # average speed close to the band


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(0, 100),
    y=st.floats(-5, 5),
    yaw=st.floats(-math.pi, math.pi),
    seed=st.integers(0, 10_000),
)
def test_sensor_invariants(x: float, y: float, yaw: float, seed: int) -> None:
    sim = Simulator(load_scenario("straight_4"), seed=seed)
    sim.vehicle.x_m, sim.vehicle.y_m, sim.vehicle.yaw_rad = x, y, yaw
    out = sim.observe()
    assert out.lidar is not None and out.radar is not None
    assert np.all((out.lidar.ranges >= 0) & (out.lidar.ranges <= 50.0))
    for o in out.truth.obstacles:
        assert -math.pi <= o.xi <= math.pi
    for obj in out.radar.objects:
        assert abs(math.atan2(obj.y_m, obj.x_m)) <= math.radians(75) + 0.05


def test_scenario_file_errors_name_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nobstacles: -1\n")
    with pytest.raises(ConfigError, match="obstacles"):
        load_scenario(bad)
    bad.write_text("name: x\nobstacels: 2\n")
    with pytest.raises(ConfigError, match="obstacels"):
        load_scenario(bad)
    bad.write_text("name: x\nobstacles: 9\nobstacle_min_gap_m: 9\n")
    with pytest.raises(ConfigError, match="obstacle_min_gap_m"):
        load_scenario(bad)


def test_shipped_scenarios_load() -> None:
    for n in (0, 2, 4):
        s = load_scenario(f"straight_{n}")
        assert s.obstacles == n and s.road_length_m == 100 and s.speed_band_mps == (35 / 3.6, 45 / 3.6)
        assert s.source is not None and s.source.name == f"straight_{n}.yaml"


def test_obstacle_type_is_plain() -> None:
    assert Obstacle(0, 1.0, 2.0, 0.5) == Obstacle(0, 1.0, 2.0, 0.5)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    commands=st.lists(
        st.tuples(
            st.floats(-1, 1), st.floats(0, 1), st.floats(0, 1), st.sampled_from([0.005, 0.01, 0.02, 0.025])
        ),
        min_size=1,
        max_size=30,
    ),
)
def test_same_seed_and_commands_give_the_same_run(
    seed: int, commands: list[tuple[float, float, float, float]]
) -> None:
    runs = []
    for _ in range(2):
        sim = Simulator(load_scenario("straight_4"), seed=seed)
        runs.append([sim.step(ActuatorCommand(s, t, b), dt) for s, t, b, dt in commands])
    for a, b in zip(*runs, strict=True):
        assert a.truth == b.truth and a.camera == b.camera and a.lidar == b.lidar and a.radar == b.radar
        assert -math.pi <= a.truth.yaw_rad <= math.pi and a.truth.speed_mps >= 0.0


def test_ground_truth_has_no_side_effects_and_counts_steps() -> None:
    sim = Simulator(load_scenario("straight_2"), seed=1)
    assert sim.ground_truth() == sim.ground_truth()
    assert sim.ground_truth().seq == 0
    out = drive(sim, ActuatorCommand(), 0.1)
    assert [o.truth.seq for o in out] == [1, 2, 3, 4, 5] and sim.ground_truth() == out[-1].truth


def test_render_on_demand_works_for_disabled_sensors() -> None:
    sim = Simulator(load_scenario("straight_2"), seed=3, sensors=())
    assert sim.step(ActuatorCommand(), DT).camera is None
    frame = sim.render("camera")
    assert isinstance(frame, CameraFrame) and frame.image.shape == (64, 128, 3) and frame.timestamp == DT
    with pytest.raises(ValueError, match="unknown sensor"):
        sim.render("sonar")
