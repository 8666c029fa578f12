"""The barrier in highway-env (issue 18): why 3 filtered drives once dipped below h = 0, held as tests.

The cause was the road, not the vehicle model: on highway-v0's 4-m lanes seod's camera lane detector
(trained on 3.5-m lanes) misjudged the lateral offset by up to 0.9 m and the heading by up to
0.037 rad, so the braking fallback's road check refused every admissible steering and steered into
the barrier. highway-env now drives the scenario's lanes (3.5 m).
"""

from __future__ import annotations

import dataclasses
import logging
import os

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
pytest.importorskip("highway_env", reason="the optional extra `highway` (make test installs it)")

from seod_experiments.grid import RunSpec
from seod_experiments.runs import run_one
from seod_sim.highway_world import HighwayWorld
from seod_sim.scenario import load_scenario
from seod_sim.worlds import make_world

from seod import resources
from seod.config import load_config
from seod.detectors import OnnxDetector

# The detector's largest error at these poses in `sim` is 0.072 m and 0.008 rad; on 4-m lanes it was
# 0.90 m and 0.037 rad. Twice the sim figures separates the two.
OFFSET_TOLERANCE_M = 0.15
HEADING_TOLERANCE_RAD = 0.016


def test_camera_lane_estimate_holds_on_highway_envs_road() -> None:
    world = HighwayWorld(load_scenario("straight_0"), seed=1, sensors=("camera",), tau_s=0.02)
    detector = OnnxDetector(resources.models_dir() / "camera_detector.onnx")
    worst_offset = worst_heading = 0.0
    for y in (-4.0, -3.0, 3.0, 4.0):  # beside the way through, where the fallback decides
        for yaw in (-0.06, 0.0, 0.06):
            st = world.rig.vehicle
            st.x_m, st.y_m, st.yaw_rad = 16.0, y, yaw
            lane = np.asarray(detector.infer(detector.prepare(world.render("camera")))["lane"]).ravel()
            worst_offset = max(worst_offset, abs(float(lane[0]) - y))
            worst_heading = max(worst_heading, abs(float(lane[1]) - yaw))
    world.close()
    assert worst_offset < OFFSET_TOLERANCE_M and worst_heading < HEADING_TOLERANCE_RAD


def test_filtered_drive_keeps_the_barrier_at_every_tick() -> None:
    # The drive of the full grid that had h < 0 on 7 ticks (min -0.0020) on 4-m lanes.
    spec = RunSpec(20.0, "filtered", 2, "offloading", "oracle", 6, "highway-env")
    result = run_one(spec, load_config(resources.config_dir() / "highway_env.yaml"))
    assert result.outcome == "finished" and not result.own_verdict["collided"]
    assert result.ticks_h_negative == 0 and result.min_barrier_h >= 0.0


def test_lanes_the_detector_was_not_trained_on_are_warned_about(caplog: pytest.LogCaptureFixture) -> None:
    shipped = load_scenario("straight_0")
    with caplog.at_level(logging.WARNING, logger="seod_sim.worlds"):
        make_world("sim", shipped, seed=0, sensors=("radar",))
        assert not caplog.records  # 3.5-m lanes: the detector's own
        wide = dataclasses.replace(shipped, name="wide", road_width_m=12.0)  # highway-v0's 4-m lanes
        make_world("sim", wide, seed=0, sensors=("radar",))
    assert len(caplog.records) == 1 and "lanes of 4 m" in caplog.text and "3.5-m lanes" in caplog.text
