"""Decision logs: one JSON object per tick (JSON Lines), and their comparison for process replay.

Like openpilot's process replay, a replayed drive's decisions are compared with a reference log
field by field, ignoring the fields that depend on wall time (TickRecord.TIMING_FIELDS). Floats are
compared with a small relative tolerance, since the same ONNX model may differ in the last bits
across CPUs.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from seod import strict_json
from seod.records import TickRecord

FORMAT = "seod-decisions/1"


class DecisionLogWriter:
    def __init__(self, path: Path, meta: dict[str, Any] | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] = path.open("w", encoding="utf-8")
        self._file.write(strict_json.dumps({"format": FORMAT, **(meta or {})}, sort_keys=True) + "\n")

    def write(self, record: TickRecord) -> None:
        self._file.write(strict_json.dumps(record.as_dict(), sort_keys=True) + "\n")

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> DecisionLogWriter:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def read_decisions(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The header and the tick records of a decision log."""
    with path.open(encoding="utf-8") as f:
        lines = [json.loads(line) for line in f if line.strip()]
    if not lines or lines[0].get("format") != FORMAT:
        raise ValueError(f"{path}: not a decision log (expected a first line with format {FORMAT!r})")
    return lines[0], lines[1:]


@dataclass(frozen=True)
class Difference:
    tick: int
    key: str
    got: Any
    expected: Any

    def __str__(self) -> str:
        return f"tick {self.tick}: {self.key}: got {self.got!r}, reference {self.expected!r}"


def compare(
    got: Iterable[dict[str, Any]], expected: Iterable[dict[str, Any]], rel_tol: float = 1e-6
) -> Iterator[Difference]:
    """Differences between two decision logs, ignoring timing fields."""
    got_list, expected_list = list(got), list(expected)
    for a, b in zip(got_list, expected_list, strict=False):
        tick = int(b.get("tick", -1))
        keys = (set(a) | set(b)) - set(TickRecord.TIMING_FIELDS)
        for key in sorted(keys):
            yield from _diff(tick, key, a.get(key), b.get(key), rel_tol)
    if len(got_list) != len(expected_list):
        yield Difference(-1, "ticks", len(got_list), len(expected_list))


def _diff(tick: int, key: str, a: Any, b: Any, rel_tol: float) -> Iterator[Difference]:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            yield from _diff(tick, f"{key}.{k}", a.get(k), b.get(k), rel_tol)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            yield from _diff(tick, f"{key}[{i}]", x, y, rel_tol)
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        if not math.isclose(a, b, rel_tol=rel_tol, abs_tol=1e-9):
            yield Difference(tick, key, a, b)
    elif a != b:
        yield Difference(tick, key, a, b)


class DecisionLogTelemetry:
    """A Telemetry sink that writes each tick's record to a decision log (seo-replay)."""

    def __init__(self, path: Path, meta: dict[str, Any] | None = None) -> None:
        self.writer = DecisionLogWriter(path, meta)

    def log_tick(self, record: TickRecord, scene: Any = None, image: Any = None) -> None:
        self.writer.write(record)

    def event(self, tick: int, text: str, level: str = "WARN") -> None:
        pass

    def close(self) -> None:
        self.writer.close()
