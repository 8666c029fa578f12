"""Labelled sensor frames from the project's simulator (seod_sim.world), seeded and reproducible.

Two kinds of samples, mixed:
- random poses: a scenario with 0–5 obstacles spread over the last two thirds of the road, the ego
  placed anywhere along it, up to 4.2 m off the centre line and at a heading of N(0, 0.12) rad — so
  obstacles are seen at every range and bearing, from everywhere on the road;
- driven poses: frames along closed-loop runs of the simulator's ground-truth policy on the §9
  scenarios (0, 2, 4 obstacles) from a random start lane — the poses the controller really visits.

Labels come from the simulator's ground truth (exact obstacle centres and ego pose), in the layout
the detectors output (see seod/aggregate.py and the model cards):
    presence[K], range_m[K], bearing_rad[K]  per sector, nearest obstacle centre within the range
    lane[2]                                  ego lateral offset from the road centre line (m), heading
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from seod_sim.autopilot import GroundTruthPolicy
from seod_sim.scenario import Scenario, load_scenario
from seod_sim.world import Simulator, VehicleState

RANGE_MAX_M = 40.0


@dataclass(frozen=True)
class SectorLayout:
    """K equal angular sectors spanning [−fov/2, fov/2] in the vehicle frame (left positive)."""

    count: int
    fov_rad: float
    range_max_m: float = RANGE_MAX_M
    min_forward_m: float = 0.0  # the camera does not see what is beside or behind it

    @property
    def width_rad(self) -> float:
        return self.fov_rad / self.count

    def centres(self) -> npt.NDArray[np.float32]:
        return (-self.fov_rad / 2 + self.width_rad * (np.arange(self.count) + 0.5)).astype(np.float32)


CAMERA_SECTORS = SectorLayout(16, math.radians(90.0), min_forward_m=1.0)
LIDAR_SECTORS = SectorLayout(24, math.radians(180.0))


@dataclass
class Samples:
    """Frames and labels; camera images uint8 (N, H, W, 3), LiDAR ranges float32 (N, beams)."""

    images: npt.NDArray[np.uint8]
    ranges: npt.NDArray[np.float32]
    lidar_angles: npt.NDArray[np.float64]
    relative: list[npt.NDArray[np.float64]]  # per sample: (M, 2) obstacle centres (x, y), vehicle frame
    lane: npt.NDArray[np.float32]  # (N, 2): offset from the road centre (m), heading (rad)

    def __len__(self) -> int:
        return len(self.lane)


def sector_labels(
    relative: list[npt.NDArray[np.float64]], layout: SectorLayout
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """presence, range_m, bearing_rad (N, K) for the nearest obstacle centre in each sector."""
    n, k = len(relative), layout.count
    presence = np.zeros((n, k), np.float32)
    range_m = np.full((n, k), layout.range_max_m, np.float32)
    bearing = np.tile(layout.centres(), (n, 1))
    for i, points in enumerate(relative):
        for x, y in points:
            r = math.hypot(x, y)
            b = math.atan2(y, x)
            if r > layout.range_max_m or abs(b) >= layout.fov_rad / 2 or x < layout.min_forward_m:
                continue
            j = min(k - 1, int((b + layout.fov_rad / 2) / layout.width_rad))
            if presence[i, j] == 0 or r < range_m[i, j]:
                presence[i, j], range_m[i, j], bearing[i, j] = 1.0, r, b
    return presence, range_m, bearing


def _relative(sim: Simulator) -> npt.NDArray[np.float64]:
    st = sim.vehicle
    c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
    out = [
        ((o.x_m - st.x_m) * c + (o.y_m - st.y_m) * s, -(o.x_m - st.x_m) * s + (o.y_m - st.y_m) * c)
        for o in sim.obstacles
    ]
    return np.array(out, dtype=np.float64).reshape(-1, 2)


class _Collector:
    def __init__(self) -> None:
        self.images: list[npt.NDArray[np.uint8]] = []
        self.ranges: list[npt.NDArray[np.float32]] = []
        self.relative: list[npt.NDArray[np.float64]] = []
        self.lane: list[tuple[float, float]] = []
        self.angles: npt.NDArray[np.float64] | None = None

    def add(self, sim: Simulator) -> None:
        out = sim.observe()
        assert out.camera is not None and out.lidar is not None
        self.images.append(out.camera.image)
        self.ranges.append(out.lidar.ranges)
        self.angles = out.lidar.angles
        self.relative.append(_relative(sim))
        self.lane.append((sim.vehicle.y_m, sim.vehicle.yaw_rad))

    def samples(self) -> Samples:
        assert self.angles is not None
        return Samples(
            np.stack(self.images),
            np.stack(self.ranges),
            self.angles,
            self.relative,
            np.array(self.lane, np.float32),
        )


def _random_pose_scenario(rng: np.random.Generator) -> Scenario:
    base = load_scenario("straight_0")
    # Random poses see obstacles anywhere across the road (no way-through rule): the detectors learn
    # every lateral position, also those the §9 scenarios (driven part) leave free.
    return dataclasses.replace(
        base,
        obstacles=int(rng.integers(0, 6)),
        obstacle_zone=(0.3, 0.97),
        obstacle_min_gap_m=6.0,
        way_through=False,
    )


def generate(n: int, seed: int, driven_fraction: float = 0.3, poses_per_world: int = 40) -> Samples:
    """n labelled frames, deterministic in `seed` (see the module docstring)."""
    rng = np.random.default_rng([seed, 5])
    collect = _Collector()
    n_driven = round(n * driven_fraction)
    while len(collect.lane) < n - n_driven:
        scenario = _random_pose_scenario(rng)
        sim = Simulator(scenario, seed=int(rng.integers(1 << 30)), sensors=("camera", "lidar"))
        centres = np.array([[o.x_m, o.y_m] for o in sim.obstacles]).reshape(-1, 2)
        for _ in range(poses_per_world):
            if len(collect.lane) >= n - n_driven:
                break
            x, y = rng.uniform(0.0, scenario.road_length_m), rng.uniform(-4.2, 4.2)
            if len(centres) and np.min(np.hypot(centres[:, 0] - x, centres[:, 1] - y)) < 2.5:
                continue  # inside or touching an obstacle: not a pose the car can be in
            yaw = float(np.clip(rng.normal(0.0, 0.12), -0.4, 0.4))
            sim.vehicle = VehicleState(x, y, yaw, 11.0)
            collect.add(sim)
    while len(collect.lane) < n:
        scenario = load_scenario(f"straight_{int(rng.choice([0, 2, 4]))}")
        # Placement across the whole road, as the detectors were trained (the way-through rule of the
        # §9 scenarios puts every obstacle on one side; the model cards report that case apart).
        scenario = dataclasses.replace(
            scenario, start_lane=int(rng.integers(0, scenario.lanes)), way_through=False
        )
        sim = Simulator(scenario, seed=int(rng.integers(1 << 30)), sensors=("camera", "lidar"))
        policy = GroundTruthPolicy.for_simulator(sim)
        truth = sim.ground_truth()
        step = 0
        stride = int(rng.integers(3, 7))
        while not truth.done and len(collect.lane) < n:
            truth = sim.step(policy.act(truth), 0.02).truth
            step += 1
            if step % stride == 0 and not truth.done:
                collect.add(sim)
    return collect.samples()


def _dilate(mask: np.ndarray) -> np.ndarray:
    out = mask.copy()
    out[:, 1:] |= mask[:, :-1]
    out[:, :-1] |= mask[:, 1:]
    return out


def metrics(
    outputs: Mapping[str, np.ndarray],
    presence: np.ndarray,
    range_m: np.ndarray,
    bearing: np.ndarray,
    lane: np.ndarray | None = None,
) -> dict[str, float]:
    """Per-sector detection quality at threshold 0.5 and regression errors on the true positives."""
    pred = outputs["presence"] >= 0.5
    truth = presence >= 0.5
    tp = float(np.sum(pred & truth))
    fp = float(np.sum(pred & ~truth))
    fn = float(np.sum(~pred & truth))
    both = pred & truth
    out = {
        "sector_accuracy": float(np.mean(pred == truth)),
        "precision": tp / max(tp + fp, 1.0),
        "recall": tp / max(tp + fn, 1.0),
        "range_mae_m": float(np.mean(np.abs(outputs["range_m"][both] - range_m[both]))) if tp else 0.0,
        "bearing_mae_deg": float(np.degrees(np.mean(np.abs(outputs["bearing_rad"][both] - bearing[both]))))
        if tp
        else 0.0,
        "positives": tp + fn,
    }
    # Within one sector: an obstacle near a sector edge shows in the neighbour too; the controller
    # cares that it is seen at about the right place, not in which of two adjacent sectors.
    near_truth, near_pred = _dilate(truth), _dilate(pred)
    out["precision_pm1"] = float(np.sum(pred & near_truth)) / max(float(np.sum(pred)), 1.0)
    out["recall_pm1"] = float(np.sum(truth & near_pred)) / max(float(np.sum(truth)), 1.0)
    if lane is not None and "lane" in outputs:
        out["lane_offset_mae_m"] = float(np.mean(np.abs(outputs["lane"][:, 0] - lane[:, 0])))
        out["lane_heading_mae_rad"] = float(np.mean(np.abs(outputs["lane"][:, 1] - lane[:, 1])))
    return out
