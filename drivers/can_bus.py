"""Opening the CAN bus named by `CanConfig`, loopback-only.

- ``socketcan``: a Linux SocketCAN interface (``vcan0`` for hardware-in-the-loop tests);
- ``virtual``: python-can's in-process bus (a bus does not receive its own frames);
- ``remote``: the token-checking python-can-remote hub of seod_drivers.can_hub, channel
  ``ws://127.0.0.1:PORT/[TOKEN]``; without a token in the URL, ``$SEOD_CAN_HUB_TOKEN`` (seo-run sets
  it per run). Only loopback IP literals are accepted (parsed: seod.endpoints): the bus must not
  leave the machine. For benches and tests; a vehicle uses SocketCAN.
"""

from __future__ import annotations

import os
import socket

import can
from seod_drivers.can_hub import TOKEN_ENV

from seod.config import CanConfig
from seod.endpoints import HubUrl, parse_hub_url

INTERFACES = ("socketcan", "virtual", "remote")


def socketcan_available(channel: str = "vcan0") -> str | None:
    """None when SocketCAN interface `channel` can be opened here, else the reason it cannot."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"the kernel has no SocketCAN ({exc.strerror})"
    try:
        s.bind((channel,))
    except OSError as exc:
        return f"no SocketCAN interface {channel!r} ({exc.strerror}); create it with `ip link add dev {channel} type vcan`"
    finally:
        s.close()
    return None


def hub_url(url: str) -> str:
    """The hub URL with its token: ValueError when it is not loopback or no token is known."""
    parsed = parse_hub_url(url)
    token = parsed.token or os.environ.get(TOKEN_ENV)
    if not token:
        raise ValueError(
            f"remote CAN hub {url!r}: no token (in the URL or ${TOKEN_ENV}); the hub serves only its own run"
        )
    return HubUrl(parsed.host, parsed.port, token).url


def open_bus(config: CanConfig) -> can.BusABC:
    """A python-can bus for `config`. Raises ValueError for an unsupported interface, can.CanError
    (or OSError) when the bus cannot be opened."""
    if config.interface == "socketcan":
        # CAN FD on the socket when the frames are authenticated (SecuredActuatorCommand … are FD)
        return can.Bus(interface="socketcan", channel=config.channel, receive_own_messages=False, fd=config.secoc)
    if config.interface == "virtual":
        return can.Bus(interface="virtual", channel=config.channel, receive_own_messages=False)
    if config.interface == "remote":
        return can.Bus(interface="remote", channel=hub_url(config.channel))
    raise ValueError(f"CAN interface {config.interface!r}: expected one of {', '.join(INTERFACES)}")


def drain(bus: can.BusABC, limit: int = 10_000) -> list[can.Message]:
    """Every frame already received, without waiting."""
    out: list[can.Message] = []
    while len(out) < limit:
        msg = bus.recv(timeout=0.0)
        if msg is None:
            break
        out.append(msg)
    return out


class SharedBus:
    """One bus shared by several drivers of a process (radar in, actuator out); shut down when the
    last user releases it."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.users = 0

    def acquire(self) -> can.BusABC:
        self.users += 1
        return self.bus

    def release(self) -> None:
        self.users -= 1
        if self.users <= 0:
            self.bus.shutdown()


def shared_bus(shared: dict[str, object], config: CanConfig) -> SharedBus:
    """The process-wide bus for `config` in a DriverContext.shared table."""
    key = f"can_bus:{config.interface}:{config.channel}"
    bus = shared.get(key)
    if not isinstance(bus, SharedBus):
        bus = SharedBus(open_bus(config))
        shared[key] = bus
    return bus
