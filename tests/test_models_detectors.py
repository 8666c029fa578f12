"""The committed detector models: they load and run through seod.inference, reach the accuracy their
model cards state on a freshly generated held-out set, and reject malformed input clearly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from seod_experiments.dataset import CAMERA_SECTORS, LIDAR_SECTORS, Samples, generate, metrics, sector_labels

from seod import resources
from seod.detectors import OnnxDetector
from seod.drivers import CameraFrame, LidarFrame
from seod.inference import InputMismatch

MODELS = resources.models_dir()
FRESH_SEED = 20261212  # neither the training seed nor the model card's held-out seed
FRESH_FRAMES = 300


@pytest.fixture(scope="module")
def fresh() -> Samples:
    return generate(FRESH_FRAMES, FRESH_SEED)


@pytest.fixture(scope="module")
def camera() -> OnnxDetector:
    return OnnxDetector(MODELS / "camera_detector.onnx", name="camera")


@pytest.fixture(scope="module")
def lidar() -> OnnxDetector:
    return OnnxDetector(MODELS / "lidar_detector.onnx", name="lidar")


def card(name: str) -> dict[str, float]:
    return json.loads((MODELS / f"{name}_detector.json").read_text())["held_out"]  # type: ignore[no-any-return]


def run_all(detector: OnnxDetector, frames: list[CameraFrame] | list[LidarFrame]) -> dict[str, np.ndarray]:
    outs = [detector.infer(detector.prepare(f)) for f in frames]
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


def assert_at_least_the_card(got: dict[str, float], stated: dict[str, float]) -> None:
    # Tolerances: ~3 standard errors of a 300-frame estimate (≈ 200–300 positive sectors).
    assert got["recall_pm1"] >= stated["recall_pm1"] - 0.07, (got, stated)
    assert got["precision_pm1"] >= stated["precision_pm1"] - 0.07, (got, stated)
    assert got["recall"] >= stated["recall"] - 0.08, (got, stated)
    assert got["range_mae_m"] <= stated["range_mae_m"] * 1.3 + 0.3, (got, stated)
    assert got["bearing_mae_deg"] <= stated["bearing_mae_deg"] * 1.3 + 0.3, (got, stated)


def test_camera_detector_accuracy_on_fresh_frames(camera: OnnxDetector, fresh: Samples) -> None:
    frames = [CameraFrame(0.0, i, img) for i, img in enumerate(fresh.images)]
    out = run_all(camera, frames)
    assert out["presence"].shape == (FRESH_FRAMES, CAMERA_SECTORS.count)
    assert np.all((out["presence"] >= 0) & (out["presence"] <= 1))
    p, r, b = sector_labels(fresh.relative, CAMERA_SECTORS)
    got = metrics(out, p, r, b, fresh.lane)
    stated = card("camera")
    assert_at_least_the_card(got, stated)
    assert got["lane_offset_mae_m"] <= stated["lane_offset_mae_m"] * 1.3 + 0.03
    assert got["lane_heading_mae_rad"] <= stated["lane_heading_mae_rad"] * 1.3 + 0.005


def test_lidar_detector_accuracy_on_fresh_frames(lidar: OnnxDetector, fresh: Samples) -> None:
    angle_min, inc = float(fresh.lidar_angles[0]), float(fresh.lidar_angles[1] - fresh.lidar_angles[0])
    frames = [LidarFrame(0.0, i, rng, angle_min, inc, 50.0) for i, rng in enumerate(fresh.ranges)]
    out = run_all(lidar, frames)
    assert out["range_m"].shape == (FRESH_FRAMES, LIDAR_SECTORS.count)
    p, r, b = sector_labels(fresh.relative, LIDAR_SECTORS)
    assert_at_least_the_card(metrics(out, p, r, b), card("lidar"))


def test_malformed_input_is_rejected_naming_model_input_and_expectation(
    camera: OnnxDetector, lidar: OnnxDetector, fresh: Samples
) -> None:
    image = fresh.images[0]
    with pytest.raises(
        InputMismatch, match=r"camera_detector\.onnx: input 'image': expected uint8\[1, 64, 128, 3\]"
    ):
        camera.prepare(CameraFrame(0.0, 0, image.astype(np.float32)))  # type: ignore[arg-type]
    with pytest.raises(InputMismatch, match="got uint8\\[1, 32, 128, 3\\]"):
        camera.prepare(CameraFrame(0.0, 0, image[:32]))
    with pytest.raises(InputMismatch, match="a CameraFrame"):
        camera.prepare(LidarFrame(0.0, 0, fresh.ranges[0], -1.57, 0.0175, 50.0))
    with pytest.raises(
        InputMismatch, match=r"input 'ranges': expected float32\[1, 180\], got float32\[1, 90\]"
    ):
        lidar.prepare(LidarFrame(0.0, 0, fresh.ranges[0][:90], -1.57, 0.035, 50.0))
    with pytest.raises(InputMismatch, match="missing"):
        lidar.infer({})


def test_models_are_small_opset_17_files() -> None:
    for name in ("camera_detector", "lidar_detector", "policy"):
        path = MODELS / f"{name}.onnx"
        assert path.stat().st_size < 2 * 1024 * 1024, path
        model = onnx.load(str(path))
        onnx.checker.check_model(model)
        assert {o.domain: o.version for o in model.opset_import}[""] == 17


def test_runtime_modules_do_not_import_torch(tmp_path: Path) -> None:
    code = (
        "import sys, seod.aggregate, seod.controller, seod.detectors, seod_sim.world, seod_experiments.closed_loop, seod_experiments.runs, seod_experiments.grid;"
        "from seod.config import load_config; from seod.controller import make_controller;"
        "make_controller(load_config().controller);"
        "sys.exit('torch' in sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=tmp_path, timeout=60)
