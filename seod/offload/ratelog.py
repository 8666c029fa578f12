"""A warning log that cannot be flooded: the first few of each code, then every 1000th."""

from __future__ import annotations

import logging
from collections import Counter


class RateLimitedLog:
    """Log the first `first` occurrences of each code, then every `every`-th; `seen` counts them all."""

    def __init__(self, logger: logging.Logger, first: int = 5, every: int = 1000) -> None:
        self.logger = logger
        self.first = first
        self.every = every
        self.seen: Counter[str] = Counter()

    def warn(self, code: str, message: str, *, exc_info: bool = False) -> None:
        self.seen[code] += 1
        n = self.seen[code]
        if n <= self.first or n % self.every == 0:
            self.logger.warning("%s (%s #%d)", message, code, n, exc_info=exc_info and n == 1)
