"""Simulator speed: simulated seconds per wall second for closed-loop 100 m runs with every sensor
rendered (camera 64×128 at 20 ms, LiDAR 180 beams at 40 ms, radar at 20 ms, dt = 20 ms).

Baselines measured in the same run: the same runs with no sensor rendered (physics + policy only),
and a naive per-pixel / per-beam Python renderer of the same camera and LiDAR models (checked to
give the same image and scan), to show what the numpy vectorisation buys.

Last line: {"sim_per_wall": …, …}.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import replace

import numpy as np
from seod_sim.autopilot import run_closed_loop
from seod_sim.render import DASH_M, PALETTE, CameraRenderer, LidarRenderer
from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator

SEEDS = range(6)


def closed_loop(sensors: tuple[str, ...]) -> tuple[float, float]:
    sim_s = wall_s = 0.0
    for name in ("straight_0", "straight_2", "straight_4"):
        scenario = load_scenario(name)
        for seed in SEEDS:
            sim = Simulator(scenario, seed=seed, sensors=sensors)
            t0 = time.perf_counter()
            result = run_closed_loop(sim, dt=0.02)
            wall_s += time.perf_counter() - t0
            sim_s += result.t
            assert result.finished, (name, seed)
    return sim_s, wall_s


def naive_camera(r: CameraRenderer, pose, obstacles) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Pixel by pixel, the same surface model as CameraRenderer (noise off)."""
    s, spec = r.scenario, r.spec
    img = np.empty((spec.height, spec.width, 3), dtype=np.uint8)
    img[:] = PALETTE[5]
    c, si = math.cos(pose.yaw), math.sin(pose.yaw)
    half, lane_w = s.road_width_m / 2, s.lane_width_m
    rows, cols = np.nonzero(r.ground)
    for i in range(len(rows)):
        fwd, lat, lh, fh = r.fwd[i], r.lat[i], r.line_half[i], r.fwd_half[i]
        gx = pose.x + fwd * c - lat * si
        gy = pose.y + fwd * si + lat * c
        on_road = abs(gy) <= half + lh
        k = min(max(round((gy + half) / lane_w), 0), s.lanes)
        marking = (
            on_road
            and abs(gy + half - k * lane_w) <= lh
            and (k in (0, s.lanes) or gx - 2 * DASH_M * math.floor(gx * (0.5 / DASH_M)) < DASH_M)
        )
        cls = 1 if on_road else 0
        if marking:
            cls = 2
        if on_road and abs(gx - s.road_length_m) <= fh:
            cls = 3
        if r.far[i]:
            cls = 4
        img[rows[i], cols[i]] = PALETTE[cls]
    r._draw_obstacles(img, pose, obstacles)
    return img


def naive_lidar(r: LidarRenderer, pose, obstacles) -> np.ndarray:  # type: ignore[no-untyped-def]
    out = np.empty(r.spec.beams, dtype=np.float32)
    half = r.scenario.road_width_m / 2
    for b, a in enumerate(r.angles):
        dc, ds = math.cos(pose.yaw + a), math.sin(pose.yaw + a)
        best = math.inf
        for ox, oy, rad in obstacles:
            px, py = ox - pose.x, oy - pose.y
            t_ca = dc * px + ds * py
            disc = rad * rad - (px * px + py * py - t_ca * t_ca)
            if disc >= 0:
                root = math.sqrt(disc)
                t = t_ca - root if t_ca - root > 0 else t_ca + root
                if t > 0:
                    best = min(best, t)
        if ds > 1e-9:
            best = min(best, (half - pose.y) / ds)
        if ds < -1e-9:
            best = min(best, (-half - pose.y) / ds)
        out[b] = best if best < r.spec.range_max_m else r.spec.range_max_m
    return out


def naive_frame_cost() -> tuple[float, float]:
    """Seconds per naive camera frame and per naive LiDAR scan, checked against the vectorised ones."""
    base = load_scenario("straight_4")
    scenario = replace(
        base, camera=replace(base.camera, noise_std=0.0), lidar=replace(base.lidar, noise_std_m=0.0)
    )
    sim = Simulator(scenario, seed=1)
    sim.vehicle.x_m, sim.vehicle.y_m, sim.vehicle.yaw_rad = 55.0, 0.7, 0.05
    obs = sim._obs
    rng = np.random.default_rng(0)
    cam, lid = sim._camera, sim._lidar
    assert np.array_equal(naive_camera(cam, sim.pose, obs), cam.render(sim.pose, obs, rng)), "camera mismatch"
    assert np.allclose(naive_lidar(lid, sim.pose, obs), lid.render(sim.pose, obs, rng)), "lidar mismatch"
    n = 5
    t0 = time.perf_counter()
    for _ in range(n):
        naive_camera(cam, sim.pose, obs)
    t_cam = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        naive_lidar(lid, sim.pose, obs)
    t_lid = (time.perf_counter() - t0) / n
    return t_cam, t_lid


def main() -> int:
    closed_loop(("camera", "lidar", "radar"))  # warm-up
    sim_s, wall_s = closed_loop(("camera", "lidar", "radar"))
    phys_sim, phys_wall = closed_loop(())
    sim_per_wall = sim_s / wall_s
    physics_only = phys_sim / phys_wall
    t_cam, t_lid = naive_frame_cost()
    # Naive estimate: the physics-only wall time plus naive sensor frames at their rates (50 Hz, 25 Hz).
    naive_wall = phys_wall + sim_s * (50 * t_cam + 25 * t_lid)
    naive = sim_s / naive_wall
    runs = 3 * len(SEEDS)
    print(f"closed-loop runs: {runs} (straight_0/2/4 × {len(SEEDS)} seeds), {sim_s:.1f} simulated s")
    print(f"all sensors rendered: {wall_s:.3f} s wall, {sim_per_wall:.1f} sim s / wall s")
    print(f"physics + policy only: {phys_wall:.3f} s wall, {physics_only:.1f} sim s / wall s")
    print(f"sensor share of the wall time: {1 - phys_wall / wall_s:.0%}")
    print(f"naive per-pixel camera: {1e3 * t_cam:.2f} ms/frame, per-beam LiDAR: {1e3 * t_lid:.2f} ms/scan")
    print(
        f"naive renderer estimate: {naive:.2f} sim s / wall s; vectorised is {sim_per_wall / naive:.0f}× faster"
    )
    print(f"a 10 s run with all sensors: {10 / sim_per_wall * 1e3:.0f} ms wall")
    print(
        json.dumps(
            {
                "sim_per_wall": round(sim_per_wall, 2),
                "physics_only_sim_per_wall": round(physics_only, 2),
                "naive_render_sim_per_wall": round(naive, 3),
                "speedup_vs_naive": round(sim_per_wall / naive, 1),
                "runs": runs,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
