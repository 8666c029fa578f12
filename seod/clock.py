"""Time, injected: a real monotonic clock for the daemon, a virtual one for replay and evaluation.

`Ratekeeper` keeps a loop on a fixed period (after openpilot's helper of that name): `keep_time()`
sleeps until the next tick, `remaining` is the slack left in this tick, `lagging` says whether the
loop is behind. On a virtual clock sleeping just advances time, so the same loop runs as fast as the
CPU allows and gives the same results every time.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic timeline."""
        ...

    def sleep_until(self, deadline: float) -> None:
        """Return once `now() >= deadline` (at once if already past)."""
        ...


class MonotonicClock:
    """The machine's monotonic clock. Sleeps coarsely, then spins the last stretch for low jitter."""

    def __init__(self, spin_s: float = 0.0005) -> None:
        self.spin_s = spin_s

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> None:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            if left > self.spin_s:
                time.sleep(left - self.spin_s)
            # else: busy-wait the final fraction of a millisecond


class VirtualClock:
    """Simulated time: `sleep_until` jumps forward; `advance` moves time explicitly."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = start

    def now(self) -> float:
        return self._t

    def sleep_until(self, deadline: float) -> None:
        self._t = max(self._t, deadline)

    def advance(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError("time does not go backwards")
        self._t += seconds


@dataclass
class LagStats:
    """Per-tick lateness (how far past its deadline each tick woke up) over the most recent ticks, and
    the overrun count since the start. Bounded: a daemon runs for days."""

    overruns: int = 0
    lags_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))

    def percentile_ms(self, q: float) -> float:
        if not self.lags_s:
            return 0.0
        ordered = sorted(self.lags_s)
        index = min(len(ordered) - 1, max(0, round(q / 100.0 * (len(ordered) - 1))))
        return ordered[index] * 1000.0


class Ratekeeper:
    """Keeps a loop on period `period_s` of `clock`.

    A tick *overruns* when its work ends after the next tick's deadline; the keeper then does not try to
    catch up with a burst of ticks but re-anchors on the current time (the loop's state, not a backlog,
    is what matters for control).
    """

    def __init__(self, period_s: float, clock: Clock, max_samples: int = 100_000) -> None:
        if period_s <= 0:
            raise ValueError("period must be positive")
        self.period_s = period_s
        self.clock = clock
        self.stats = LagStats(lags_s=deque(maxlen=max_samples))
        self._next = clock.now() + period_s
        self._last_wake = clock.now()

    @property
    def remaining(self) -> float:
        """Seconds left before the next tick's deadline (negative: this tick is late)."""
        return self._next - self.clock.now()

    @property
    def lagging(self) -> bool:
        return self.remaining < 0

    @property
    def tick_start(self) -> float:
        """When the current tick started (the time keep_time() last returned)."""
        return self._last_wake

    def keep_time(self) -> bool:
        """Sleep until the next tick. Returns True if this tick overran its period."""
        overran = self.lagging
        if overran:
            self.stats.overruns += 1
            self._next = self.clock.now()  # re-anchor: no catch-up burst
        else:
            self.clock.sleep_until(self._next)
        woke = self.clock.now()
        self.stats.lags_s.append(max(0.0, woke - self._next))
        self._last_wake = woke
        self._next += self.period_s
        return overran
