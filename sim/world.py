"""The scenario simulator: a kinematic-bicycle vehicle on a straight road with static obstacles.

Deterministic (same scenario and seed ⇒ the same trajectory and the same sensor frames, bit for bit)
and stepped explicitly, so it runs as fast as the CPU allows on a virtual clock or is paced by a
real one by the caller::

    from seod_sim.scenario import load_scenario
    from seod_sim.world import Simulator
    from seod.drivers import ActuatorCommand

    sim = Simulator(load_scenario("straight_2"), seed=7)
    out = sim.step(ActuatorCommand(steering_rad=0.0, throttle=0.2), dt=0.02)
    out.camera   # CameraFrame | None (None when the camera is not due in this step)
    out.lidar    # LidarFrame | None
    out.radar    # RadarScan | None (the object list inside the radar's field of view, noisy)
    out.truth    # GroundTruth: ego pose, obstacles with exact r and ξ, collided / off_road / finished

World frame: x along the road (start at x = 0, finish at road_length), y to the left, the road spans
|y| <= road_width/2; yaw is measured from +x. The vehicle state is the reference point (centre of
gravity, l_f = l_r) pose and speed; β = atan(l_r/(l_f+l_r)·tan δ_f).

Dynamics (exact for inputs held over a sub-step): ẋ = v·cos(ψ+β), ẏ = v·sin(ψ+β), ψ̇ = v·sin β / l_r,
v̇ = throttle·a_max − brake·b_max, v clamped to [0, v_max]. So a constant δ_f drives a circle of
radius R = l_r / sin β, and full braking from v stops in v²/(2·b_max).

Sensors each have a period (scenario `camera/lidar/radar.period_ms`); a sensor samples at the end of
the first step whose time reaches its next sample time k·period (k = 1, 2, …), and its frame carries
that step's time; ground truth comes with every step (its seq = steps taken; `ground_truth()` has no side
effects). `observe()` renders all sensors now, regardless of their periods. Each sensor draws
its noise from its own generator seeded from (seed, sensor), so enabling or disabling one sensor
does not change another's frames.

The episode ends (the vehicle freezes, `done`) on a collision (body rectangle meets an obstacle
circle), a road departure (a body corner leaves the road) or at the finish (reference point reaches
road_length).
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np
from seod_sim.render import CameraRenderer, LidarRenderer, Pose, radar_detections
from seod_sim.scenario import Scenario

from seod.drivers import (
    ActuatorCommand,
    CameraFrame,
    GroundTruth,
    LidarFrame,
    ObstacleTruth,
    RadarObject,
    RadarScan,
    wrap_angle,
)

SENSORS = ("camera", "lidar", "radar")
_SENSOR_STREAM = {"camera": 1, "lidar": 2, "radar": 3, "placement": 0, "speed": 4}
NS = 1_000_000_000


@dataclass(frozen=True)
class Obstacle:
    id: int
    x_m: float
    y_m: float
    radius_m: float


@dataclass
class VehicleState:
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    steering_rad: float = 0.0


@dataclass
class SimOutput:
    """What one `step()` produced. Sensor frames are None when that sensor was not due."""

    t: float
    truth: GroundTruth
    camera: CameraFrame | None = None
    lidar: LidarFrame | None = None
    radar: RadarScan | None = None

    @property
    def done(self) -> bool:
        return self.truth.done


def place_obstacles(scenario: Scenario, seed: int) -> tuple[Obstacle, ...]:
    """Seeded obstacle positions: longitudinally uniform in the obstacle zone with at least
    `obstacle_min_gap_m` between consecutive ones; laterally uniform in the band that leaves the way
    through free (the seed picks its side; `seod_sim.scenario` states the rule), or uniform across
    the road with `way_through: false`. Obstacles listed in the scenario file stand where it says."""
    listed = scenario.explicit_obstacles
    if listed is not None:
        return tuple(Obstacle(i, o.x_m, o.y_m, scenario.obstacle_radius(o)) for i, o in enumerate(listed))
    n = scenario.obstacles
    assert isinstance(n, int)
    if n == 0:
        return ()
    rng = np.random.default_rng([seed, _SENSOR_STREAM["placement"]])
    lo = scenario.obstacle_zone[0] * scenario.road_length_m
    hi = scenario.obstacle_zone[1] * scenario.road_length_m
    slack = (hi - lo) - (n - 1) * scenario.obstacle_min_gap_m
    # Sorted uniform points in the slack plus the fixed gaps: uniform over all valid spacings.
    xs = lo + np.sort(rng.uniform(0.0, slack, n)) + scenario.obstacle_min_gap_m * np.arange(n)
    if scenario.way_through:
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        low, high = scenario.obstacle_band(side)
        ys = rng.uniform(low, high, n)
    else:
        half = scenario.road_width_m / 2 - scenario.obstacle_radius_m
        ys = rng.uniform(-half, half, n)
    return tuple(
        Obstacle(i, float(x), float(y), scenario.obstacle_radius_m)
        for i, (x, y) in enumerate(zip(xs, ys, strict=True))
    )


def slip_angle(steering_rad: float, l_f: float, l_r: float) -> float:
    """β = atan(l_r/(l_f + l_r)·tan δ_f)."""
    return math.atan(l_r / (l_f + l_r) * math.tan(steering_rad))


class Simulator:
    """One scenario run. `seed` (default: the scenario's) drives obstacle placement, the start speed
    and every sensor's noise. `sensors` picks which sensors render (default: all three)."""

    def __init__(
        self, scenario: Scenario, seed: int | None = None, sensors: Collection[str] = SENSORS
    ) -> None:
        unknown = set(sensors) - set(SENSORS)
        if unknown:
            raise ValueError(f"unknown sensors {sorted(unknown)}; known: {', '.join(SENSORS)}")
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        self.sensors = tuple(s for s in SENSORS if s in sensors)
        self.obstacles = place_obstacles(scenario, self.seed)
        self._obs = np.array([[o.x_m, o.y_m, o.radius_m] for o in self.obstacles], dtype=np.float64).reshape(
            -1, 3
        )
        self._ids = [o.id for o in self.obstacles]
        self._camera = CameraRenderer(scenario.camera, scenario)
        self._lidar = LidarRenderer(scenario.lidar, scenario)
        self._rng = {name: np.random.default_rng([self.seed, _SENSOR_STREAM[name]]) for name in SENSORS}
        self._period_ns = {
            "camera": round(scenario.camera.period_ms * 1e6),
            "lidar": round(scenario.lidar.period_ms * 1e6),
            "radar": round(scenario.radar.period_ms * 1e6),
        }
        self.reset()

    # --- state ----------------------------------------------------------------------------------

    def reset(self) -> None:
        s = self.scenario
        lo, hi = s.speed_band_mps
        start_rng = np.random.default_rng([self.seed, _SENSOR_STREAM["speed"]])
        self.target_speed_mps = float(start_rng.uniform(lo, hi))
        lane = s.lanes // 2 if s.start_lane is None else s.start_lane
        self.start_lane = lane
        self.vehicle = VehicleState(0.0, s.lane_center_y(lane), 0.0, self.target_speed_mps)
        self.t_ns = 0
        self.collided = False
        self.off_road = False
        self.finished = False
        self.steps = 0
        self._seq = dict.fromkeys(SENSORS, 0)
        self._next_ns = dict(self._period_ns)
        for name in SENSORS:
            self._rng[name] = np.random.default_rng([self.seed, _SENSOR_STREAM[name]])

    @property
    def t(self) -> float:
        """Simulated time in seconds."""
        return self.t_ns / NS

    @property
    def done(self) -> bool:
        return self.collided or self.off_road or self.finished

    @property
    def pose(self) -> Pose:
        return Pose(self.vehicle.x_m, self.vehicle.y_m, self.vehicle.yaw_rad)

    @property
    def beta(self) -> float:
        v = self.scenario.vehicle
        return slip_angle(self.vehicle.steering_rad, v.l_f_m, v.l_r_m)

    # --- stepping -------------------------------------------------------------------------------

    def step(self, command: ActuatorCommand, dt: float) -> SimOutput:
        """Hold `command` for `dt` seconds (sub-stepped at physics_dt_ms), then sample due sensors."""
        if not dt > 0 or not math.isfinite(dt):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        dt_ns = round(dt * NS)
        sub_ns = round(self.scenario.physics_dt_ms * 1e6)
        left = dt_ns
        while left > 0:
            h = min(sub_ns, left)
            if not self.done:
                self._integrate(command, h / NS)
                self.check_events()
            left -= h
        return self.advance_clock(dt_ns)

    def advance_clock(self, dt_ns: int) -> SimOutput:
        """Time moves on by `dt_ns` after the vehicle moved; the sensors that fall due sample. (Shared
        with a world that moves the vehicle itself: `seod_sim.highway_world`.)"""
        self.t_ns += dt_ns
        self.steps += 1
        out = SimOutput(self.t, self.ground_truth())
        for name in self.sensors:
            if self.t_ns >= self._next_ns[name]:
                period = self._period_ns[name]
                self._next_ns[name] = (self.t_ns // period + 1) * period
                setattr(out, name, self._sample(name))
        return out

    def observe(self) -> SimOutput:
        """Render every enabled sensor now (e.g. a first frame at t = 0)."""
        out = SimOutput(self.t, self.ground_truth())
        for name in self.sensors:
            setattr(out, name, self._sample(name))
        return out

    def render(self, name: str) -> CameraFrame | LidarFrame | RadarScan:
        """Render one sensor now, whether or not it is enabled or due (on-demand frames: a caller that
        gates a sensor never pays for rendering it). Uses the sensor's own noise generator."""
        if name not in SENSORS:
            raise ValueError(f"unknown sensor {name!r}; known: {', '.join(SENSORS)}")
        return self._sample(name)

    def _integrate(self, command: ActuatorCommand, h: float) -> None:
        spec = self.scenario.vehicle
        st = self.vehicle
        steer = min(max(_finite(command.steering_rad), -spec.max_steer_rad), spec.max_steer_rad)
        throttle = min(max(_finite(command.throttle), 0.0), 1.0)
        brake = min(max(_finite(command.brake), 0.0), 1.0)
        st.steering_rad = steer
        a = throttle * spec.max_accel_mps2 - brake * spec.max_brake_mps2
        v0 = st.speed_mps
        v1 = v0 + a * h
        if v1 < 0.0:  # stops inside the sub-step: travel v0²/(2|a|), exactly
            s = v0 * v0 / (2.0 * -a) if a < 0 else 0.0
            v1 = 0.0
        elif v1 > spec.max_speed_mps:
            # accelerates up to the cap, then cruises
            t_cap = (spec.max_speed_mps - v0) / a if a > 0 else 0.0
            s = v0 * t_cap + 0.5 * a * t_cap * t_cap + spec.max_speed_mps * (h - t_cap)
            v1 = spec.max_speed_mps
        else:
            s = v0 * h + 0.5 * a * h * h
        beta = slip_angle(steer, spec.l_f_m, spec.l_r_m)
        dpsi = s * math.sin(beta) / spec.l_r_m
        theta = st.yaw_rad + beta  # direction of travel of the reference point
        if abs(dpsi) < 1e-12:
            st.x_m += s * math.cos(theta)
            st.y_m += s * math.sin(theta)
        else:  # an arc of radius l_r / sin β: exact for a constant steering angle
            k = s / dpsi
            st.x_m += k * (math.sin(theta + dpsi) - math.sin(theta))
            st.y_m += k * (math.cos(theta) - math.cos(theta + dpsi))
        st.yaw_rad = wrap_angle(st.yaw_rad + dpsi)
        st.speed_mps = v1

    def check_events(self) -> None:
        """Collision, road departure and finish of the current state (sticky; the vehicle stops)."""
        # Plain floats: a handful of obstacles is faster without numpy.
        spec = self.scenario.vehicle
        st = self.vehicle
        c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
        hl, hw = spec.length_m / 2, spec.width_m / 2
        for o in self.obstacles:
            dx, dy = o.x_m - st.x_m, o.y_m - st.y_m
            ex = max(abs(dx * c + dy * s) - hl, 0.0)  # distance outside the body, along and across it
            ey = max(abs(-dx * s + dy * c) - hw, 0.0)
            if ex * ex + ey * ey <= o.radius_m * o.radius_m:
                self.collided = True
        # The corner farthest from the centre line: |y| + half extents projected on y.
        reach = abs(st.y_m) + hl * abs(s) + hw * abs(c)
        if reach > self.scenario.road_width_m / 2:
            self.off_road = True
        if st.x_m >= self.scenario.road_length_m:
            self.finished = True
        if self.done:
            st.speed_mps = 0.0

    # --- sensors --------------------------------------------------------------------------------

    def ground_truth(self) -> GroundTruth:
        st = self.vehicle
        obstacles = tuple(
            ObstacleTruth(
                o.id,
                o.x_m,
                o.y_m,
                o.radius_m,
                math.hypot(st.x_m - o.x_m, st.y_m - o.y_m),
                wrap_angle(math.atan2(st.y_m - o.y_m, st.x_m - o.x_m) - st.yaw_rad),
            )
            for o in self.obstacles
        )
        return GroundTruth(
            self.t,
            self.steps,  # no side effect: asking twice gives the same truth
            st.x_m,
            st.y_m,
            st.yaw_rad,
            st.speed_mps,
            st.steering_rad,
            obstacles,
            self.collided,
            self.off_road,
            self.finished,
        )

    def _sample(self, name: str) -> CameraFrame | LidarFrame | RadarScan:
        seq = self._seq[name]
        self._seq[name] = seq + 1
        rng = self._rng[name]
        if name == "camera":
            return CameraFrame(self.t, seq, self._camera.render(self.pose, self._obs, rng))
        if name == "lidar":
            r = self._lidar
            return LidarFrame(
                self.t,
                seq,
                r.render(self.pose, self._obs, rng),
                r.angle_min,
                r.angle_increment,
                r.spec.range_max_m,
            )
        spec = self.scenario.radar
        dets = radar_detections(
            spec,
            self.pose,
            self.vehicle.speed_mps,
            self.beta,
            self.scenario.vehicle.l_r_m,
            self._obs,
            self._ids,
            rng,
        )
        speed = max(0.0, self.vehicle.speed_mps + float(rng.normal(0.0, spec.ego_speed_noise_std_mps)))
        objects = tuple(RadarObject(d.id, d.x_m, d.y_m, d.v_rel_x_mps, d.v_rel_y_mps) for d in dets)
        return RadarScan(self.t, seq, objects, speed)


def _finite(value: float) -> float:
    return value if math.isfinite(value) else 0.0


@dataclass
class RunResult:
    """Summary of a closed-loop run (see `run_closed_loop`)."""

    steps: int
    t: float
    collided: bool
    off_road: bool
    finished: bool
    trajectory: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, x, y, yaw
