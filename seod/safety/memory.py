"""The critical state x keeps obstacles the radar saw but sees no more (out of its field of view).

A forward radar (150° here) loses a static obstacle as the car passes it, while the obstacle is still
beside the car and Ψ still has to keep the car clear of it: forgetting it lets π steer back early and
the true barrier value dips below 0 beside the obstacle. So x = the latest scan's objects plus every
object seen within the last `hold_s` seconds and absent from that scan, dead-reckoned from where it
was last seen to now with the ego odometry (`Aggregate.motion_since`; static obstacles, SEO.md §3).
An object is forgotten `hold_s` after its last detection (at §9 speeds it is then > 15 m behind, where
it no longer matters for Ψ or Δmax).
"""

from __future__ import annotations

import math

from seod.aggregate import Aggregate
from seod.drivers import RadarScan, xi_from_relative


class ObstacleMemory:
    def __init__(self, hold_s: float) -> None:
        self.hold_s = hold_s
        self._last: dict[int, tuple[float, float, float]] = {}  # id → (x, y, stamp) of the last sighting
        self._current: list[tuple[float, float]] = []
        self._ids: set[int] = set()

    def observe(self, scan: RadarScan) -> None:
        for o in scan.objects:
            self._last[o.id] = (o.x_m, o.y_m, scan.timestamp)
        self._current = scan.state
        self._ids = {o.id for o in scan.objects}

    def state(self, aggregate: Aggregate, now: float) -> list[tuple[float, float]]:
        """x at `now`: (r, ξ) of the latest scan's objects, then of the remembered ones."""
        out = list(self._current)
        for key, (x, y, stamp) in list(self._last.items()):
            if key in self._ids:
                continue
            if now - stamp > self.hold_s:
                del self._last[key]
                continue
            m = aggregate.motion_since(stamp, now)
            c, s = math.cos(m.dyaw_rad), math.sin(m.dyaw_rad)
            dx, dy = x - m.dx_m, y - m.dy_m
            px, py = c * dx + s * dy, -s * dx + c * dy
            r = math.hypot(px, py)
            if r > 0.0 and math.isfinite(r):
                out.append((r, xi_from_relative(px, py)))
        return out
