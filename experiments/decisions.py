"""Decision logs: one JSON object per tick (JSON Lines), and their comparison for process replay.

Like openpilot's process replay, a replayed drive's decisions are compared with a reference log
field by field, ignoring the fields that depend on wall time (TickRecord.TIMING_FIELDS): discrete
fields exactly, continuous ones within a tolerance derived from the float arithmetic that makes them
(below), so that a replay means the same on every CPU.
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


# --- what "the same decisions" means on another CPU (issue 20) -------------------------------------------
#
# Discrete fields — the tick, window, window tick, δmax in ticks, new_window, stale, Ψ's intervention,
# every model's decision (compute, gate, offload_start, accept, fallback, …), how each offload concluded
# (offload_outcomes: accepted / rejected / fallback) and why it fell back (fallback_reasons: timeout,
# late, edge_full, … of seod.offload.policy.FallbackReason), and every string or count — compare exactly: in an open-loop replay they depend only on the recorded radar (decoded from integer CAN
# signals), the table T and the seeded virtual edge, never on a neural network's output.
#
# Continuous fields compare within a tolerance derived from the arithmetic that makes them:
#
# * Controller outputs (steering_desired_rad, steering_rad, throttle, brake; |value| ≤ 1) come out of
#   float32 networks run by onnxruntime, whose kernels (AVX2, AVX-512, NEON; summation order, FMA,
#   vectorised sigmoid/tanh) round differently per ISA. A float32 dot product of n terms carries a rounding
#   error of at most γ_n·Σ|w·x| (γ_n = n·u/(1 − n·u), u = 2⁻²⁴; Higham, Accuracy and Stability, §3.1);
#   taken as independent (Higham & Mary 2019, probabilistic bound) it is ≤ λ·√n·u·‖w∘x‖₂ except with
#   probability 2·exp(−λ²/2). Propagated to the policy's outputs through its Jacobian at the actual input
#   (ReLU MLP 32→96→96→96→2: exact to first order), plus 16·ε32 on every (O(1)) input feature for the
#   detectors' own float32 error (detector outputs moved by ±4 ulps move the features by ≤ 4.2·ε32 on the
#   reference drive), with λ = 6 (a miss once in 10⁸ products) and √2 for two independent machines: the
#   bound on the reference drive is 7.1·10⁻⁵ (steering) and 1.03·10⁻⁴ (accel), 1.7·10⁻⁵ of it the
#   policy's own rounding. onnxruntime against an exact float64 evaluation differs by ≤ 1.2·10⁻⁶ on
#   every tick (the 2026-12-18 report of another CPU: 5.1·10⁻⁷). The tolerance is the next power of two
#   above the bound: 2⁻¹³ = 1024·ε32 ≈ 1.22·10⁻⁴ (0.007° of steering). tests/test_replay.py recomputes
#   the bound from the committed policy on the reference drive and fails if the tolerance no longer
#   covers it. (The worst-case bound n·u·|W|·|x| through |W| lets every rounding conspire, which
#   different summation orders do not: 6·10⁻⁴ to 2·10⁻², too wide to notice a real change.)
# * The barrier values (barrier_h) are float64 from the critical state x, but x keeps the objects the radar
#   no longer sees dead-reckoned with the yaw rate of the steering sent (seod.safety.memory, up to
#   memory_s = 2 s), so they inherit the control tolerance Δδ: ψ̇ = v·sin β/l_r with dβ/dδ ≤ 0.61 for
#   |δ| ≤ 0.5 rad gives Δψ ≤ (v_max/l_r)·0.61·memory_s·Δδ = 12.2·Δδ; the object moves by ≤ v_max·memory_s·Δψ
#   = 488·Δδ in range and ≤ Δψ + 488·Δδ/r̄ = 134·Δδ in angle; with |∂h/∂ξ| ≤ σ/(2·r̄) = 0.06 and
#   |∂h/∂r| = 1/r² ≤ 1/r̄² = 1/16: Δh ≤ 38.5·Δδ, tolerance 40·Δδ ≈ 4.9·10⁻³ (the reference drive with
#   ±4-ulp network outputs: 3.9·10⁻¹⁰). Plus the float64 geometry below.
# * Expirations (delta_max_s) are the table's values (exact) and the rest is float64 geometry: ~30
#   operations on magnitudes up to 2·horizon = 100 m, the transcendental ones (sqrt, atan2, sin, cos)
#   within 4 ulps on every libm/SIMD path (glibc's FMA variants, numpy's SIMD loops): ≤ 64·ε64·100 m
#   ≈ 1.4·10⁻¹²; tolerance 2⁻³⁶ ≈ 1.5·10⁻¹¹ absolute plus 64·ε64 relative.
# * Energy (energy_seo_j, energy_baseline_j) is a float64 running sum, one term per tick (a few ulps each:
#   the radio's Rayleigh draw goes through libm's log and sqrt); after N ticks the sums differ by at most
#   N·16·ε64 relative, ≤ 2⁻³⁰ ≈ 9.3·10⁻¹⁰ for drives up to 2¹⁸ ticks (87 min at τ = 20 ms).
#
# A float field not named here compares exactly (add it here with its derivation). What no tolerance can
# absorb: a continuous value that sits within its rounding error of a threshold (a detector's presence at
# exactly 0.5, Ψ's safe-set boundary, a table cell edge) may flip a discrete field on another CPU; that is
# reported as the difference it is.

EPS32 = 2.0**-23  # float32 machine epsilon (the spacing at 1.0); unit roundoff u = EPS32 / 2
EPS64 = 2.0**-52


@dataclass(frozen=True)
class Tolerance:
    """|got − reference| ≤ abs + rel·max(|got|, |reference|)."""

    abs: float
    rel: float = 0.0

    def allows(self, a: float, b: float) -> bool:
        if math.isinf(a) or math.isinf(b) or math.isnan(a) or math.isnan(b):
            return a == b or (math.isnan(a) and math.isnan(b))
        return abs(a - b) <= self.abs + self.rel * max(abs(a), abs(b))


CONTROL_TOLERANCE = Tolerance(abs=1024 * EPS32)
GEOMETRY_TOLERANCE = Tolerance(abs=2.0**-36, rel=64 * EPS64)
BARRIER_TOLERANCE = Tolerance(abs=40 * CONTROL_TOLERANCE.abs + GEOMETRY_TOLERANCE.abs, rel=64 * EPS64)
ENERGY_TOLERANCE = Tolerance(abs=0.0, rel=2.0**-30)
CONTINUOUS: dict[str, Tolerance] = {
    "steering_desired_rad": CONTROL_TOLERANCE,
    "steering_rad": CONTROL_TOLERANCE,
    "throttle": CONTROL_TOLERANCE,
    "brake": CONTROL_TOLERANCE,
    "barrier_h": BARRIER_TOLERANCE,
    "delta_max_s": GEOMETRY_TOLERANCE,
    "energy_seo_j": ENERGY_TOLERANCE,
    "energy_baseline_j": ENERGY_TOLERANCE,
}


@dataclass(frozen=True)
class Difference:
    tick: int
    key: str
    got: Any
    expected: Any

    def __str__(self) -> str:
        return f"tick {self.tick}: {self.key}: got {self.got!r}, reference {self.expected!r}"


def compare(got: Iterable[dict[str, Any]], expected: Iterable[dict[str, Any]]) -> Iterator[Difference]:
    """Differences between two decision logs, ignoring timing fields: discrete fields exactly, the
    continuous ones (CONTINUOUS) within their float tolerance."""
    got_list, expected_list = list(got), list(expected)
    for a, b in zip(got_list, expected_list, strict=False):
        tick = int(b.get("tick", -1))
        keys = (set(a) | set(b)) - set(TickRecord.TIMING_FIELDS)
        for key in sorted(keys):
            yield from _diff(tick, key, a.get(key), b.get(key), CONTINUOUS.get(key))
    if len(got_list) != len(expected_list):
        yield Difference(-1, "ticks", len(got_list), len(expected_list))


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _diff(tick: int, key: str, a: Any, b: Any, tolerance: Tolerance | None) -> Iterator[Difference]:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            yield from _diff(tick, f"{key}.{k}", a.get(k), b.get(k), tolerance)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            yield from _diff(tick, f"{key}[{i}]", x, y, tolerance)
    elif tolerance is not None and _is_number(a) and _is_number(b):
        if not tolerance.allows(float(a), float(b)):
            yield Difference(tick, key, a, b)
    elif type(a) is bool or type(b) is bool:  # True == 1 in Python; a flag never equals a number
        if type(a) is not type(b) or a != b:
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

    def slack(self, idle: bool) -> None:
        pass

    def close(self) -> None:
        self.writer.close()
