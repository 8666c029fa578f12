"""systemd integration: sd_notify messages on a real notify socket, and the unit files."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from seod.service import ServiceNotifier

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def notify_socket(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[socket.socket]:
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    monkeypatch.setenv("WATCHDOG_USEC", "200000")
    yield sock
    sock.close()


def test_ready_watchdog_status_stopping_reach_the_socket(notify_socket: socket.socket) -> None:
    notifier = ServiceNotifier()  # after the environment is set: it connects at construction
    assert notifier.watchdog_interval_s == pytest.approx(0.1)
    notifier.ready("running")
    assert notify_socket.recv(1024).decode().splitlines() == ["READY=1", "STATUS=running"]
    assert notifier.watchdog(10.0) is True
    assert notify_socket.recv(1024) == b"WATCHDOG=1"
    assert notifier.watchdog(10.05) is False  # not due yet: half of WATCHDOG_USEC
    assert notifier.watchdog(10.2) is True
    assert notify_socket.recv(1024) == b"WATCHDOG=1"
    notifier.stopping()
    assert notify_socket.recv(1024) == b"STOPPING=1"


def test_non_ascii_status_is_sent_as_utf8(notify_socket: socket.socket) -> None:
    ServiceNotifier().ready("τ = 20 ms")
    assert notify_socket.recv(1024).decode("utf-8").splitlines() == ["READY=1", "STATUS=τ = 20 ms"]


def test_a_reader_that_stops_reading_never_blocks_the_sender(notify_socket: socket.socket) -> None:
    notifier = ServiceNotifier()

    def flood() -> None:
        for i in range(20_000):  # far beyond a datagram socket's buffer
            notifier.watchdog(float(i))

    sender = threading.Thread(target=flood, daemon=True)
    sender.start()
    sender.join(10.0)
    assert not sender.is_alive(), "the notifier blocked on a full socket"
    assert notify_socket.recv(1024) == b"WATCHDOG=1"


def test_without_notify_socket_every_call_is_a_no_op(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = ServiceNotifier()
    notifier.ready()
    assert notifier.watchdog(0.0) is True  # sent to nowhere, but the loop's bookkeeping still runs


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here")
@pytest.mark.parametrize("unit", ["seod.service", "seo-edge.service"])
def test_unit_files_verify(unit: str, tmp_path: Path) -> None:
    # ExecStart must exist for `verify`: point it at this environment's console scripts.
    text = (
        (ROOT / "systemd" / unit).read_text().replace("/opt/seod/.venv/bin", str(Path(sys.executable).parent))
    )
    (tmp_path / unit).write_text(text)
    result = subprocess.run(
        ["systemd-analyze", "verify", str(tmp_path / unit)],
        capture_output=True,
        text=True,
        env={**os.environ, "SYSTEMD_LOG_LEVEL": "warning"},
        check=False,
    )
    problems = [line for line in result.stderr.splitlines() if unit in line]
    assert result.returncode == 0 and not problems, result.stderr
    for key in (
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
    ):
        assert key in text, key
