"""Scenario files with listed obstacles, accepted by both worlds; a layout with no way through refused."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

from seod_sim.autopilot import GroundTruthPolicy
from seod_sim.scenario import load_scenario, way_through_gaps
from seod_sim.worlds import make_world

from seod.config import ConfigError

HEAD = "name: mine\nroad_length_m: 100\nroad_width_m: 10.5\nlanes: 3\n"


def write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "mine.yaml"
    p.write_text(HEAD + body, encoding="utf-8")
    return p


def test_listed_obstacles_stand_where_the_file_says_in_both_worlds() -> None:
    pytest.importorskip("highway_env")
    scenario = load_scenario("listed_3")
    assert scenario.obstacle_count == 3
    for world in ("sim", "highway-env"):
        w = make_world(world, scenario, seed=5)
        got = [(o.x_m, o.y_m, o.radius_m) for o in w.obstacles]
        assert got == [(68.0, -1.6, 0.6), (78.0, -3.5, 0.6), (90.0, -2.0, 0.9)], world
        truth = w.ground_truth()
        assert [(o.x_m, o.y_m) for o in truth.obstacles] == [g[:2] for g in got]
    env = make_world("highway-env", scenario, seed=5).env.unwrapped  # type: ignore[union-attr]
    boxes = [(float(o.position[0]), float(o.position[1]) - 3.5, o.LENGTH) for o in env.road.objects]  # lane 1 at 3.5
    expected = [(68.0, -1.6, 1.2), (78.0, -3.5, 1.2), (90.0, -2.0, 1.8)]  # squares of side 2·radius
    assert [b == pytest.approx(e) for b, e in zip(boxes, expected, strict=True)] == [True] * 3


def test_same_listed_file_drives_through_in_both_worlds() -> None:
    pytest.importorskip("highway_env")
    for world in ("sim", "highway-env"):
        w = make_world(world, load_scenario("listed_2"), seed=1, sensors=("radar",))
        policy = GroundTruthPolicy.for_simulator(w)
        truth = w.ground_truth()
        while not truth.done and w.t < 20:
            truth = w.step(policy.act(truth), 0.02).truth
        assert truth.finished and not truth.collided and not truth.off_road, world


def test_layout_without_way_through_is_refused_with_the_reason(tmp_path: Path) -> None:
    p = write(tmp_path, "obstacles:\n  - {x_m: 70.0, y_m: 2.0}\n  - {x_m: 80.0, y_m: -2.0}\n")
    with pytest.raises(ConfigError) as err:
        load_scenario(p)
    text = str(err.value)
    assert "mine.yaml: obstacles: expected a layout with a way through" in text
    assert "pass_clearance_m = 5 m" in text and "#0 at y +2.00 m" in text and "#1 at y -2.00 m" in text
    p2 = write(tmp_path, "way_through: false\nobstacles:\n  - {x_m: 70.0, y_m: 2.0}\n  - {x_m: 80.0, y_m: -2.0}\n")
    assert load_scenario(p2).obstacle_count == 2  # drivable without the guarantee, if the user says so


def test_gap_rule_is_the_straight_way_through() -> None:
    s = load_scenario("listed_2")
    listed = s.explicit_obstacles
    assert listed is not None
    gaps = way_through_gaps(s, listed)
    assert gaps == [pytest.approx((3.5, 3.65))]  # left edge: 5 m from y = −1.5, body 0.7 m inside


def test_bad_entries_name_their_index_and_key(tmp_path: Path) -> None:
    cases = {
        "obstacles:\n  - {x_m: 70.0}\n": "obstacles[0]",
        "obstacles:\n  - {x_m: 70.0, y_m: 1.0}\n  - {x_m: 80.0, y_m: 1.0, size: 2}\n": "obstacles[1]",
        "obstacles:\n  - {x_m: 170.0, y_m: -3.0}\n": "obstacles[0].x_m",
        "obstacles:\n  - {x_m: 70.0, y_m: -6.0}\n": "obstacles[0].y_m",
        "obstacles:\n  - {x_m: 70.0, y_m: -3.0, radius_m: -1}\n": "obstacles[0].radius_m",
        "obstacles: -1\n": "obstacles",
        "obstacles:\n  - {x_m: .nan, y_m: 1.0}\n": "obstacles[0].x_m",
        "obstacles:\n  - {x_m: 70.0, y_m: .nan}\n": "obstacles[0].y_m",
    }
    for body, key in cases.items():
        with pytest.raises(ConfigError) as err:
            load_scenario(write(tmp_path, body))
        assert f"mine.yaml: {key}" in str(err.value), body
