"""The built-in driver policy: drives from ground truth (a stand-in until a neural controller exists).

Lane keeping + steering around obstacles + speed held in the band. For each obstacle ahead it picks
the side to pass (the feasible one closest to where the previous pass ended), giving a lateral
target y_pass = y_o ± (radius + half width + clearance) clamped to the road; the reference path is
piecewise linear through those targets and back to the start lane, followed by pure pursuit.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from seod_sim.scenario import Scenario
from seod_sim.world import Obstacle, RunResult, Simulator
from seod_sim.worlds import SimulatedWorld

from seod.drivers import ActuatorCommand, GroundTruth


@dataclass(frozen=True)
class PolicyParams:
    clearance_m: float = 1.6  # free space between the body side and the obstacle
    edge_margin_m: float = 0.35  # free space kept to the road edge
    approach_m: float = 14.0  # start moving over this far before an obstacle
    depart_m: float = 3.5  # hold the pass offset this far after it
    lookahead_min_m: float = 4.0
    lookahead_s: float = 0.45
    speed_gain: float = 1.5  # (m/s²) per (m/s) of speed error


class GroundTruthPolicy:
    """u = π(ground truth). `act(truth)` returns the command for the next tick."""

    def __init__(
        self,
        scenario: Scenario,
        obstacles: tuple[Obstacle, ...],
        target_speed_mps: float,
        start_y: float,
        params: PolicyParams | None = None,
    ) -> None:
        self.scenario = scenario
        self.params = params or PolicyParams()
        lo, hi = scenario.speed_band_mps
        self.target_speed = min(max(target_speed_mps, lo), hi)
        self.home_y = start_y
        self.waypoints = self._plan(sorted(obstacles, key=lambda o: o.x_m))

    @classmethod
    def for_simulator(cls, sim: SimulatedWorld, params: PolicyParams | None = None) -> GroundTruthPolicy:
        return cls(sim.scenario, sim.obstacles, sim.target_speed_mps, sim.vehicle.y_m, params)

    def _plan(self, obstacles: list[Obstacle]) -> list[tuple[float, float]]:
        p, s, v = self.params, self.scenario, self.scenario.vehicle
        y_lim = s.road_width_m / 2 - v.width_m / 2 - p.edge_margin_m
        points: list[tuple[float, float]] = [(-1e9, self.home_y)]
        prev_y = self.home_y
        for o in obstacles:
            offset = o.radius_m + v.width_m / 2 + p.clearance_m
            options = []
            for side in (1.0, -1.0):
                y = min(max(o.y_m + side * offset, -y_lim), y_lim)
                gap = abs(y - o.y_m) - o.radius_m - v.width_m / 2
                options.append((gap < 0.5, -min(gap, p.clearance_m), abs(y - prev_y), y))
            y_pass = min(options)[3]
            points.append((o.x_m - p.approach_m, points[-1][1] if len(points) > 1 else self.home_y))
            points.append((o.x_m - v.length_m / 2, y_pass))
            points.append((o.x_m + p.depart_m, y_pass))
            prev_y = y_pass
        points.append((points[-1][0] + p.approach_m, self.home_y))
        points.append((1e9, self.home_y))
        # Approach points may fall before the previous obstacle's hold: keep x increasing.
        clean: list[tuple[float, float]] = []
        for x, y in points:
            if clean and x <= clean[-1][0]:
                continue
            clean.append((x, y))
        return clean

    def reference_y(self, x: float) -> float:
        pts = self.waypoints
        for (x0, y0), (x1, y1) in itertools.pairwise(pts):
            if x0 <= x <= x1:
                return y0 + (y1 - y0) * (x - x0) / (x1 - x0)
        return self.home_y

    def act(self, truth: GroundTruth) -> ActuatorCommand:
        p, v = self.params, self.scenario.vehicle
        lookahead = max(p.lookahead_min_m, p.lookahead_s * truth.speed_mps)
        x_t = truth.x_m + lookahead
        y_t = self.reference_y(x_t)
        alpha = math.atan2(y_t - truth.y_m, x_t - truth.x_m) - truth.yaw_rad
        wheelbase = v.l_f_m + v.l_r_m
        steer = math.atan2(2.0 * wheelbase * math.sin(alpha), lookahead)
        steer = max(-v.max_steer_rad, min(v.max_steer_rad, steer))
        accel = p.speed_gain * (self.target_speed - truth.speed_mps)
        if accel >= 0:
            return ActuatorCommand(steer, min(1.0, accel / max(v.max_accel_mps2, 1e-9)), 0.0)
        return ActuatorCommand(steer, 0.0, min(1.0, -accel / max(v.max_brake_mps2, 1e-9)))


def run_closed_loop(
    sim: Simulator, dt: float = 0.02, max_time_s: float = 60.0, record: bool = False
) -> RunResult:
    """Drive `sim` with the ground-truth policy until the episode ends or `max_time_s` passes."""
    policy = GroundTruthPolicy.for_simulator(sim)
    truth = sim.ground_truth()
    result = RunResult(0, 0.0, False, False, False)
    while not truth.done and sim.t < max_time_s:
        out = sim.step(policy.act(truth), dt)
        truth = out.truth
        result.steps += 1
        if record:
            result.trajectory.append((truth.timestamp, truth.x_m, truth.y_m, truth.yaw_rad))
    result.t, result.collided, result.off_road, result.finished = (
        sim.t,
        truth.collided,
        truth.off_road,
        truth.finished,
    )
    return result
