"""A Continental ARS 408-21 radar in object mode on the CAN bus (config/ars408.dbc) → `RadarScan`.

Registered as driver ``ars408_radar``; options (``pipelines[].driver_options``): `Ars408Options`
(sensor ID, mounting position and yaw, minimum probability of existence, quality / extended
information, range). At start-up the driver sends ``RadarCfg`` (object mode, quality, extended
information, max distance) unless ``configure: false``, checks ``RadarState`` against it
(``config_mismatch``) and sends it again after each RadarState (~1 Hz) that disagrees. `read()` drains the bus and returns the complete, intact cycles in the car's
frame (seod_drivers.ars408_codec); a cycle that is incomplete or fails a check is not used and
`status().stale` is true until an intact one arrives — the fail-safe of SEO.md §5.

**The ARS 408 has no message authentication (no SecOC):** anyone who can send on this bus can inject
or suppress objects. The driver says so at start-up (a warning), and seod's own frames on the bus
(the actuator command, ``can.secoc``) can still be authenticated.
"""

from __future__ import annotations

import logging

import can
from seod_drivers.ars408_codec import Ars408Decoder, Ars408Options
from seod_drivers.ars408_emulator import radar_cfg
from seod_drivers.can_bus import SharedBus, drain, shared_bus
from seod_drivers.can_codec import ErrorCounts

from seod.clock import Clock
from seod.drivers import DriverContext, DriverKind, DriverSpec, DriverStatus, RadarScan

log = logging.getLogger(__name__)
NO_SECOC_WARNING = (
    "ARS 408 radar: its CAN frames carry no authentication (no SecOC) — a node that can send on this "
    "bus can inject or hide objects; only the bus's physical and kernel access protect the radar input"
)


class Ars408RadarSource:
    def __init__(
        self, bus: can.BusABC, options: Ars408Options, clock: Clock, stale_after_s: float, owner: SharedBus | None = None
    ) -> None:
        self.bus = bus
        self.options = options
        self.clock = clock
        self.stale_after_s = stale_after_s
        self.errors = ErrorCounts(log)
        self.decoder = Ars408Decoder(options, self.errors)
        self.last_scan: RadarScan | None = None
        self._last_time: float | None = None
        self._owner = owner
        self._bus_detail = ""
        self._state_seen = 0
        if options.configure:
            self.configure()

    def configure(self) -> None:
        try:
            self.bus.send(radar_cfg(self.options, self.decoder.ids_db), timeout=0.05)
        except (can.CanError, OSError) as exc:
            self.errors.add("bus_error", f"send RadarCfg: {exc}")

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
        if self.options.configure and self.decoder.state_ok is False and self.decoder.states != self._state_seen:
            self._state_seen = self.decoder.states
            self.configure()  # the sensor reports another configuration (RadarState, ~1 Hz): send ours again
        if scans:
            self.last_scan = scans[-1]
            self._last_time = now
        return scans

    def status(self) -> DriverStatus:
        now = self.clock.now()
        stale = self._last_time is None or now - self._last_time > self.stale_after_s or self.decoder.invalid
        detail = self._bus_detail or ("the newest ARS 408 cycle failed its checks" if self.decoder.invalid else "")
        if not detail and self._last_time is None:
            detail = "no ARS 408 cycle yet"
        return DriverStatus(self._last_time, stale, self.errors.as_dict(), detail)

    def close(self) -> None:
        if self._owner is not None:
            self._owner.release()
            self._owner = None


def create(context: DriverContext, options: Ars408Options) -> Ars408RadarSource:
    cfg = context.config
    name = context.pipeline.name if context.pipeline is not None else "radar"
    stale_ms = options.stale_after_ms if options.stale_after_ms is not None else cfg.runtime.stale_after_ms
    if options.sensor_id == 0 and not cfg.can.secoc and cfg.actuator.driver == "can_actuator":
        # 0x200 is both the sensor's RadarCfg and seod's plain ActuatorCommand: the radar would take
        # every steering command for a reconfiguration.
        raise ValueError(
            f"pipelines[{name}].driver_options.sensor_id: 0 shares ID 0x200 (RadarCfg) with the plain "
            "ActuatorCommand; set can.secoc: true (SecuredActuatorCommand, 0x110) or a sensor_id of 1..7"
        )
    log.warning(NO_SECOC_WARNING)
    owner = shared_bus(context.shared, cfg.can)
    return Ars408RadarSource(owner.acquire(), options, context.clock, float(stale_ms) / 1000.0, owner)


DRIVER = DriverSpec(DriverKind.CAN, Ars408Options, create)
