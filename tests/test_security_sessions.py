"""One certificate holding the edge's sessions (issue 23: one vehicle's certificate held 63 of 64, and a
new ego1 session failed). A real seo-edge; the attacker is its own process holding many sessions under
ego2's valid certificate, as the red team did.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from test_inference_models import detector_model

from seod.offload.process import EdgeProcess
from seod.offload.session import ROSTER_ENV, ZENOH_CONFIG_DIR, get_as_self
from seod.offload.session_cap import DEFAULT_PER_IDENTITY

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import churn  # noqa: E402  (bench/churn.py: fresh_session_s)

MAX_SESSIONS = 6  # the edge's max_sessions in these tests, so that a dozen sessions exhaust it
HOLD = 12

HOLDER = textwrap.dedent(
    """
    import json, sys, time, zenoh
    endpoint, cert, key, ca, count = sys.argv[1:6]
    tls = {"root_ca_certificate": ca, "connect_certificate": cert, "connect_private_key": key,
           "enable_mtls": True}
    conf = {"mode": "peer", "listen": {"endpoints": []}, "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"shared_memory": {"enabled": False}, "link": {"tls": tls}}}
    sessions = []
    for _ in range(int(count)):
        try:
            sessions.append(zenoh.open(zenoh.Config.from_json5(json.dumps(conf))))
        except Exception:
            pass
    print("holding", len(sessions), flush=True)
    sys.stdin.read()  # until the test closes our stdin
    """
)


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    path = tmp_path_factory.mktemp("cap_models") / "camera.onnx"
    return {"camera": detector_model(path, side=32, seed=0)}


@pytest.fixture(scope="module")
def small_edge_config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    text = (ZENOH_CONFIG_DIR / "edge.json5").read_text()
    assert "max_sessions: 64," in text
    path = tmp_path_factory.mktemp("cap_zenoh") / "edge.json5"
    path.write_text(text.replace("max_sessions: 64,", f"max_sessions: {MAX_SESSIONS},"))
    return path


@pytest.fixture
def holder(test_pki: Any) -> Iterator[Any]:
    procs: list[subprocess.Popen[str]] = []

    def start(endpoint: str, identity: str = "ego2", count: int = HOLD) -> subprocess.Popen[str]:
        ident = test_pki.identity(identity)
        proc = subprocess.Popen(
            [sys.executable, "-c", HOLDER, endpoint, str(ident.certificate), str(ident.private_key),
             str(test_pki.dir / "ca.pem"), str(count)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        procs.append(proc)
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("holding")
        return proc

    yield start
    for proc in procs:
        assert proc.stdin is not None
        proc.stdin.close()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def summary(path: Path, wait_s: float = 1.1) -> dict[str, Any]:
    time.sleep(wait_s)  # seo-edge rewrites it every second
    result: dict[str, Any] = json.loads(path.read_text())
    return result


def ego1_answer_s(edge: EdgeProcess, test_pki: Any, timeout_s: float) -> float | None:
    return churn.fresh_session_s(
        edge.endpoint, test_pki.vehicle("ego1"), lambda s: edge.health(s, timeout_s=1.0), timeout_s
    )


@pytest.fixture(scope="module")
def capped_edge(
    test_pki: Any, models: dict[str, Path], small_edge_config: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[EdgeProcess, Path]]:
    """One seo-edge for the tests below (each looks only at its own vehicles): max_sessions 6, the default
    cap, a roster that revokes ego3, its counters in summary.json."""
    from conftest import TEST_FLEET

    base = tmp_path_factory.mktemp("capped_edge")
    roster = base / "fleet.yaml"
    roster.write_text(yaml.safe_dump({**TEST_FLEET, "revoked": ["ego3"]}))
    out = base / "summary.json"
    args = ["--zenoh-config", str(small_edge_config), "--summary-json", str(out)]
    with EdgeProcess(models, extra_args=args, env={**os.environ, ROSTER_ENV: str(roster)}) as edge:
        yield edge, out


def test_one_certificate_holds_at_most_its_cap_and_another_vehicle_still_gets_in(
    test_pki: Any, capped_edge: tuple[EdgeProcess, Path], holder: Any
) -> None:
    edge, out = capped_edge
    holder(edge.endpoint)
    counts = summary(out)
    assert counts["sessions_by_identity"].get("ego2", 0) <= DEFAULT_PER_IDENTITY, counts
    assert counts["sessions_evicted"]["ego2"] >= 1, counts
    print(f"\n{counts['sessions_by_identity']}, evicted {counts['sessions_evicted']}")
    took = ego1_answer_s(edge, test_pki, 10.0)
    assert took is not None and took < 5.0, f"ego1 got no session beside ego2's {HOLD} ({took})"
    assert any("session cap: closed ego2's session" in line for line in edge.lines)
    assert any("max_sessions 6 < 18 roster ids" in line for line in edge.lines)  # said at start
    assert edge.alive()


def test_without_the_cap_the_same_holder_locks_another_vehicle_out(
    test_pki: Any, models: dict[str, Path], small_edge_config: Path, holder: Any
) -> None:
    """The control: the test above can tell a cap from none."""
    args = ["--zenoh-config", str(small_edge_config), "--sessions-per-identity", "0"]
    with EdgeProcess(models, extra_args=args) as edge:
        holder(edge.endpoint, count=MAX_SESSIONS)  # enough to fill max_sessions when nothing caps them
        assert ego1_answer_s(edge, test_pki, 2.0) is None, "max_sessions did not lock ego1 out: no control"


# --- revocation by id (roster `revoked:`), at the edge ----------------------------------------------------


def raw_vehicle_session(test_pki: Any, name: str, endpoint: str) -> Any:
    """A session as an attacker writes it: its own config (no access control), the named certificate."""
    import zenoh

    ident = test_pki.identity(name)
    tls = {"root_ca_certificate": str(test_pki.dir / "ca.pem"), "connect_certificate": str(ident.certificate),
           "connect_private_key": str(ident.private_key), "enable_mtls": True}  # fmt: skip
    conf = {"mode": "peer", "listen": {"endpoints": []}, "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"shared_memory": {"enabled": False}, "link": {"tls": tls}}}  # fmt: skip
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def test_a_revoked_vehicles_still_valid_certificate_gets_no_session_at_the_edge(
    test_pki: Any, capped_edge: tuple[EdgeProcess, Path]
) -> None:
    """ego3's certificate is valid and of the fleet CA; the edge's roster revokes ego3. The edge closes
    every link of ego3's certificate as it opens (Zenoh re-dials at once, so a session exists for moments
    between) and serves it nothing, while ego2 (same CA, not revoked) is served by the same edge."""
    edge, out = capped_edge
    honest, revoked = (raw_vehicle_session(test_pki, n, edge.endpoint) for n in ("ego2", "ego3"))
    try:
        assert "served_to_you" in edge.wait_reachable(honest, timeout_s=5.0)
        samples = []
        for _ in range(20):  # Zenoh re-dials a closed link at once: a session may exist for a moment
            samples.append(bool(list(revoked.info.peers_zid())))
            time.sleep(0.05)
        print(f"\nrevoked ego3 had a session in {sum(samples)} of {len(samples)} samples")
        assert not all(samples), "the revoked certificate kept its session"
        for key in ("seo/ego3/offload/camera", "seo/edge0/health"):
            replies = list(get_as_self(revoked, key, payload=b"{}", timeout=0.5))
            assert not [r for r in replies if r.ok is not None], f"{key} answered a revoked vehicle"
        counts = summary(out)
        assert counts["sessions_refused"].get("ego3", 0) >= 2, counts  # closed, re-dialled, closed again
        assert "ego3" not in counts["sessions_by_identity"]
        assert any("closed ego3's session" in line for line in edge.lines)
    finally:
        honest.close()
        revoked.close()


# --- the cap's bookkeeping, fed link events in order (the real-process tests above show it acting) -------


class _Kind:
    PUT, DELETE = "put", "delete"


class _Link:
    def __init__(self, zid: str, who: str, port: int) -> None:
        self.zid, self.auth_identifier = zid, who
        self.src, self.dst = "tls/127.0.0.1:7447", f"tls/127.0.0.1:{port}"


class _Event:
    def __init__(self, kind: str, link: _Link) -> None:
        self.kind, self.link = kind, link


def test_the_cap_keeps_the_first_sessions_and_closes_each_newer_one_and_every_unlisted_one() -> None:
    from seod.offload.session_cap import SessionCap

    cap = SessionCap(None, 2, allowed=["ego1", "ego2"], delete_kind=_Kind.DELETE)
    a, b, c = _Link("A", "ego1", 40001), _Link("B", "ego1", 40002), _Link("C", "ego1", 40003)
    for link in (a, b, c):
        cap._on_event(_Event(_Kind.PUT, link))
    assert cap.sessions() == {"ego1": 2} and cap.evicted["ego1"] == 1  # C, the newest, not A
    cap._on_event(_Event(_Kind.PUT, _Link("B", "ego1", 40004)))  # a second link of a kept session: kept
    assert cap.evicted["ego1"] == 1
    cap._on_event(_Event(_Kind.DELETE, c))
    cap._on_event(_Event(_Kind.PUT, _Link("C", "ego1", 40005)))  # C dials again: closed again
    assert cap.evicted["ego1"] == 2 and cap.sessions() == {"ego1": 2}
    cap._on_event(_Event(_Kind.DELETE, a))  # A leaves: a newcomer may take its place
    cap._on_event(_Event(_Kind.PUT, _Link("D", "ego1", 40006)))
    assert cap.evicted["ego1"] == 2 and cap.sessions() == {"ego1": 2}
    cap._on_event(_Event(_Kind.PUT, _Link("E", "ego2", 40007)))
    cap._on_event(_Event(_Kind.PUT, _Link("M", "mallory", 40008)))
    assert cap.refused == {"mallory": 1} and cap.sessions() == {"ego1": 2, "ego2": 1}
    with pytest.raises(ValueError, match="at least 1"):
        SessionCap(None, 0, delete_kind=_Kind.DELETE)


def test_seo_edge_warns_when_max_sessions_cannot_give_every_roster_id_its_cap() -> None:
    from seod.offload.session_cap import sizing_problem

    assert sizing_problem(8, 2, 64) is None  # the shipped roster and edge.json5
    problem = sizing_problem(19, 2, 6)
    assert problem is not None and "max_sessions 6 < 19 roster ids" in problem
