"""Behaviour-cloning data for the policy: seeded random situations labelled by the classical law (no torch).

Situations in the lane frame — 0 to 4 obstacles ahead or just behind, anywhere across the usable
width (and a metre beyond), the ego anywhere across it at a heading of mostly N(0, 0.12) rad (30 %:
uniform in ±0.35 rad) and 6–16 m/s — are turned into the controller's features by
seod.controller.occupancy_profile and labelled with seod.controller.classical_command.
"""

from __future__ import annotations

import numpy as np

from seod.config import ControllerConfig
from seod.controller import classical_command, feature_count, occupancy_profile


def synthetic_features(n: int, config: ControllerConfig, seed: int) -> np.ndarray:
    """n random situations as feature vectors (see the module docstring)."""
    rng = np.random.default_rng(seed)
    w = config.half_width_m
    out = np.empty((n, feature_count(config)), dtype=np.float32)
    for i in range(n):
        k = int(rng.integers(0, 5))
        points = np.stack(
            [rng.uniform(-3.0, config.lookahead_m + 8.0, k), rng.uniform(-w - 1.0, w + 1.0, k)], 1
        )
        profile = occupancy_profile(points.reshape(-1, 2), config)
        offset = rng.uniform(-w, w)
        heading = rng.normal(0.0, 0.12) if rng.random() < 0.7 else rng.uniform(-0.35, 0.35)
        speed = rng.uniform(6.0, 16.0)
        out[i, : config.profile_bins] = profile
        out[i, config.profile_bins :] = [offset / w, heading, speed / config.target_speed_mps]
    return out


def labels(features: np.ndarray, config: ControllerConfig) -> np.ndarray:
    return np.array(
        [[c.steering_rad, c.accel] for c in map(lambda f: classical_command(f, config), features)], np.float32
    )
