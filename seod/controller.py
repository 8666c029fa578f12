"""The main controller π (SEO.md §5): Θ → u = (steering, throttle, brake), before the safety filter Ψ.

Two implementations behind one interface (`Controller.act(theta) -> Command`), picked by
`ControllerConfig.kind`:

- `ClassicalController`: lane keeping plus obstacle avoidance on a lateral occupancy profile.
- `NeuralController`: an MLP in ONNX (models/policy.onnx, behaviour-cloned from the classical one by
  models/training/train_policy.py) on the same features, run by `seod.inference.OnnxRunner`.

Both see the world only through Θ. Every detector output is used with its age: its obstacle points
and the camera's lane estimate are moved by the ego motion since the frame's capture (`Timed.motion`,
dead-reckoned by the aggregate from odometry), so a gated camera still steers the car sensibly, and
worse the older its output is.

Where lane keeping gets its inputs: the camera detector regresses the ego's lateral offset from the
lane centre and its heading relative to the lane (output `lane`), propagated to now by odometry. Until
the camera has delivered once, the car is taken to be centred and aligned.

Features (`features()`, shared by both so that the neural policy can learn the classical one exactly):
    profile[j], j < bins   how free lane position b_j is: 1 − max over obstacles ahead (X ∈ [−behind,
                           lookahead] m, lane frame) of nearness·overlap, nearness = 1 − max(X, 0)/lookahead,
                           overlap = max(0, 1 − |Y − b_j|/clearance); in [0, 1], 1 = free.
                           b_j = linspace(−half_width, half_width, bins)
    offset / half_width    lane offset now
    heading                rad, relative to the lane, now
    speed / target_speed
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from seod import resources
from seod.aggregate import Lane, Theta
from seod.config import ControllerConfig
from seod.drivers import ActuatorCommand

DEFAULT_POLICY = resources.model("policy.onnx")
BEHIND_M = 2.0  # an obstacle is still avoided until it is this far behind the reference point
EXTRA_FEATURES = 3  # offset, heading, speed after the profile


@dataclass(frozen=True)
class Command:
    """u: front steering angle (rad, left > 0), throttle and brake in [0, 1] (never both > 0)."""

    steering_rad: float
    throttle: float
    brake: float

    @classmethod
    def from_accel(cls, steering_rad: float, accel: float) -> Command:
        """accel ∈ [−1, 1]: > 0 throttle, < 0 brake."""
        a = min(1.0, max(-1.0, accel))
        return cls(steering_rad, max(0.0, a), max(0.0, -a))

    @property
    def accel(self) -> float:
        return self.throttle - self.brake


class Controller(Protocol):
    config: ControllerConfig

    def act(self, theta: Theta) -> Command: ...

    def control(self, theta: Theta) -> ActuatorCommand: ...


class _Base:
    config: ControllerConfig

    def act(self, theta: Theta) -> Command:
        raise NotImplementedError

    def control(self, theta: Theta) -> ActuatorCommand:
        """The loop's ControllerPort: π(Θ) as the actuator command (before Ψ)."""
        u = self.act(theta)
        return ActuatorCommand(u.steering_rad, u.throttle, u.brake)


def feature_count(config: ControllerConfig) -> int:
    return config.profile_bins + EXTRA_FEATURES


def lane_positions(config: ControllerConfig) -> npt.NDArray[np.float64]:
    return _lane_positions(config.half_width_m, config.profile_bins)


@functools.lru_cache(maxsize=16)
def _lane_positions(half_width_m: float, bins: int) -> npt.NDArray[np.float64]:
    # Asked for on every tick: computed once per (half width, bins), read-only so no caller can alter it.
    positions = np.linspace(-half_width_m, half_width_m, bins)
    positions.flags.writeable = False
    return positions


def lane_now(theta: Theta) -> Lane:
    """The camera's lane estimate moved to now by the ego motion since its frame (centred if none)."""
    timed = theta.lane()
    if timed is None:
        return Lane(0.0, 0.0)
    lane, m = timed.value, timed.motion
    offset = lane.offset_m + m.dx_m * math.sin(lane.heading_rad) + m.dy_m * math.cos(lane.heading_rad)
    return Lane(offset, lane.heading_rad + m.dyaw_rad)


def obstacles_now(theta: Theta, config: ControllerConfig) -> npt.NDArray[np.float64]:
    """All obstacle points (x, y) in the current vehicle frame: detectors (age-compensated) and radar."""
    parts = [
        timed.motion.to_now(timed.value.obstacles(config.presence_threshold))
        for timed in theta.detections.values()
    ]
    if config.use_radar and theta.radar is not None:
        parts.append(theta.radar.motion.to_now(theta.radar.value.obstacles()))
    return np.concatenate(parts, axis=0) if parts else np.zeros((0, 2))


def occupancy_profile(
    points_lane: npt.NDArray[np.float64], config: ControllerConfig
) -> npt.NDArray[np.float64]:
    """profile[j] for obstacle points (X ahead, Y lane position) in the lane frame (see module doc)."""
    positions = lane_positions(config)
    profile = np.ones(config.profile_bins)
    if points_lane.shape[0] == 0:
        return profile
    ahead = points_lane[(points_lane[:, 0] >= -BEHIND_M) & (points_lane[:, 0] <= config.lookahead_m)]
    if ahead.shape[0] == 0:
        return profile
    nearness = 1.0 - np.maximum(0.0, ahead[:, 0]) / config.lookahead_m
    overlap = np.clip(1.0 - np.abs(positions[None, :] - ahead[:, 1:2]) / config.clearance_m, 0.0, 1.0)
    out: npt.NDArray[np.float64] = np.minimum(profile, np.min(1.0 - nearness[:, None] * overlap, axis=0))
    return out


def features(theta: Theta, config: ControllerConfig) -> npt.NDArray[np.float32]:
    """The controller's view of Θ as a float32 vector of `feature_count(config)` values."""
    lane = lane_now(theta)
    points = obstacles_now(theta, config)
    c, s = math.cos(lane.heading_rad), math.sin(lane.heading_rad)
    lane_points = np.empty_like(points)
    lane_points[:, 0] = points[:, 0] * c - points[:, 1] * s
    lane_points[:, 1] = lane.offset_m + points[:, 0] * s + points[:, 1] * c
    profile = occupancy_profile(lane_points, config)
    extra = [
        lane.offset_m / config.half_width_m,
        lane.heading_rad,
        theta.ego_speed_mps / config.target_speed_mps,
    ]
    return np.concatenate([profile, extra]).astype(np.float32)


def classical_command(f: npt.NDArray[np.floating], config: ControllerConfig) -> Command:
    """The classical law on a feature vector: pick a target lane position, steer to it, hold the speed.

    Target: the lane position whose profile is freest, preferring the centre and — so that the car does
    not hesitate between passing left and right — the side it is already on. With `path_weight` > 0,
    reaching it must also not cross a position more threatened than the current one (a near obstacle
    between here and there). That term is off by default: the committed policy (and the replay
    reference in tests/data) were made without it; on the 4-obstacle scenario without Ψ it turns one
    collision in 20 seeds into a finish (`make models` and `make replay-ref` after switching it on).
    """
    bins = config.profile_bins
    profile = np.asarray(f[:bins], dtype=np.float64)
    offset = float(f[bins]) * config.half_width_m
    heading = float(f[bins + 1])
    speed = float(f[bins + 2]) * config.target_speed_mps
    positions = lane_positions(config)
    threat = 1.0 - profile
    here = int(
        np.clip(np.rint((offset + config.half_width_m) / (2 * config.half_width_m) * (bins - 1)), 0, bins - 1)
    )
    crossing = np.zeros(bins)  # worst threat strictly between here and each position, above the current one
    for step in (1, -1):
        worst = threat[here]
        j = here + step
        while 0 <= j < bins:
            crossing[j] = worst - threat[here]
            worst = max(worst, threat[j])
            j += step
    cost = (
        config.block_weight * threat
        + config.path_weight * crossing
        + config.centre_weight * np.abs(positions) / config.half_width_m
        + config.stay_weight * np.abs(positions - offset) / config.half_width_m
    )
    target = float(positions[int(np.argmin(cost))])
    preview = max(config.min_preview_m, config.preview_time_s * speed)
    wanted_heading = math.atan2(target - offset, preview)
    steering = config.heading_gain * (wanted_heading - heading)
    steering = min(config.max_steering_rad, max(-config.max_steering_rad, steering))
    accel = config.speed_gain * (config.target_speed_mps - speed)
    return Command.from_accel(steering, accel)


class ClassicalController(_Base):
    def __init__(self, config: ControllerConfig) -> None:
        self.config = config

    def act(self, theta: Theta) -> Command:
        return classical_command(features(theta, self.config), self.config)


class NeuralController(_Base):
    """The ONNX policy: input `features` float32[1, F], output `command` float32[1, 2] = (steering, accel)."""

    def __init__(self, config: ControllerConfig, *, threads: int = 1) -> None:
        from seod.inference import OnnxRunner  # onnxruntime only when the neural policy is used

        self.config = config
        self.path = config.model or DEFAULT_POLICY
        self.runner = OnnxRunner(self.path, threads=threads, name="policy")
        spec = self.runner.input_spec("features")
        if spec.shape[-1] != feature_count(config):
            raise ValueError(
                f"{self.path}: the policy takes {spec.shape[-1]} features but the controller config gives "
                f"{feature_count(config)} (profile_bins = {config.profile_bins}); retrain with make models"
            )

    def act(self, theta: Theta) -> Command:
        f = features(theta, self.config)
        out = self.runner.run({"features": f[None, :]})["command"]
        steering = float(np.clip(out[0, 0], -self.config.max_steering_rad, self.config.max_steering_rad))
        return Command.from_accel(steering, float(out[0, 1]))


def make_controller(config: ControllerConfig) -> Controller:
    if config.kind == "neural":
        return NeuralController(config)
    return ClassicalController(config)


__all__ = [
    "ClassicalController",
    "Command",
    "Controller",
    "NeuralController",
    "classical_command",
    "feature_count",
    "features",
    "make_controller",
]
