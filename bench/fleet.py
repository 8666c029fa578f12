"""The real fleet (seo-fleet: router, edges, seod daemons on mutual TLS) beside the virtual fleet's
prediction for the same vehicles, drives and edges (seod_experiments.fleet_sim, aligned drives).

    .venv/bin/python bench/fleet.py [--duration-s 8] [--vehicles 1 2 4] [--edges 1 2] [--out DIR]

For each (N vehicles, M edges): acceptance (accepted offloads / opportunities), fleet gain,
late_outputs, fairness, the vehicles' worst tick overruns and tick-work p99, and the CPU the whole
fleet burnt per wall second (getrusage of the waited-for children: the router, edges and daemons);
beside them the virtual fleet's predicted acceptance and gain, and the ratio real / predicted. Then
the check the issue asks for at N = 3, M = 2. Edges serve at the platform's T_N (16.2 ms, one server
each), as in the virtual fleet.

Last line: one JSON object with `rows` (vehicles, edges, acceptance, gain, late_outputs,
predicted_acceptance, …) and `check_3x2`.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from seod_experiments.fleet_drives import offload_config, record_drives
from seod_experiments.fleet_sim import FleetSpec, VirtualFleet

from seod import resources
from seod.config import load_config

CONFIG = resources.shipped_config("inprocess.yaml")


def real_fleet(n: int, m: int, duration_s: float, out: Path) -> dict[str, Any]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    cmd = [sys.executable, "-m", "seod_tools.fleet", "--vehicles", str(n), "--edges", str(m),
           "--duration-s", f"{duration_s:g}", "--config", str(CONFIG), "--out", str(out)]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 240)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(
            f"bench/fleet.py: seo-fleet {n}×{m} failed ({done.returncode}):\n{done.stderr[-2000:]}"
        )
    report = json.loads((out / "fleet.json").read_text())
    vehicles = report["vehicles"]
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {
        "aggregate": report["aggregate"],
        "overruns_max": max(v.get("overruns", 0) for v in vehicles),
        "ticks_min": min(v.get("ticks", 0) for v in vehicles),
        "tick_work_p99_ms_max": max(v.get("tick_work_p99_ms", 0.0) for v in vehicles),
        "edges": report["edges"],
        "cpu_per_wall_s": cpu_s / wall,
        "wall_s": wall,
    }


def predicted(config: Any, traces: list[Any], n: int, m: int, duration_s: float) -> dict[str, Any]:
    r = VirtualFleet(config, traces, FleetSpec(n, m, duration_s=duration_s, aligned=True)).run()
    return {
        "acceptance": r.acceptance,
        "gain": r.gain,
        "late_outputs": r.late_outputs,
        "utilisation": r.utilisation,
    }


def row(n: int, m: int, real: dict[str, Any], pred: dict[str, Any]) -> dict[str, Any]:
    agg = real["aggregate"]
    acc, pacc = agg["acceptance"], pred["acceptance"]
    return {
        "vehicles": n,
        "edges": m,
        "acceptance": acc,
        "gain": agg["gain"],
        "late_outputs": agg["late_outputs"],
        "fairness": agg["fairness"],
        "predicted_acceptance": pacc,
        "predicted_gain": pred["gain"],
        "acceptance_ratio": acc / pacc if acc is not None and pacc else None,
        "edge_utilisation": [e["utilisation"] for e in real["edges"]],
        "overruns_max": real["overruns_max"],
        "ticks_min": real["ticks_min"],
        "tick_work_p99_ms_max": real["tick_work_p99_ms_max"],
        "cpu_per_wall_s": real["cpu_per_wall_s"],
    }


def _fmt(x: Any, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=8.0, help="≤ a drive (~9 s)")
    parser.add_argument("--vehicles", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--edges", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--out", type=Path, default=None, help="keep each run's fleet.json and logs here")
    args = parser.parse_args()
    config = offload_config(load_config(CONFIG))
    sizes = [(n, m) for n in args.vehicles for m in args.edges]
    most = max([n for n, _ in sizes] + [3])
    traces = record_drives(config, range(most))  # vehicle i drives seed i in both fleets
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start; "
          f"{args.duration_s:g} s per run; edges serve at T_N, one server each")  # fmt: skip
    base = args.out or Path(tempfile.mkdtemp(prefix="seod-bench-fleet-"))
    rows = []
    print(f"{'N':>3}{'M':>3}{'accept':>8}{'pred.':>8}{'ratio':>7}{'gain':>8}{'pred.':>8}{'late':>6}{'fair':>7}"
          f"{'edge util':>12}{'overruns':>10}{'work p99':>10}{'CPU/s':>7}")  # fmt: skip
    for n, m in sizes:
        real = real_fleet(n, m, args.duration_s, base / f"fleet_{n}x{m}")
        r = row(n, m, real, predicted(config, traces, n, m, args.duration_s))
        rows.append(r)
        util = "/".join(f"{u:.0%}" for u in r["edge_utilisation"])
        print(f"{n:>3}{m:>3}{_fmt(r['acceptance'], '8.1%')}{_fmt(r['predicted_acceptance'], '8.1%')}"
              f"{_fmt(r['acceptance_ratio'], '7.2f')}{_fmt(r['gain'], '8.1%')}{_fmt(r['predicted_gain'], '8.1%')}"
              f"{_fmt(r['late_outputs'], '6d')}{_fmt(r['fairness'], '7.3f')}{util:>12}"
              f"{r['overruns_max']:>7}/{r['ticks_min']:<3}{r['tick_work_p99_ms_max']:>8.1f}ms"
              f"{r['cpu_per_wall_s']:>7.2f}", flush=True)  # fmt: skip
    real = real_fleet(3, 2, args.duration_s, base / "fleet_3x2")
    check = row(3, 2, real, predicted(config, traces, 3, 2, args.duration_s))
    diff = None
    if check["acceptance"] is not None and check["predicted_acceptance"] is not None:
        diff = check["acceptance"] - check["predicted_acceptance"]
    print(f"check N=3, M=2: acceptance real {_fmt(check['acceptance'], '.1%')} vs predicted "
          f"{_fmt(check['predicted_acceptance'], '.1%')} (difference {_fmt(diff, '+.1%')}); gain real "
          f"{_fmt(check['gain'], '.1%')} vs predicted {_fmt(check['predicted_gain'], '.1%')}")  # fmt: skip
    print(f"runs kept in {base}" if args.out else f"runs in {base} (temporary)")
    print(json.dumps({"rows": rows, "check_3x2": check | {"acceptance_difference": diff},
                      "duration_s": args.duration_s, "load_average_end": os.getloadavg()[0]}))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
