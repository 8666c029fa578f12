"""Per-phase time of each tick on the loop thread: wall clock and the thread's own CPU time.

A tick is cut into consecutive laps; each `lap(phase)` charges the time since the previous lap to that
phase, so every moment of a tick is charged to exactly one phase (nested work — Δmax inside the window
logic — is a lap of its own between two laps of the outer phase). The phases, in tick order:

    drivers     reading the sensor drivers (the daemon; a simulated world's rendering is not here)
    sense       the critical state x: radar scan checks, memory, aggregate (`SeoLoop.state_update`)
    control     π and Ψ, with the braking fallback (`controls_update`)
    actuate     sending the command
    schedule    the window logic of Algorithm 1 and the energy ledger (`optimize_update`)
    expiration  Δmax: the table T or the on-line walk
    infer       local inference of a Λ' model, with its input preparation (and a lazy frame's rendering)
    offload     the offload client: encoding, sending, accepting a reply, falling back
    telemetry   publishing the tick (the record handed to the writer thread)

The CPU time (`time.thread_time`) is what the energy ledger charges (SEO.md §6, runtime overhead);
the wall time is what an overrun is made of. Nothing here allocates per lap beyond float arithmetic.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any

PHASES = (
    "drivers",
    "sense",
    "control",
    "actuate",
    "schedule",
    "expiration",
    "infer",
    "offload",
    "telemetry",
)
# Work the baseline (every model at every sample, no SEO) does too: its loop reads the drivers, keeps
# x, runs π and Ψ, actuates and publishes. SEO adds the window logic, Δmax and the offload client.
BASELINE_PHASES = ("drivers", "sense", "control", "actuate", "telemetry")
# Charged as the detectors' energy (T_N·P_N on the platform's accelerator), not as runtime overhead.
MODEL_PHASES = ("infer",)


class PhaseTimer:
    """Laps of the current tick (`cpu_s`, `wall_s` per phase) and the history of finished ticks."""

    def __init__(
        self,
        *,
        cpu: Callable[[], float] = time.thread_time,
        wall: Callable[[], float] = time.perf_counter,
        history: int = 100_000,
    ) -> None:
        self._cpu = cpu
        self._wall = wall
        self.cpu_s = dict.fromkeys(PHASES, 0.0)
        self.wall_s = dict.fromkeys(PHASES, 0.0)
        self._c = cpu()
        self._w = wall()
        self.ticks = 0
        self.total_cpu_s = dict.fromkeys(PHASES, 0.0)
        self.total_wall_s = dict.fromkeys(PHASES, 0.0)
        self.wall_ms: dict[str, deque[float]] = {p: deque(maxlen=history) for p in PHASES}
        self.tick_cpu_ms: deque[float] = deque(maxlen=history)

    def start(self) -> None:
        """The tick begins now (what happened since the last lap is not charged)."""
        self._c = self._cpu()
        self._w = self._wall()

    def lap(self, phase: str) -> None:
        """Charge the time since the previous lap (or `start`) to `phase`."""
        c, w = self._cpu(), self._wall()
        self.cpu_s[phase] += c - self._c
        self.wall_s[phase] += w - self._w
        self._c, self._w = c, w

    def finish(self) -> dict[str, float]:
        """Close the tick: add it to the history and return its wall time per phase (ms)."""
        tick_ms = {}
        cpu_total = 0.0
        for p in PHASES:
            wall, cpu = self.wall_s[p], self.cpu_s[p]
            self.total_wall_s[p] += wall
            self.total_cpu_s[p] += cpu
            self.wall_ms[p].append(wall * 1e3)
            tick_ms[p] = wall * 1e3
            cpu_total += cpu
            self.wall_s[p] = 0.0
            self.cpu_s[p] = 0.0
        self.tick_cpu_ms.append(cpu_total * 1e3)
        self.ticks += 1
        return tick_ms

    def cpu_of(self, phases: Iterable[str]) -> float:
        """CPU seconds of `phases` in the current (unfinished) tick."""
        return sum(self.cpu_s[p] for p in phases)

    def summary(self) -> dict[str, Any]:
        """Per phase: wall p50/p99/max and mean (ms per tick), CPU total (s)."""
        out: dict[str, Any] = {}
        for p in PHASES:
            values = sorted(self.wall_ms[p])
            out[p] = {
                "wall_p50_ms": _pick(values, 50),
                "wall_p99_ms": _pick(values, 99),
                "wall_max_ms": values[-1] if values else 0.0,
                "wall_mean_ms": self.total_wall_s[p] * 1e3 / self.ticks if self.ticks else 0.0,
                "cpu_s": self.total_cpu_s[p],
            }
        return out


def _pick(ordered: list[float], q: float) -> float:
    if not ordered:
        return 0.0
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


def format_phases(tick_ms: Mapping[str, float], top: int = 9) -> str:
    """A tick's phases as `name ms` pairs, largest first (for an overrun's log line)."""
    ranked = sorted(tick_ms.items(), key=lambda kv: -kv[1])[:top]
    return ", ".join(f"{name} {ms:.2f}" for name, ms in ranked if ms >= 0.005)
