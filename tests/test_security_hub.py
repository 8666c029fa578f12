"""The CAN hub attacked from outside (issue 23, item 1): a squatter on its port, a fake hub, a relay in
the middle, a wrong key, a role sending another role's frames, half-sent handshakes — each against the
real hub process (`python -m seod_drivers.can_hub`), seod, seo-plant and seo-run.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from seod_drivers.can_hub import HANDSHAKE_TIMEOUT_S, CanHub, parse_address
from seod_drivers.can_hub_protocol import (
    CREDENTIAL_ENV,
    MAGIC,
    Credential,
    CredentialError,
    HubAuthError,
    load_credential,
    new_key,
    split_record,
    write_credential,
)
from seod_tools import run as run_cli
from seod_tools.testbed import config_tree

BIN = Path(sys.executable).parent
ACTUATOR, RADAR_OBJECT = 512, 1547  # config/seod.dbc: ActuatorCommand (SEOD), RadarObject (RADAR)


def frame(arbitration_id: int, payload: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=payload, is_extended_id=False)


class FakeHub:
    """A listener on the hub's address that is not the hub: it keeps every byte a client sends and
    answers a hello with `answer` (random bytes shaped like a challenge) or nothing at all."""

    def __init__(self, answer: bytes | None) -> None:
        self.answer = answer
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.address = f"tcp/127.0.0.1:{self.sock.getsockname()[1]}"
        self.received: list[bytes] = []
        self.closed = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        conn, _ = self.sock.accept()
        data = bytearray()
        with conn:
            conn.settimeout(20)
            while chunk := conn.recv(4096):
                data += chunk
                if self.answer is not None and split_record(bytearray(data)) is not None:
                    conn.sendall(len(self.answer).to_bytes(2, "big") + self.answer)
                    self.answer = None
        self.received.append(bytes(data))
        self.closed.set()

    def credential(self, directory: Path, role: str) -> tuple[Path, bytes]:
        key = new_key()
        return write_credential(directory / f"{role}.credential", Credential(role, self.address, key)), key


def only_a_hello(received: bytes, role: str, key: bytes) -> None:
    buffer = bytearray(received)
    hello = split_record(buffer)
    assert (
        hello is not None
        and hello.startswith(MAGIC)
        and hello[len(MAGIC) + 1 :][: len(role)] == role.encode()
    )
    assert not buffer, f"the client sent {len(buffer)} more bytes to a hub that proved nothing"
    assert key not in received and key.hex().encode() not in received


def test_a_client_sends_a_fake_hub_nothing_but_its_hello(tmp_path: Path) -> None:
    fake = FakeHub(answer=os.urandom(64))
    path, key = fake.credential(tmp_path, "seod")
    from seod_drivers.can_bus import HubBus

    with pytest.raises(HubAuthError, match="could not prove it holds the seod key"):
        HubBus(path)
    assert fake.closed.wait(5)
    only_a_hello(fake.received[0], "seod", key)


def test_a_silent_fake_hub_is_a_timeout_not_a_hang(tmp_path: Path) -> None:
    fake = FakeHub(answer=None)
    path, key = fake.credential(tmp_path, "plant")
    from seod_drivers.can_bus import HubBus

    start = time.monotonic()
    with pytest.raises(can.CanError, match="sent nothing in time"):
        HubBus(path, timeout_s=0.5)
    assert time.monotonic() - start < 3
    assert fake.closed.wait(5)
    only_a_hello(fake.received[0], "plant", key)


@pytest.mark.parametrize("program", ["seo-plant", "seod"])
def test_seod_and_the_plant_refuse_a_fake_hub(program: str, tmp_path: Path) -> None:
    fake = FakeHub(answer=os.urandom(64))
    role = "plant" if program == "seo-plant" else "seod"
    path, key = fake.credential(tmp_path, role)
    config, _ = config_tree(tmp_path)
    argv = {
        "seo-plant": [str(BIN / "seo-plant"), "--config", str(config), "--no-zenoh", "--duration-s", "2"],
        "seod": [str(BIN / "seod"), "--config", str(config), "--no-offload", "--duration-s", "2"],
    }[program]
    done = subprocess.run(
        argv, env={**os.environ, CREDENTIAL_ENV: str(path)}, capture_output=True, text=True, timeout=60
    )
    assert done.returncode != 0
    assert f"could not prove it holds the {role} key" in done.stderr, done.stderr[-2000:]
    assert fake.closed.wait(5)
    only_a_hello(fake.received[0], role, key)


def test_seo_run_stops_when_the_hub_cannot_bind_its_port(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The red-team squat: another process listens on the hub's port first. seo-run now stops with the
    reason, and no client ever reaches the squatter (seod and the plant were never started)."""
    squatter = socket.create_server(("127.0.0.1", 0))
    squatter.setblocking(False)
    port = squatter.getsockname()[1]
    config, _ = config_tree(tmp_path, can={"interface": "remote", "channel": f"tcp/127.0.0.1:{port}"})
    out = tmp_path / "out"
    try:
        assert run_cli.main(["--config", str(config), "--out", str(out), "--duration-s", "10"]) == 1
        err = capsys.readouterr().err
        assert "the CAN hub did not start" in err and "address already in use" in err.lower(), err
        assert not (out / "logs" / "seod.log").exists() and not (out / "logs" / "seo-plant.log").exists()
        with pytest.raises(BlockingIOError):
            squatter.accept()
    finally:
        squatter.close()


def children(pid: int) -> list[int]:
    """Children of every thread of `pid` (a child started from another thread is listed under it)."""
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            found += [int(c) for c in (task / "children").read_text().split()]
    return found


def proc_env(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(item.decode(errors="replace").partition("=")[::2] for item in raw if item)


@pytest.mark.integration
def test_seo_run_hands_each_role_its_own_file_and_stops_when_the_hub_dies(tmp_path: Path) -> None:
    config, _ = config_tree(tmp_path)
    env = {**os.environ, CREDENTIAL_ENV: "/nonexistent/inherited"}  # never passed on to a child
    proc = subprocess.Popen(
        [str(BIN / "seo-run"), "--config", str(config), "--out", str(tmp_path / "out"), "--duration-s", "40"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = ""
        while "running" not in line:
            line = proc.stdout.readline()
            assert line, proc.stderr.read() if proc.stderr else ""
        by_name: dict[str, int] = {}
        wanted = {"seod_drivers.can_hub", "seo-edge", "seo-plant", "seod"}
        deadline = time.monotonic() + 5.0
        while set(by_name) != wanted and time.monotonic() < deadline:  # once seo-plant was missing
            for child in children(proc.pid):
                cmdline = Path(f"/proc/{child}/cmdline").read_bytes().decode(errors="replace")
                for name in ("seod_drivers.can_hub", "seo-edge", "seo-plant", "bin/seod\0"):
                    if name in cmdline:
                        by_name[name.strip("\0").removeprefix("bin/")] = child
            time.sleep(0.05)
        assert set(by_name) == wanted, by_name
        envs = {name: proc_env(pid) for name, pid in by_name.items()}
        assert CREDENTIAL_ENV not in envs["seo-edge"] and CREDENTIAL_ENV not in envs["seod_drivers.can_hub"]
        seod_cred = load_credential(Path(envs["seod"][CREDENTIAL_ENV]))
        plant_cred = load_credential(Path(envs["seo-plant"][CREDENTIAL_ENV]))
        assert (seod_cred.role, plant_cred.role) == ("seod", "plant") and seod_cred.key != plant_cred.key
        for name, variables in envs.items():  # the secrets live in 0600 files, not in anyone's environment
            text = "\n".join(variables.values())
            assert seod_cred.key.hex() not in text and plant_cred.key.hex() not in text, name
        os.kill(by_name["seod_drivers.can_hub"], signal.SIGKILL)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:  # Ctrl-C: seo-run stops its children (a SIGKILL would orphan them)
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 1
    assert "can-hub exited with code -9" in err, err[-2000:]


# --- against the real hub process -------------------------------------------------------------------


@pytest.fixture
def tcp_hub() -> Iterator[CanHub]:
    hub = CanHub(listen="tcp/127.0.0.1:0").start()
    try:
        yield hub
    finally:
        hub.stop()


def test_each_role_sends_only_its_own_frames(hub: CanHub) -> None:
    seod, plant, monitor = hub.bus("seod"), hub.bus("plant"), hub.bus("monitor")
    try:
        plant.send(frame(ACTUATOR, b"\x7f" * 8))  # a plant "steering left, full throttle"
        monitor.send(frame(ACTUATOR))
        seod.send(frame(RADAR_OBJECT))  # seod inventing an obstacle
        plant.send(frame(0x7FF))  # an id nobody sends
        plant.send(frame(RADAR_OBJECT, b"\x01" * 8))
        seod.send(frame(ACTUATOR, b"\x02" * 8))
        got_seod, got_plant = seod.recv(2.0), plant.recv(2.0)
        assert (
            got_seod is not None and got_seod.arbitration_id == RADAR_OBJECT and got_seod.data == b"\x01" * 8
        )
        assert (
            got_plant is not None and got_plant.arbitration_id == ACTUATOR and got_plant.data == b"\x02" * 8
        )
        assert seod.recv(0.3) is None and plant.recv(0.1) is None
        monitor_got = [monitor.recv(1.0), monitor.recv(1.0)]
        assert sorted(m.arbitration_id for m in monitor_got if m is not None) == [ACTUATOR, RADAR_OBJECT]
    finally:
        for bus in (seod, plant, monitor):
            bus.shutdown()
    hub.stop(remove=False)
    log = hub.log_path.read_text()
    assert (
        "refused ActuatorCommand from role plant" in log
        and "refused ActuatorCommand from role monitor" in log
    )
    assert "refused RadarObject from role seod" in log and "refused 0x7ff from role plant" in log


def test_a_wrong_key_gets_no_session(hub: CanHub, tmp_path: Path) -> None:
    from seod_drivers.can_bus import HubBus

    real = load_credential(hub.credential("seod"))
    forged = write_credential(tmp_path / "forged", Credential("seod", real.hub, new_key()))
    with pytest.raises(HubAuthError):
        HubBus(forged)
    other_role = write_credential(
        tmp_path / "other", Credential("plant", real.hub, real.key)
    )  # seod's key as plant
    with pytest.raises(HubAuthError):
        HubBus(other_role)


def test_credential_files_must_be_private(hub: CanHub, tmp_path: Path) -> None:
    path = tmp_path / "copy"
    path.write_text(hub.credential("seod").read_text())
    path.chmod(0o644)
    with pytest.raises(CredentialError, match="mode 0644"):
        load_credential(path)
    assert oct(hub.credential("plant").stat().st_mode & 0o777) == "0o600"
    assert oct(hub.directory.stat().st_mode & 0o777) == "0o700"


def test_the_hub_binds_only_private_sockets_and_loopback(tmp_path: Path) -> None:
    def start(listen: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen([sys.executable, "-m", "seod_drivers.can_hub", "--listen", listen],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        assert proc.stdin is not None
        proc.stdin.write(json.dumps({"version": 1, "roles": {"seod": new_key().hex()}}))
        proc.stdin.close()
        return proc

    def result(proc: subprocess.Popen[str]) -> tuple[int, str]:
        assert proc.stderr is not None and proc.stdout is not None
        err = proc.stderr.read()  # the hub exits at once: its few lines fit any pipe
        proc.stdout.close()
        proc.stderr.close()
        return proc.wait(timeout=30), err

    shared = tmp_path / "shared"
    shared.mkdir(mode=0o755)
    shared.chmod(0o755)
    started = start(f"unix:{shared / 'hub.sock'}"), start("tcp/0.0.0.0:0")  # both at once: independent
    (refused, refused_err), (wildcard, wildcard_err) = (result(p) for p in started)
    assert refused == 2 and "expected a directory of uid" in refused_err
    assert wildcard == 2 and "loopback" in wildcard_err
    with pytest.raises(ValueError, match="loopback"):
        parse_address("tcp/10.0.0.1:5")


class Relay:
    """A man in the middle that passes the handshake through, then replays the client's first frame
    record and forwards an altered copy of the second."""

    def __init__(self, target: str) -> None:
        _, host, port = parse_address(target)
        self.target = (host, port)
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.address = f"tcp/127.0.0.1:{self.sock.getsockname()[1]}"
        self.hub_closed = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        client, _ = self.sock.accept()
        upstream = socket.create_connection(self.target)

        def down() -> None:
            while data := upstream.recv(4096):
                client.sendall(data)
            self.hub_closed.set()

        threading.Thread(target=down, daemon=True).start()
        buffer, count = bytearray(), 0
        while data := client.recv(4096):
            buffer += data
            while (body := split_record(buffer)) is not None:
                rec = len(body).to_bytes(2, "big") + body
                count += 1
                upstream.sendall(rec)
                if count == 3:  # the first sealed frame: sent again
                    upstream.sendall(rec)


def test_a_relay_in_the_middle_cannot_replay_or_alter_frames(tcp_hub: CanHub, tmp_path: Path) -> None:
    from seod_drivers.can_bus import HubBus

    relay = Relay(tcp_hub.address)
    real = load_credential(tcp_hub.credential("seod"))
    via_relay = write_credential(tmp_path / "relayed", Credential("seod", relay.address, real.key))
    plant = tcp_hub.bus("plant")
    seod = HubBus(via_relay)  # the handshake passes through: the relay has no key, so it learns none
    try:
        seod.send(frame(ACTUATOR, b"\x05" * 8))
        got = plant.recv(2.0)
        assert got is not None and got.data == b"\x05" * 8
        assert plant.recv(0.5) is None, "the replayed record was delivered"
        assert relay.hub_closed.wait(5), "the hub kept a connection whose records fail authentication"
    finally:
        seod.shutdown()
        plant.shutdown()
    tcp_hub.stop(remove=False)
    assert "failed authentication" in tcp_hub.log_path.read_text()


def threads_of(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("Threads:"):
            return int(line.split()[1])
    raise AssertionError("no Threads line")


def test_half_sent_handshakes_time_out_on_one_thread(tcp_hub: CanHub) -> None:
    """The red-team run kept 300 half-sent requests open (250+ threads) on python-can-remote's hub."""
    _, host, port = parse_address(tcp_hub.address)
    assert tcp_hub.process is not None
    stalled: list[socket.socket] = []
    for k in range(300):
        s = socket.create_connection((host, port))
        s.sendall(b"\x00" if k % 2 else b"\x00\x30SEODCAN1")  # half a length / half a hello
        stalled.append(s)
    assert threads_of(tcp_hub.process.pid) <= 2
    start = time.monotonic()
    bus = tcp_hub.bus("seod")  # an honest client still gets in
    bus.shutdown()
    for s in stalled:
        s.settimeout(HANDSHAKE_TIMEOUT_S + 3)
        with contextlib.suppress(ConnectionResetError):  # closed with our half record unread: a reset
            assert s.recv(1) == b""  # closed by the hub
        s.close()
    assert time.monotonic() - start < HANDSHAKE_TIMEOUT_S + 3


def test_the_hub_carries_can_fd_frames(hub: CanHub) -> None:
    """The frame path is generic (issue 21 brings CAN FD with SecOC): 64 data bytes, FD and BRS flags."""
    seod, plant = hub.bus("seod"), hub.bus("plant")
    try:
        payload = bytes(range(64))
        plant.send(can.Message(arbitration_id=RADAR_OBJECT, data=payload, is_extended_id=False, is_fd=True,
                               bitrate_switch=True))  # fmt: skip
        got = seod.recv(2.0)
    finally:
        seod.shutdown()
        plant.shutdown()
    assert (
        got is not None and got.is_fd and got.bitrate_switch and bytes(got.data) == payload and got.dlc == 64
    )
