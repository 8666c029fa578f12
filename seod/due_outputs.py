"""What a window owes (SEO.md §5): each optimizable model's output by the window's deadline.

Counted once, here, for the loop (seod.loop) and the virtual fleet: an output the window owes is
*late* if it enters Θ after the window's deadline — the promise Δmax in seconds after it was sampled
(the wall-clock rule), or with no finite Δmax the window's own end, tick δmax — or never (settled when
the next window opens; a window the fail-safe supersedes owes nothing more: every model then runs at
full rate). An *opportunity* is a due model's first concluding decision in its window.
"""

from __future__ import annotations

import math
from collections.abc import Mapping


def window_deadline(now_s: float, promise_s: float, delta_max_ticks: int, tau_s: float) -> float:
    """The deadline of a window opened at `now_s` with Δmax `promise_s` (seconds) and δmax ticks."""
    span = promise_s if math.isfinite(promise_s) else delta_max_ticks * tau_s
    return now_s + max(span, delta_max_ticks * tau_s)


class DueOutputs:
    """The current window's debts and the running count of late outputs."""

    def __init__(self) -> None:
        self.late = 0
        self.deadline_s = math.inf
        self.due: dict[str, int] = {}  # model → its fallback tick last_i
        self.concluded: set[str] = set()
        self.delivered: set[str] = set()

    def open(self, due: Mapping[str, int], deadline_s: float, *, superseded: bool = False) -> None:
        """A new window with these due models; the last one's undelivered outputs are late (unless
        the fail-safe `superseded` it)."""
        if not superseded:
            self.late += len(set(self.due) - self.delivered)
        self.due = dict(due)
        self.deadline_s = deadline_s
        self.concluded = set()
        self.delivered = set()

    def conclude(self, name: str) -> bool:
        """`name`'s decision concluded its window's work; True the first time for a due model."""
        if name in self.due and name not in self.concluded:
            self.concluded.add(name)
            return True
        return False

    def deliver(self, name: str, at_s: float) -> None:
        """`name`'s output entered Θ at `at_s`; the one the window owes must be in by the deadline."""
        if name in self.due and name not in self.delivered:
            self.delivered.add(name)
            if at_s > self.deadline_s:
                self.late += 1
