"""Session exhaustion by connect+close churn (issue 23): a real seo-edge, the attacker its own process
(bench/churn.py's, no certificate), a vehicle opening fresh sessions after it.

Zenoh's TLS acceptor spends 100 ms on each connection closed before its handshake (upstream
eclipse-zenoh/zenoh#2685, #2734) and queues up to 1,024 of them: the red team's 1,500 connect+close
locked new sessions out for minutes (128 s on this machine, bench/results/churn.json). seo-edge now
shortens its listeners' accept queue (seod.offload.listen_backlog), which bounds what a burst leaves
queued, and so the time to recover.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_inference_models import detector_model

from seod.offload.listen_backlog import DEFAULT_BACKLOG, shorten_accept_queue

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import churn  # noqa: E402  (bench/churn.py: the attacker and the measurements, shared with the bench)

CHURN = 1500
RECOVERY_BOUND_S = 30.0  # measured 5-7 s with the short queue, 128 s with Zenoh's (bench/results/churn.json)


def listen_backlog(port: int) -> int:
    """The backlog of the socket listening on 127.0.0.1:`port`, as `ss` reports it (Send-Q)."""
    out = subprocess.run(["ss", "-Hltn", f"( sport = :{port} )"], capture_output=True, text=True, check=True)
    (line,) = out.stdout.splitlines()
    return int(line.split()[2])


needs_tools = pytest.mark.skipif(
    shutil.which("prlimit") is None or shutil.which("ss") is None, reason="needs prlimit and ss"
)


@needs_tools
def test_shortening_changes_only_the_backlog_of_this_process_listeners_on_the_port() -> None:
    mine, other = socket.socket(), socket.socket()
    try:
        for s in (mine, other):
            s.bind(("127.0.0.1", 0))
            s.listen(128)
        port = mine.getsockname()[1]
        assert shorten_accept_queue([port], 3) == 1
        assert listen_backlog(port) == 3 and listen_backlog(other.getsockname()[1]) == 128
        with socket.create_connection(("127.0.0.1", port), timeout=2):  # still listening, still accepting
            conn, _ = mine.accept()
            conn.close()
        with pytest.raises(ValueError, match="at least 1"):
            shorten_accept_queue([port], 0)
    finally:
        mine.close()
        other.close()


@pytest.fixture(scope="module")
def edge(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """One seo-edge with a soft file limit of 1,024 and the default short queue, for both tests below: the
    fleet test first, then the burst (which ends once a fresh session answers again)."""
    path = tmp_path_factory.mktemp("churn_models") / "camera.onnx"
    with churn.limited_edge({"camera": detector_model(path, side=32, seed=0)}, DEFAULT_BACKLOG) as process:
        yield process


@needs_tools
def test_a_fleet_reconnecting_at_once_gets_in_through_the_short_queue(test_pki: Any, edge: Any) -> None:
    """The short queue drops SYNs beyond it; honest vehicles that dial at the same moment (the edge
    restarted) retry and all get in: their handshakes succeed, so the acceptor never stalls."""
    vehicles = ["ego1", "ego2", "ego3", "v0", "v1", "v2", "v3", "v4", "v5", "bench", "fz", "truck-7"]
    times: dict[str, float | None] = {}

    def dial(name: str) -> None:
        times[name] = churn.fresh_session_s(
            edge.endpoint, test_pki.vehicle(name), lambda s: edge.health(s, timeout_s=2.0), 15.0
        )

    threads = [threading.Thread(target=dial, args=(v,)) for v in vehicles]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(
        f"\n{len(vehicles)} vehicles at once: slowest answered after {max(t or 99.0 for t in times.values()):.1f} s"
    )
    assert all(t is not None for t in times.values()), times


@needs_tools
def test_after_a_connect_close_burst_new_sessions_open_again_within_seconds(test_pki: Any, edge: Any) -> None:
    """1,500 connect+close in about half a second against an edge given a soft file limit of 1,024 (as in
    the red-team run: stuck at 1,024 descriptors, no vehicle session for over 4 minutes). The short queue
    leaves few dead connections ahead of the next vehicle: a fresh session answers within seconds."""
    assert edge.pid is not None
    port = int(edge.endpoint.rpartition(":")[2])
    assert listen_backlog(port) == DEFAULT_BACKLOG
    attacker = churn.run_attacker(port, CHURN)
    burst_end = time.monotonic()
    time.sleep(0.5)
    queued, held = churn.close_wait(port), churn.open_fds(edge.pid)
    answered = churn.fresh_session_s(
        edge.endpoint, test_pki.vehicle("ego1"), lambda s: edge.health(s, timeout_s=1.0), RECOVERY_BOUND_S
    )
    recovered = time.monotonic() - burst_end
    print(f"\nchurn: {attacker}; {queued} in CLOSE-WAIT, edge holds {held} descriptors; "
          f"a fresh vehicle session answered {recovered:.1f} s after the burst")  # fmt: skip
    assert attacker["completed"] < 400, "the kernel queued most of the burst: the short queue is not in force"
    assert queued < 400 and held < 600
    assert answered is not None, f"no fresh session within {RECOVERY_BOUND_S} s of the burst"
    assert edge.alive()
