"""Radar over CAN: object-list frames (config/seod.dbc) → `RadarScan` with x = {(r_j, ξ_j)} and v.

Registered as driver ``can_radar``. Options (``pipelines[].driver_options``): ``stale_after_ms``
(default: runtime.stale_after_ms). `read()` drains the frames already received (never waits) and
returns the scans they complete, stamped with the driver clock's time of reception. Bad frames (bad
checksum, wrong DLC, unknown id, out-of-range value …) are counted per kind in `status().errors`,
logged and dropped; a bus error is counted as ``bus_error`` and the loop goes on. A radar frame that
fails a check invalidates its scan (`RadarScanDecoder`), and `status().stale` is true from then
until an intact scan arrives — as it is when no complete scan arrived for `stale_after`; seod then
trips the fail-safe (δmax = 0, SEO.md §5), so ``stale_after_ms`` may only make the loop's own
`runtime.stale_after_ms` stricter.

With ``can.secoc: true`` the radar and ego-speed frames must come secured (``SecuredRadarStatus``
…, seod_drivers.can_secoc): a forged, replayed, reordered, delayed or plain frame is refused, counted
by kind and invalidates its scan, so a stream that fails authentication is stale, never an empty
road. The driver asks the plant (or radar) for a freshness sync at start-up and after a restart.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import can
from seod_drivers.can_bus import SharedBus, drain, shared_bus
from seod_drivers.can_codec import CanCodec, ErrorCounts, RadarScanDecoder
from seod_drivers.can_secoc import SecOcNode, node_for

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
        secoc: SecOcNode | None = None,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.stale_after_s = stale_after_s
        self.errors = ErrorCounts(log)
        self.secoc = secoc
        self.decoder = RadarScanDecoder(codec, self.errors, secoc.receive if secoc is not None else None)
        self.last_scan: RadarScan | None = None
        self._last_time: float | None = None
        self._owner = owner
        self._bus_detail = ""

    def read(self) -> list[RadarScan]:
        now = self.clock.now()
        try:
            frames = drain(self.bus)
            self._bus_detail = ""
        except (can.CanError, OSError) as exc:
            self.errors.add("bus_error", str(exc))
            self._bus_detail = f"bus error: {exc}"
            return []
        scans = [s for s in (self.decoder.feed(m, now) for m in frames) if s is not None]
        if self.secoc is not None:
            for msg in self.secoc.outgoing():  # freshness requests
                try:
                    self.bus.send(msg, timeout=0.005)
                except (can.CanError, OSError) as exc:
                    self.errors.add("bus_error", f"send: {exc}")
        if scans:
            self.last_scan = scans[-1]
            self._last_time = now
        return scans

    def status(self) -> DriverStatus:
        now = self.clock.now()
        stale = self._last_time is None or now - self._last_time > self.stale_after_s or self.decoder.invalid
        detail = self._bus_detail
        if not detail and self.decoder.invalid:
            detail = "the newest radar scan failed its checks"
        if not detail and self.secoc is not None and not self.secoc.synced:
            detail = "SecOC: waiting for the radar's freshness sync"
        if not detail and self._last_time is None:
            detail = "no radar scan yet"
        return DriverStatus(self._last_time, stale, self.errors.as_dict(), detail)

    def close(self) -> None:
        if self._owner is not None:
            self._owner.release()
            self._owner = None


@dataclass(frozen=True)
class CanRadarOptions:
    stale_after_ms: float | None = field(default=None, metadata=meta(doc="default: runtime.stale_after_ms"))


def create(context: DriverContext, options: CanRadarOptions) -> CanRadarSource:
    from seod.offload.session import pki_dir

    cfg = context.config
    stale_ms = options.stale_after_ms if options.stale_after_ms is not None else cfg.runtime.stale_after_ms
    codec = CanCodec(cfg.can.dbc)
    secoc = node_for(codec, cfg.can, pki_dir(cfg), ("SEOD",), context.clock.now, send=False)
    if secoc is not None:
        log.info("radar frames authenticated (SecOC, CAN FD): %s", ", ".join(sorted(f"{s}->{r}" for s, r in secoc.receivers)))
    owner = shared_bus(context.shared, cfg.can)
    return CanRadarSource(owner.acquire(), codec, context.clock, stale_ms / 1000.0, owner, secoc)


DRIVER = DriverSpec(DriverKind.CAN, CanRadarOptions, create)
