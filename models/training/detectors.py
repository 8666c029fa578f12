"""The detector networks (torch: training only; the runtime runs their ONNX export).

Both output, per angular sector of their layout (experiments/dataset.py: CAMERA_SECTORS, LIDAR_SECTORS):
presence (probability), range_m (nearest obstacle centre, m) and bearing_rad; the camera also `lane`
(offset from the road centre in m, heading relative to the road in rad).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from seod_experiments.dataset import SectorLayout
from torch import nn

LANE_SCALE = (4.0, 0.3)  # typical magnitudes of offset (m) and heading (rad): the lane head's units
CROP_TOP = 16  # camera rows above this are sky for any pose on the road (horizon at row 20)


class SectorHeads(nn.Module):
    """raw (B, 3K) → probability, range (m) and bearing (rad) per sector."""

    def __init__(self, layout: SectorLayout) -> None:
        super().__init__()
        self.k = layout.count
        self.range_max = layout.range_max_m
        self.half_width = layout.width_rad / 2
        self.register_buffer("centres", torch.from_numpy(layout.centres()))

    def forward(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        logits = raw[:, : self.k]
        range_m = torch.sigmoid(raw[:, self.k : 2 * self.k]) * self.range_max
        bearing = self.centres + self.half_width * torch.tanh(raw[:, 2 * self.k : 3 * self.k])
        return logits, range_m, bearing


def _sector_columns(layout: SectorLayout, columns: int, width: int, fov_rad: float) -> np.ndarray:
    """Feature-column indices of each sector (a feature column covers width/columns image columns),
    padded to the widest sector by repetition; pinhole: bearing(u) = atan((cx − u)/f)."""
    f = (width / 2.0) / math.tan(fov_rad / 2.0)
    cx = (width - 1) / 2.0
    step = width / columns
    centres = step * np.arange(columns) + (step - 1) / 2.0
    bearing = np.arctan((cx - centres) / f)
    edges = -layout.fov_rad / 2 + layout.width_rad * np.arange(layout.count + 1)
    rows = []
    for j in range(layout.count):
        inside = np.flatnonzero((bearing >= edges[j]) & (bearing < edges[j + 1]))
        if len(inside) == 0:  # narrower than a feature column: take the nearest one
            inside = np.array([int(np.argmin(np.abs(bearing - 0.5 * (edges[j] + edges[j + 1]))))])
        rows.append(inside)
    widest = max(len(r) for r in rows)
    return np.array([np.resize(r, widest) for r in rows], dtype=np.int64)


class CameraDetector(nn.Module):
    """image uint8[1, 64, 128, 3] (RGB, as rendered) → presence, range_m, bearing_rad [1, K], lane [1, 2].

    2-D convolutions that keep the column resolution (64 feature columns), the rows folded into
    channels, a 1-D convolution across columns, then per sector a max over its columns and sector-level
    convolutions (as in the LiDAR detector). The lane head reads the column features pooled to 16.
    """

    def __init__(
        self, layout: SectorLayout, height: int = 64, width: int = 128, fov_rad: float = math.pi / 2
    ) -> None:
        super().__init__()
        self.k = layout.count
        self.features = nn.Sequential(
            nn.Conv2d(3, 8, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(8, 16, 3, stride=(2, 1), padding=1),
            nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=(2, 1), padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=(2, 1), padding=1),
            nn.ReLU(),
        )
        rows = math.ceil((height - CROP_TOP) / 16)
        columns = math.ceil(width / 2)
        self.columns = nn.Sequential(nn.Conv1d(32 * rows, 48, 3, padding=1), nn.ReLU())
        index = _sector_columns(layout, columns, width, fov_rad)
        self.width = index.shape[1]
        self.register_buffer("sector_index", torch.from_numpy(index.reshape(-1)))
        self.sector_net = nn.Sequential(
            nn.Conv1d(48, 48, 3, padding=1),
            nn.ReLU(),
            nn.Conv1d(48, 3, 1),
        )
        self.lane = nn.Sequential(
            nn.AvgPool1d(columns // 16), nn.Flatten(), nn.Linear(48 * 16, 64), nn.ReLU(), nn.Linear(64, 2)
        )
        self.heads = SectorHeads(layout)
        self.register_buffer("lane_scale", torch.tensor(LANE_SCALE))

    def train_outputs(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = image[:, CROP_TOP:, :, :].permute(0, 3, 1, 2).float() * (1.0 / 255.0) - 0.5
        f = self.features(x)  # (B, C, rows, columns)
        batch = f.shape[0]
        cols = self.columns(f.reshape(batch, f.shape[1] * f.shape[2], f.shape[3]))  # (B, 48, columns)
        pooled = (
            cols.index_select(2, self.sector_index).reshape(batch, cols.shape[1], self.k, self.width).amax(-1)
        )
        raw = self.sector_net(pooled)
        logits, range_m, bearing = self.heads(raw.reshape(batch, 3 * self.k))
        return logits, range_m, bearing, self.lane(cols) * self.lane_scale

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        logits, range_m, bearing, lane = self.train_outputs(image)
        return torch.sigmoid(logits), range_m, bearing, lane


class LidarDetector(nn.Module):
    """ranges float32[1, beams] (m, beam k at angle_min + k·increment) → presence, range_m, bearing_rad.

    Beam-level 1-D convolutions, then a max over each sector's beams (a fixed mask: sector outputs
    come from their own beams, plus the neighbours' through the sector-level convolution).
    """

    def __init__(self, layout: SectorLayout, angles: np.ndarray, range_max_m: float) -> None:
        super().__init__()
        self.range_max = range_max_m
        self.k = layout.count
        self.register_buffer("cos", torch.from_numpy(np.cos(angles).astype(np.float32)))
        self.register_buffer("sin", torch.from_numpy(np.sin(angles).astype(np.float32)))
        edges = -layout.fov_rad / 2 + layout.width_rad * np.arange(layout.count + 1)
        inside = (angles[None, :] >= edges[:-1, None] - 1e-9) & (angles[None, :] <= edges[1:, None] + 1e-9)
        # Beam indices of each sector, padded to the widest sector by repeating its last beam.
        width = int(inside.sum(axis=1).max())
        index = np.array([np.resize(np.flatnonzero(row), width) for row in inside], dtype=np.int64)
        self.register_buffer("sector_index", torch.from_numpy(index.reshape(-1)))
        self.width = width
        self.features = nn.Sequential(
            nn.Conv1d(4, 24, 5, padding=2),
            nn.ReLU(),
            nn.Conv1d(24, 32, 5, padding=2),
            nn.ReLU(),
            nn.Conv1d(32, 32, 5, padding=2),
            nn.ReLU(),
        )
        self.sector_net = nn.Sequential(
            nn.Conv1d(32 + 1, 48, 3, padding=1),
            nn.ReLU(),
            nn.Conv1d(48, 48, 3, padding=1),
            nn.ReLU(),
            nn.Conv1d(48, 3, 1),
        )
        self.heads = SectorHeads(layout)

    def train_outputs(self, ranges: torch.Tensor) -> tuple[torch.Tensor, ...]:
        r = ranges * (1.0 / self.range_max)
        hit = (ranges < self.range_max * 0.999).float()
        # Beam geometry as extra channels: forward and lateral position of each return.
        x = torch.stack([r, hit, r * self.cos, r * self.sin * (self.range_max / 10.0)], dim=1)
        f = self.features(x)  # (B, C, beams)
        batch = f.shape[0]
        pooled = (
            f.index_select(2, self.sector_index).reshape(batch, f.shape[1], self.k, self.width).amax(dim=-1)
        )
        nearest = r.index_select(1, self.sector_index).reshape(batch, 1, self.k, self.width).amin(dim=-1)
        raw = self.sector_net(torch.cat([pooled, nearest], dim=1))  # (B, 3, K)
        logits, range_m, bearing = self.heads(raw.reshape(raw.shape[0], 3 * self.k))
        return logits, range_m, bearing

    def forward(self, ranges: torch.Tensor) -> tuple[torch.Tensor, ...]:
        logits, range_m, bearing = self.train_outputs(ranges)
        return torch.sigmoid(logits), range_m, bearing
