"""The CAN hub's wire protocol, with no I/O: credentials, the mutual handshake, sealed records, frames.

**Credential file** (JSON, mode 0600, owned by the user who reads it; written per role by the hub's
parent — seo-run, or `seod_drivers.can_hub.CanHub` in tests — and read by seod_drivers.can_bus):

    {"version": 1, "role": "seod", "hub": "unix:/tmp/seo-run-x/can/hub.sock", "key": "<64 hex digits>"}

- ``role``: who the holder is on the bus (`ROLE_SENDERS`: seod, plant, monitor); the hub lets it send
  only the frames whose DBC sender (``BO_ … SENDER``) is one of the role's nodes;
- ``hub``: where the hub listens, ``unix:PATH`` (an AF_UNIX socket in a 0700 directory) or
  ``tcp/127.0.0.1:PORT`` (a loopback IP literal, the port chosen at start-up);
- ``key``: the role's 32-byte secret, fresh for every run, never sent anywhere.
Other top-level keys are allowed and ignored here, so later secrets (e.g. SecOC keys) can share a file.
A process finds its file in ``$SEOD_CAN_CREDENTIAL`` (a path: the secret itself is never in the
environment). The hub gets every role's key on its stdin, as ``{"version": 1, "roles": {ROLE: KEY}}``.

**Handshake** (each message is a record: a 2-byte big-endian length, then the body):

    client → hub   HELLO = b"SEODCAN1" ‖ len(role) ‖ role ‖ Nc            Nc, Ns: 32 random bytes each
    hub → client   Ns ‖ HMAC-SHA256(key, b"seod-can-hub/server" ‖ role ‖ Nc ‖ Ns)
    client         checks the hub's proof in constant time; a hub that cannot prove it holds the role's key
                   gets nothing more (HubAuthError), so a squatter or a fake hub learns no secret
    client → hub   HMAC-SHA256(key, b"seod-can-hub/client" ‖ role ‖ Nc ‖ Ns)
    both           HKDF-SHA256(key, salt Nc ‖ Ns) → one ChaCha20-Poly1305 key per direction
    hub → client   sealed WELCOME: the arbitration ids the role may send

then sealed frames both ways. A record's nonce is its sequence number in its direction, so a replayed,
reordered, altered or relayed-from-another-session record fails to open and the connection closes: a
relay that passed the handshake through still cannot read, inject or change a frame.

**Frame**: ``>dIBB`` timestamp, arbitration id, flags (extended, remote, error, FD, BRS, ESI), DLC, then
the data (≤ 8 bytes, ≤ 64 for CAN FD) — the layout of python-can-remote's binary messages.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import stat
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

CREDENTIAL_ENV = "SEOD_CAN_CREDENTIAL"
VERSION = 1
MAGIC = b"SEODCAN1"
NONCE_BYTES = 32
KEY_BYTES = 32
MAX_RECORD = 512  # a sealed FD frame is 15 + 64 + 16 bytes; a WELCOME lists a few ids
LENGTH = struct.Struct(">H")
FRAME = struct.Struct(">dIBB")
SERVER_LABEL, CLIENT_LABEL, SESSION_LABEL = (
    b"seod-can-hub/server",
    b"seod-can-hub/client",
    b"seod-can-hub/session",
)

#: Who may send what: each role's DBC nodes (config/seod.dbc `BU_`). The plant is the radar and the vehicle.
ROLE_SENDERS: dict[str, tuple[str, ...]] = {"seod": ("SEOD",), "plant": ("RADAR", "VEHICLE"), "monitor": ()}

_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 0x1, 0x2, 0x4, 0x8, 0x10, 0x20


class ProtocolError(can.CanError):
    """A malformed or unauthentic message: the connection is closed."""


class HubAuthError(ProtocolError):
    """The peer could not prove it holds the role's key."""


class CredentialError(ValueError):
    """A credential file that is missing, malformed or readable by others."""


@dataclass(frozen=True)
class Credential:
    role: str
    hub: str
    key: bytes

    def to_json(self) -> str:
        return json.dumps({"version": VERSION, "role": self.role, "hub": self.hub, "key": self.key.hex()})


def new_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


def check_role(role: str) -> str:
    if role not in ROLE_SENDERS:
        raise CredentialError(f"CAN hub role {role!r}: expected one of {', '.join(ROLE_SENDERS)}")
    return role


def parse_key(text: object, where: str) -> bytes:
    try:
        key = bytes.fromhex(text) if isinstance(text, str) else b""
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise CredentialError(f"{where}: expected a key of {2 * KEY_BYTES} hex digits")
    return key


def write_credential(path: Path, credential: Credential) -> Path:
    """Write `credential` to a new file, 0600 from the start (O_EXCL: never over an existing file)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(credential.to_json() + "\n")
    return path


def load_credential(path: Path) -> Credential:
    """The credential in `path`: CredentialError when it is missing, malformed, not ours or not 0600."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError as exc:
        raise CredentialError(f"CAN hub credential {path}: {exc.strerror}") from None
    with os.fdopen(fd) as f:
        info = os.fstat(f.fileno())
        if info.st_uid != os.getuid() or info.st_mode & 0o077:
            raise CredentialError(
                f"CAN hub credential {path}: mode {stat.S_IMODE(info.st_mode):04o}, owner uid {info.st_uid};"
                f" expected 0600 and uid {os.getuid()}"
            )
        try:
            data = json.loads(f.read(4096))
        except (ValueError, UnicodeDecodeError) as exc:
            raise CredentialError(f"CAN hub credential {path}: not JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("version") != VERSION:
        raise CredentialError(f"CAN hub credential {path}: expected an object with version {VERSION}")
    role, hub = data.get("role"), data.get("hub")
    if not isinstance(role, str) or not isinstance(hub, str):
        raise CredentialError(f"CAN hub credential {path}: expected string fields role and hub")
    return Credential(check_role(role), hub, parse_key(data.get("key"), f"CAN hub credential {path}"))


def allowed_ids(db: cantools.database.can.Database, role: str) -> frozenset[int]:
    """The arbitration ids `role` may send: the DBC messages whose senders include one of its nodes."""
    nodes = set(ROLE_SENDERS[check_role(role)])
    return frozenset(int(m.frame_id) for m in db.messages if nodes & set(m.senders or ()))


# --- records -------------------------------------------------------------------------------------------


def record(body: bytes) -> bytes:
    if len(body) > MAX_RECORD:
        raise ProtocolError(f"record of {len(body)} bytes (at most {MAX_RECORD})")
    return LENGTH.pack(len(body)) + body


def split_record(buffer: bytearray) -> bytes | None:
    """Take one complete record off the front of `buffer` (None: not complete yet)."""
    if len(buffer) < LENGTH.size:
        return None
    (n,) = LENGTH.unpack_from(buffer)
    if n > MAX_RECORD:
        raise ProtocolError(f"record of {n} bytes announced (at most {MAX_RECORD})")
    if len(buffer) < LENGTH.size + n:
        return None
    body = bytes(buffer[LENGTH.size : LENGTH.size + n])
    del buffer[: LENGTH.size + n]
    return body


class Sealer:
    """One direction of a session: ChaCha20-Poly1305 with the record's sequence number as nonce."""

    def __init__(self, key: bytes) -> None:
        self._aead = ChaCha20Poly1305(key)
        self._seq = 0

    def seal(self, plain: bytes) -> bytes:
        nonce = self._seq.to_bytes(12, "big")
        self._seq += 1
        return self._aead.encrypt(nonce, plain, None)

    def open(self, sealed: bytes) -> bytes:
        nonce = self._seq.to_bytes(12, "big")
        try:
            plain = self._aead.decrypt(nonce, sealed, None)
        except InvalidTag:
            raise ProtocolError(
                "a record failed authentication (altered, replayed or not from this session)"
            ) from None
        self._seq += 1
        return plain


@dataclass
class Session:
    send: Sealer
    recv: Sealer


def _proof(key: bytes, label: bytes, role: str, nc: bytes, ns: bytes) -> bytes:
    return hmac.new(key, label + role.encode() + nc + ns, hashlib.sha256).digest()


def _session(key: bytes, role: str, nc: bytes, ns: bytes, *, server: bool) -> Session:
    okm = HKDF(hashes.SHA256(), 2 * KEY_BYTES, nc + ns, SESSION_LABEL + role.encode()).derive(key)
    to_hub, to_client = Sealer(okm[:KEY_BYTES]), Sealer(okm[KEY_BYTES:])
    return Session(send=to_client, recv=to_hub) if server else Session(send=to_hub, recv=to_client)


# --- the handshake, client side ----------------------------------------------------------------------


class ClientHandshake:
    """`hello()` → send; `on_challenge(body)` checks the hub and returns the proof to send;
    `on_welcome(body)` returns the ids the role may send. `session` is set after the challenge."""

    def __init__(self, credential: Credential) -> None:
        self.credential = credential
        self.nc = secrets.token_bytes(NONCE_BYTES)
        self.session: Session | None = None

    def hello(self) -> bytes:
        role = self.credential.role.encode()
        return MAGIC + bytes([len(role)]) + role + self.nc

    def on_challenge(self, body: bytes) -> bytes:
        c = self.credential
        if len(body) != NONCE_BYTES + 32:
            raise HubAuthError(f"the CAN hub at {c.hub} answered {len(body)} bytes, not a challenge")
        ns, proof = body[:NONCE_BYTES], body[NONCE_BYTES:]
        if not hmac.compare_digest(proof, _proof(c.key, SERVER_LABEL, c.role, self.nc, ns)):
            raise HubAuthError(f"the CAN hub at {c.hub} could not prove it holds the {c.role} key")
        self.session = _session(c.key, c.role, self.nc, ns, server=False)
        return _proof(c.key, CLIENT_LABEL, c.role, self.nc, ns)

    def on_welcome(self, body: bytes) -> frozenset[int]:
        assert self.session is not None
        try:
            ids = json.loads(self.session.recv.open(body))["allowed"]
        except ProtocolError:
            raise HubAuthError(
                f"the CAN hub at {self.credential.hub} refused the {self.credential.role} key"
            ) from None
        except (ValueError, KeyError, TypeError):
            raise ProtocolError("the CAN hub's welcome is malformed") from None
        return frozenset(int(i) for i in ids)


# --- the handshake, hub side -------------------------------------------------------------------------


class ServerHandshake:
    """`on_hello(body)` → the challenge to send; `on_proof(body)` → the sealed welcome to send;
    then `role` and `session` are the peer's."""

    def __init__(self, keys: Mapping[str, bytes], allowed: Mapping[str, frozenset[int]]) -> None:
        self.keys, self.allowed = keys, allowed
        self.role = ""
        self.nc = self.ns = b""
        self.session: Session | None = None

    def on_hello(self, body: bytes) -> bytes:
        if not body.startswith(MAGIC) or len(body) < len(MAGIC) + 1:
            raise ProtocolError("not a CAN hub hello")
        n = body[len(MAGIC)]
        role_bytes, nc = body[len(MAGIC) + 1 : len(MAGIC) + 1 + n], body[len(MAGIC) + 1 + n :]
        role = role_bytes.decode(errors="replace")
        if len(role_bytes) != n or len(nc) != NONCE_BYTES or role not in self.keys:
            raise ProtocolError(f"hello for unknown role {role[:32]!r} or of bad length")
        self.role, self.nc, self.ns = role, nc, secrets.token_bytes(NONCE_BYTES)
        return self.ns + _proof(self.keys[role], SERVER_LABEL, role, nc, self.ns)

    def on_proof(self, body: bytes) -> bytes:
        key = self.keys[self.role]
        if not hmac.compare_digest(body, _proof(key, CLIENT_LABEL, self.role, self.nc, self.ns)):
            raise HubAuthError(f"a client could not prove it holds the {self.role} key")
        self.session = _session(key, self.role, self.nc, self.ns, server=True)
        return self.session.send.seal(json.dumps({"allowed": sorted(self.allowed[self.role])}).encode())


# --- frames ------------------------------------------------------------------------------------------


def encode_frame(msg: can.Message) -> bytes:
    flags = (
        (_EXT if msg.is_extended_id else 0)
        | (_RTR if msg.is_remote_frame else 0)
        | (_ERR if msg.is_error_frame else 0)
        | (_FD if msg.is_fd else 0)
        | (_BRS if msg.bitrate_switch else 0)
        | (_ESI if msg.error_state_indicator else 0)
    )
    return FRAME.pack(msg.timestamp, msg.arbitration_id, flags, msg.dlc) + bytes(msg.data)


def decode_frame(body: bytes) -> can.Message:
    if len(body) < FRAME.size:
        raise ProtocolError(f"a frame of {len(body)} bytes")
    timestamp, arbitration_id, flags, dlc = FRAME.unpack_from(body)
    data = body[FRAME.size :]
    fd, ext = bool(flags & _FD), bool(flags & _EXT)
    if len(data) > (64 if fd else 8) or arbitration_id > (0x1FFFFFFF if ext else 0x7FF):
        raise ProtocolError(f"a frame with id 0x{arbitration_id:x} and {len(data)} data bytes")
    return can.Message(
        timestamp=timestamp, arbitration_id=arbitration_id, is_extended_id=ext,
        is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR), is_fd=fd,
        bitrate_switch=bool(flags & _BRS), error_state_indicator=bool(flags & _ESI),
        dlc=dlc if flags & _RTR else len(data), data=data,
    )  # fmt: skip
