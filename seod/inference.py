"""The ONNX runner shared by seod (local inference, fallback) and seo-edge (served models).

A thin layer over `onnxruntime.InferenceSession`: CPU provider only, a fixed number of intra-op
threads (1 by default: onnxruntime's default of one thread per core has a multi-millisecond p99 tail
on a 2-core machine, which would eat a 20 ms tick), warm-up runs on zeros at construction so the
first real deadline does not pay for lazy allocation, and input validation that names the model file,
the input, what was expected and what was given.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

log = logging.getLogger(__name__)

# onnxruntime's element type names ("tensor(float)") → numpy dtypes.
_ORT_DTYPES: dict[str, np.dtype[Any]] = {
    "tensor(float)": np.dtype(np.float32),
    "tensor(double)": np.dtype(np.float64),
    "tensor(float16)": np.dtype(np.float16),
    "tensor(int8)": np.dtype(np.int8),
    "tensor(int16)": np.dtype(np.int16),
    "tensor(int32)": np.dtype(np.int32),
    "tensor(int64)": np.dtype(np.int64),
    "tensor(uint8)": np.dtype(np.uint8),
    "tensor(uint16)": np.dtype(np.uint16),
    "tensor(uint32)": np.dtype(np.uint32),
    "tensor(uint64)": np.dtype(np.uint64),
    "tensor(bool)": np.dtype(np.bool_),
}


class InferenceError(RuntimeError):
    """A model could not be loaded or run."""


class InputMismatch(InferenceError, ValueError):
    """The inputs given to a model do not match its declared inputs."""

    def __init__(self, model: Path, input_name: str, expected: str, got: str) -> None:
        self.model = model
        self.input_name = input_name
        self.expected = expected
        self.got = got
        super().__init__(f"{model}: input {input_name!r}: expected {expected}, got {got}")


Dim = int | None  # None: a dynamic dimension (symbolic or unknown in the model file)


@dataclass(frozen=True)
class TensorSpec:
    """One declared input or output of a model."""

    name: str
    shape: tuple[Dim, ...]
    dtype: np.dtype[Any]

    def accepts_shape(self, shape: tuple[int, ...]) -> bool:
        return len(shape) == len(self.shape) and all(
            d is None or d == s for d, s in zip(self.shape, shape, strict=True)
        )

    def concrete_shape(self, dynamic: int = 1) -> tuple[int, ...]:
        """The declared shape with dynamic dimensions set to `dynamic` (for warm-up inputs)."""
        return tuple(dynamic if d is None else d for d in self.shape)

    def describe(self) -> str:
        dims = ", ".join("?" if d is None else str(d) for d in self.shape)
        return f"{self.dtype.name}[{dims}]"


def _dim(value: Any) -> Dim:
    return value if isinstance(value, int) and value >= 0 else None


def _spec(arg: Any, model: Path) -> TensorSpec:
    dtype = _ORT_DTYPES.get(arg.type)
    if dtype is None:
        raise InferenceError(
            f"{model}: {arg.name!r} has element type {arg.type}, which seod does not support"
        )
    return TensorSpec(arg.name, tuple(_dim(d) for d in (arg.shape or ())), dtype)


class OnnxRunner:
    """One ONNX model on onnxruntime's CPU provider.

    `run(feeds)` validates the inputs, runs the model and returns {output name: array};
    `last_latency_s` is the wall time of the last `run` (session.run only, not validation).
    """

    def __init__(
        self,
        path: Path | str,
        *,
        threads: int = 1,
        warmup_runs: int = 3,
        name: str | None = None,
        warmup_feeds: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        self.path = Path(path)
        self.name = name or self.path.stem
        if threads < 1:
            raise ValueError(f"{self.path}: threads must be >= 1, got {threads}")
        if not self.path.is_file():
            raise InferenceError(f"{self.path}: no such model file")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 3  # warnings from onnxruntime go to stderr otherwise
        try:
            self._session = ort.InferenceSession(
                str(self.path), sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own exception types (Fail, InvalidGraph, …)
            raise InferenceError(f"{self.path}: cannot load the model: {exc}") from exc
        self.threads = threads
        self.inputs = tuple(_spec(a, self.path) for a in self._session.get_inputs())
        self.outputs = tuple(_spec(a, self.path) for a in self._session.get_outputs())
        self._output_names = [o.name for o in self.outputs]
        # (input, dtype, shape) combinations already accepted: the per-tick feeds repeat them, and a
        # repeat needs no second check (validation stays exact for anything new).
        self._accepted: set[tuple[str, np.dtype[Any], tuple[int, ...]]] = set()
        self.last_latency_s: float | None = None
        self.runs = 0
        self.warmed_up = self.warm_up(warmup_runs, warmup_feeds)

    def input_spec(self, name: str) -> TensorSpec:
        for spec in self.inputs:
            if spec.name == name:
                return spec
        raise KeyError(name)

    def zeros(self) -> dict[str, np.ndarray]:
        """Inputs of the declared shapes and dtypes, all zero (dynamic dimensions set to 1)."""
        return {s.name: np.zeros(s.concrete_shape(), dtype=s.dtype) for s in self.inputs}

    def warm_up(self, runs: int = 3, feeds: Mapping[str, np.ndarray] | None = None) -> bool:
        """Run the model `runs` times on `feeds` (default: zeros); not counted in `runs`.

        Best effort: a model whose dynamic dimensions cannot be 1 may reject the zeros; that is logged
        and the runner still loads (the first real run then pays the warm-up). Returns whether it ran.
        """
        checked = self.validate(feeds) if feeds is not None else self.zeros()
        try:
            for _ in range(runs):
                self._session.run(self._output_names, checked)
        except Exception as exc:  # onnxruntime's own exception types
            log.warning("%s: warm-up failed, continuing without it: %s", self.path, exc)
            return False
        return runs > 0

    def validate(self, feeds: Mapping[str, np.ndarray] | np.ndarray) -> dict[str, np.ndarray]:
        """Check `feeds` against the declared inputs; a bare array is accepted for a one-input model."""
        if isinstance(feeds, dict) and len(feeds) == len(self.inputs):
            accepted = self._accepted
            for key, value in feeds.items():
                if not isinstance(value, np.ndarray) or (key, value.dtype, value.shape) not in accepted:
                    break
            else:
                return feeds
        if isinstance(feeds, np.ndarray):
            if len(self.inputs) != 1:
                names = ", ".join(s.name for s in self.inputs)
                raise InputMismatch(self.path, "<all>", f"a mapping with inputs {names}", "a single array")
            feeds = {self.inputs[0].name: feeds}
        unknown = sorted(set(feeds) - {s.name for s in self.inputs})
        if unknown:
            declared = ", ".join(s.name for s in self.inputs)
            raise InputMismatch(
                self.path, unknown[0], f"one of the declared inputs ({declared})", "an unknown input"
            )
        checked: dict[str, np.ndarray] = {}
        for spec in self.inputs:
            if spec.name not in feeds:
                raise InputMismatch(self.path, spec.name, spec.describe(), "nothing (the input is missing)")
            value = feeds[spec.name]
            if not isinstance(value, np.ndarray):
                raise InputMismatch(self.path, spec.name, spec.describe(), type(value).__name__)
            if value.dtype != spec.dtype or not spec.accepts_shape(value.shape):
                got = f"{value.dtype.name}[{', '.join(str(s) for s in value.shape)}]"
                raise InputMismatch(self.path, spec.name, spec.describe(), got)
            checked[spec.name] = value
        self._accepted.update((name, value.dtype, value.shape) for name, value in checked.items())
        return checked

    def run(self, feeds: Mapping[str, np.ndarray] | np.ndarray) -> dict[str, np.ndarray]:
        checked = self.validate(feeds)
        start = time.perf_counter()
        try:
            results = self._session.run(self._output_names, checked)
        except Exception as exc:  # shapes passed validation but the graph rejected them (e.g. a reshape)
            raise InferenceError(f"{self.path}: inference failed: {exc}") from exc
        finally:
            self.last_latency_s = time.perf_counter() - start
        self.runs += 1
        return {name: np.asarray(value) for name, value in zip(self._output_names, results, strict=True)}

    def __repr__(self) -> str:
        ins = ", ".join(f"{s.name}: {s.describe()}" for s in self.inputs)
        return f"OnnxRunner({self.name!r}, {self.path}, inputs=[{ins}], threads={self.threads})"
