"""The connect+close churn attack of issue 23 against a real seo-edge, with Zenoh's accept queue (1,024)
and with the edge's short one (`--listen-backlog`, seod.offload.listen_backlog), in the same run.

Per case: a seo-edge on a free loopback port, started with the soft file limit most services get (1,024,
as in the red-team run); the attacker, its own process and no certificate, opens `--churn` TCP
connections to the edge's port in about a second and closes each at once (non-blocking, in batches:
what a SYN the kernel drops does not stall it); then a vehicle (ego1's certificate) opens fresh sessions
until one gets the edge's health answer. Figures: connections the kernel completed for the attacker,
sockets left in CLOSE-WAIT and descriptors the edge holds 0.5 s after the burst, seconds from the end of
the burst to the first answered fresh session (`recovery_s`; null: none within `--wait-s`).

    .venv/bin/python bench/churn.py                  # both cases, 1,500 connections, prints the JSON
    .venv/bin/python bench/churn.py --write          # and writes bench/results/churn.json
    .venv/bin/python bench/churn.py --knobs --churn 300 --write   # Zenoh's settings tried → churn_knobs.json
    .venv/bin/python bench/churn.py attack PORT N    # the attacker alone (the tests run it so)

Last line: one JSON object, keys `cases` (per backlog) and `ratio_recovery` (Zenoh's queue / the short one).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

RESULT = Path(__file__).parent / "results" / "churn.json"
KNOBS_RESULT = Path(__file__).parent / "results" / "churn_knobs.json"
SOFT_NOFILE = 1024


def attack(
    port: int, count: int, batch: int = 100, settle_s: float = 0.05, for_s: float = 0.0
) -> dict[str, Any]:
    """`count` connect+close to 127.0.0.1:`port`, `batch` at a time (again and again for `for_s` seconds
    when given); how many the kernel completed."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, min(hard, batch + 64)), hard))
    completed = attempted = 0
    start = time.monotonic()
    while True:
        completed += _burst(port, count, batch, settle_s)
        attempted += count
        if time.monotonic() - start >= for_s:
            break
    return {"attempted": attempted, "completed": completed, "seconds": round(time.monotonic() - start, 3)}


def _burst(port: int, count: int, batch: int, settle_s: float) -> int:
    completed = 0
    for first in range(0, count, batch):
        socks = []
        for _ in range(min(batch, count - first)):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setblocking(False)
            s.connect_ex(("127.0.0.1", port))
            socks.append(s)
        _, writable, _ = select.select([], socks, [], settle_s)
        completed += sum(1 for s in writable if s.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) == 0)
        for s in socks:
            s.close()
    return completed


def run_attacker(port: int, count: int) -> dict[str, Any]:
    """The attack as its own process; its JSON line."""
    out = subprocess.run(
        [sys.executable, __file__, "attack", str(port), str(count)],
        capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def during(models: dict[str, Path], security: Any, backlog: int, seconds: float) -> dict[str, Any]:
    """A churn sustained for `seconds` (bursts of 100 back to back); meanwhile a vehicle tries fresh
    sessions one after another (each given 3 s). How many of its tries got the health answer."""
    with limited_edge(models, backlog) as edge:
        port = int(edge.endpoint.rpartition(":")[2])
        proc = subprocess.Popen(
            [sys.executable, __file__, "attack", str(port), "100", str(seconds)],
            stdout=subprocess.PIPE,
            text=True,
        )
        time.sleep(1.0)
        tries = ok = 0
        while proc.poll() is None:
            tries += 1
            took = fresh_session_s(edge.endpoint, security, lambda s: edge.health(s, timeout_s=1.0), 3.0)
            ok += took is not None
        attacker = json.loads((proc.communicate()[0] or "{}").strip().splitlines()[-1])
        return {
            "listen_backlog": backlog or 1024,
            "attacker": attacker,
            "vehicle_tries": tries,
            "vehicle_ok": ok,
        }


def close_wait(port: int) -> int:
    out = subprocess.run(
        ["ss", "-Htan", "state", "close-wait", f"( sport = :{port} )"], capture_output=True, text=True
    )
    return len(out.stdout.splitlines())


def open_fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def fresh_session_s(endpoint: str, security: Any, health: Any, timeout_s: float) -> float | None:
    """Seconds until a new vehicle session opens and `health(session)` answers (None: not within timeout_s)."""
    from seod.offload.session import VEHICLE_ZENOH, open_session

    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        try:
            session = open_session(VEHICLE_ZENOH, connect=[endpoint], security=security)
        except Exception:
            time.sleep(0.2)
            continue
        try:
            if health(session) is not None:
                return time.monotonic() - start
        finally:
            session.close()
    return None


def limited_edge(models: dict[str, Path], backlog: int, extra: list[str] | None = None) -> Any:
    """A seo-edge started with a soft file limit of 1,024 and `--listen-backlog backlog` (and `extra`)."""
    from seod.offload.process import EdgeProcess

    class LimitedEdge(EdgeProcess):
        def command(self) -> list[str]:
            return ["prlimit", f"--nofile={SOFT_NOFILE}:", "--", *super().command()]

    return LimitedEdge(models, extra_args=["--listen-backlog", str(backlog), *(extra or [])])


def measure(
    models: dict[str, Path],
    security: Any,
    backlog: int,
    churn: int,
    wait_s: float,
    extra: list[str] | None = None,
) -> dict[str, Any]:
    with limited_edge(models, backlog, extra) as edge:
        assert edge.pid is not None
        port = int(edge.endpoint.rpartition(":")[2])
        attacker = run_attacker(port, churn)
        burst_end = time.monotonic()
        time.sleep(0.5)
        queued, held = close_wait(port), open_fds(edge.pid)
        answered = fresh_session_s(
            edge.endpoint, security, lambda s: edge.health(s, timeout_s=1.0), wait_s - 0.5
        )
        recovered = None if answered is None else time.monotonic() - burst_end  # from the burst's end
        return {
            "listen_backlog": backlog or 1024,
            "attacker": attacker,
            "close_wait_after_0.5s": queued,
            "edge_fds_after_0.5s": held,
            "recovery_s": None if recovered is None else round(recovered, 1),
            "edge_alive": edge.alive(),
        }


#: Zenoh settings tried against the churn with Zenoh's own queue (edge.json5 edited): none acts before TLS.
KNOBS = {
    "shipped edge.json5 (accept_timeout 2000, accept_pending 32, max_sessions 64)": {},
    "accept_timeout 200, accept_pending 4": {"accept_timeout: 2000": "accept_timeout: 200",
                                              "accept_pending: 32": "accept_pending: 4"},
    "accept_pending 1000, max_sessions 1000": {"accept_pending: 32": "accept_pending: 1000",
                                               "max_sessions: 64": "max_sessions: 1000"},
}  # fmt: skip


def knobs(
    models: dict[str, Path], security: Any, churn: int, wait_s: float, tmp: Path
) -> list[dict[str, Any]]:
    from seod.offload.session import ZENOH_CONFIG_DIR

    shipped = (ZENOH_CONFIG_DIR / "edge.json5").read_text()
    out = []
    for i, (name, edits) in enumerate(KNOBS.items()):
        text = shipped
        for old, new in edits.items():
            assert old in text, old
            text = text.replace(old, new)
        path = tmp / f"edge_knob{i}.json5"
        path.write_text(text)
        case = measure(models, security, 0, churn, wait_s, ["--zenoh-config", str(path)])
        out.append({"zenoh": name, **case})
        print(f"knob: {json.dumps(out[-1])}", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["attack"]:
        for_s = float(args[3]) if len(args) > 3 else 0.0
        print(json.dumps(attack(int(args[1]), int(args[2]), for_s=for_s)), flush=True)
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--churn", type=int, default=1500)
    p.add_argument("--wait-s", type=float, default=240.0)
    p.add_argument(
        "--backlog", type=int, default=4, help="the edge's short accept queue (seo-edge's default)"
    )
    p.add_argument("--short-only", action="store_true", help="only the short queue (no baseline, no ratio)")
    p.add_argument("--sustain-s", type=float, default=20.0, help="the sustained churn's length (0: not run)")
    p.add_argument("--write", action="store_true", help="write bench/results/churn.json (churn_knobs.json)")
    p.add_argument("--knobs", action="store_true", help="instead: Zenoh's settings tried, with Zenoh's queue")
    opts = p.parse_args(args)
    import shutil

    if shutil.which("prlimit") is None or shutil.which("ss") is None:
        print(json.dumps({"bench": "churn", "skipped": "needs prlimit and ss (util-linux, iproute2)"}))
        return 0
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_inference_models import detector_model

    from seod import pki
    from seod.offload.session import PKI_ENV, ROSTER_ENV, Security
    from seod.roster import load_roster, vehicle_acl

    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        roster_path = base / "fleet.yaml"
        roster_path.write_text("key_prefix: seo\nvehicles: [ego1]\nedges: [edge0]\nplants: [plant]\n")
        roster = load_roster(roster_path)
        pki.ensure(base / "pki", roster.nodes())
        os.environ[PKI_ENV], os.environ[ROSTER_ENV] = str(base / "pki"), str(roster_path)
        security = Security(pki.Identity.of(base / "pki", "ego1"), vehicle_acl(roster, "ego1"))
        models = {"camera": detector_model(base / "camera.onnx", side=32, seed=0)}
        if opts.knobs:
            tried = {
                "bench": "churn_knobs",
                "churn": opts.churn,
                "cases": knobs(models, security, opts.churn, opts.wait_s, base),
            }
            if opts.write:
                KNOBS_RESULT.write_text(json.dumps(tried, indent=2) + "\n")
            print(json.dumps(tried))
            return 0
        cases = []
        for backlog in (opts.backlog,) if opts.short_only else (0, opts.backlog):
            case = measure(models, security, backlog, opts.churn, opts.wait_s)
            print(f"backlog {case['listen_backlog']}: {json.dumps(case)}", flush=True)
            cases.append(case)
        sustained = []
        for backlog in ((opts.backlog,) if opts.short_only else (0, opts.backlog)) if opts.sustain_s else ():
            case = during(models, security, backlog, opts.sustain_s)
            print(f"sustained, backlog {case['listen_backlog']}: {json.dumps(case)}", flush=True)
            sustained.append(case)
    before, after = cases[0]["recovery_s"], cases[-1]["recovery_s"]
    ratio = round(before / after, 1) if before and after and len(cases) == 2 else None
    result = {
        "bench": "churn",
        "churn": opts.churn,
        "cases": cases,
        "sustained": sustained,
        "ratio_recovery": ratio,
    }
    if opts.write:
        RESULT.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
