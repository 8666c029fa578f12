"""seo-fleet: N vehicles and M edges through a Zenoh router, on loopback, for real.

seo-fleet --vehicles N --edges M --duration-s S --out D [--kill-edge ID@SECONDS ...] [--config F]

Security as everywhere: a fleet PKI in D/pki (a CA and one certificate per node, CN = its id; kept
between runs in the same D) and a roster D/fleet.yaml (veh1…vehN, edge1…edgeM, router) from which
every session's access control is generated; every link is mutual TLS on 127.0.0.1.
Starts seo-router, M seo-edge processes (ids edge1 … edgeM, one server each whose service lasts the
platform's T_N unless --service-ms says otherwise) and N seod daemons (ids veh1 … vehN), each with its
own in-process simulated drive (seed --seed + i) and offloading to whichever edge answers soonest
(liveliness discovery through the router). The daemons wait at their start gate (`seod --start-gate`)
until all are up, then drive together. `--kill-edge edge1@3` SIGKILLs edge1 3 s into the drives. When the daemons end (S seconds, or their drive is over) every process is stopped and
D/fleet.json is written: `vehicles` (each daemon's summary plus vehicle, late_outputs, edges_used),
`edges` (edge, served, would_miss, overloaded, utilisation) and `aggregate` (gain, acceptance,
late_outputs, fairness). Logs of every process in D/logs. Exit code 0 when every vehicle reported,
1 when a process failed, 2 for a usage or config error.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml
from seod_tools import cli
from seod_tools.supervise import Supervisor, bin_path, wait_for_port

from seod import pki, resources
from seod.config import load_config
from seod.fleet import (
    FleetError,
    client_zenoh,
    edge_entry,
    fleet_report,
    parse_kill,
    vehicle_config,
    vehicle_entry,
)
from seod.offload.session import PKI_ENV, ROSTER_ENV
from seod.ports import free_port
from seod.roster import load_roster

DEFAULT_FLEET_CONFIG = resources.shipped_config("inprocess.yaml")


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-fleet", __doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=cli.positive_int, default=2, help="vehicle daemons (default 2)")
    p.add_argument("--edges", type=cli.positive_int, default=1, help="edge servers (default 1)")
    p.add_argument(
        "--duration-s", type=cli.positive_float, default=6.0, help="how long the vehicles drive (default 6)"
    )
    p.add_argument("--out", type=Path, required=True, help="output directory (fleet.json, logs/, pki/)")
    cli.add_config(p)
    p.set_defaults(config=DEFAULT_FLEET_CONFIG)  # the vehicles drive the in-process simulator
    p.add_argument(
        "--kill-edge", action="append", default=[], metavar="ID@SECONDS", help="SIGKILL an edge then (repeatable; default: none)"
    )
    p.add_argument("--seed", type=cli.non_negative_int, default=0, help="vehicle i drives scenario seed SEED + i (default 0)")
    p.add_argument(
        "--service-ms", type=cli.positive_float, default=None, help="edge service time (default: the platform's T_N)"
    )
    p.add_argument(
        "--startup-timeout-s", type=cli.positive_float, default=90.0, help="for every process to be ready"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), run_fleet, argv)


def _wait_line(path: Path, prefix: str, proc: Any, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and any(
            line.startswith(prefix) for line in path.read_text(errors="replace").splitlines()
        ):
            return
        if proc.poll() is not None:
            raise RuntimeError(
                f"{path.stem} exited with code {proc.returncode} before it was ready (see {path})"
            )
        time.sleep(0.05)
    raise TimeoutError(f"{path.stem} was not ready after {timeout_s:g} s (see {path})")


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _strict(value: Any) -> Any:
    """NaN/inf → None: fleet.json is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_strict(v) for v in value]
    return value


def run_fleet(args: argparse.Namespace) -> int:
    edges = [f"edge{i + 1}" for i in range(args.edges)]
    vehicles = [f"veh{i + 1}" for i in range(args.vehicles)]
    base = load_config(args.config)
    try:
        kills = sorted((s, e) for e, s in (parse_kill(k, edges) for k in args.kill_edge))
    except FleetError as exc:
        raise cli.UsageError(str(exc)) from None
    if not any(p.optimization == "offload" for p in base.optimizable):
        raise cli.UsageError(f"{args.config}: no pipeline offloads; nothing for the edges to do")
    service_ms = args.service_ms
    if service_ms is None:
        first = next(p for p in base.optimizable if p.optimization == "offload")
        service_ms = base.platform_profile.models[first.power_entry].inference_s * 1000.0
    out: Path = args.out.resolve()
    for sub in ("logs", "zenoh", "vehicles", "edges"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for stale in [out / "fleet.json", *(out / "vehicles").glob("*.json"), *(out / "edges").glob("*.json")]:
        stale.unlink(missing_ok=True)

    roster_file = out / "fleet.yaml"
    roster = {"key_prefix": base.offload.key_prefix, "vehicles": vehicles, "edges": edges, "plants": [],
              "routers": ["router"]}  # fmt: skip
    roster_file.write_text(
        "# written by seo-fleet: the fleet's roster (certificate CNs, access control)\n"
        + yaml.safe_dump(roster, sort_keys=False)
    )
    try:
        issued = pki.ensure(out / "pki", load_roster(roster_file).nodes())
    except pki.PkiError as exc:
        raise cli.UsageError(str(exc)) from None
    if issued:
        print(f"seo-fleet: issued certificates in {out / 'pki'} for {', '.join(issued)}", flush=True)
    secure = {PKI_ENV: str(out / "pki"), ROSTER_ENV: str(roster_file)}  # every child finds them here
    router_port = free_port()
    router = f"tls/127.0.0.1:{router_port}"
    client = out / "zenoh" / "client.json5"
    client.write_text(client_zenoh(router))
    killed: dict[str, float] = {}
    failed: list[str] = []
    with Supervisor(log_dir=out / "logs") as group, tempfile.TemporaryDirectory() as tmp:
        try:
            proc = group.start(
                "seo-router",
                [bin_path("seo-router"), "--config", str(args.config), "--zenoh-listen", router, "--id", "router"],
                env=secure,
            )
            wait_for_port("127.0.0.1", router_port, timeout_s=args.startup_timeout_s, proc=proc)
            edge_procs = {}
            for e in edges:
                edge_procs[e] = group.start(
                    e,
                    [bin_path("seo-edge"), "--config", str(args.config), "--zenoh-config", str(client), "--id", e,
                     "--service-ms", f"{service_ms:g}", "--summary-json", str(out / "edges" / f"{e}.json")],
                    env=secure,
                )  # fmt: skip
            for e in edges:
                _wait_line(
                    out / "logs" / f"{e}.log", "seo-edge: ready", edge_procs[e], args.startup_timeout_s
                )
            sockets: dict[str, socket.socket] = {}
            vehicle_procs = {}
            for i, v in enumerate(vehicles):
                zenoh_file = out / "zenoh" / f"{v}.json5"
                zenoh_file.write_text(client.read_text())
                config_file = out / "vehicles" / f"{v}.yaml"
                doc = vehicle_config(base, v, seed=args.seed + i, zenoh=zenoh_file)
                config_file.write_text("# written by seo-fleet\n" + yaml.safe_dump(doc, sort_keys=False))
                notify = os.path.join(tmp, f"{v}.sock")
                sockets[v] = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                sockets[v].bind(notify)
                sockets[v].settimeout(0.05)
                vehicle_procs[v] = group.start(
                    v,
                    [bin_path("seod"), "--config", str(config_file), "--duration-s", f"{args.duration_s:g}", "--start-gate",
                     "--summary-json", str(out / "vehicles" / f"{v}.json"), "--force"],
                    env={"NOTIFY_SOCKET": notify, **secure},
                )  # fmt: skip
            ready: set[str] = set()
            deadline = time.monotonic() + args.startup_timeout_s
            while ready != set(vehicles):
                for v, s in sockets.items():
                    if v in ready:
                        continue
                    try:
                        if "READY=1" in s.recv(4096).decode(errors="replace").splitlines():
                            ready.add(v)
                    except TimeoutError:
                        pass
                    if vehicle_procs[v].poll() is not None and v not in ready:
                        raise RuntimeError(
                            f"{v} exited with code {vehicle_procs[v].returncode} before it was ready"
                        )
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        f"vehicles not ready after {args.startup_timeout_s:g} s: {set(vehicles) - ready}"
                    )
            for s in sockets.values():
                s.close()
            # Every vehicle is at its start gate (start-up times differ by seconds here): all drive at once,
            # so the edges see the whole fleet's load and a kill at T s hits every drive at its T s.
            for p in vehicle_procs.values():
                p.send_signal(signal.SIGUSR1)
            t0 = time.monotonic()
            print(
                f"seo-fleet: router, {len(edges)} edge(s), {len(vehicles)} vehicle(s) running; logs in {out / 'logs'}",
                flush=True,
            )
            pending = list(kills)
            limit = t0 + args.duration_s + 60.0
            while any(p.poll() is None for p in vehicle_procs.values()) and time.monotonic() < limit:
                now = time.monotonic() - t0
                while pending and pending[0][0] <= now:
                    _, e = pending.pop(0)
                    if edge_procs[e].poll() is None:
                        os.kill(edge_procs[e].pid, signal.SIGKILL)  # a crash: no goodbye on the link
                        killed[e] = round(now, 3)
                        print(f"seo-fleet: killed {e} at {now:.2f} s", flush=True)
                for name, p in [("seo-router", proc), *edge_procs.items()]:
                    if name not in killed and p.poll() is not None:
                        raise RuntimeError(
                            f"{name} exited with code {p.returncode} mid-run (see {out / 'logs'})"
                        )
                time.sleep(0.05)
            for v, p in vehicle_procs.items():
                if p.poll() is None:
                    failed.append(f"{v} did not finish in time")
                elif p.returncode != 0:
                    failed.append(f"{v} exited with code {p.returncode}")
        except (RuntimeError, TimeoutError) as exc:
            print(f"seo-fleet: {exc}", file=sys.stderr)
            failed.append(str(exc))
        # leaving the block stops every process (edges write their last counters on SIGTERM)
    vehicle_rows = [vehicle_entry(v, _read_json(out / "vehicles" / f"{v}.json")) for v in vehicles]
    edge_rows = [edge_entry(e, _read_json(out / "edges" / f"{e}.json"), killed.get(e)) for e in edges]
    settings = {"vehicles": len(vehicles), "edges": len(edges), "duration_s": args.duration_s, "seed": args.seed,
                "service_ms": service_ms, "kill_edge": args.kill_edge, "config": str(args.config)}  # fmt: skip
    report = _strict(fleet_report(vehicle_rows, edge_rows, settings))
    (out / "fleet.json").write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    agg = report["aggregate"]
    print(f"{'vehicle':<8}{'accepted':>9}{'opport.':>8}{'gain':>8}{'late':>6}  edges used")
    for v in report["vehicles"]:
        if "error" in v:
            print(f"{v['vehicle']:<8}  {v['error']}")
            continue
        print(f"{v['vehicle']:<8}{v['accepted_offloads']:>9}{v['offload_opportunities']:>8}"
              f"{cli.percent(v['gain']['combined']):>8}{v['late_outputs']:>6}  {', '.join(v['edges_used']) or '-'}")  # fmt: skip
    for e in report["edges"]:
        note = f" (killed at {e['killed_at_s']} s)" if e.get("killed_at_s") is not None else ""
        print(f"{e['edge']:<8} served {e['served']}, would_miss {e['would_miss']}, overloaded {e['overloaded']}, "
              f"utilisation {cli.percent(e['utilisation'])}{note}")  # fmt: skip
    fairness = agg["fairness"]
    print(f"aggregate: gain {cli.percent(agg['gain'])}, acceptance {cli.percent(agg['acceptance'])}, "
          f"late outputs {agg['late_outputs']}, fairness "
          f"{f'{fairness:.3f}' if isinstance(fairness, (int, float)) else '—'}")  # fmt: skip
    print(f"wrote {out / 'fleet.json'}")
    for problem in failed:
        print(f"seo-fleet: {problem}", file=sys.stderr)
    return 1 if failed or agg["failed_vehicles"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
