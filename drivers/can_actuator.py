"""Actuators over CAN: one ActuatorCommand frame (steering, throttle, brake, rolling counter,
checksum; config/seod.dbc) per `send()`, i.e. per tick. Registered as driver ``can_actuator``.

Values beyond the DBC range are clamped; a non-finite command is sent as straight + full brake and
counted (``invalid_command``); a send failure is counted (``bus_error``) and logged, never raised.

With ``can.secoc: true`` the command goes out as ``SecuredActuatorCommand`` (CAN FD, truncated
AES-128-CMAC and freshness; seod_drivers.can_secoc), and the sink keeps a bus connection of its own
on which it answers the vehicle's freshness requests before each command.
"""

from __future__ import annotations

import logging

import can
from seod_drivers.can_bus import SharedBus, drain, open_bus, shared_bus
from seod_drivers.can_codec import ActuatorCodec, CanCodec, ErrorCounts, FrameError
from seod_drivers.can_secoc import SecOcNode, node_for

from seod.clock import Clock
from seod.drivers import ActuatorCommand, DriverContext, DriverKind, DriverSpec, DriverStatus, NoOptions

log = logging.getLogger(__name__)


class CanActuatorSink:
    def __init__(
        self,
        bus: can.BusABC,
        codec: CanCodec,
        clock: Clock,
        owner: SharedBus | None = None,
        secoc: SecOcNode | None = None,
        secoc_bus: can.BusABC | None = None,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.errors = ErrorCounts(log)
        self.codec = ActuatorCodec(codec, self.errors)
        self.secoc = secoc
        self.secoc_bus = secoc_bus  # where the vehicle's freshness requests are read
        self.sent = 0
        self.last_command: ActuatorCommand | None = None
        self._last_time: float | None = None
        self._owner = owner

    def _freshness(self) -> list[can.Message]:
        assert self.secoc is not None
        if self.secoc_bus is not None:
            try:
                frames = drain(self.secoc_bus)
            except (can.CanError, OSError) as exc:
                self.errors.add("bus_error", f"receive: {exc}")
                frames = []
            for msg in frames:
                try:
                    self.secoc.receive(msg)
                except FrameError as exc:
                    self.errors.add(exc.kind, exc.detail)
        return self.secoc.outgoing()

    def send(self, command: ActuatorCommand) -> None:
        msg = self.codec.encode(command)
        frames = [msg]
        if self.secoc is not None:
            frames = [*self._freshness(), self.secoc.protect(msg)]
        try:
            for frame in frames:
                self.bus.send(frame, timeout=0.005)
        except (can.CanError, OSError) as exc:
            self.errors.add("bus_error", f"send: {exc}")
            return
        self.sent += 1
        self.last_command = command
        self._last_time = self.clock.now()

    def status(self) -> DriverStatus:
        return DriverStatus(self._last_time, self._last_time is None, self.errors.as_dict())

    def close(self) -> None:
        if self.secoc_bus is not None:
            self.secoc_bus.shutdown()
            self.secoc_bus = None
        if self._owner is not None:
            self._owner.release()
            self._owner = None


def create(context: DriverContext, _options: NoOptions) -> CanActuatorSink:
    from seod.offload.session import pki_dir

    cfg = context.config
    codec = CanCodec(cfg.can.dbc)
    secoc = node_for(codec, cfg.can, pki_dir(cfg), ("SEOD",), context.clock.now, receive=False)
    owner = shared_bus(context.shared, cfg.can)
    secoc_bus = open_bus(cfg.can) if secoc is not None else None
    if secoc is not None:
        log.info("actuator command authenticated (SecOC, CAN FD, SecuredActuatorCommand)")
    return CanActuatorSink(owner.acquire(), codec, context.clock, owner, secoc, secoc_bus)


DRIVER = DriverSpec(DriverKind.CAN, NoOptions, create)
