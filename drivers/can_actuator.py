"""Actuators over CAN: one ActuatorCommand frame (steering, throttle, brake, rolling counter,
checksum; config/seod.dbc) per `send()`, i.e. per tick. Registered as driver ``can_actuator``.

Values beyond the DBC range are clamped; a non-finite command is sent as straight + full brake and
counted (``invalid_command``); a send failure is counted (``bus_error``) and logged, never raised.
"""

from __future__ import annotations

import logging

import can
from seod_drivers.can_bus import SharedBus, shared_bus
from seod_drivers.can_codec import ActuatorCodec, CanCodec, ErrorCounts

from seod.clock import Clock
from seod.drivers import ActuatorCommand, DriverContext, DriverKind, DriverSpec, DriverStatus, NoOptions

log = logging.getLogger(__name__)


class CanActuatorSink:
    def __init__(
        self, bus: can.BusABC, codec: CanCodec, clock: Clock, owner: SharedBus | None = None
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.errors = ErrorCounts(log)
        self.codec = ActuatorCodec(codec, self.errors)
        self.sent = 0
        self.last_command: ActuatorCommand | None = None
        self._last_time: float | None = None
        self._owner = owner

    def send(self, command: ActuatorCommand) -> None:
        msg = self.codec.encode(command)
        try:
            self.bus.send(msg, timeout=0.005)
        except (can.CanError, OSError) as exc:
            self.errors.add("bus_error", f"send: {exc}")
            return
        self.sent += 1
        self.last_command = command
        self._last_time = self.clock.now()

    def status(self) -> DriverStatus:
        return DriverStatus(self._last_time, self._last_time is None, self.errors.as_dict())

    def close(self) -> None:
        if self._owner is not None:
            self._owner.release()
            self._owner = None


def create(context: DriverContext, _options: NoOptions) -> CanActuatorSink:
    cfg = context.config
    owner = shared_bus(context.shared, cfg.can)
    return CanActuatorSink(owner.acquire(), CanCodec(cfg.can.dbc), context.clock, owner)


DRIVER = DriverSpec(DriverKind.CAN, NoOptions, create)
