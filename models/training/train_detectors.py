"""Train the camera and LiDAR detectors on simulator frames and export them to ONNX (opset 17).

    .venv/bin/python -m models.training.train_detectors [--train N] [--epochs E] [--only camera|lidar] [--out-dir D]

Writes models/<name>.onnx, models/<name>.json (held-out metrics, read back by the tests) and the
model card models/<name>.md. Seeded: the same arguments give the same data and the same training.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from seod_experiments.dataset import (
    CAMERA_SECTORS,
    LIDAR_SECTORS,
    Samples,
    SectorLayout,
    generate,
    metrics,
    sector_labels,
)
from torch import nn

from .common import MODELS_DIR, export, seed_all, train
from .detectors import CameraDetector, LidarDetector

HELD_OUT_SEED = 1_000_003
TRAIN_SEED = 11


def _sector_loss(
    logits: torch.Tensor,
    range_m: torch.Tensor,
    bearing: torch.Tensor,
    target: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    layout: SectorLayout,
) -> torch.Tensor:
    presence, range_t, bearing_t = target
    bce = nn.functional.binary_cross_entropy_with_logits(logits, presence, pos_weight=torch.tensor(3.0))
    count = presence.sum().clamp(min=1.0)
    range_err = (
        nn.functional.smooth_l1_loss(range_m, range_t, reduction="none", beta=0.5) * presence
    ).sum() / count
    bearing_err = ((bearing - bearing_t).abs() / layout.width_rad * presence).sum() / count
    return bce + 0.2 * range_err + bearing_err


def _labels(samples: Samples, layout: SectorLayout) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    p, r, b = sector_labels(samples.relative, layout)
    return torch.from_numpy(p), torch.from_numpy(r), torch.from_numpy(b)


def _predict(
    model: nn.Module, inputs: np.ndarray, names: list[str], batch: int = 512
) -> dict[str, np.ndarray]:
    parts: list[tuple[torch.Tensor, ...]] = []
    with torch.no_grad():
        for i in range(0, len(inputs), batch):
            parts.append(model(torch.from_numpy(inputs[i : i + batch])))
    return {name: torch.cat([p[k] for p in parts]).numpy() for k, name in enumerate(names)}


def train_camera(train_set: Samples, held: Samples, epochs: int, out: Path) -> dict[str, float]:
    layout = CAMERA_SECTORS
    model = CameraDetector(layout)
    images = torch.from_numpy(train_set.images)
    target = _labels(train_set, layout)
    lane = torch.from_numpy(train_set.lane)
    lane_scale = torch.tensor([4.0, 0.3])

    def loss_fn(m: nn.Module, batch: torch.Tensor, index: slice | torch.Tensor) -> torch.Tensor:
        logits, range_m, bearing, lane_pred = m.train_outputs(batch)
        sector = _sector_loss(logits, range_m, bearing, tuple(t[index] for t in target), layout)  # type: ignore[arg-type]
        lane_err = nn.functional.smooth_l1_loss(lane_pred / lane_scale, lane[index] / lane_scale, beta=0.05)
        return sector + 2.0 * lane_err

    train(model, images, loss_fn, epochs=epochs, batch=128, lr=2e-3, label="camera", weight_decay=1e-4)
    names = ["presence", "range_m", "bearing_rad", "lane"]
    p, r, b = sector_labels(held.relative, layout)
    result = metrics(_predict(model, held.images, names), p, r, b, held.lane)
    export(model, (torch.zeros(1, 64, 128, 3, dtype=torch.uint8),), out, ["image"], names)
    return result


def train_lidar(
    train_set: Samples, held: Samples, epochs: int, out: Path, range_max_m: float
) -> dict[str, float]:
    layout = LIDAR_SECTORS
    model = LidarDetector(layout, train_set.lidar_angles, range_max_m)
    ranges = torch.from_numpy(train_set.ranges)
    target = _labels(train_set, layout)

    def loss_fn(m: nn.Module, batch: torch.Tensor, index: slice | torch.Tensor) -> torch.Tensor:
        logits, range_m, bearing = m.train_outputs(batch)
        return _sector_loss(logits, range_m, bearing, tuple(t[index] for t in target), layout)  # type: ignore[arg-type]

    train(model, ranges, loss_fn, epochs=epochs, batch=128, lr=2e-3, label="lidar", weight_decay=1e-4)
    names = ["presence", "range_m", "bearing_rad"]
    p, r, b = sector_labels(held.relative, layout)
    result = metrics(_predict(model, held.ranges, names), p, r, b)
    export(model, (torch.zeros(1, len(train_set.lidar_angles)),), out, ["ranges"], names)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=int, default=16_000, help="training frames")
    parser.add_argument("--held-out", type=int, default=2_000, help="held-out frames (seeded apart)")
    parser.add_argument("--epochs", type=int, default=None, help="both models (default: 20 camera, 25 LiDAR)")
    parser.add_argument("--only", choices=["camera", "lidar"], default=None)
    parser.add_argument("--out-dir", type=Path, default=MODELS_DIR)
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    seed_all(TRAIN_SEED)
    start = time.perf_counter()
    train_set = generate(args.train, TRAIN_SEED)
    held = generate(args.held_out, HELD_OUT_SEED)
    print(
        f"data: {len(train_set)} training + {len(held)} held-out frames ({time.perf_counter() - start:.0f} s)"
    )
    from seod_sim.scenario import load_scenario

    range_max = load_scenario("straight_0").lidar.range_max_m
    epochs = {"camera": args.epochs or 20, "lidar": args.epochs or 25}
    jobs = {
        "camera": lambda out: train_camera(train_set, held, epochs["camera"], out),
        "lidar": lambda out: train_lidar(train_set, held, epochs["lidar"], out, range_max),
    }
    for name, job in jobs.items():
        if args.only not in (None, name):
            continue
        out = args.out_dir / f"{name}_detector.onnx"
        seed_all(TRAIN_SEED)  # each model from the same seed: --only gives what a full run gives
        t0 = time.perf_counter()
        result = job(out)
        info = {
            "model": out.name,
            "train_frames": len(train_set),
            "held_out_frames": len(held),
            "held_out_seed": HELD_OUT_SEED,
            "train_seed": TRAIN_SEED,
            "epochs": epochs[name],
            "train_seconds": round(time.perf_counter() - t0, 1),
            "held_out": result,
        }
        out.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
        print(f"{name}: held-out {json.dumps(result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
