"""Closed-loop drives of the simulator with the project's perception and controller (no torch).

sensor frames → ONNX detectors → Aggregate Θ → controller π → (safety filter Ψ) → simulator, every
tick τ. Used by the tests (the committed models drive the §9 scenarios) and by models/train_policy.py
(the states the policy visits, labelled by the classical law: one DAgger round).

`detector_every` runs a detector only at every n-th of its frames, so Θ holds stale outputs — the
controller must then use them with their age.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from seod_sim.scenario import Scenario
from seod_sim.world import Simulator

from seod.aggregate import Aggregate, RadarState, kinematic_yaw_rate
from seod.controller import Controller, features
from seod.detectors import OnnxDetector
from seod.drivers import ActuatorCommand

Shield = Callable[[Sequence[tuple[float, float]], float], float]  # Ψ: (x, steering) → steering


@dataclass
class DriveResult:
    finished: bool = False
    collided: bool = False
    off_road: bool = False
    ticks: int = 0
    min_gap_m: float = math.inf  # smallest distance between the reference point and an obstacle centre
    interventions: int = 0
    max_age_s: dict[str, float] = field(default_factory=dict)
    features: list[np.ndarray] = field(default_factory=list)


def drive(
    scenario: Scenario,
    seed: int,
    controller: Controller,
    detectors: Mapping[str, OnnxDetector],
    *,
    shield: Shield | None = None,
    detector_every: Mapping[str, int] | None = None,
    tau_s: float = 0.02,
    max_time_s: float = 30.0,
    steering_noise: Callable[[int], float] | None = None,
    record_features: bool = False,
) -> DriveResult:
    """One run from the start line until the finish, a collision, a road departure or `max_time_s`."""
    sim = Simulator(scenario, seed=seed)
    aggregate = Aggregate(detectors)
    every = dict(detector_every or {})
    seen = dict.fromkeys(detectors, 0)
    result = DriveResult(max_age_s=dict.fromkeys(detectors, 0.0))
    out = sim.observe()
    command = ActuatorCommand()
    l_f, l_r = scenario.vehicle.l_f_m, scenario.vehicle.l_r_m
    while not out.done and out.t < max_time_s:
        now = out.t
        obstacles: list[tuple[float, float]] = []
        if out.radar is not None:
            obstacles = out.radar.state
            r, xi = zip(*obstacles, strict=True) if obstacles else ((), ())
            aggregate.update_radar(
                RadarState(tuple(r), tuple(xi), out.radar.ego_speed_mps), out.radar.timestamp
            )
        speed = aggregate.snapshot(now).ego_speed_mps
        aggregate.update_odometry(speed, kinematic_yaw_rate(speed, command.steering_rad, l_f, l_r), now)
        for name, detector in detectors.items():
            frame = out.camera if detector.input.name == "image" else out.lidar
            if frame is None:
                continue
            if seen[name] % every.get(name, 1) == 0:
                aggregate.update_outputs(name, detector.infer(detector.prepare(frame)), frame.timestamp)
            seen[name] += 1
        theta = aggregate.snapshot(now)
        for name, timed in theta.detections.items():
            result.max_age_s[name] = max(result.max_age_s[name], timed.age_s)
        if record_features:
            result.features.append(features(theta, controller.config))
        u = controller.act(theta)
        steering = u.steering_rad
        if steering_noise is not None:
            steering += steering_noise(result.ticks)
        if shield is not None and obstacles:
            filtered = shield(obstacles, steering)
            result.interventions += filtered != steering
            steering = filtered
        command = ActuatorCommand(steering, u.throttle, u.brake)
        out = sim.step(command, tau_s)
        result.ticks += 1
        for o in out.truth.obstacles:
            result.min_gap_m = min(result.min_gap_m, o.r)
    result.finished, result.collided, result.off_road = (
        out.truth.finished,
        out.truth.collided,
        out.truth.off_road,
    )
    return result


def safety_shield(config: object | None = None) -> Shield:
    """Ψ of seod.safety with the default (or given) SafetyConfig, in steering terms."""
    from seod.config import SafetyConfig
    from seod.safety.filter import SafetyFilter

    psi = SafetyFilter(config if isinstance(config, SafetyConfig) else SafetyConfig())

    def shield(obstacles: Sequence[tuple[float, float]], steering: float) -> float:
        return psi.filter_steering(obstacles, steering)[0]

    return shield
