"""Controller π: the classical law's behaviour, ages in its features, the ONNX policy against it."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seod import resources
from seod.aggregate import Aggregate, RadarState
from seod.config import ControllerConfig, load_config
from seod.controller import (
    ClassicalController,
    Command,
    NeuralController,
    classical_command,
    feature_count,
    features,
    make_controller,
    occupancy_profile,
)
from seod.inference import InputMismatch

CONFIG = ControllerConfig(use_radar=False)


def camera(
    lane: tuple[float, float] = (0.0, 0.0), obstacle: tuple[float, float] | None = None
) -> dict[str, np.ndarray]:
    """Camera-detector outputs with at most one obstacle at (range, bearing)."""
    k = 16
    out = {
        "presence": np.zeros((1, k), np.float32),
        "range_m": np.full((1, k), 40.0, np.float32),
        "bearing_rad": np.zeros((1, k), np.float32),
        "lane": np.array([lane], np.float32),
    }
    if obstacle is not None:
        out["presence"][0, 7] = 0.95
        out["range_m"][0, 7], out["bearing_rad"][0, 7] = obstacle
    return out


def theta_for(*, speed: float = 11.1, now: float = 0.0, stamp: float = 0.0, **kw):  # type: ignore[no-untyped-def]
    agg = Aggregate(["camera"])
    agg.update_radar(RadarState((), (), speed), now)
    agg.update_outputs("camera", camera(**kw), stamp)
    return agg.snapshot(now)


def test_free_road_steers_back_to_the_centre() -> None:
    ctl = ClassicalController(CONFIG)
    assert ctl.act(theta_for(lane=(2.0, 0.0))).steering_rad < -0.05  # left of centre: steer right
    assert ctl.act(theta_for(lane=(-2.0, 0.0))).steering_rad > 0.05
    centred = ctl.act(theta_for(lane=(0.0, 0.0)))
    assert abs(centred.steering_rad) < 1e-6


def test_obstacle_is_passed_on_the_freer_side_ties_on_the_side_the_car_is_on() -> None:
    ctl = ClassicalController(CONFIG)
    # Obstacle 15 m ahead, 1.5 m left of the lane centre, car centred: pass on the right.
    assert ctl.act(theta_for(obstacle=(15.0, math.atan2(1.5, 15.0)))).steering_rad < -0.1
    assert ctl.act(theta_for(obstacle=(15.0, math.atan2(-1.5, 15.0)))).steering_rad > 0.1
    # Obstacle on the centre line, car 0.5 m left of it: equal room either side, so it stays left —
    # although, with the road free, it would steer back to the centre.
    on_centre = (15.0, math.atan2(-0.5, 15.0))
    assert ctl.act(theta_for(lane=(0.5, 0.0))).steering_rad < 0
    assert ctl.act(theta_for(lane=(0.5, 0.0), obstacle=on_centre)).steering_rad > 0.1
    assert ctl.act(theta_for(lane=(-0.5, 0.0), obstacle=(15.0, math.atan2(0.5, 15.0)))).steering_rad < -0.1


def test_speed_is_held_with_throttle_or_brake_never_both() -> None:
    ctl = ClassicalController(CONFIG)
    slow = ctl.act(theta_for(speed=8.0))
    fast = ctl.act(theta_for(speed=14.0))
    assert slow.throttle > 0 and slow.brake == 0
    assert fast.brake > 0 and fast.throttle == 0
    assert Command.from_accel(0.0, -3.0) == Command(0.0, 0.0, 1.0)


def test_a_stale_output_is_used_with_its_age() -> None:
    """An obstacle seen 20 m ahead one second ago, at 10 m/s, is now 10 m ahead; the lane estimate
    of a car heading 0.1 rad off the lane has moved by the lateral drift since."""
    fresh = features(theta_for(speed=10.0, now=0.0, stamp=0.0, obstacle=(20.0, 0.0)), CONFIG)
    stale = features(theta_for(speed=10.0, now=1.0, stamp=0.0, obstacle=(20.0, 0.0)), CONFIG)
    centre = CONFIG.profile_bins // 2
    assert fresh[centre] == pytest.approx(20.0 / CONFIG.lookahead_m)
    assert stale[centre] == pytest.approx(10.0 / CONFIG.lookahead_m, abs=1e-4)
    drift = features(theta_for(speed=10.0, now=1.0, stamp=0.0, lane=(0.0, 0.1)), CONFIG)
    assert drift[CONFIG.profile_bins] * CONFIG.half_width_m == pytest.approx(10.0 * math.sin(0.1), rel=1e-3)


def test_no_camera_yet_means_centred_and_aligned() -> None:
    agg = Aggregate(["camera"])
    agg.update_radar(RadarState((), (), 11.1), 0.0)
    f = features(agg.snapshot(0.0), CONFIG)
    assert f.shape == (feature_count(CONFIG),)
    assert np.all(f[: CONFIG.profile_bins] == 1.0) and f[CONFIG.profile_bins] == 0.0


def test_radar_objects_are_avoided_when_configured() -> None:
    agg = Aggregate(["camera"])
    agg.update_radar(RadarState((15.0,), (math.pi,), 11.1), 0.0)  # dead ahead
    agg.update_outputs("camera", camera(), 0.0)
    with_radar = features(agg.snapshot(0.0), dataclasses.replace(CONFIG, use_radar=True))
    without = features(agg.snapshot(0.0), CONFIG)
    centre = CONFIG.profile_bins // 2
    assert with_radar[centre] < 0.5 and without[centre] == 1.0


# --- the neural policy ----------------------------------------------------------------------------------


def random_features(n: int, seed: int, config: ControllerConfig) -> np.ndarray:
    from seod_experiments.policy_data import (
        synthetic_features,  # torch-free: training is not a test dependency
    )

    return synthetic_features(n, config, seed)


def test_policy_runs_through_onnxruntime_and_clones_the_classical_law() -> None:
    config = load_config().controller
    card = json.loads((resources.model("policy.json")).read_text())
    policy = NeuralController(dataclasses.replace(config, kind="neural"))
    x = random_features(600, seed=424242, config=config)
    pred = np.array([policy.runner.run({"features": f[None]})["command"][0] for f in x])
    target = np.array([[c.steering_rad, c.accel] for c in (classical_command(f, config) for f in x)])
    mae = float(np.mean(np.abs(np.clip(pred[:, 0], -0.5, 0.5) - target[:, 0])))
    assert mae <= card["held_out"]["steering_mae_rad"] + 0.01
    decisive = np.abs(target[:, 0]) > 0.05
    agreement = float(np.mean(np.sign(pred[decisive, 0]) == np.sign(target[decisive, 0])))
    assert agreement >= card["held_out"]["steering_sign_agreement"] - 0.03


def test_policy_rejects_malformed_features_clearly() -> None:
    policy = NeuralController(dataclasses.replace(load_config().controller, kind="neural"))
    with pytest.raises(InputMismatch, match="features"):
        policy.runner.run({"features": np.zeros((1, 5), np.float32)})
    with pytest.raises(InputMismatch, match="float32"):
        policy.runner.run({"features": np.zeros((1, feature_count(policy.config)), np.float64)})


def test_policy_and_config_must_agree_on_the_feature_layout() -> None:
    config = dataclasses.replace(load_config().controller, kind="neural", profile_bins=11)
    with pytest.raises(ValueError, match="profile_bins"):
        NeuralController(config)


def test_config_picks_the_implementation() -> None:
    config = load_config().controller
    assert isinstance(make_controller(dataclasses.replace(config, kind="classical")), ClassicalController)
    assert isinstance(make_controller(dataclasses.replace(config, kind="neural")), NeuralController)


# --- invariants ------------------------------------------------------------------------------------------

obstacle_points = st.lists(st.tuples(st.floats(-10.0, 60.0), st.floats(-8.0, 8.0)), min_size=0, max_size=6)


@settings(max_examples=80, deadline=None)
@given(points=obstacle_points, extra=st.tuples(st.floats(-10.0, 60.0), st.floats(-8.0, 8.0)))
def test_profile_is_in_unit_range_and_an_extra_obstacle_never_frees_a_position(
    points: list[tuple[float, float]], extra: tuple[float, float]
) -> None:
    base = occupancy_profile(np.array(points, dtype=np.float64).reshape(-1, 2), CONFIG)
    more = occupancy_profile(np.array([*points, extra], dtype=np.float64).reshape(-1, 2), CONFIG)
    assert np.all((base >= 0.0) & (base <= 1.0))
    assert np.all(more <= base + 1e-12)


@settings(max_examples=80, deadline=None)
@given(
    profile=st.lists(st.floats(0.0, 1.0), min_size=CONFIG.profile_bins, max_size=CONFIG.profile_bins),
    offset=st.floats(-1.5, 1.5),
    heading=st.floats(-1.0, 1.0),
    speed=st.floats(0.0, 2.0),
)
def test_classical_command_is_always_within_limits(
    profile: list[float], offset: float, heading: float, speed: float
) -> None:
    u = classical_command(np.array([*profile, offset, heading, speed]), CONFIG)
    assert abs(u.steering_rad) <= CONFIG.max_steering_rad
    assert 0.0 <= u.throttle <= 1.0 and 0.0 <= u.brake <= 1.0
    assert u.throttle == 0.0 or u.brake == 0.0
