"""Decision logs: written, read back, and compared ignoring timing fields."""

from __future__ import annotations

from pathlib import Path

import pytest
from seod_experiments.decisions import DecisionLogWriter, compare, read_decisions

from seod.records import TickRecord


def records(gate_at: int = -1) -> list[TickRecord]:
    out = []
    for tick in range(6):
        decision = "gate" if tick == gate_at else "compute"
        out.append(
            TickRecord(
                tick, tick * 0.02, 0, tick, 6, tick == 0, False, {"camera": decision}, tick_ms=tick * 1.5
            )
        )
    return out


def test_round_trip_and_timing_fields_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "d.jsonl"
    with DecisionLogWriter(path, {"drive": "x"}) as writer:
        for r in records():
            writer.write(r)
    header, rows = read_decisions(path)
    assert header["drive"] == "x" and len(rows) == 6
    other = [r.as_dict() | {"tick_ms": 99.0, "time_s": 5.0} for r in records()]
    assert list(compare(other, rows)) == []


def test_a_changed_decision_is_reported_with_its_tick() -> None:
    diffs = list(compare([r.as_dict() for r in records(gate_at=3)], [r.as_dict() for r in records()]))
    assert [str(d) for d in diffs] == ["tick 3: decisions.camera: got 'gate', reference 'compute'"]


def test_missing_ticks_are_a_difference() -> None:
    diffs = list(compare([r.as_dict() for r in records()[:4]], [r.as_dict() for r in records()]))
    assert [(d.key, d.got, d.expected) for d in diffs] == [("ticks", 4, 6)]


def test_not_a_decision_log(tmp_path: Path) -> None:
    path = tmp_path / "x.jsonl"
    path.write_text('{"hello": 1}\n')
    with pytest.raises(ValueError, match="not a decision log"):
        read_decisions(path)
