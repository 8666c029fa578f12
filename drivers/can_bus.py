"""Opening the CAN bus named by `CanConfig`, loopback-only.

- ``socketcan``: a Linux SocketCAN interface (``vcan0`` for hardware-in-the-loop tests);
- ``virtual``: python-can's in-process bus (a bus does not receive its own frames);
- ``remote``: a python-can-remote hub, channel ``ws://127.0.0.1:PORT/`` (start the hub with
  ``python -m can_remote -i virtual -c vbus -H 127.0.0.1 -p PORT``). Only loopback hosts are
  accepted: the bus must not leave the machine.
"""

from __future__ import annotations

import socket
from urllib.parse import urlparse

import can

from seod.config import CanConfig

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


def _check_loopback(url: str) -> str:
    full = url if "://" in url else "ws://" + url
    host = urlparse(full).hostname or ""
    if host not in ("127.0.0.1", "localhost", "::1") and not host.startswith("127."):
        raise ValueError(f"remote CAN hub {url!r}: only loopback hosts (127.0.0.1) are allowed")
    return full


def open_bus(config: CanConfig) -> can.BusABC:
    """A python-can bus for `config`. Raises ValueError for an unsupported interface, can.CanError
    (or OSError) when the bus cannot be opened."""
    if config.interface == "socketcan":
        return can.Bus(interface="socketcan", channel=config.channel, receive_own_messages=False)
    if config.interface == "virtual":
        return can.Bus(interface="virtual", channel=config.channel, receive_own_messages=False)
    if config.interface == "remote":
        return can.Bus(interface="remote", channel=_check_loopback(config.channel))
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
