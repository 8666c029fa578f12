"""Sensor models of the simulator, vectorised with numpy: camera image, LiDAR scan, radar object list.

All three see the same world: a straight road along +x spanning |y| <= road_width/2 (y to the left),
dashed lane lines between lanes, solid edge lines, a finish band at x = road_length, and obstacles as
vertical orange cylinders. Sensors sit at the vehicle's reference point; the camera looks along the
heading from `mount_height_m` with its horizon at image row `horizon_row`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from seod_sim.scenario import CameraSpec, LidarSpec, RadarSpec, Scenario

# Colour of each surface class: grass, road, marking, finish band, far haze, sky.
PALETTE = np.array(
    [[70, 130, 60], [95, 95, 100], [235, 235, 235], [200, 40, 40], [139, 185, 208], [150, 195, 235]],
    dtype=np.uint8,
)
OBSTACLE = np.array([235, 120, 30], dtype=np.uint8)
OBSTACLE_STRIPE = np.array([245, 245, 245], dtype=np.uint8)

OBSTACLE_HEIGHT_M = 1.2
DASH_M = 3.0  # lane dashes: 3 m painted, 3 m gap
LINE_HALF_WIDTH_M = 0.075
FAR_M = 300.0


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    yaw: float


class CameraRenderer:
    """Forward pinhole camera. The ground rays of all pixels below the horizon are computed once; a
    frame is then a handful of array operations plus one rectangle per visible obstacle."""

    def __init__(self, spec: CameraSpec, scenario: Scenario) -> None:
        self.spec = spec
        self.scenario = scenario
        h, w = spec.height, spec.width
        self.f = (w / 2.0) / math.tan(math.radians(spec.fov_deg) / 2.0)
        self.cx = (w - 1) / 2.0
        self.cy = spec.horizon_row
        rows = np.arange(h, dtype=np.float64)[:, None]
        cols = np.arange(w, dtype=np.float64)[None, :]
        below = rows - self.cy
        ground = np.broadcast_to(below > 1e-6, (h, w))
        with np.errstate(divide="ignore"):
            depth = np.where(below > 1e-6, spec.mount_height_m * self.f / np.maximum(below, 1e-6), np.inf)
        depth = np.broadcast_to(depth, (h, w))
        lateral = -(cols - self.cx) / self.f * depth  # left positive
        self.ground = ground.copy()
        self.fwd = np.where(self.ground, np.minimum(depth, FAR_M), 0.0)[self.ground]
        self.lat = np.where(self.ground, lateral, 0.0)[self.ground]
        # Half a pixel's ground footprint, laterally (one column: d/f; one row: |lat|/(row − horizon)) and
        # longitudinally (one row: d/(row − horizon)): lines at least that wide stay unbroken far away.
        rows_below = np.broadcast_to(np.maximum(below, 1e-6), (h, w))[self.ground]
        self.line_half = np.maximum(
            LINE_HALF_WIDTH_M, 0.5 * np.maximum(self.fwd / self.f, np.abs(self.lat) / rows_below)
        )
        self.fwd_half = np.maximum(0.5, 0.5 * self.fwd / rows_below)
        self.far = (depth >= FAR_M)[self.ground]
        self.sky_classes = np.full((h, w), 5, dtype=np.uint8)
        # The ground is every row below the horizon (a suffix of whole rows, in C order like the masked
        # arrays above): a frame fills rows [ground_row, h) and copies the sky above.
        self.ground_row = h - int(self.ground[:, 0].sum())
        self.road_reach = scenario.road_width_m / 2.0 + self.line_half
        self.sky = np.take(PALETTE, self.sky_classes[: self.ground_row], axis=0)
        # Uniform integer pixel noise in [−k, k]: std = sqrt(((2k+1)² − 1)/12) ≈ noise_std.
        self.noise_k = round(math.sqrt(3.0 * spec.noise_std**2 + 0.25) - 0.5) if spec.noise_std > 0 else 0

    def render(
        self, pose: Pose, obstacles: npt.NDArray[np.float64], rng: np.random.Generator
    ) -> npt.NDArray[np.uint8]:
        """obstacles: array (N, 3) of x, y, radius. Returns (height, width, 3) uint8 RGB."""
        s = self.scenario
        c, si = math.cos(pose.yaw), math.sin(pose.yaw)
        gx = pose.x + self.fwd * c - self.lat * si
        gy = pose.y + self.fwd * si + self.lat * c
        half = s.road_width_m / 2.0
        lane_w = s.lane_width_m
        on_road = np.abs(gy) <= self.road_reach
        # Distance to the nearest lane boundary (index k = 0..lanes, from the right edge). The same
        # values as np.clip / masked assignment, with fewer passes: this runs for every camera sample.
        from_right = gy + half
        k = np.minimum(np.maximum(np.rint(from_right / lane_w), 0), s.lanes)
        to_line = np.abs(from_right - k * lane_w)
        edge = (k == 0) | (k == s.lanes)
        dashed_on = gx - (2 * DASH_M) * np.floor(gx * (0.5 / DASH_M)) < DASH_M  # (np.mod is 10× slower)
        marking = on_road & (to_line <= self.line_half) & (edge | dashed_on)
        finish = on_road & (np.abs(gx - s.road_length_m) <= self.fwd_half)
        cls = on_road.astype(np.uint8)  # 0 grass, 1 road
        np.putmask(cls, marking, 2)
        np.putmask(cls, finish, 3)
        np.putmask(cls, self.far, 4)
        h, w = self.spec.height, self.spec.width
        img = np.empty((h, w, 3), dtype=np.uint8)
        img[: self.ground_row] = self.sky
        np.take(PALETTE, cls.reshape(h - self.ground_row, w), axis=0, out=img[self.ground_row :])
        self._draw_obstacles(img, pose, obstacles)
        if self.noise_k > 0:
            noise = rng.integers(-self.noise_k, self.noise_k + 1, size=img.shape, dtype=np.int16)
            noise += img
            np.clip(noise, 0, 255, out=noise)
            return noise.astype(np.uint8)
        return img

    def _draw_obstacles(
        self, img: npt.NDArray[np.uint8], pose: Pose, obstacles: npt.NDArray[np.float64]
    ) -> None:
        if len(obstacles) == 0:
            return
        h, w = self.spec.height, self.spec.width
        c, si = math.cos(pose.yaw), math.sin(pose.yaw)
        dx = obstacles[:, 0] - pose.x
        dy = obstacles[:, 1] - pose.y
        fwd = dx * c + dy * si
        lat = -dx * si + dy * c
        for j in np.argsort(-fwd):  # painter's algorithm: far first
            d = fwd[j] - obstacles[j, 2] * 0.5
            if d <= 0.2:
                continue
            u = self.cx - self.f * lat[j] / fwd[j]
            half_w = self.f * obstacles[j, 2] / d
            v_bottom = self.cy + self.f * self.spec.mount_height_m / d
            v_top = self.cy - self.f * (OBSTACLE_HEIGHT_M - self.spec.mount_height_m) / d
            c0, c1 = max(0, math.floor(u - half_w + 0.5)), min(w, math.floor(u + half_w + 0.5) + 1)
            r0, r1 = max(0, math.floor(v_top + 0.5)), min(h, math.floor(v_bottom + 0.5) + 1)
            if c0 >= c1 or r0 >= r1:
                continue
            img[r0:r1, c0:c1] = OBSTACLE
            # A reflective band at 60–75 % of the height, as on a traffic barrel.
            s0 = self.cy - self.f * (0.75 * OBSTACLE_HEIGHT_M - self.spec.mount_height_m) / d
            s1 = self.cy - self.f * (0.60 * OBSTACLE_HEIGHT_M - self.spec.mount_height_m) / d
            b0, b1 = max(r0, math.floor(s0 + 0.5)), min(r1, math.floor(s1 + 0.5))
            if b0 < b1:
                img[b0:b1, c0:c1] = OBSTACLE_STRIPE


class LidarRenderer:
    """2-D scanner: analytic ray casts against obstacle circles and (optionally) the road-edge curbs."""

    def __init__(self, spec: LidarSpec, scenario: Scenario) -> None:
        self.spec = spec
        self.scenario = scenario
        fov = math.radians(spec.fov_deg)
        if spec.beams == 1:
            self.angle_min, self.angle_increment = 0.0, 0.0
        elif spec.fov_deg >= 360.0:
            self.angle_min, self.angle_increment = -math.pi, 2 * math.pi / spec.beams
        else:
            self.angle_min, self.angle_increment = -fov / 2, fov / (spec.beams - 1)
        self.angles = self.angle_min + self.angle_increment * np.arange(spec.beams)

    def render(
        self, pose: Pose, obstacles: npt.NDArray[np.float64], rng: np.random.Generator
    ) -> npt.NDArray[np.float32]:
        spec = self.spec
        theta = pose.yaw + self.angles
        dc, ds = np.cos(theta), np.sin(theta)
        best = np.full(spec.beams, np.inf)
        if len(obstacles):
            px = obstacles[:, 0] - pose.x
            py = obstacles[:, 1] - pose.y
            rad = obstacles[:, 2]
            t_ca = dc[:, None] * px[None, :] + ds[:, None] * py[None, :]  # (beams, N)
            d2 = (px * px + py * py)[None, :] - t_ca * t_ca
            disc = (rad * rad)[None, :] - d2
            root = np.sqrt(np.maximum(disc, 0.0))
            t_near = t_ca - root
            t = np.where(t_near > 0, t_near, t_ca + root)  # inside a circle: the far wall
            t = np.where((disc >= 0) & (t > 0), t, np.inf)
            best = np.minimum(best, t.min(axis=1))
        if spec.see_road_edges:
            half = self.scenario.road_width_m / 2.0
            with np.errstate(divide="ignore", invalid="ignore"):
                t_left = np.where(ds > 1e-9, (half - pose.y) / ds, np.inf)
                t_right = np.where(ds < -1e-9, (-half - pose.y) / ds, np.inf)
            best = np.minimum(best, np.where(t_left > 0, t_left, np.inf))
            best = np.minimum(best, np.where(t_right > 0, t_right, np.inf))
        hit = best < spec.range_max_m
        if spec.noise_std_m > 0:
            best = best + np.where(hit, rng.normal(0.0, spec.noise_std_m, size=spec.beams), 0.0)
        ranges = np.where(hit, np.clip(best, 0.0, spec.range_max_m), spec.range_max_m)
        out: npt.NDArray[np.float32] = ranges.astype(np.float32)
        return out


@dataclass(frozen=True)
class RadarDetection:
    id: int
    x_m: float
    y_m: float
    v_rel_x_mps: float
    v_rel_y_mps: float


def radar_detections(
    spec: RadarSpec,
    pose: Pose,
    speed: float,
    beta: float,
    l_r: float,
    obstacles: npt.NDArray[np.float64],
    ids: Sequence[int],
    rng: np.random.Generator,
) -> list[RadarDetection]:
    """Object list of the obstacles inside the field of view, with range/angle/velocity noise.

    Relative velocity of a static point in the rotating vehicle frame: −v_ref − ω × p, with the
    reference point's velocity v·(cos β, sin β) and yaw rate ω = v·sin β / l_r.
    """
    out: list[RadarDetection] = []
    if len(obstacles) == 0:
        return out
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    dx = obstacles[:, 0] - pose.x
    dy = obstacles[:, 1] - pose.y
    lx = dx * c + dy * s
    ly = -dx * s + dy * c
    rng_true = np.hypot(lx, ly)
    az = np.arctan2(ly, lx)
    visible = (np.abs(az) <= math.radians(spec.fov_deg) / 2) & (rng_true <= spec.range_max_m)
    n = len(obstacles)
    # Draw noise for every obstacle, visible or not, so the noise stream does not depend on the FOV.
    n_r = rng.normal(0.0, spec.range_noise_std_m, n)
    n_a = rng.normal(0.0, math.radians(spec.angle_noise_std_deg), n)
    n_v = rng.normal(0.0, spec.velocity_noise_std_mps, (n, 2))
    omega = speed * math.sin(beta) / l_r
    for j in range(n):
        if not visible[j]:
            continue
        r = max(0.0, float(rng_true[j] + n_r[j]))
        a = float(az[j] + n_a[j])
        vx = -speed * math.cos(beta) + omega * float(ly[j]) + float(n_v[j, 0])
        vy = -speed * math.sin(beta) - omega * float(lx[j]) + float(n_v[j, 1])
        out.append(RadarDetection(int(ids[j]), r * math.cos(a), r * math.sin(a), vx, vy))
    return out
