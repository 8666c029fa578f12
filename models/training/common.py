"""Shared by the training scripts: seeding, the MLP trainer loop and ONNX export (torch: training only)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

MODELS_DIR = Path(__file__).resolve().parent.parent  # models/: the .onnx files and their cards
OPSET = 17


def seed_all(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)


def train(
    model: nn.Module,
    inputs: torch.Tensor,
    loss_fn: Callable[[nn.Module, torch.Tensor, slice | torch.Tensor], torch.Tensor],
    *,
    epochs: int,
    batch: int,
    lr: float,
    label: str,
    weight_decay: float = 0.0,
) -> None:
    """Adam with a cosine schedule over `epochs` passes of shuffled minibatches; prints the loss per epoch."""
    optimiser = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    steps = epochs * max(1, len(inputs) // batch)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=lr, total_steps=steps)
    start = time.perf_counter()
    model.train()
    for epoch in range(epochs):
        order = torch.randperm(len(inputs))
        total, count = 0.0, 0
        for i in range(0, len(inputs) - batch + 1, batch):
            index = order[i : i + batch]
            loss = loss_fn(model, inputs[index], index)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            total += float(loss.detach()) * len(index)
            count += len(index)
        print(
            f"{label}: epoch {epoch + 1}/{epochs} loss {total / max(count, 1):.5f} ({time.perf_counter() - start:.0f} s)"
        )
    model.eval()


def export(
    model: nn.Module,
    example: tuple[torch.Tensor, ...],
    path: Path,
    input_names: list[str],
    output_names: list[str],
) -> None:
    """Export to ONNX opset 17 with a fixed batch of 1 (the runtime feeds one frame per call)."""
    model.eval()
    with torch.no_grad():
        torch.onnx.export(
            model,
            example,
            str(path),
            input_names=input_names,
            output_names=output_names,
            opset_version=OPSET,
            dynamo=False,
        )
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
