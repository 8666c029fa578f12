"""Aggregate Θ: latest output per model by capture stamp, ages, odometry motion, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seod.aggregate import (
    Aggregate,
    AggregateError,
    Detections,
    Motion,
    RadarState,
    kinematic_yaw_rate,
)


def outputs(
    k: int = 4, *, present: int | None = None, r: float = 10.0, lane: bool = False
) -> dict[str, np.ndarray]:
    presence = np.zeros((1, k), np.float32)
    if present is not None:
        presence[0, present] = 0.9
    out = {
        "presence": presence,
        "range_m": np.full((1, k), r, np.float32),
        "bearing_rad": np.linspace(-0.5, 0.5, k, dtype=np.float32)[None],
    }
    if lane:
        out["lane"] = np.array([[0.5, -0.1]], np.float32)
    return out


def test_snapshot_carries_each_outputs_age_and_missing_models() -> None:
    agg = Aggregate(["camera", "lidar"])
    agg.update_outputs("camera", outputs(lane=True), stamp_s=1.00)
    theta = agg.snapshot(1.30)
    assert theta.missing == ("lidar",)
    assert set(theta.detections) == {"camera"}
    assert theta.detections["camera"].age_s == pytest.approx(0.30)
    assert theta.detections["camera"].is_stale(0.2) and not theta.detections["camera"].is_stale(0.5)
    lane = theta.lane()
    assert (
        lane is not None and lane.value.offset_m == pytest.approx(0.5) and lane.age_s == pytest.approx(0.30)
    )


def test_gated_model_keeps_its_last_output_and_ages() -> None:
    agg = Aggregate(["camera"])
    agg.update_outputs("camera", outputs(present=1), stamp_s=0.0)
    ages = [agg.snapshot(t).detections["camera"].age_s for t in (0.02, 0.04, 0.06)]
    assert ages == pytest.approx([0.02, 0.04, 0.06])
    agg.update_outputs("camera", outputs(present=2), stamp_s=0.06)
    theta = agg.snapshot(0.06)
    assert theta.detections["camera"].age_s == 0.0
    assert theta.detections["camera"].value.presence[2] == pytest.approx(0.9)


def test_older_output_never_replaces_a_fresher_one() -> None:
    agg = Aggregate(["lidar"])
    assert agg.update_outputs("lidar", outputs(present=0), stamp_s=0.10)
    assert not agg.update_outputs("lidar", outputs(present=3), stamp_s=0.04)  # a late offload reply
    assert agg.out_of_order == 1
    held = agg.snapshot(0.12).detections["lidar"]
    assert held.stamp_s == 0.10 and held.value.presence[0] == pytest.approx(0.9)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda o: o.pop("range_m"), "missing"),
        (lambda o: o.__setitem__("range_m", np.zeros((1, 5), np.float32)), "expected shape"),
        (lambda o: o.__setitem__("bearing_rad", np.zeros((2, 4), np.float32)), "expected shape"),
        (lambda o: o.__setitem__("presence", np.full((1, 4), np.nan, np.float32)), "non-finite"),
        (lambda o: o.__setitem__("lane", np.zeros((1, 3), np.float32)), "lane"),
    ],
)
def test_malformed_outputs_are_rejected_and_the_held_one_kept(mutate, message) -> None:  # type: ignore[no-untyped-def]
    agg = Aggregate(["camera"])
    agg.update_outputs("camera", outputs(present=1), stamp_s=0.0)
    bad = outputs()
    mutate(bad)
    with pytest.raises(AggregateError, match=message):
        agg.update_outputs("camera", bad, stamp_s=0.02)
    assert agg.snapshot(0.02).detections["camera"].stamp_s == 0.0


def test_unknown_model_is_an_error() -> None:
    with pytest.raises(AggregateError, match="unknown model 'camra'"):
        Aggregate(["camera"]).update_outputs("camra", outputs(), 0.0)


def test_detection_points_are_in_the_vehicle_frame() -> None:
    det = Detections.from_outputs(
        {
            "presence": np.array([[0.9, 0.1, 0.7]], np.float32),
            "range_m": np.array([[10.0, 5.0, 20.0]], np.float32),
            "bearing_rad": np.array([[0.0, 0.3, math.pi / 2]], np.float32),
        }
    )
    points = det.obstacles()
    np.testing.assert_allclose(points, [[10.0, 0.0], [0.0, 20.0]], atol=1e-5)


def test_radar_state_dead_ahead_is_xi_pi() -> None:
    state = RadarState((10.0, 5.0), (math.pi, -math.pi / 2), 11.0)
    np.testing.assert_allclose(state.obstacles(), [[10.0, 0.0], [0.0, 5.0]], atol=1e-9)
    with pytest.raises(AggregateError):
        RadarState((1.0,), (), 0.0)


def test_motion_without_odometry_is_straight_at_the_current_speed() -> None:
    agg = Aggregate(["camera"])
    agg.update_radar(RadarState((), (), 10.0), 0.0)
    agg.update_outputs("camera", outputs(), 0.0)
    m = agg.snapshot(0.5).detections["camera"].motion
    assert (m.dx_m, m.dy_m, m.dyaw_rad) == pytest.approx((5.0, 0.0, 0.0))


def test_odometry_on_a_circle_matches_the_exact_arc() -> None:
    agg = Aggregate(["camera"])
    v, w, dt = 10.0, 0.4, 0.01
    for i in range(101):
        agg.update_odometry(v, w, i * dt)
    m = agg.motion_since(0.0, 1.0)
    radius = v / w
    assert m.dyaw_rad == pytest.approx(w * 1.0)
    assert m.dx_m == pytest.approx(radius * math.sin(w), rel=1e-3)
    assert m.dy_m == pytest.approx(radius * (1 - math.cos(w)), rel=1e-3)


@settings(max_examples=60, deadline=None)
@given(
    dx=st.floats(-20, 20),
    dy=st.floats(-5, 5),
    dyaw=st.floats(-1.0, 1.0),
    px=st.floats(-50, 50),
    py=st.floats(-50, 50),
)
def test_motion_to_now_preserves_world_distances(
    dx: float, dy: float, dyaw: float, px: float, py: float
) -> None:
    """A static point seen from the moved vehicle keeps its distance to the moved vehicle's past spot."""
    m = Motion(dx, dy, dyaw)
    now = m.to_now(np.array([[px, py]]))[0]
    past_origin_now = m.to_now(np.array([[0.0, 0.0]]))[0]
    assert math.dist(now, past_origin_now) == pytest.approx(math.hypot(px, py), abs=1e-6)
    assert math.hypot(*now) == pytest.approx(math.hypot(px - dx, py - dy), abs=1e-6)


def test_kinematic_yaw_rate_matches_the_bicycle() -> None:
    assert kinematic_yaw_rate(10.0, 0.0) == 0.0
    beta = math.atan(0.5 * math.tan(0.3))
    assert kinematic_yaw_rate(10.0, 0.3) == pytest.approx(10.0 * math.sin(beta) / 2.0)
