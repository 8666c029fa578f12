"""Authenticated CAN frames in the manner of AUTOSAR SecOC — the protocol only, no bus (sans-I/O).

A secured frame carries the authentic PDU (the 8-byte frame of config/seod.dbc, checksum included),
then the freshness value and a truncated AES-128-CMAC (`cryptography`'s CMAC), 24 bytes on CAN FD:

    PDU (8) ‖ epoch (4) ‖ counter (4) ‖ MAC (8),   MAC = CMAC_k(id (4) ‖ PDU ‖ epoch ‖ counter)[:8]

The freshness value is (epoch, counter). The *epoch* is drawn at random when a sender starts; the
*counter* is the sender's monotonic time since then in 100 µs units, bumped by one where two frames
would share a value — strictly increasing, and it tells the receiver how old a frame is. The
receiver learns a sender's epoch and time only from an authenticated **freshness sync**: it sends a
FreshnessRequest with a fresh 64-bit nonce; the sender answers FreshnessSync = nonce ‖ epoch ‖
counter ‖ MAC. A sync is believed only for one of the receiver's outstanding nonces and within
`sync_timeout_ms` of that request, so an old sync cannot be replayed. Hence:

- a restarted **sender** has a new epoch: its frames verify but are ``unsynced`` until the receiver,
  seeing them, asks and is answered (one round trip); frames of the old epoch are then ``replayed``;
- a restarted **receiver** knows nothing: every frame is ``unsynced`` until its first sync, after
  which frames older than the sync are ``replayed`` — no old frame is accepted, no new one locked out.

A receiver rejects, and counts by kind (`REJECT_KINDS`): ``forged`` (the MAC does not verify: forged
or altered — one flipped bit is enough, and the receiver cannot tell the two apart), ``replayed``
(a counter already accepted, older than the sync, or of an earlier epoch), ``reordered`` (older than
the newest accepted frame of its ID but never seen), ``stale`` (older than `max_delay_ms` by the
sender's time: a delayed frame), ``unsynced`` (no sync yet, or an unknown epoch) and ``malformed``.
Keys are per sender/receiver pair (`secoc_keys`); a key's compromise exposes that pair only.
"""

from __future__ import annotations

import hmac
import secrets
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

KEY_BYTES = 16
MAC_BYTES = 8
NONCE_BYTES = 8
PDU_BYTES = 8
SECURED_BYTES = PDU_BYTES + 4 + 4 + MAC_BYTES  # 24: a CAN FD length
SYNC_BYTES = NONCE_BYTES + 4 + 4 + MAC_BYTES  # 24
COUNTER_UNIT_S = 1e-4
COUNTER_MAX = 0xFFFF_FFFF
REJECT_KINDS = ("forged", "replayed", "reordered", "stale", "unsynced", "malformed")
_FV = struct.Struct(">II")
_ID = struct.Struct(">I")


class SecOcReject(ValueError):
    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


@dataclass(frozen=True)
class SecOcOptions:
    """Receiver timing (`can.secoc_max_delay_ms` sets the first)."""

    max_delay_ms: float = 100.0  # a frame older than this by the sender's clock is stale
    request_interval_ms: float = 50.0  # at most one FreshnessRequest per interval while unsynced
    sync_timeout_ms: float = 500.0  # an answer later than this after its request is refused
    stale_resync: int = 3  # this many stale frames in a row: ask for a new sync (clock drift)

    def __post_init__(self) -> None:
        for name in ("max_delay_ms", "request_interval_ms", "sync_timeout_ms"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 < v < 10_000):
                raise ValueError(f"secoc.{name}: expected a number in (0, 10000) ms, got {v!r}")
        if not (isinstance(self.stale_resync, int) and self.stale_resync >= 1):
            raise ValueError(f"secoc.stale_resync: expected an integer >= 1, got {self.stale_resync!r}")


def mac(key: bytes, can_id: int, body: bytes) -> bytes:
    """The truncated AES-128-CMAC over the frame ID and `body`."""
    c = CMAC(algorithms.AES(key))
    c.update(_ID.pack(can_id))
    c.update(body)
    return c.finalize()[:MAC_BYTES]


class SecOcSender:
    """The sending end of one pair: protects PDUs and answers freshness requests."""

    def __init__(self, key: bytes, clock: Callable[[], float], epoch: int | None = None) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"SecOC key: expected {KEY_BYTES} bytes, got {len(key)}")
        self.key = key
        self.clock = clock
        self._new_epoch(epoch)
        self.syncs_sent = 0

    def _new_epoch(self, epoch: int | None = None) -> None:
        self.epoch = epoch if epoch is not None else secrets.randbits(32)
        self._t0 = self.clock()
        self._last = 0

    def next_counter(self) -> int:
        c = max(self._last + 1, int((self.clock() - self._t0) / COUNTER_UNIT_S))
        if c > COUNTER_MAX:  # ~5 days: a new epoch; the receiver resynchronises once
            self._new_epoch()
            c = 1
        self._last = c
        return c

    def protect(self, can_id: int, pdu: bytes) -> bytes:
        if len(pdu) != PDU_BYTES:
            raise ValueError(f"SecOC PDU: expected {PDU_BYTES} bytes, got {len(pdu)}")
        body = pdu + _FV.pack(self.epoch, self.next_counter())
        return body + mac(self.key, can_id, body)

    def answer(self, sync_id: int, nonce: bytes) -> bytes:
        """The FreshnessSync payload for a request carrying `nonce`."""
        if len(nonce) != NONCE_BYTES:
            raise SecOcReject("malformed", f"freshness request: {len(nonce)} bytes")
        body = bytes(nonce) + _FV.pack(self.epoch, self.next_counter())
        self.syncs_sent += 1
        return body + mac(self.key, sync_id, body)


class SecOcReceiver:
    """The receiving end of one pair: verifies secured PDUs, asks for and checks freshness syncs."""

    def __init__(self, key: bytes, clock: Callable[[], float], options: SecOcOptions | None = None) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"SecOC key: expected {KEY_BYTES} bytes, got {len(key)}")
        self.key = key
        self.clock = clock
        self.options = options or SecOcOptions()
        self._window = self.options.max_delay_ms / 1000.0 / COUNTER_UNIT_S
        self.epoch: int | None = None
        self._offset = 0.0  # sender counter − local time (units), lower bound
        self._floor = 0  # counters up to the sync's are history
        self._last: dict[int, int] = {}
        self._seen: dict[int, deque[int]] = {}
        self._old_epochs: deque[int] = deque(maxlen=16)
        self._unknown_epochs: set[int] = set()
        self._nonces: dict[bytes, float] = {}  # outstanding requests: nonce → time sent
        self._request_time: float | None = None
        self._want_sync = True
        self._stale_run = 0
        self.syncs = 0

    @property
    def synced(self) -> bool:
        return self.epoch is not None

    def _now_units(self) -> float:
        return self.clock() / COUNTER_UNIT_S

    def verify(self, can_id: int, data: bytes) -> bytes:
        """The authentic PDU of a secured frame, or `SecOcReject` saying why it is refused."""
        if len(data) != SECURED_BYTES:
            raise SecOcReject("malformed", f"id 0x{can_id:x}: {len(data)} bytes, expected {SECURED_BYTES}")
        body, tag = data[:-MAC_BYTES], data[-MAC_BYTES:]
        if not hmac.compare_digest(mac(self.key, can_id, body), tag):
            raise SecOcReject("forged", f"id 0x{can_id:x}: MAC does not verify")
        epoch, counter = _FV.unpack_from(body, PDU_BYTES)
        if epoch != self.epoch:
            if epoch in self._old_epochs:
                raise SecOcReject("replayed", f"id 0x{can_id:x}: frame of an earlier epoch")
            self._unknown_epochs.add(epoch)
            self._want_sync = True
            raise SecOcReject("unsynced", f"id 0x{can_id:x}: epoch {epoch:08x} not synchronised")
        last = self._last.get(can_id, self._floor)
        if counter <= last:
            recent = self._seen.get(can_id)
            # a counter among the recent ones (or older than a full history of them) is a replay; a
            # newer one never seen arrived out of order
            seen = counter <= self._floor or (
                recent is not None and (counter in recent or (len(recent) == recent.maxlen and counter < recent[0]))
            )
            kind = "replayed" if seen else "reordered"
            raise SecOcReject(kind, f"id 0x{can_id:x}: counter {counter} <= {last}")
        now = self._now_units()
        age = now + self._offset - counter
        if age > self._window:
            self._stale_run += 1
            if self._stale_run >= self.options.stale_resync:
                self._want_sync = True
            raise SecOcReject("stale", f"id 0x{can_id:x}: {age * COUNTER_UNIT_S * 1000:.1f} ms old")
        self._stale_run = 0
        self._last[can_id] = counter
        self._seen.setdefault(can_id, deque(maxlen=256)).append(counter)
        self._offset = max(self._offset, counter - now)
        return bytes(body[:PDU_BYTES])

    def request(self) -> bytes | None:
        """A FreshnessRequest nonce to send now, or None (synced, or asked too recently)."""
        if not self._want_sync:
            return None
        now = self.clock()
        interval = self.options.request_interval_ms / 1000.0
        if self._request_time is not None and now - self._request_time < interval:
            return None
        nonce = secrets.token_bytes(NONCE_BYTES)
        self._nonces = {n: t for n, t in self._nonces.items() if now - t <= self.options.sync_timeout_ms / 1000.0}
        self._nonces[nonce] = now
        self._request_time = now
        return nonce

    def on_sync(self, sync_id: int, data: bytes) -> None:
        """Take a FreshnessSync; `SecOcReject` when it is not the answer to the outstanding request."""
        if len(data) != SYNC_BYTES:
            raise SecOcReject("malformed", f"sync 0x{sync_id:x}: {len(data)} bytes, expected {SYNC_BYTES}")
        body, tag = data[:-MAC_BYTES], data[-MAC_BYTES:]
        if not hmac.compare_digest(mac(self.key, sync_id, body), tag):
            raise SecOcReject("forged", f"sync 0x{sync_id:x}: MAC does not verify")
        nonce = bytes(body[:NONCE_BYTES])
        sent = self._nonces.pop(nonce, None)  # nonces are 64 random bits: a dict lookup leaks nothing useful
        if sent is None:
            raise SecOcReject("replayed", f"sync 0x{sync_id:x}: not an answer to an outstanding request")
        rtt = self.clock() - sent
        if rtt > self.options.sync_timeout_ms / 1000.0:
            raise SecOcReject("stale", f"sync 0x{sync_id:x}: answered after {rtt * 1000:.1f} ms")
        epoch, counter = _FV.unpack_from(body, NONCE_BYTES)
        if self.epoch is not None and self.epoch != epoch:
            self._old_epochs.append(self.epoch)
        self._old_epochs.extend(e for e in self._unknown_epochs if e != epoch)
        self._unknown_epochs.clear()
        self.epoch = epoch
        # Measured from the request, not the answer: the sender's counter was read after `sent`, so
        # this over-estimates its clock — an answer held back by an attacker makes frames look older
        # (stale: the fail-safe), never younger.
        self._offset = counter - sent / COUNTER_UNIT_S
        self._floor = counter
        self._last.clear()
        self._seen.clear()
        self._nonces.clear()  # answers to the other outstanding requests are refused from now on
        self._request_time = None  # the next need for a sync may ask at once
        self._want_sync = False
        self._stale_run = 0
        self.syncs += 1
