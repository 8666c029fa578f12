"""The optimizable models Λ' at runtime: sensor frame → input tensors → ONNX detector → outputs.

`OnnxDetector` is the loop's `DetectorPort` (seod.loop): `prepare(frame)` turns a camera or LiDAR
frame into the model's feeds (also what is offloaded to the edge), `infer(feeds)` runs the model on
`seod.inference.OnnxRunner`. The models and their output layout are documented in models/*.md and
seod/aggregate.py; the inputs are the frames as the drivers deliver them:

    camera_detector.onnx  image   uint8[1, 64, 128, 3]  RGB image, rows top to bottom
    lidar_detector.onnx   ranges  float32[1, 180]       metres, beam k at −π/2 + k·π/179 (left > 0)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from seod.drivers import CameraFrame, Frame, LidarFrame
from seod.inference import InputMismatch, OnnxRunner

Tensors = dict[str, np.ndarray]


class OnnxDetector:
    """One detector model; `prepare` accepts the frame type matching the model's input."""

    def __init__(self, path: Path | str, *, name: str | None = None, threads: int = 1) -> None:
        self.runner = OnnxRunner(path, threads=threads, name=name)
        self.name = self.runner.name
        self.input = self.runner.inputs[0]
        if len(self.runner.inputs) != 1 or self.input.name not in ("image", "ranges"):
            declared = ", ".join(s.name for s in self.runner.inputs)
            raise ValueError(
                f"{self.runner.path}: a detector takes one input 'image' or 'ranges', not {declared}"
            )

    def prepare(self, frame: Frame) -> Tensors:
        if self.input.name == "image":
            if not isinstance(frame, CameraFrame):
                raise InputMismatch(self.runner.path, "image", "a CameraFrame", type(frame).__name__)
            array: np.ndarray = np.ascontiguousarray(frame.image)[None]
        else:
            if not isinstance(frame, LidarFrame):
                raise InputMismatch(self.runner.path, "ranges", "a LidarFrame", type(frame).__name__)
            array = np.asarray(frame.ranges, dtype=np.float32)[None]
        # Shape and dtype are checked here, at the boundary, not first inside onnxruntime.
        return self.runner.validate({self.input.name: array})

    def infer(self, feeds: Tensors) -> Tensors:
        return self.runner.run(feeds)

    @property
    def last_latency_ms(self) -> float:
        latency = self.runner.last_latency_s
        return 0.0 if latency is None else latency * 1e3
