"""Strict JSON for everything seod writes (RFC 8259: no `Infinity` / `NaN` literals).

A non-finite number is written as a string: ∞ as "inf", −∞ as "-inf", NaN as "nan" (what Python's
`float()` reads back; `number` does that for a field that may hold one).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import PurePath
from typing import Any


def plain(value: Any) -> Any:
    """`value` with every non-finite float replaced (see the module doc) and paths as strings."""
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, Mapping):
        return {str(k) if not isinstance(k, (str, int, float, bool)) else k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [plain(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return plain(dataclasses.asdict(value))
    if isinstance(value, PurePath):
        return str(value)
    if hasattr(value, "item"):  # numpy scalars
        return plain(value.item())
    if hasattr(value, "tolist"):  # numpy arrays
        return plain(value.tolist())
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def dumps(value: Any, **kwargs: Any) -> str:
    """json.dumps of `plain(value)`; raises rather than ever writing a non-standard literal."""
    return json.dumps(plain(value), allow_nan=False, **kwargs)


def number(value: Any) -> float:
    """A number written by `dumps` read back: "inf"/"-inf"/"nan" → the float."""
    if isinstance(value, str):
        if value in ("inf", "-inf", "nan"):
            return float(value)
        raise ValueError(f"not a number: {value!r}")
    return float(value)
