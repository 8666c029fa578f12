"""The filtered control beyond Ψ: the road check and braking fallback, the obstacle memory of x, the
scenario rule (a way through by construction), the window cap check, strict JSON."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from seod_experiments.closed_loop import simulate
from seod_sim.scenario import load_scenario
from seod_sim.world import place_obstacles

from seod import strict_json
from seod.aggregate import Aggregate
from seod.config import ConfigError, SafetyConfig, load_config
from seod.drivers import RadarObject, RadarScan
from seod.runtime import TableSafety, build_detectors
from seod.safety.memory import ObstacleMemory
from seod.safety.model import barrier, beta_from_steering, beta_max, steering_from_beta
from seod.safety.road import RoadView, keeps_road, reach_m

CFG = SafetyConfig()
FB = CFG.fallback
BMAX = beta_max(CFG)
TAU = 0.02


def step(y: float, yaw: float, beta: float, v: float) -> tuple[float, float]:
    """Exact kinematic bicycle over one tick at constant β (the simulator's model)."""
    s = v * TAU
    kappa = math.sin(beta) / CFG.l_r_m
    course = yaw + beta
    if abs(kappa) < 1e-12:
        return y + s * math.sin(course), yaw
    return y + (math.cos(course) - math.cos(course + kappa * s)) / kappa, yaw + kappa * s


@given(
    st.floats(-3.8, 3.8),
    st.floats(-0.3, 0.3),
    st.floats(3.0, 15.0),
    st.lists(st.floats(-1.0, 1.0), min_size=150, max_size=150),
)
@settings(max_examples=60, deadline=None)
def test_steering_only_what_keeps_the_road_never_leaves_it(
    y: float, yaw: float, v: float, wishes: list[float]
) -> None:
    """An adversarial π (any steering, every tick) with only road-keeping steerings applied (the
    nearest to π's wish, else course parallel to the road) stays on the road — the invariant the
    braking fallback rests on (estimate = truth here; the margins cover the estimate's error)."""
    if reach_m(y, yaw, FB) > FB.road_half_width_m - FB.edge_margin_m:
        return
    grid = [-BMAX + 2 * BMAX * k / 64 for k in range(65)]
    for wish in wishes:
        road = RoadView(y, yaw, v)
        kept = [b for b in grid if keeps_road(road, b, TAU, CFG.a_max_mps2, BMAX, CFG.l_r_m, FB)]
        beta = min(kept, key=lambda b: abs(b - wish * BMAX)) if kept else max(-BMAX, min(BMAX, -yaw))
        y, yaw = step(y, yaw, beta, v)
        assert reach_m(y, yaw, FB) <= FB.road_half_width_m, (y, yaw)


def test_keeps_road_rejects_steering_off_the_edge_and_accepts_the_lane() -> None:
    centred = RoadView(0.0, 0.0, 11.0)
    assert keeps_road(centred, 0.0, TAU, CFG.a_max_mps2, BMAX, CFG.l_r_m, FB)
    assert keeps_road(centred, BMAX, TAU, CFG.a_max_mps2, BMAX, CFG.l_r_m, FB)  # one tick: can still straighten
    edge = RoadView(FB.road_half_width_m - FB.edge_margin_m - 0.95, 0.3, 11.0)  # near the left edge, heading left
    assert not keeps_road(edge, BMAX, TAU, CFG.a_max_mps2, BMAX, CFG.l_r_m, FB)


@pytest.fixture(scope="module")
def safety() -> TableSafety:
    return TableSafety(CFG, tau_s=TAU)


def test_braking_fallback_when_no_admissible_steering_keeps_the_road(safety: TableSafety) -> None:
    """Near the left edge, heading slightly left, an obstacle ahead slightly right: every steering Ψ
    admits points further left than the car can straighten up from on the road."""
    road = RoadView(3.55, 0.03, 11.0)
    obstacle = (7.5, math.pi - 0.2)  # 7.5 m ahead, bearing 0.2 rad to the right
    assert safety.filter.filter_beta(safety.closer([obstacle]), 0.0).feasible  # Ψ itself has a way: left
    out = safety.shield([obstacle], 0.0, road)
    assert out.brake and out.intervened
    assert keeps_road(road, beta_from_steering(out.steering_rad), TAU, CFG.a_max_mps2, BMAX, CFG.l_r_m, FB)
    # Without the road constraint Ψ alone steers (no brake), and in the lane's middle it still can.
    assert not safety.shield([obstacle], 0.0, None).brake
    assert not safety.shield([obstacle], 0.0, RoadView(0.0, 0.0, 11.0)).brake


def test_unfiltered_control_neither_brakes_nor_steers(safety: TableSafety) -> None:
    off = TableSafety(dataclasses.replace(CFG, filtered=False), safety.table, TAU)
    road = RoadView(3.65, 0.0, 11.0)
    out = off.shield([(7.5, math.pi - 0.2)], 0.1, road)
    assert (out.steering_rad, out.intervened, out.brake) == (0.1, False, False)


def test_a_drive_with_no_way_through_stops_safely() -> None:
    """One obstacle on the centre line (way_through: false): Ψ cannot pass it on the 10.5 m road, so the
    filtered control brakes to a stop — no collision, not off the road. (The brake starts only when no
    admissible steering keeps the road, so this stop may end slightly inside h < 0: without a way
    through, the safe set cannot be kept; the §9 scenarios always have one.)"""
    base = load_scenario("straight_0")
    scenario = dataclasses.replace(base, obstacles=1, way_through=False)
    seed = next(s for s in range(500) if abs(place_obstacles(scenario, s)[0].y_m) < 0.3)
    config = load_config()
    result, loop = simulate(config, scenario, seed, detectors=build_detectors(config))
    assert result.outcome == "stopped", result.outcome
    assert result.braking_ticks > 0 and loop.counters.braking_ticks == result.braking_ticks
    assert result.safety.min_distance_m > 3.0  # reference point to the obstacle's centre


def test_obstacle_memory_keeps_what_left_the_field_of_view() -> None:
    aggregate = Aggregate([])
    memory = ObstacleMemory(hold_s=1.0)
    memory.observe(RadarScan(0.0, 0, (RadarObject(7, 2.0, 4.0, -10.0, 0.0),), 10.0))
    for k in range(1, 11):  # straight ahead at 10 m/s; the object is no longer in the scans
        t = k * 0.02
        aggregate.update_odometry(10.0, 0.0, t)
        memory.observe(RadarScan(t, k, (), 10.0))
    (r, xi), = memory.state(aggregate, 0.2)
    assert r == pytest.approx(math.hypot(0.0, 4.0), abs=0.05)  # passed 2 m: now beside the car
    assert abs(xi) == pytest.approx(math.pi / 2, abs=0.02)
    assert memory.state(aggregate, 1.3) == []  # forgotten hold_s after the last sighting


@given(st.integers(0, 10_000), st.sampled_from(["straight_2", "straight_4"]))
@settings(max_examples=60, deadline=None)
def test_every_scenario_has_a_way_through(seed: int, name: str) -> None:
    """The rule of seod_sim.scenario: driving straight along y* passes every obstacle inside the safe
    set of the default safety filter (h ≥ 0 all along) with the body on the road."""
    scenario = load_scenario(name)
    obstacles = place_obstacles(scenario, seed)
    sides = [s for s in (1.0, -1.0) if all(abs(o.y_m - scenario.way_through_y(s)) >= scenario.pass_clearance_m for o in obstacles)]
    assert sides, "no side leaves the way through free"
    y = scenario.way_through_y(sides[0])
    assert abs(y) + scenario.vehicle.width_m / 2 < scenario.road_width_m / 2
    xs = np.arange(0.0, scenario.road_length_m, 0.05)
    for o in obstacles:
        r = np.hypot(xs - o.x_m, y - o.y_m)
        xi = np.arctan2(y - o.y_m, xs - o.x_m)
        assert min(barrier(float(a), float(b), CFG) for a, b in zip(r, xi, strict=True)) >= 0.0


def test_pass_clearance_covers_the_filters_straight_pass_distance() -> None:
    xi = np.linspace(0.0, math.pi, 20_001)
    r_min = CFG.r_bar_m / (CFG.sigma * np.cos(xi / 2) + 1 - CFG.sigma)
    assert load_scenario("straight_4").pass_clearance_m >= float(np.max(r_min * np.sin(xi)))


def test_a_window_cap_beyond_what_the_table_certifies_is_refused(tmp_path: Path) -> None:
    config = tmp_path / "long.yaml"
    default = Path(load_config().source)
    config.write_text(default.read_text().replace("max_window: 50", "max_window: 200"))
    for name in ("platforms", "sensors.yaml", "scenarios", "zenoh", "seod.dbc"):
        (tmp_path / name).symlink_to(default.parent / name)
    (tmp_path.parent / "models").exists() or (tmp_path.parent / "models").symlink_to(default.parent.parent / "models")
    with pytest.raises(ConfigError) as err:
        load_config(config)
    assert "runtime.max_window" in str(err.value) and "at most 125 ticks" in str(err.value)


def test_strict_json_writes_no_non_standard_literals() -> None:
    text = strict_json.dumps({"a": math.inf, "b": -math.inf, "c": math.nan, "d": [1.5, Path("x")]})
    assert "Infinity" not in text and "NaN" not in text
    data = json.loads(text)
    assert data == {"a": "inf", "b": "-inf", "c": "nan", "d": [1.5, "x"]}
    assert strict_json.number(data["a"]) == math.inf and math.isnan(strict_json.number(data["c"]))
    assert steering_from_beta(beta_from_steering(0.3)) == pytest.approx(0.3)
