"""seod.inference.OnnxRunner on real onnxruntime sessions over models built in the test."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_inference_models import (
    affine_model,
    detector_model,
    detector_reference,
    reshape_model,
    smooth_image,
    two_input_model,
)

from seod.inference import InferenceError, InputMismatch, OnnxRunner


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("models")
    return {
        "affine": affine_model(d / "affine.onnx", scale=2.0, bias=1.0),
        "dynamic": affine_model(d / "dynamic.onnx", shape=("N", 4), scale=-1.0, bias=0.5),
        "two": two_input_model(d / "two.onnx"),
        "detector": detector_model(d / "detector.onnx", side=32),
    }


def test_run_returns_outputs_by_name_and_records_latency(models: dict[str, Path]) -> None:
    runner = OnnxRunner(models["affine"])
    assert runner.last_latency_s is None and runner.runs == 0  # warm-up is not a run
    x = np.random.default_rng(1).standard_normal((1, 3, 8, 8)).astype(np.float32)
    out = runner.run({"x": x})
    assert set(out) == {"y"}
    np.testing.assert_allclose(out["y"], 2.0 * x + 1.0, rtol=1e-6)
    assert runner.last_latency_s is not None and 0 < runner.last_latency_s < 1.0
    assert runner.runs == 1


def test_a_bare_array_feeds_a_one_input_model(models: dict[str, Path]) -> None:
    runner = OnnxRunner(models["detector"])
    image = smooth_image(32)
    out = runner.run(image)
    np.testing.assert_allclose(out["scores"], detector_reference(image, side=32), rtol=1e-4, atol=1e-5)


def test_declared_inputs_and_outputs(models: dict[str, Path]) -> None:
    runner = OnnxRunner(models["two"], name="fusion")
    assert runner.name == "fusion"
    assert [(s.name, s.shape, s.dtype.name) for s in runner.inputs] == [
        ("a", (2, 3), "float32"),
        ("b", (2, 3), "int64"),
    ]
    assert [s.name for s in runner.outputs] == ["total", "s"]
    out = runner.run({"a": np.zeros((2, 3), np.float32), "b": np.full((2, 3), 2, np.int64)})
    assert float(out["s"]) == 12.0


def test_dtype_mismatch_names_model_input_expected_and_got(models: dict[str, Path]) -> None:
    runner = OnnxRunner(models["affine"])
    with pytest.raises(InputMismatch) as err:
        runner.run({"x": np.zeros((1, 3, 8, 8), dtype=np.float64)})
    text = str(err.value)
    assert str(models["affine"]) in text and "'x'" in text
    assert "expected float32[1, 3, 8, 8]" in text and "got float64[1, 3, 8, 8]" in text
    assert err.value.input_name == "x"


def test_shape_mismatch_is_an_error(models: dict[str, Path]) -> None:
    runner = OnnxRunner(models["affine"])
    with pytest.raises(InputMismatch, match=r"expected float32\[1, 3, 8, 8\], got float32\[1, 3, 8, 9\]"):
        runner.run({"x": np.zeros((1, 3, 8, 9), dtype=np.float32)})
    with pytest.raises(InputMismatch, match=r"got float32\[3, 8, 8\]"):
        runner.run(np.zeros((3, 8, 8), dtype=np.float32))


def test_missing_unknown_and_non_array_inputs(models: dict[str, Path]) -> None:
    runner = OnnxRunner(models["two"])
    with pytest.raises(InputMismatch, match=r"'b'.*missing"):
        runner.run({"a": np.zeros((2, 3), np.float32)})
    with pytest.raises(InputMismatch, match=r"'c'.*unknown input"):
        runner.run({"a": np.zeros((2, 3), np.float32), "b": np.zeros((2, 3), np.int64), "c": np.zeros(1)})
    with pytest.raises(InputMismatch, match="single array"):
        runner.run(np.zeros((2, 3), np.float32))
    with pytest.raises(InputMismatch, match="got list"):
        runner.run({"a": [[0.0] * 3] * 2, "b": np.zeros((2, 3), np.int64)})  # type: ignore[dict-item]


def test_dynamic_dimension_accepts_any_size(models: dict[str, Path]) -> None:
    runner = OnnxRunner(models["dynamic"])
    assert runner.inputs[0].shape == (None, 4)
    for n in (1, 5, 17):
        x = np.ones((n, 4), np.float32)
        np.testing.assert_allclose(runner.run({"x": x})["y"], -x + 0.5)
    with pytest.raises(InputMismatch, match=r"expected float32\[\?, 4\]"):
        runner.run({"x": np.ones((2, 5), np.float32)})


def test_missing_or_corrupt_model_file_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(InferenceError, match="no such model file"):
        OnnxRunner(tmp_path / "absent.onnx")
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"this is not a protobuf")
    with pytest.raises(InferenceError, match=f"{corrupt}: cannot load"):
        OnnxRunner(corrupt)


def test_threads_must_be_positive(models: dict[str, Path]) -> None:
    with pytest.raises(ValueError, match="threads"):
        OnnxRunner(models["affine"], threads=0)
    assert OnnxRunner(models["affine"], threads=2).threads == 2


def test_zeros_follow_declared_inputs_and_warm_up_is_not_counted(models: dict[str, Path]) -> None:
    runner = OnnxRunner(models["dynamic"], warmup_runs=0)
    zeros = runner.zeros()
    assert zeros["x"].shape == (1, 4) and zeros["x"].dtype == np.float32 and not zeros["x"].any()
    assert runner.warmed_up is False
    assert runner.warm_up(2) is True
    assert runner.runs == 0 and runner.last_latency_s is None


def test_a_model_that_rejects_zeros_still_loads_and_can_be_warmed_with_real_feeds(tmp_path: Path) -> None:
    # x: float32[N] reshaped to [2, N/2]: the default warm-up input (N = 1) fails at run time
    path = reshape_model(tmp_path / "reshape.onnx")
    assert OnnxRunner(path).warmed_up is False
    runner = OnnxRunner(path, warmup_feeds={"x": np.zeros(4, np.float32)})
    assert runner.warmed_up is True
    np.testing.assert_array_equal(runner.run({"x": np.arange(4, dtype=np.float32)})["y"], [[0, 1], [2, 3]])
    with pytest.raises(InferenceError, match="inference failed"):
        runner.run({"x": np.arange(3, dtype=np.float32)})
    assert runner.last_latency_s is not None


@settings(max_examples=40, deadline=None)
@given(
    rows=st.integers(1, 8),
    values=st.lists(st.floats(-1e6, 1e6, allow_nan=False, width=32), min_size=4, max_size=4),
)
def test_property_dynamic_model_matches_numpy(
    models: dict[str, Path], rows: int, values: list[float]
) -> None:
    runner = _cached(models["dynamic"])
    x = np.tile(np.array(values, dtype=np.float32), (rows, 1))
    np.testing.assert_allclose(runner.run({"x": x})["y"], -x + np.float32(0.5), rtol=1e-6, atol=1e-6)


_RUNNERS: dict[Path, OnnxRunner] = {}


def _cached(path: Path) -> OnnxRunner:
    if path not in _RUNNERS:
        _RUNNERS[path] = OnnxRunner(path)
    return _RUNNERS[path]
