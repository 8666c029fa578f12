"""Behaviour cloning of the classical controller into models/policy.onnx (the neural controller π).

Data: seeded random situations in the lane frame — 0 to 4 obstacles ahead or just behind, anywhere
across the usable width, the ego anywhere across it at a heading of up to ±0.35 rad and 6–16 m/s —
turned into the controller's features by seod.controller.occupancy_profile and labelled with
seod.controller.classical_command (experiments/policy_data.py); then one DAgger round: the states the
exported policy visits in closed loop (seod_experiments.closed_loop) on the §9 scenarios (with the detectors and Ψ, half the runs
with steering perturbations), labelled by the classical law, are added and the policy fine-tuned.

    .venv/bin/python -m models.training.train_policy [--samples N] [--epochs E] [--out models/policy.onnx]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from seod_experiments.closed_loop import simulate
from seod_experiments.policy_data import labels, synthetic_features
from torch import nn

from seod.aggregate import Theta
from seod.config import DEFAULT_CONFIG, Config, ControllerConfig, load_config
from seod.controller import EXTRA_FEATURES, feature_count, features
from seod.drivers import ActuatorCommand
from seod.loop_ports import ControllerPort
from seod.runtime import build_detectors

from .common import MODELS_DIR, export, seed_all, train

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


class Perturbed:
    """π with a seeded steering offset added (before Ψ), recording the features of every state it sees."""

    def __init__(self, config: ControllerConfig, noise: Callable[[int], float] | None) -> None:
        self.inner: ControllerPort | None = None
        self.config = config
        self.noise = noise
        self.ticks = 0
        self.features: list[np.ndarray] = []

    def wrap(self, inner: ControllerPort) -> Perturbed:
        """For `simulate(controller=...)`: this wrapper around the loop's own π."""
        self.inner = inner
        return self

    def control(self, theta: Theta) -> ActuatorCommand:
        assert self.inner is not None
        self.features.append(features(theta, self.config))
        u = self.inner.control(theta)
        if self.noise is not None:
            u = ActuatorCommand(u.steering_rad + self.noise(self.ticks), u.throttle, u.brake)
        self.ticks += 1
        return u


def dagger_states(
    policy_path: Path, detector_dir: Path, base: Config, runs: int, seed: int
) -> np.ndarray:
    """Features of the states the policy visits in closed loop (seod_experiments.closed_loop: Ψ on, the detectors
    in `detector_dir` at full rate), with seeded steering perturbations so that it also sees how to
    recover."""
    config = base.replace(
        pipelines=[
            dataclasses.replace(p, model=detector_dir / f"{p.name}_detector.onnx", optimization="none")
            if p.subset == "optimizable"
            else p
            for p in base.pipelines
        ],
        controller=dataclasses.replace(base.controller, kind="neural", model=policy_path),
        safety=dataclasses.replace(base.safety, filtered=True),
    )
    detectors = build_detectors(config)
    rng = np.random.default_rng([seed, 77])
    states: list[np.ndarray] = []
    for i in range(runs):
        scenario = ("straight_0", "straight_2", "straight_4", "straight_4")[i % 4]
        kicks = rng.normal(0.0, 0.15, 64)  # a steering offset held for 0.5 s, every 0.5 s, on half the runs
        noise = (lambda tick, k=kicks: float(k[(tick // 25) % 64])) if i % 2 else None
        perturbed = Perturbed(config.controller, noise)
        simulate(config, scenario, 1000 + i, detectors=detectors, controller=perturbed.wrap)
        states.extend(perturbed.features)
    return np.array(states, dtype=np.float32)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--samples", type=int, default=120_000)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--dagger-runs", type=int, default=24, help="closed-loop runs for one DAgger round")
    parser.add_argument("--detectors", type=Path, default=MODELS_DIR, help="directory of the detector models")
    parser.add_argument("--out", type=Path, default=MODELS_DIR / "policy.onnx")
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    seed_all(args.seed)
    base = load_config(args.config)
    config = base.controller

    x = synthetic_features(args.samples, config, args.seed)
    y = labels(x, config)
    held_x = synthetic_features(5_000, config, args.seed + 1000)
    held_y = labels(held_x, config)

    inputs, targets = torch.from_numpy(x), torch.from_numpy(y)
    scale = torch.tensor([1.0 / config.max_steering_rad, 0.5])  # steering and accel errors weigh alike

    def loss_fn(model: nn.Module, batch: torch.Tensor, index: slice | torch.Tensor) -> torch.Tensor:
        return nn.functional.smooth_l1_loss(model(batch) * scale, targets[index] * scale, beta=0.05)

    model = Policy(feature_count(config))
    train(model, inputs, loss_fn, epochs=args.epochs, batch=256, lr=3e-3, label="policy")
    export(model, (torch.zeros(1, feature_count(config)),), args.out, ["features"], ["command"])
    dagger = 0
    if args.dagger_runs > 0:
        visited = dagger_states(args.out, args.detectors, base, args.dagger_runs, args.seed)
        dagger = len(visited)
        print(f"policy: DAgger round, {dagger} closed-loop states labelled by the classical law")
        x = np.concatenate([x, visited, visited])  # twice: they are the states that matter
        y = np.concatenate([y, labels(visited, config), labels(visited, config)])
        inputs, targets = torch.from_numpy(x), torch.from_numpy(y)
        train(
            model,
            inputs,
            loss_fn,
            epochs=max(1, args.epochs // 3),
            batch=256,
            lr=1e-3,
            label="policy (DAgger)",
        )
        export(model, (torch.zeros(1, feature_count(config)),), args.out, ["features"], ["command"])
    metrics = evaluate(model, held_x, held_y, config)
    print("policy held-out:", json.dumps(metrics))
    card = {
        "features": feature_count(config),
        "profile_bins": config.profile_bins,
        "extra_features": EXTRA_FEATURES,
        "samples": len(x),
        "dagger_states": dagger,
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
