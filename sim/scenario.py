"""Scenario files (config/scenarios/*.yaml): the road, the obstacles, the vehicle and its sensors.

Loaded with seod.config's `build()`, so a wrong key or value is an error naming file, key and what
was expected. Every field has a default; a scenario file states what makes it different, e.g.::

    name: straight_2
    obstacles: 2
    seed: 2

A way through, by construction (`way_through: true`, the default). The seed picks a side of the road
(left or right) for the way through: the straight line y* = ±(road_width/2 − vehicle width/2 −
`way_edge_m`), along which the body keeps `way_edge_m` to that edge. Every obstacle centre is then drawn
uniformly in the band on the road that is at least `pass_clearance_m` from y* (the other part of the
road). A car driving along y* passes every obstacle with its reference point ≥ `pass_clearance_m`
from the obstacle's centre, which is more than the safety filter's straight-pass distance
max_ξ r_min(ξ)·sin ξ (4.76 m with SEO.md §3's σ = 0.48, r̄ = 4 m; `pass_clearance_m` defaults to
5.0 m): that drive stays in the safe set h ≥ 0 of every obstacle and on the road, so the filtered
control always has a way to the end. Longitudinally, obstacles are uniform in `obstacle_zone` with at
least `obstacle_min_gap_m` between consecutive ones. `way_through: false` draws centres uniformly
across the road (no guarantee: Ψ may then have no way past an obstacle near the centre line).

Obstacles may also be listed explicitly, as users write scenarios::

    obstacles: [{x_m: 72.0, y_m: 1.5}, {x_m: 85.0, y_m: -2.0, radius_m: 0.5}]

x along the road from the start, y the lateral offset from the road's centre line (positive to the
left), radius default `obstacle_radius_m`. Both worlds (`seod_sim.world`, `seod_sim.highway_world`)
place them there. With `way_through: true` such a file is refused unless a way through exists by the
same rule as above: some straight line y* with the body `way_edge_m` or more inside the road edges
(|y*| ≤ road_width/2 − width/2 − way_edge_m) keeps `pass_clearance_m` from every obstacle centre; the
error names the obstacles that close the road.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from seod import resources
from seod.config import ConfigError, build, in_range, load_yaml, meta, non_negative, positive
from seod.records import RoadGeometry

SCENARIO_DIR = resources.scenario_dir()


@dataclass(frozen=True)
class VehicleSpec:
    """Kinematic bicycle (SEO.md §3: l_f = l_r = 2 m) and its limits. The body is a rectangle centred
    on the reference point (the centre of gravity, where β is defined and where the sensors sit)."""

    l_f_m: float = field(default=2.0, metadata=meta(check=positive))
    l_r_m: float = field(default=2.0, metadata=meta(check=positive))
    length_m: float = field(default=4.6, metadata=meta(check=positive))
    width_m: float = field(default=1.8, metadata=meta(check=positive))
    max_steer_rad: float = field(default=math.pi / 4, metadata=meta(check=in_range(0.0, math.pi / 2)))
    max_accel_mps2: float = field(default=3.0, metadata=meta(check=non_negative, doc="at throttle 1"))
    max_brake_mps2: float = field(default=8.0, metadata=meta(check=non_negative, doc="at brake 1"))
    max_speed_mps: float = field(default=20.0, metadata=meta(check=positive))


@dataclass(frozen=True)
class CameraSpec:
    period_ms: float = field(default=20.0, metadata=meta(check=positive))
    width: int = field(default=128, metadata=meta(check=positive))
    height: int = field(default=64, metadata=meta(check=positive))
    fov_deg: float = field(default=90.0, metadata=meta(check=in_range(1.0, 170.0), doc="horizontal"))
    mount_height_m: float = field(default=1.5, metadata=meta(check=positive))
    horizon_row: float = field(default=20.0, metadata=meta(doc="image row of the horizon (pitch)"))
    noise_std: float = field(default=3.0, metadata=meta(check=non_negative, doc="pixel noise, grey levels"))


@dataclass(frozen=True)
class LidarSpec:
    period_ms: float = field(default=40.0, metadata=meta(check=positive))
    beams: int = field(default=180, metadata=meta(check=positive))
    fov_deg: float = field(default=180.0, metadata=meta(check=in_range(1.0, 360.0)))
    range_max_m: float = field(default=50.0, metadata=meta(check=positive))
    noise_std_m: float = field(default=0.02, metadata=meta(check=non_negative))
    see_road_edges: bool = field(default=True, metadata=meta(doc="curbs at the road edges reflect"))


@dataclass(frozen=True)
class RadarSpec:
    period_ms: float = field(default=20.0, metadata=meta(check=positive))
    fov_deg: float = field(default=150.0, metadata=meta(check=in_range(1.0, 360.0)))
    range_max_m: float = field(default=100.0, metadata=meta(check=positive))
    range_noise_std_m: float = field(default=0.1, metadata=meta(check=non_negative))
    angle_noise_std_deg: float = field(default=0.3, metadata=meta(check=non_negative))
    velocity_noise_std_mps: float = field(default=0.1, metadata=meta(check=non_negative))
    ego_speed_noise_std_mps: float = field(default=0.02, metadata=meta(check=non_negative))


@dataclass(frozen=True)
class ObstacleSpec:
    """One obstacle placed by the scenario file: metres along the road, metres left of the centre line."""

    x_m: float = field(metadata=meta(doc="along the road from the start"))
    y_m: float = field(metadata=meta(doc="lateral offset from the centre line, positive to the left"))
    radius_m: float | None = field(default=None, metadata=meta(doc="default: the scenario's obstacle_radius_m"))


@dataclass(frozen=True)
class Scenario:
    """A 100 m straight road with lanes and 0–N static obstacles in its final third (SEO.md §9)."""

    name: str = "straight"
    seed: int = 0
    road_length_m: float = field(default=100.0, metadata=meta(check=positive))
    road_width_m: float = field(default=10.5, metadata=meta(check=positive))
    lanes: int = field(default=3, metadata=meta(check=positive))
    start_lane: int | None = field(default=None, metadata=meta(doc="0 = rightmost; default: middle"))
    obstacles: int | tuple[ObstacleSpec, ...] = field(
        default=0, metadata=meta(doc="a count (seeded placement) or a list of {x_m, y_m[, radius_m]}")
    )
    obstacle_radius_m: float = field(default=0.6, metadata=meta(check=positive))
    obstacle_zone: tuple[float, float] = field(
        default=(2.0 / 3.0, 0.95), metadata=meta(doc="longitudinal zone, fractions of the road length")
    )
    obstacle_min_gap_m: float = field(default=9.0, metadata=meta(check=non_negative))
    way_through: bool = field(default=True, metadata=meta(doc="place obstacles so that a way through exists"))
    pass_clearance_m: float = field(
        default=5.0, metadata=meta(check=positive, doc="lateral distance from the way through to every obstacle centre")
    )
    way_edge_m: float = field(default=0.7, metadata=meta(check=non_negative, doc="the way through's body to road edge"))
    speed_min_kmh: float = field(default=35.0, metadata=meta(check=positive))
    speed_max_kmh: float = field(default=45.0, metadata=meta(check=positive))
    physics_dt_ms: float = field(default=10.0, metadata=meta(check=positive, doc="largest physics sub-step"))
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    lidar: LidarSpec = field(default_factory=LidarSpec)
    radar: RadarSpec = field(default_factory=RadarSpec)
    source: Path | None = field(default=None, compare=False)

    @property
    def obstacle_count(self) -> int:
        return self.obstacles if isinstance(self.obstacles, int) else len(self.obstacles)

    @property
    def explicit_obstacles(self) -> tuple[ObstacleSpec, ...] | None:
        """The listed obstacles, or None when the file gives a count."""
        return None if isinstance(self.obstacles, int) else self.obstacles

    def obstacle_radius(self, o: ObstacleSpec) -> float:
        return self.obstacle_radius_m if o.radius_m is None else o.radius_m

    @property
    def lane_width_m(self) -> float:
        return self.road_width_m / self.lanes

    def lane_center_y(self, lane: int) -> float:
        """y of lane `lane`'s centre (0 = rightmost, y grows to the left; the road spans ±width/2)."""
        return -self.road_width_m / 2 + (lane + 0.5) * self.lane_width_m

    def way_through_y(self, side: float) -> float:
        """y of the way through on `side` (+1 left, −1 right): the reference point's lane along which the
        body keeps `way_edge_m` to that road edge."""
        return side * (self.road_width_m / 2 - self.vehicle.width_m / 2 - self.way_edge_m)

    def obstacle_band(self, side: float) -> tuple[float, float]:
        """Lateral range (low, high) of obstacle centres when the way through is on `side`: every
        centre at least `pass_clearance_m` from it and the obstacle on the road."""
        edge = self.road_width_m / 2 - self.obstacle_radius_m
        near = self.way_through_y(side) - side * self.pass_clearance_m
        return (-edge, near) if side > 0 else (near, edge)

    @property
    def speed_band_mps(self) -> tuple[float, float]:
        return self.speed_min_kmh / 3.6, self.speed_max_kmh / 3.6

    def road_geometry(self) -> RoadGeometry:
        """The road and the ego body, for drawing the scene (telemetry)."""
        return RoadGeometry(
            self.road_length_m, self.road_width_m, self.lanes, self.vehicle.length_m, self.vehicle.width_m
        )

    def with_seed(self, seed: int) -> Scenario:
        from dataclasses import replace

        return replace(self, seed=seed)


def load_scenario(path: Path | str) -> Scenario:
    """Read and check a scenario file. A bare name (``straight_2``) means config/scenarios/<name>.yaml."""
    p = Path(path)
    if not p.suffix and not p.exists():
        p = SCENARIO_DIR / f"{p.name}.yaml"
    p = p.resolve()
    data = load_yaml(p)
    listed = data.get("obstacles") if isinstance(data, dict) else None
    if isinstance(listed, list):  # each entry first, so an error names its index and key
        for i, item in enumerate(listed):
            build(ObstacleSpec, item, file=p, key=f"obstacles[{i}]")
    scenario = build(Scenario, data, file=p)
    check_scenario(scenario, p)
    from dataclasses import replace

    return replace(scenario, source=p)


def check_scenario(s: Scenario, path: Path | str) -> None:
    """Raise ConfigError (file, key, what was expected) if `s` cannot run: e.g. no way through."""
    if len(s.obstacle_zone) != 2 or not 0.0 <= s.obstacle_zone[0] < s.obstacle_zone[1] <= 1.0:
        raise ConfigError(path, "obstacle_zone", "two fractions 0 <= a < b <= 1", list(s.obstacle_zone))
    if s.speed_min_kmh > s.speed_max_kmh:
        raise ConfigError(
            path, "speed_max_kmh", f"a speed >= speed_min_kmh ({s.speed_min_kmh})", s.speed_max_kmh
        )
    if s.start_lane is not None and not 0 <= s.start_lane < s.lanes:
        raise ConfigError(path, "start_lane", f"a lane index in [0, {s.lanes - 1}]", s.start_lane)
    if 2 * s.obstacle_radius_m >= s.road_width_m:
        raise ConfigError(
            path, "obstacle_radius_m", "an obstacle narrower than the road", s.obstacle_radius_m
        )
    if not isinstance(s.obstacles, int):
        _check_listed(s, s.obstacles, path)
        return
    n = s.obstacles
    if n < 0:
        raise ConfigError(path, "obstacles", "a count >= 0 or a list of {x_m, y_m}", n)
    zone = (s.obstacle_zone[1] - s.obstacle_zone[0]) * s.road_length_m
    if n > 1 and (n - 1) * s.obstacle_min_gap_m > zone:
        raise ConfigError(
            path,
            "obstacle_min_gap_m",
            f"a gap that fits {n} obstacles in {zone:.1f} m",
            s.obstacle_min_gap_m,
        )
    if s.way_through and n > 0:
        low, high = s.obstacle_band(1.0)
        if low > high:
            raise ConfigError(
                path,
                "pass_clearance_m",
                f"a clearance that leaves room for obstacles on a {s.road_width_m:g} m road (at most "
                f"{s.way_through_y(1.0) + s.road_width_m / 2 - s.obstacle_radius_m:.2f} m)",
                s.pass_clearance_m,
            )


def way_through_gaps(s: Scenario, obstacles: tuple[ObstacleSpec, ...]) -> list[tuple[float, float]]:
    """The intervals of y* (straight lines the reference point may follow, the body `way_edge_m` inside
    the road) that keep `pass_clearance_m` from every obstacle centre; empty: no way through."""
    limit = s.road_width_m / 2 - s.vehicle.width_m / 2 - s.way_edge_m
    gaps = [(-limit, limit)] if limit >= 0 else []
    for o in obstacles:
        lo, hi = o.y_m - s.pass_clearance_m, o.y_m + s.pass_clearance_m
        gaps = [part for a, b in gaps for part in ((a, min(b, lo)), (max(a, hi), b)) if part[0] <= part[1]]
    return gaps


def _check_listed(s: Scenario, listed: tuple[ObstacleSpec, ...], path: Path | str) -> None:
    for i, o in enumerate(listed):
        radius = s.obstacle_radius(o)
        if not 0 < radius < math.inf:
            raise ConfigError(path, f"obstacles[{i}].radius_m", "a number > 0", o.radius_m)
        if not 0.0 <= o.x_m <= s.road_length_m:
            raise ConfigError(path, f"obstacles[{i}].x_m", f"a position on the road, 0 to {s.road_length_m:g} m", o.x_m)
        if not abs(o.y_m) <= s.road_width_m / 2:  # also NaN
            raise ConfigError(
                path, f"obstacles[{i}].y_m", f"an offset on the road, |y| <= {s.road_width_m / 2:g} m", o.y_m
            )
    if s.way_through and listed and not way_through_gaps(s, listed):
        blocking = ", ".join(f"#{i} at y {o.y_m:+.2f} m (x {o.x_m:g} m)" for i, o in enumerate(listed))
        limit = s.road_width_m / 2 - s.vehicle.width_m / 2 - s.way_edge_m
        raise ConfigError(
            path,
            "obstacles",
            f"a layout with a way through: no straight line with |y| <= {limit:.2f} m keeps "
            f"pass_clearance_m = {s.pass_clearance_m:g} m from every obstacle centre ({blocking}); move an "
            "obstacle, or set way_through: false to drive it without that guarantee",
            [[o.x_m, o.y_m] for o in listed],
        )
