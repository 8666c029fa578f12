"""Opening the CAN bus named by `CanConfig`, loopback-only.

- ``socketcan``: a Linux SocketCAN interface (``vcan0`` for hardware-in-the-loop tests);
- ``virtual``: python-can's in-process bus (a bus does not receive its own frames);
- ``remote``: seod's CAN hub (seod_drivers.can_hub) for benches and tests, reached with the role's
  credential file (``$SEOD_CAN_CREDENTIAL`` or `open_bus(..., credential=)`; format in
  seod_drivers.can_hub_protocol). The channel says where seo-run starts the hub (``unix``: an AF_UNIX
  socket in a private directory; ``tcp/127.0.0.1:PORT``, 0 = chosen at start-up); a client goes where
  its credential says, and only after the hub proved it holds the role's key (`HubBus`).
  A vehicle uses SocketCAN.
"""

from __future__ import annotations

import os
import select
import socket
import threading
from pathlib import Path

import can
from seod_drivers.can_hub import connect
from seod_drivers.can_hub_protocol import (
    CREDENTIAL_ENV,
    ClientHandshake,
    CredentialError,
    ProtocolError,
    decode_frame,
    encode_frame,
    load_credential,
    record,
    split_record,
)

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


class HubBus(can.BusABC):
    """A client of seod's CAN hub. Opening it runs the mutual handshake: the hub must prove it holds
    the role's key before this process sends anything but its role name and a nonce; a hub that
    cannot (a squatter, a fake, a relay without the key) raises HubAuthError and learns nothing."""

    def __init__(self, credential: Path, timeout_s: float = 5.0) -> None:
        cred = load_credential(credential)
        self.role = cred.role
        self._sock = connect(cred.hub, timeout_s)
        self._buffer = bytearray()
        self._send_lock = threading.Lock()
        try:
            shake = ClientHandshake(cred)
            self._sock.sendall(record(shake.hello()))
            self._sock.sendall(record(shake.on_challenge(self._read_record(timeout_s))))
            self.allowed = shake.on_welcome(self._read_record(timeout_s))
        except BaseException:
            self._sock.close()
            raise
        assert shake.session is not None
        self._session = shake.session
        self._sock.settimeout(None)
        super().__init__(channel=cred.hub)
        self.channel_info = f"seod CAN hub {cred.hub} as {cred.role}"

    def _read_record(self, timeout_s: float | None) -> bytes:
        body = self._next_record(timeout_s)
        if body is None:
            raise ProtocolError("the CAN hub sent nothing in time")
        return body

    def _next_record(self, timeout_s: float | None) -> bytes | None:
        while (body := split_record(self._buffer)) is None:
            ready, _, _ = select.select([self._sock], [], [], timeout_s)
            if not ready:
                return None
            chunk = self._sock.recv(65536)
            if not chunk:
                raise can.CanOperationError("the CAN hub closed the connection")
            self._buffer += chunk
        return body

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            body = self._next_record(timeout)
            return (None if body is None else decode_frame(self._session.recv.open(body))), False
        except ProtocolError as exc:  # the stream is no longer trustworthy: nothing more is read from it
            self._sock.close()
            raise can.CanOperationError(str(exc)) from None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._send_lock:
            try:
                self._sock.sendall(record(self._session.send.seal(encode_frame(msg))))
            except OSError as exc:
                raise can.CanOperationError(f"the CAN hub connection failed: {exc}") from None

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()


def credential_path(explicit: Path | None = None) -> Path:
    """The role's credential file: `explicit`, else ``$SEOD_CAN_CREDENTIAL``."""
    if explicit is not None:
        return explicit
    named = os.environ.get(CREDENTIAL_ENV)
    if not named:
        raise CredentialError(
            f"remote CAN hub: no credential (${CREDENTIAL_ENV} names none); the hub serves only its own run"
        )
    return Path(named)


def open_bus(config: CanConfig, credential: Path | None = None) -> can.BusABC:
    """A python-can bus for `config`. Raises ValueError for an unsupported interface or a bad
    credential, can.CanError (HubAuthError: a hub that is not ours) or OSError when it cannot open."""
    if config.interface == "socketcan":
        # CAN FD on the socket when the frames are authenticated (SecuredActuatorCommand … are FD)
        return can.Bus(interface="socketcan", channel=config.channel, receive_own_messages=False, fd=config.secoc)
    if config.interface == "virtual":
        return can.Bus(interface="virtual", channel=config.channel, receive_own_messages=False)
    if config.interface == "remote":
        return HubBus(credential_path(credential))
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
