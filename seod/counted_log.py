"""One rate-limited warning log whose counts are the counters a summary exports.

A bad sensor or a slow machine must not flood the log, and nothing may go uncounted: every event is
counted per kind, and the first `first` of each kind and then every `every`-th are logged, with the
count so far. The `Counter` it counts into is the one the caller exports (summaries, `status()`).
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


def due(count: int, *, first: int = 5, every: int = 1000) -> bool:
    """Whether the `count`-th event of a kind is logged."""
    return count <= first or count % every == 0


@dataclass
class CountedLog:
    """Counts events per kind into `counts` and logs them rate-limited as
    `message.format(kind=…, n=…, detail=…)`."""

    logger: logging.Logger
    message: str = "{kind} (#{n}): {detail}"
    counts: Counter[str] = field(default_factory=Counter)
    first: int = 5
    every: int = 1000

    def add(self, kind: str, detail: object, n: int = 1) -> int:
        """Count `n` events of `kind`; returns the count so far."""
        self.counts[kind] += n
        count = self.counts[kind]
        if due(count, first=self.first, every=self.every):
            self.logger.warning("%s", self.message.format(kind=kind, n=count, detail=detail))
        return count

    def as_dict(self) -> dict[str, int]:
        return dict(self.counts)


def counters_dict(counters: Any) -> dict[str, Any]:
    """A dataclass of counters as plain data for a summary: each field by name, Counters as dicts."""
    return {
        f.name: dict(value) if isinstance(value, Mapping) else value
        for f in dataclasses.fields(counters)
        for value in [getattr(counters, f.name)]
    }
