"""Small ONNX models built with onnx.helper, shared by the inference, offload and edge tests.

They are real models, checked by onnx's full checker and run by real onnxruntime sessions; this
module's own tests check that each computes what its builder says.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
IR_VERSION = 8  # readable by every onnxruntime >= 1.14


def _save(graph: onnx.GraphProto, path: Path) -> Path:
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION)
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))
    return path


def affine_model(
    path: Path, shape: tuple[int | str, ...] = (1, 3, 8, 8), scale: float = 2.0, bias: float = 1.0
) -> Path:
    """y = scale·x + bias over float32 `shape` (strings are dynamic dimensions)."""
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, list(shape))
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, list(shape))
    inits = [
        numpy_helper.from_array(np.array(scale, dtype=np.float32), "scale"),
        numpy_helper.from_array(np.array(bias, dtype=np.float32), "bias"),
    ]
    nodes = [helper.make_node("Mul", ["x", "scale"], ["xs"]), helper.make_node("Add", ["xs", "bias"], ["y"])]
    return _save(helper.make_graph(nodes, "affine", [x], [y], inits), path)


def two_input_model(path: Path) -> Path:
    """total = a + float(b) over [2, 3]; s = sum(total) as a scalar: two inputs of two dtypes."""
    a = helper.make_tensor_value_info("a", TensorProto.FLOAT, [2, 3])
    b = helper.make_tensor_value_info("b", TensorProto.INT64, [2, 3])
    total = helper.make_tensor_value_info("total", TensorProto.FLOAT, [2, 3])
    s = helper.make_tensor_value_info("s", TensorProto.FLOAT, [])
    nodes = [
        helper.make_node("Cast", ["b"], ["bf"], to=TensorProto.FLOAT),
        helper.make_node("Add", ["a", "bf"], ["total"]),
        helper.make_node("ReduceSum", ["total"], ["s"], keepdims=0),
    ]
    return _save(helper.make_graph(nodes, "two_inputs", [a, b], [total, s]), path)


def detector_model(path: Path, side: int = 64, classes: int = 10, seed: int = 0) -> Path:
    """A detector-shaped stand-in: image float32[1, 3, side, side] → scores float32[1, classes].

    scores = relu(flatten(image) @ W + b) with a seeded random W: real compute, real input size.
    """
    rng = np.random.default_rng(seed)
    features = 3 * side * side
    weight = (rng.standard_normal((features, classes)) / np.sqrt(features)).astype(np.float32)
    bias = rng.standard_normal(classes).astype(np.float32)
    image = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, side, side])
    scores = helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, classes])
    nodes = [
        helper.make_node("Flatten", ["image"], ["flat"], axis=1),
        helper.make_node("MatMul", ["flat", "W"], ["mm"]),
        helper.make_node("Add", ["mm", "b"], ["pre"]),
        helper.make_node("Relu", ["pre"], ["scores"]),
    ]
    inits = [numpy_helper.from_array(weight, "W"), numpy_helper.from_array(bias, "b")]
    return _save(helper.make_graph(nodes, "detector", [image], [scores], inits), path)


def detector_reference(image: np.ndarray, side: int = 64, classes: int = 10, seed: int = 0) -> np.ndarray:
    """What `detector_model` computes, in numpy."""
    rng = np.random.default_rng(seed)
    features = 3 * side * side
    weight = (rng.standard_normal((features, classes)) / np.sqrt(features)).astype(np.float32)
    bias = rng.standard_normal(classes).astype(np.float32)
    out: np.ndarray = np.maximum(image.reshape(1, -1) @ weight + bias, 0.0)
    return out


def smooth_image(side: int = 64, seed: int = 0) -> np.ndarray:
    """A camera-like frame: smooth gradients plus a little noise, quantised to 8-bit levels."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:side, 0:side] / side
    channels = [np.sin(3 * xx + c) * np.cos(2 * yy - c) for c in range(3)]
    image = (np.stack(channels)[None] + 0.02 * rng.standard_normal((1, 3, side, side))) * 0.5 + 0.5
    return (np.round(np.clip(image, 0, 1) * 255) / 255).astype(np.float32)


def reshape_model(path: Path) -> Path:
    """x: float32[N] → reshaped to [2, N/2]: valid for every declared shape, fails at run time for odd N."""
    graph = helper.make_graph(
        [helper.make_node("Reshape", ["x", "shape"], ["y"])],
        "reshape",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N"])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [2, None])],
        [numpy_helper.from_array(np.array([2, -1], dtype=np.int64), "shape")],
    )
    return _save(graph, path)


def _session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_affine_model_computes_scale_x_plus_bias(tmp_path: Path) -> None:
    x = np.arange(1 * 3 * 8 * 8, dtype=np.float32).reshape(1, 3, 8, 8)
    (y,) = _session(affine_model(tmp_path / "a.onnx", scale=3.0, bias=-1.0)).run(None, {"x": x})
    np.testing.assert_allclose(y, 3.0 * x - 1.0)


def test_two_input_model_adds_and_sums(tmp_path: Path) -> None:
    a = np.ones((2, 3), dtype=np.float32)
    b = np.arange(6, dtype=np.int64).reshape(2, 3)
    total, s = _session(two_input_model(tmp_path / "t.onnx")).run(None, {"a": a, "b": b})
    np.testing.assert_allclose(total, a + b)
    assert float(s) == 21.0


def test_detector_model_matches_its_numpy_reference(tmp_path: Path) -> None:
    image = smooth_image(32)
    (scores,) = _session(detector_model(tmp_path / "d.onnx", side=32)).run(None, {"image": image})
    np.testing.assert_allclose(scores, detector_reference(image, side=32), rtol=1e-4, atol=1e-5)
    assert scores.shape == (1, 10)
