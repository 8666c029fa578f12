"""The CAN hub for benches and tests: a bus across processes that only its own run can use.

    with CanHub() as hub:                          # AF_UNIX socket in a fresh 0700 directory, fresh keys
        bus = hub.bus("seod")                      # seod_drivers.can_bus.HubBus, role seod
        env = hub.env("plant")                     # {"SEOD_CAN_CREDENTIAL": <the plant's 0600 file>}

``python -m seod_drivers.can_hub --listen unix:DIR/hub.sock | tcp/127.0.0.1:0`` reads every role's key on
its stdin (never argv or the environment: both readable by others in /proc), binds — a unix socket only in
a directory of ours with mode 0700, a TCP port only on a loopback IP literal, port 0 = chosen now — and
reports ``{"event": "listening", "hub": ADDRESS}`` on stdout; a failure to bind is one line on stderr and
exit 2. Clients (seod_drivers.can_bus) and hub prove to each other that they hold the role's key before
any frame moves (seod_drivers.can_hub_protocol: mutual HMAC challenge, then sealed records); the hub
forwards a frame only when the DBC names the sender's role as its sender (`ROLE_SENDERS`) and drops,
counts and logs any other by its DBC name. One thread (asyncio): a client that stalls mid-handshake is
dropped after `HANDSHAKE_TIMEOUT_S`, at most `MAX_PENDING` handshakes (a new one closes the oldest: an
honest handshake takes well under a millisecond) and `MAX_CLIENTS` clients at once,
and a client that does not read is disconnected when `MAX_BUFFERED` bytes wait for it.

This replaces python-can-remote's hub, which authenticates nobody and sends its URL token in clear to
whoever listens on its fixed port. A real vehicle uses SocketCAN, where the kernel's permissions on the
interface decide who may send.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import selectors
import shutil
import socket
import stat
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from seod_drivers.can_hub_protocol import (
    CREDENTIAL_ENV,
    LENGTH,
    MAX_RECORD,
    ROLE_SENDERS,
    Credential,
    ProtocolError,
    ServerHandshake,
    Session,
    allowed_ids,
    check_role,
    decode_frame,
    encode_frame,
    new_key,
    parse_key,
    record,
    write_credential,
)

HANDSHAKE_TIMEOUT_S = 2.0
MAX_PENDING = 32
MAX_CLIENTS = 16
MAX_BUFFERED = 1 << 20

log = logging.getLogger(__name__)


class HubError(RuntimeError):
    """The hub could not start (its reason attached)."""


def parse_address(address: str) -> tuple[str, str, int]:
    """(`unix`, path, 0) or (`tcp`, host, port) of a hub address; ValueError unless loopback / unix."""
    from seod.endpoints import EndpointError, require_loopback

    if address.startswith("unix:"):
        path = address[len("unix:") :]
        if not os.path.isabs(path):
            raise ValueError(f"CAN hub address {address!r}: expected unix:/ABSOLUTE/PATH")
        return "unix", path, 0
    try:
        locator = require_loopback(address)
    except EndpointError as exc:
        raise ValueError(f"CAN hub address: {exc}") from None
    if locator.protocol != "tcp":
        raise ValueError(f"CAN hub address {address!r}: expected unix:PATH or tcp/127.0.0.1:PORT")
    return "tcp", locator.host, locator.port


def check_private_dir(path: Path) -> None:
    """ValueError unless `path` is a directory of ours that nobody else can enter (0700)."""
    info = os.lstat(path)
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or info.st_mode & 0o077:
        raise ValueError(
            f"CAN hub socket directory {path}: mode {stat.S_IMODE(info.st_mode):04o}, uid {info.st_uid};"
            f" expected a directory of uid {os.getuid()} with mode 0700"
        )


class HubServer:
    def __init__(
        self, keys: Mapping[str, bytes], allowed: Mapping[str, frozenset[int]], names: Mapping[int, str]
    ) -> None:
        self.keys, self.allowed, self.names = keys, allowed, names
        self.clients: dict[asyncio.StreamWriter, Session] = {}
        self.pending: dict[asyncio.StreamWriter, None] = {}  # oldest first
        self.refused: Counter[str] = Counter()

    async def handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if len(self.clients) >= MAX_CLIENTS:
            self.refused["client_limit"] += 1
            writer.close()
            return
        if len(self.pending) >= MAX_PENDING:
            self.refused["pending_limit"] += 1
            oldest = next(iter(self.pending))
            del self.pending[oldest]
            oldest.close()
        self.pending[writer] = None
        role = "?"
        try:
            try:
                shake = ServerHandshake(self.keys, self.allowed)
                session = await asyncio.wait_for(self._handshake(shake, reader, writer), HANDSHAKE_TIMEOUT_S)
                role = shake.role
            finally:
                self.pending.pop(writer, None)
            self.clients[writer] = session
            log.info("a %s client joined (%d clients)", role, len(self.clients))
            while True:
                self._forward(
                    role, session, decode_frame(session.recv.open(await _read_record(reader))), writer
                )
        except TimeoutError:
            self.refused["handshake_timeout"] += 1
            log.warning("dropped a client that did not finish its handshake within %g s", HANDSHAKE_TIMEOUT_S)
        except ProtocolError as exc:
            self.refused["protocol"] += 1
            log.warning("closed a %s connection: %s", role, exc)
        except (asyncio.IncompleteReadError, ConnectionError):
            pass
        finally:
            self.clients.pop(writer, None)
            writer.close()

    async def _handshake(
        self, shake: ServerHandshake, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> Session:
        writer.write(record(shake.on_hello(await _read_record(reader))))
        writer.write(record(shake.on_proof(await _read_record(reader))))
        await writer.drain()
        assert shake.session is not None
        return shake.session

    def _forward(self, role: str, _session: Session, msg: Any, sender: asyncio.StreamWriter) -> None:
        if msg.arbitration_id not in self.allowed[role] or msg.is_error_frame or msg.is_remote_frame:
            name = self.names.get(msg.arbitration_id, f"0x{msg.arbitration_id:x}")
            self.refused[f"{role}:{name}"] += 1
            if (
                self.refused[f"{role}:{name}"] in (1, 10, 100, 1000)
                or self.refused[f"{role}:{name}"] % 10000 == 0
            ):
                log.warning("refused %s from role %s (not its sender in the DBC; %d so far)", name, role,
                            self.refused[f"{role}:{name}"])  # fmt: skip
            return
        frame = encode_frame(msg)
        for writer, session in list(self.clients.items()):
            if writer is sender:
                continue
            if writer.transport.get_write_buffer_size() > MAX_BUFFERED:
                log.warning("disconnected a client that reads nothing (%d bytes waiting)", MAX_BUFFERED)
                self.clients.pop(writer, None)
                writer.close()
                continue
            writer.write(record(session.send.seal(frame)))


async def _read_record(reader: asyncio.StreamReader) -> bytes:
    (n,) = LENGTH.unpack(await reader.readexactly(LENGTH.size))
    if n > MAX_RECORD:
        raise ProtocolError(f"record of {n} bytes announced (at most {MAX_RECORD})")
    return await reader.readexactly(n)


def read_keys(text: str) -> dict[str, bytes]:
    """The hub's stdin: ``{"version": 1, "roles": {ROLE: HEX}}``."""
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"keys on stdin: not JSON ({exc})") from None
    roles = data.get("roles") if isinstance(data, dict) else None
    if not isinstance(roles, dict) or not roles:
        raise ValueError('keys on stdin: expected {"version": 1, "roles": {ROLE: KEY}}')
    return {check_role(str(r)): parse_key(k, f"keys on stdin, role {r}") for r, k in roles.items()}


async def serve(address: str, keys: Mapping[str, bytes], dbc: Path | list[Path], ready: IO[str]) -> None:
    """Bind `address`, report it on `ready`, serve until cancelled. Several DBCs (an ARS 408 beside
    seod's frames) are merged: a role may send what any of them gives its nodes."""
    import cantools

    dbcs = dbc if isinstance(dbc, list) else [dbc]
    db = cantools.database.load_file(str(dbcs[0]))
    if not isinstance(db, cantools.database.can.Database):
        raise ValueError(f"{dbcs[0]}: not a CAN database")
    for extra in dbcs[1:]:
        db.add_dbc_file(str(extra))
    hub = HubServer(keys, {r: allowed_ids(db, r) for r in keys}, {m.frame_id: m.name for m in db.messages})
    kind, host, port = parse_address(address)
    if kind == "unix":
        check_private_dir(Path(host).parent)
        server = await asyncio.start_unix_server(hub.handle, path=host)
        os.chmod(host, 0o600)
        actual = address
    else:
        server = await asyncio.start_server(hub.handle, host=host, port=port, reuse_port=False)
        bound = server.sockets[0].getsockname()
        actual = f"tcp/{host}:{bound[1]}" if ":" not in host else f"tcp/[{host}]:{bound[1]}"
    ready.write(json.dumps({"event": "listening", "hub": actual}) + "\n")
    ready.flush()
    async with server:
        await server.serve_forever()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m seod_drivers.can_hub", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--listen", required=True, help="unix:/DIR/hub.sock (DIR 0700) or tcp/127.0.0.1:PORT (0: any)"
    )
    parser.add_argument(
        "--dbc", type=Path, action="append", default=None, help="who sends what (repeatable; default: config/seod.dbc)"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="can-hub %(levelname)s: %(message)s")
    from seod import resources

    try:
        keys = read_keys(sys.stdin.read(65536))
        asyncio.run(serve(args.listen, keys, args.dbc or [resources.dbc()], sys.stdout))
    except KeyboardInterrupt:
        return 0
    except (ValueError, OSError) as exc:
        print(f"can-hub: cannot serve {args.listen}: {exc}", file=sys.stderr)
        return 2
    return 0


class CanHub:
    """Starts the hub as a child process with fresh keys and writes one 0600 credential per role."""

    def __init__(
        self,
        listen: str = "unix",
        roles: tuple[str, ...] = tuple(ROLE_SENDERS),
        directory: Path | None = None,
        dbc: Path | list[Path] | None = None,
        startup_timeout_s: float = 10.0,
        log_path: Path | None = None,
    ) -> None:
        self.listen = listen
        self.roles = tuple(check_role(r) for r in roles)
        self.dbc = dbc
        self.startup_timeout_s = startup_timeout_s
        self._own_dir = directory is None
        self.directory = directory or Path(tempfile.mkdtemp(prefix="seod-can-"))  # 0700
        check_private_dir(self.directory)
        self.log_path = log_path or self.directory / "hub.log"
        self.address = ""
        self.process: subprocess.Popen[bytes] | None = None
        self._keys = {r: new_key() for r in self.roles}

    def command(self) -> list[str]:
        listen = f"unix:{self.directory / 'hub.sock'}" if self.listen == "unix" else self.listen
        cmd = [sys.executable, "-m", "seod_drivers.can_hub", "--listen", listen]
        dbcs = self.dbc if isinstance(self.dbc, list) else [self.dbc] if self.dbc else []
        return cmd + [a for d in dbcs for a in ("--dbc", str(d))]

    def start(self) -> CanHub:
        with open(self.log_path, "ab") as err:
            env = {k: v for k, v in os.environ.items() if k != CREDENTIAL_ENV}  # the hub needs none
            self.process = subprocess.Popen(
                self.command(),
                env=env,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=err,
                start_new_session=True,
            )
        assert self.process.stdin is not None and self.process.stdout is not None
        keys = {"version": 1, "roles": {r: k.hex() for r, k in self._keys.items()}}
        try:
            self.process.stdin.write(json.dumps(keys).encode())
            self.process.stdin.close()
        except BrokenPipeError:
            pass
        line = _readline(self.process.stdout, self.startup_timeout_s)
        try:
            self.address = str(json.loads(line)["hub"])
        except (ValueError, KeyError, TypeError):
            self.stop(remove=False)
            reason = self.log_path.read_text(errors="replace").strip().splitlines()[-1:] or [
                "no reason given"
            ]
            raise HubError(f"the CAN hub did not start: {reason[0]}") from None
        for role, key in self._keys.items():
            write_credential(self.credential(role), Credential(role, self.address, key))
        return self

    def credential(self, role: str) -> Path:
        return self.directory / f"{check_role(role)}.credential"

    def env(self, role: str) -> dict[str, str]:
        return {CREDENTIAL_ENV: str(self.credential(role))}

    def bus(self, role: str) -> Any:
        from seod_drivers.can_bus import HubBus

        return HubBus(self.credential(role))

    def stop(self, remove: bool = True) -> None:
        if self.process is not None:
            if self.process.poll() is None:
                self.process.terminate()
                try:
                    self.process.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.process.kill()
                    self.process.wait()
            if self.process.stdout:
                self.process.stdout.close()
            self.process = None
        if remove and self._own_dir:
            shutil.rmtree(self.directory, ignore_errors=True)

    def __enter__(self) -> CanHub:
        return self.start()

    def __exit__(self, *exc: object | TracebackType) -> None:
        self.stop()


def _readline(stream: IO[bytes], timeout_s: float) -> str:
    """One line from a child's pipe, or "" at EOF or after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    buf = b""
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        while b"\n" not in buf and time.monotonic() < deadline:
            if not sel.select(max(0.0, deadline - time.monotonic())):
                break
            chunk = os.read(stream.fileno(), 4096)
            if not chunk:
                break
            buf += chunk
    return buf.decode(errors="replace")


def connect(address: str, timeout_s: float) -> socket.socket:
    """A stream socket to the hub at `address` (unix or loopback TCP)."""
    kind, host, port = parse_address(address)
    if kind == "unix":
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(timeout_s)
        try:
            sock.connect(host)
        except OSError:
            sock.close()
            raise
        return sock
    sock = socket.create_connection((host, port), timeout=timeout_s)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


if __name__ == "__main__":
    raise SystemExit(main())
