"""Issue 13, nothing lost: seod and seo-record stopped by signals (also during start-up), a close that
hangs, restarts — real processes, real files read back."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from seod_drivers.recording import RecordingReader
from seod_tools.startup import CLOSE_TIMEOUT_S, prepare_run_dir

from seod.adapters.rrd_reader import entity_paths

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
INPROCESS = ROOT / "config" / "inprocess.yaml"


def seod(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [str(BIN / "seod"), "--config", str(INPROCESS), "--no-offload", "-q", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )


def catches(pid: int, signum: int) -> bool:
    """Whether process `pid` has a handler for `signum`: its SigCgt mask in /proc (Linux)."""
    status = Path(f"/proc/{pid}/status").read_text()
    mask = next(line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:"))
    return bool(int(mask, 16) >> (signum - 1) & 1)


def wait_until_it_catches(process: subprocess.Popen[bytes], signum: int, timeout_s: float = 30.0) -> None:
    # Before seod's first line runs, the interpreter is starting and the kernel's default action (die)
    # applies to any program: "during start-up" begins when its handler is in place, seen from outside.
    deadline = time.monotonic() + timeout_s
    while not catches(process.pid, signum):
        assert process.poll() is None, "seod exited before it installed its SIGTERM handler"
        assert time.monotonic() < deadline, f"no SIGTERM handler after {timeout_s} s"
        time.sleep(0.002)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the handler mask in /proc (Linux)")
@pytest.mark.parametrize("after_s", [0.0, 0.25])
def test_sigterm_during_start_up_exits_cleanly_with_summary_and_recording(
    tmp_path: Path, after_s: float
) -> None:
    runs = tmp_path / "runs"
    process = seod("--runs-dir", str(runs))
    wait_until_it_catches(process, signal.SIGTERM)
    time.sleep(after_s)  # at once (the heavy imports are still running), and in a later start-up step
    process.send_signal(signal.SIGTERM)
    out, _ = process.communicate(timeout=60)
    assert process.returncode == 0, out.decode()
    summary = json.loads((runs / "latest" / "summary.json").read_text())
    assert summary["ticks"] == 0 or "energy_j" in summary  # stopped in start-up, or at its first tick
    rrd = runs / "latest" / "run.rrd"
    assert rrd.stat().st_size > 0 and "/events" in entity_paths(rrd)


def test_the_summary_is_written_before_a_close_that_hangs(tmp_path: Path) -> None:
    summary_path = tmp_path / "summary.json"
    # A driver whose close never returns (a bus that hangs): injected at the only seam there is.
    script = textwrap.dedent(
        f"""
        import sys, time
        import seod.daemon
        seod.daemon.Seod.close = lambda self: time.sleep(600)
        from seod_tools.daemon import main
        sys.exit(main(["--config", {str(INPROCESS)!r}, "--no-offload", "--duration-s", "0.5",
                       "--summary-json", {str(summary_path)!r}, "-q"]))
        """
    )
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - started
    assert result.returncode == 0, result.stderr
    summary = json.loads(summary_path.read_text())
    assert summary["ticks"] > 0 and "energy_j" in summary
    assert summary["close_timed_out"] == "the daemon"
    assert "did not finish within" in result.stderr
    assert elapsed < 60 + CLOSE_TIMEOUT_S  # it did not wait for the 600 s close


def test_each_run_keeps_its_own_recording_and_summary(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    for _ in range(2):
        process = seod("--runs-dir", str(runs), "--duration-s", "0.3")
        out, _ = process.communicate(timeout=120)
        assert process.returncode == 0, out.decode()
    dirs = sorted(p for p in runs.iterdir() if not p.is_symlink())
    assert len(dirs) == 2
    for d in dirs:
        assert json.loads((d / "summary.json").read_text())["run"] == d.name
        assert (d / "run.rrd").stat().st_size > 0
    assert (runs / "latest").resolve() == dirs[-1].resolve()


def test_retention_keeps_the_newest_runs_only(tmp_path: Path) -> None:
    names = [f"2026121{d}T120000Z-{100 + d}" for d in range(6)]
    for name in names[:5]:
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text("{}")
    (tmp_path / "notes").mkdir()  # not a run directory: left alone
    prepare_run_dir(tmp_path, 3, names[5])
    left = sorted(p.name for p in tmp_path.iterdir() if not p.is_symlink())
    assert left == [*names[3:], "notes"]
    assert os.readlink(tmp_path / "latest") == names[5]


def test_seo_record_finishes_its_files_on_sigterm(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    process = subprocess.Popen(
        [str(BIN / "seo-record"), "--scenario", "straight_2", "--out", str(out), "--pace", "realtime"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 60
    while not ((out / "can.log").exists() and (out / "can.log").stat().st_size > 4096):
        assert time.monotonic() < deadline and process.poll() is None, "seo-record did not start"
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=30)
    assert process.returncode == 0, stderr.decode()
    assert json.loads(stdout)["interrupted"] is True
    reader = RecordingReader(out)
    meta = reader.meta()
    assert meta["result"]["interrupted"] is True and meta["pace"] == "realtime"
    assert not meta["result"]["finished"]
    for stream in ("camera", "lidar", "truth"):
        result = reader.sensors(stream)
        assert result.damage is None, result.damage  # the MCAP has its footer
        assert len(result.frames) == meta["counts"][stream]
    messages, damage = reader.can_messages()
    assert damage is None and len(messages) == meta["counts"]["can_frames"]  # the tail was flushed


def test_seo_record_realtime_pace_takes_the_drive_s_time(tmp_path: Path) -> None:
    started = time.monotonic()
    result = subprocess.run(
        [
            str(BIN / "seo-record"),
            "--scenario",
            "straight_2",
            "--out",
            str(tmp_path / "rt"),
            "--pace",
            "realtime",
            "--duration-s",
            "1.0",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0  # a complete recording of a drive cut at --duration-s (it did not finish)
    assert json.loads(result.stdout)["finished"] is False
    assert json.loads(result.stdout)["t_s"] == pytest.approx(1.0)
    assert time.monotonic() - started >= 1.0  # a second of drive took at least a second


def notify_socket(tmp_path: Path) -> tuple[socket.socket, dict[str, str]]:
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(0.05)
    return sock, {**os.environ, "NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000"}


def messages_for(sock: socket.socket, seconds: float, until: str | None = None) -> list[str]:
    got: list[str] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and (until is None or not any(until in m for m in got)):
        with contextlib.suppress(TimeoutError):
            got += sock.recv(4096).decode().splitlines()
    return got


@pytest.mark.parametrize("opened", [True, False])
def test_the_start_gate_holds_the_first_tick_until_sigusr1(tmp_path: Path, opened: bool) -> None:
    sock, env = notify_socket(tmp_path)
    summary_path = tmp_path / "summary.json"
    process = subprocess.Popen(
        [str(BIN / "seod"), "--config", str(INPROCESS), "--no-offload", "-q", "--start-gate",
         "--summary-json", str(summary_path)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        ready = messages_for(sock, 60.0, until="READY=1")
        assert "READY=1" in ready and any("start gate" in m for m in ready), ready
        held = messages_for(sock, 0.8)  # at the gate: the watchdog is petted, no tick runs
        assert "WATCHDOG=1" in held and not any(m.startswith("STATUS=running") for m in held), held
        if opened:
            process.send_signal(signal.SIGUSR1)
            released = time.monotonic()
            assert any(m.startswith("STATUS=running") for m in messages_for(sock, 30.0, until="running"))
            time.sleep(0.5)
        process.send_signal(signal.SIGTERM)
        out, _ = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
        sock.close()
    assert process.returncode == 0, out.decode()
    summary = json.loads(summary_path.read_text())
    if opened:  # every tick ran after the gate opened: none in the 0.8 s held
        assert summary["ticks"] > 0 and summary["run_s"] <= time.monotonic() - released
    else:
        assert summary["ticks"] == 0
