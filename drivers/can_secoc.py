"""SecOC on a node of the bus: which frames are secured, by which pair's key (config/seod.dbc).

`SecOcNode(codec, nodes, keys, clock)` is the SecOC side of one process — seod is node ``SEOD``, the
plant is ``VEHICLE`` and ``RADAR``. For every DBC message ``Secured<Name>`` (CAN FD, 24 bytes) whose
transmitter is one of `nodes`, `protect()` turns a plain ``<Name>`` frame into it; for every one
it receives, `receive()` verifies it and returns the plain frame, so the plain decoders stay as
they are. ``FreshnessRequest_<S>_<R>`` / ``FreshnessSync_<S>_<R>`` frames are handled here and the
answers and requests to send are in `outgoing()`. A plain frame of a secured message is refused
(``unauthenticated``): an attacker cannot fall back to the unauthenticated protocol. No bus here.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from pathlib import Path

import can
from seod_drivers.can_codec import CanCodec, FrameError
from seod_drivers.secoc import SecOcOptions, SecOcReceiver, SecOcReject, SecOcSender
from seod_drivers.secoc_keys import SUBDIR, Pair, load

from seod.config import CanConfig

SECURED = "Secured"
REQUEST, SYNC = "FreshnessRequest", "FreshnessSync"


def secured_pairs(codec: CanCodec) -> dict[str, Pair]:
    """Plain message name → (sender, receiver) for every Secured message of the DBC."""
    out: dict[str, Pair] = {}
    for m in codec.db.messages:
        if m.name.startswith(SECURED):
            receivers = sorted({r for s in m.signals for r in s.receivers})
            if len(m.senders) != 1 or len(receivers) != 1:
                raise ValueError(f"{codec.path}: {m.name}: a secured message needs one sender and one receiver")
            out[m.name[len(SECURED):]] = (m.senders[0], receivers[0])
    return out


def pairs_of(codec: CanCodec) -> set[Pair]:
    return set(secured_pairs(codec).values())


def node_for(
    codec: CanCodec,
    config: CanConfig,
    pki: Path,
    nodes: Collection[str],
    clock: Callable[[], float],
    send: bool = True,
    receive: bool = True,
) -> SecOcNode | None:
    """The SecOC node of a process on the bus of `config` (None when `can.secoc` is off); the keys
    from `can.secoc_keys`, else PKI/secoc. Raises SecOcKeyError naming a missing or unsafe key."""
    if not config.secoc:
        return None
    keys_dir = config.secoc_keys if config.secoc_keys is not None else pki / SUBDIR
    mine = {p for p in pairs_of(codec) if (send and p[0] in nodes) or (receive and p[1] in nodes)}
    options = SecOcOptions(max_delay_ms=config.secoc_max_delay_ms)
    return SecOcNode(codec, nodes, load(keys_dir, mine), clock, options, send, receive)


class SecOcNode:
    def __init__(
        self,
        codec: CanCodec,
        nodes: Collection[str],
        keys: Mapping[Pair, bytes],
        clock: Callable[[], float],
        options: SecOcOptions | None = None,
        send: bool = True,
        receive: bool = True,
    ) -> None:
        """`send` / `receive`: take the sending / receiving ends of this node's pairs (a process with
        two bus connections gives each connection one direction, so a request is answered once)."""
        self.codec = codec
        self.nodes = set(nodes)
        self._tx: dict[int, tuple[int, SecOcSender]] = {}  # plain id → (secured id, sender)
        self._rx: dict[int, tuple[int, SecOcReceiver]] = {}  # secured id → (plain id, receiver)
        self._plain_rx: set[int] = set()
        self._requests: dict[int, tuple[int, SecOcSender]] = {}  # request id → (sync id, sender)
        self._syncs: dict[int, SecOcReceiver] = {}  # sync id → receiver
        self._ask: list[tuple[int, SecOcReceiver]] = []  # (request id, receiver)
        self._out: list[can.Message] = []
        senders: dict[Pair, SecOcSender] = {}
        receivers: dict[Pair, SecOcReceiver] = {}
        for name, pair in secured_pairs(codec).items():
            sender, receiver = pair
            plain, secured = codec.frame_id(name), codec.frame_id(SECURED + name)
            request = codec.frame_id(f"{REQUEST}_{sender}_{receiver}")
            sync = codec.frame_id(f"{SYNC}_{sender}_{receiver}")
            if send and sender in self.nodes:
                s = senders.get(pair) or senders.setdefault(pair, SecOcSender(keys[pair], clock))
                self._tx[plain] = (secured, s)
                self._requests[request] = (sync, s)
            if receive and receiver in self.nodes:
                if pair not in receivers:
                    receivers[pair] = SecOcReceiver(keys[pair], clock, options)
                    self._ask.append((request, receivers[pair]))
                self._rx[secured] = (plain, receivers[pair])
                self._plain_rx.add(plain)
                self._syncs[sync] = receivers[pair]
        self.senders = senders
        self.receivers = receivers

    def protect(self, msg: can.Message) -> can.Message:
        """The secured FD frame for a plain frame this node sends secured (else `msg` itself)."""
        entry = self._tx.get(msg.arbitration_id)
        if entry is None:
            return msg
        secured_id, sender = entry
        return _fd(secured_id, sender.protect(secured_id, bytes(msg.data)), msg.timestamp)

    def receive(self, msg: can.Message) -> can.Message | None:
        """The plain frame of a verified secured frame, `msg` for other traffic, None for SecOC's own
        frames; FrameError (a SecOC kind, or ``unauthenticated``) for a frame that is refused."""
        arb = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return msg
        try:
            if arb in self._rx:
                plain_id, receiver = self._rx[arb]
                pdu = receiver.verify(arb, bytes(msg.data))
                return can.Message(timestamp=msg.timestamp, arbitration_id=plain_id, is_extended_id=False, data=pdu)
            if arb in self._syncs:
                self._syncs[arb].on_sync(arb, bytes(msg.data))
                return None
            if arb in self._requests:
                sync_id, sender = self._requests[arb]
                self._out.append(_fd(sync_id, sender.answer(sync_id, bytes(msg.data)), msg.timestamp))
                return None
        except SecOcReject as exc:
            raise FrameError(exc.kind, exc.detail) from None
        if arb in self._plain_rx:
            raise FrameError("unauthenticated", f"id 0x{arb:x}: a plain frame of a secured message")
        return msg

    def outgoing(self) -> list[can.Message]:
        """Freshness answers and requests to send now."""
        out, self._out = self._out, []
        for request_id, receiver in self._ask:
            nonce = receiver.request()
            if nonce is not None:
                out.append(can.Message(arbitration_id=request_id, is_extended_id=False, data=nonce))
        return out

    @property
    def synced(self) -> bool:
        return all(r.synced for r in self.receivers.values())


def _fd(arbitration_id: int, data: bytes, timestamp: float) -> can.Message:
    return can.Message(
        timestamp=timestamp, arbitration_id=arbitration_id, is_extended_id=False, is_fd=True,
        bitrate_switch=True, data=data,
    )  # fmt: skip
