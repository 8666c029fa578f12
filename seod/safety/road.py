"""The road side of the filtered control: can the car still stay on the road after this steering?

Ψ (SEO.md §3) only knows the obstacles. Its nearest admissible steering can point the car off a road
too narrow for the safe set (σ = 0.48, r̄ = 4 m keeps the reference point ≥ 4.76 m from an obstacle's
centre when passing it straight; the §9 road leaves it ±4.35 m). The filtered control therefore only
applies a steering after which the car can still straighten up on the road, and otherwise brakes
(`seod.runtime.TableSafety.shield`, the braking fallback):

    keeps_road(β) ⇔ after one tick holding β (at most v·τ + ½·a_max·τ² of arc), full counter-steer
                    turns the car parallel to the road with every body corner at least
                    `edge_margin_m` inside the road edges.

With β held the reference point drives a circle of curvature κ = sin β / l_r (closed form). Counter-
steering at β_max from a heading ψ > 0 (towards the left edge) moves the course ψ − β_max back to 0
on a circle of radius R = l_r / sin β_max, so the reference point gains R·(1 − cos(ψ − β_max)) more
lateral offset when ψ > β_max and none otherwise; the corners then reach at most
|y| + ½·length·|sin ψ| + ½·width. The kinematic model has no speed in it: straightening costs the
same at any speed, so braking is not needed for the road — only when no admissible steering keeps it.
A car that only applies steerings that keep the road (and brakes otherwise) never leaves it.

The car's lateral offset from the road centre line and its heading relative to the road come from
the lane estimate (`SeoLoop._road_view`: the camera detector's `lane` output, dead-reckoned by the
odometry); its uncertainty is covered by `edge_margin_m` (offset) and `heading_margin_rad` (the check
must pass for the heading estimate ± that margin). The road half-width and the body come from
`SafetyConfig.fallback`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from seod.config import FallbackConfig

_SAMPLES = 4


@dataclass(frozen=True)
class RoadView:
    """Where the car is on the road: lateral offset of the reference point from the centre line (m,
    left > 0), heading relative to the road (rad), speed (m/s), the steering it applies now (rad)."""

    offset_m: float
    heading_rad: float
    speed_mps: float
    steering_rad: float = 0.0


def reach_m(offset: float, yaw: float, cfg: FallbackConfig) -> float:
    """Largest |y| of a body corner: the reference point's |y| plus the half extents projected on y."""
    return abs(offset) + 0.5 * cfg.body_length_m * abs(math.sin(yaw)) + 0.5 * cfg.body_width_m * abs(math.cos(yaw))


def keeps_road(
    road: RoadView, beta: float, tau_s: float, a_max: float, beta_max: float, l_r: float, cfg: FallbackConfig
) -> bool:
    """Whether after one tick holding slip angle β the car can still straighten up on the road, for
    every heading within `heading_margin_rad` of the estimate."""
    u = cfg.heading_margin_rad
    return all(
        _straightens(road.offset_m, road.heading_rad + d, road.speed_mps, beta, tau_s, a_max, beta_max, l_r, cfg)
        for d in ((-u, u) if u > 0.0 else (0.0,))
    )


def _straightens(
    offset: float,
    heading: float,
    speed: float,
    beta: float,
    tau_s: float,
    a_max: float,
    beta_max: float,
    l_r: float,
    cfg: FallbackConfig,
) -> bool:
    limit = cfg.road_half_width_m - cfg.edge_margin_m
    v = max(0.0, speed)
    arc = v * tau_s + 0.5 * a_max * tau_s * tau_s
    kappa = math.sin(beta) / l_r
    course = heading + beta  # direction of travel of the reference point
    y, yaw = offset, heading
    for k in range(1, _SAMPLES + 1):
        s = arc * k / _SAMPLES
        if abs(kappa) < 1e-9:
            y = offset + s * math.sin(course)
        else:
            y = offset + (math.cos(course) - math.cos(course + kappa * s)) / kappa
        yaw = heading + kappa * s
        if reach_m(y, yaw, cfg) > limit:
            return False
    radius = l_r / math.sin(beta_max)
    turn = abs(yaw) - beta_max
    y_out = y + math.copysign(radius * (1.0 - math.cos(turn)), yaw) if turn > 0.0 else y
    return abs(y_out) + 0.5 * cfg.body_length_m * min(1.0, abs(math.sin(yaw))) + 0.5 * cfg.body_width_m <= limit
