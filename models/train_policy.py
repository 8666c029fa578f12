"""Behaviour cloning of the classical controller into models/policy.onnx (the neural controller π).

Data: seeded random situations in the lane frame — 0 to 4 obstacles ahead or just behind, anywhere
across the usable width, the ego anywhere across it at a heading of up to ±0.35 rad and 6–16 m/s —
turned into the controller's features by seod.controller.occupancy_profile and labelled with
seod.controller.classical_command. Optionally, states recorded in closed loop in the simulator
(`--sim-states FILE.npy`, written by models/train_detectors.py's driving runs) are added.

    .venv/bin/python -m models.train_policy [--samples N] [--epochs E] [--out models/policy.onnx]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

from models.common import MODELS_DIR, export, seed_all, train
from seod.config import DEFAULT_CONFIG, ControllerConfig, load_config
from seod.controller import EXTRA_FEATURES, classical_command, feature_count, occupancy_profile

HIDDEN = 96


class Policy(nn.Module):
    """features float32[1, F] → command float32[1, 2] = (steering rad, accel in [−1, 1])."""

    def __init__(self, inputs: int, hidden: int = HIDDEN) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(inputs, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 2),
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)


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


def evaluate(
    model: nn.Module, features: np.ndarray, target: np.ndarray, config: ControllerConfig
) -> dict[str, float]:
    with torch.no_grad():
        pred = model(torch.from_numpy(features)).numpy()
    steer_err = np.abs(pred[:, 0] - target[:, 0])
    # Same steering direction where the classical law steers decisively (> 0.05 rad).
    decisive = np.abs(target[:, 0]) > 0.05
    agree = np.sign(pred[decisive, 0]) == np.sign(target[decisive, 0])
    return {
        "steering_mae_rad": float(steer_err.mean()),
        "steering_p95_abs_err_rad": float(np.quantile(steer_err, 0.95)),
        "steering_sign_agreement": float(agree.mean()),
        "accel_mae": float(np.abs(pred[:, 1] - target[:, 1]).mean()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--samples", type=int, default=120_000)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--sim-states", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=MODELS_DIR / "policy.onnx")
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    seed_all(args.seed)
    config = load_config(args.config).controller

    x = synthetic_features(args.samples, config, args.seed)
    if args.sim_states is not None and args.sim_states.is_file():
        sim = np.load(args.sim_states).astype(np.float32)
        print(f"policy: adding {len(sim)} closed-loop states from {args.sim_states}")
        x = np.concatenate([x, sim, sim])  # twice: they are the states that matter
    y = labels(x, config)
    held_x = synthetic_features(5_000, config, args.seed + 1000)
    held_y = labels(held_x, config)

    inputs, targets = torch.from_numpy(x), torch.from_numpy(y)
    scale = torch.tensor([1.0 / config.max_steering_rad, 0.5])  # steering and accel errors weigh alike

    def loss_fn(model: nn.Module, batch: torch.Tensor, index: slice | torch.Tensor) -> torch.Tensor:
        return nn.functional.smooth_l1_loss(model(batch) * scale, targets[index] * scale, beta=0.05)

    model = Policy(feature_count(config))
    train(model, inputs, loss_fn, epochs=args.epochs, batch=256, lr=3e-3, label="policy")
    metrics = evaluate(model, held_x, held_y, config)
    print("policy held-out:", json.dumps(metrics))
    export(model, (torch.zeros(1, feature_count(config)),), args.out, ["features"], ["command"])
    card = {
        "features": feature_count(config),
        "profile_bins": config.profile_bins,
        "extra_features": EXTRA_FEATURES,
        "samples": len(x),
        "epochs": args.epochs,
        "seed": args.seed,
        "held_out": metrics,
    }
    args.out.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    if not math.isfinite(metrics["steering_mae_rad"]):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
