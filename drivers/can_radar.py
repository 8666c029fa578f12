"""Radar over CAN: object-list frames (config/seod.dbc) → `RadarScan` with x = {(r_j, ξ_j)} and v.

Registered as driver ``can_radar``. Options (``pipelines[].driver_options``): ``stale_after_ms``
(default: runtime.stale_after_ms). `read()` drains the frames already received (never waits) and
returns the scans they complete, stamped with the driver clock's time of reception. Bad frames (bad
checksum, wrong DLC, unknown id, out-of-range value …) are counted per kind in `status().errors`,
logged and dropped; a bus error is counted as ``bus_error`` and the loop goes on. `status().stale`
turns true when no complete scan arrived for `stale_after`; seod then trips the fail-safe (δmax = 0,
SEO.md §5), so ``stale_after_ms`` may only make the loop's own `runtime.stale_after_ms` stricter.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import can
from seod_drivers.can_bus import SharedBus, drain, shared_bus
from seod_drivers.can_codec import CanCodec, ErrorCounts, RadarScanDecoder

from seod.clock import Clock
from seod.config import meta
from seod.drivers import DriverContext, DriverKind, DriverSpec, DriverStatus, RadarScan

log = logging.getLogger(__name__)


class CanRadarSource:
    def __init__(
        self,
        bus: can.BusABC,
        codec: CanCodec,
        clock: Clock,
        stale_after_s: float,
        owner: SharedBus | None = None,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.stale_after_s = stale_after_s
        self.errors = ErrorCounts(log)
        self.decoder = RadarScanDecoder(codec, self.errors)
        self.last_scan: RadarScan | None = None
        self._last_time: float | None = None
        self._owner = owner
        self._bus_detail = ""
        self._last_error: float | None = None

    def read(self) -> list[RadarScan]:
        now = self.clock.now()
        try:
            frames = drain(self.bus)
            self._bus_detail = ""
        except (can.CanError, OSError) as exc:
            self.errors.add("bus_error", str(exc))
            self._bus_detail = f"bus error: {exc}"
            self._last_error = now
            return []
        errors_before = sum(self.errors.counts.values())
        scans = [s for s in (self.decoder.feed(m, now) for m in frames) if s is not None]
        if sum(self.errors.counts.values()) != errors_before:
            self._last_error = now
        if scans:
            self.last_scan = scans[-1]
            self._last_time = now
        return scans

    def status(self) -> DriverStatus:
        now = self.clock.now()
        stale = self._last_time is None or now - self._last_time > self.stale_after_s
        detail = self._bus_detail or ("no radar scan yet" if self._last_time is None else "")
        return DriverStatus(self._last_time, stale, self.errors.as_dict(), detail, self._last_error)

    def close(self) -> None:
        if self._owner is not None:
            self._owner.release()
            self._owner = None


@dataclass(frozen=True)
class CanRadarOptions:
    stale_after_ms: float | None = field(default=None, metadata=meta(doc="default: runtime.stale_after_ms"))


def create(context: DriverContext, options: CanRadarOptions) -> CanRadarSource:
    cfg = context.config
    owner = shared_bus(context.shared, cfg.can)
    stale_ms = options.stale_after_ms if options.stale_after_ms is not None else cfg.runtime.stale_after_ms
    codec = CanCodec(cfg.can.dbc)
    return CanRadarSource(owner.acquire(), codec, context.clock, stale_ms / 1000.0, owner)


DRIVER = DriverSpec(DriverKind.CAN, CanRadarOptions, create)
