"""seo-eval fleet: how many vehicles an edge carries — the virtual fleet of seod_experiments.fleet_sim.

seo-eval fleet [--vehicles 1 8 64 256] [--edges 1 4] [--duration-s 10] [--drives 8] [--seed 0]
               [--backend serial|process|dask] [--workers N] [--scheduler tcp://127.0.0.1:8786]
               [--out DIR] [--json]

One row per (vehicles, edges): vehicles, edges, acceptance, gain, gain_gating, late_outputs, fairness
(and utilisation, saturated, sent, accepted, opportunities, would_miss, expired, overloaded). --json
prints the rows as one JSON array; --out DIR also writes DIR/fleet_sweep.json (rows, per-vehicle and
per-edge detail) and DIR/fleet_capacity.png. The dask backend starts a local cluster on 127.0.0.1
(no dashboard) unless --scheduler names one.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from seod_experiments import executors, fleet_sweep
from seod_experiments.executors import Mapper, dask_map, default_workers, process_map, serial_map
from seod_tools import cli

from seod.config import load_config
from seod.resources import portable_name


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-eval fleet", "Capacity of a fleet of edges in virtual time (SEO.md §7).")
    cli.add_config(p)
    p.set_defaults(config=fleet_sweep.FLEET_CONFIG)  # the fleet's vehicles drive the in-process simulator
    p.add_argument(
        "--vehicles",
        type=cli.positive_int,
        nargs="+",
        default=[1, 8, 64, 256],
        help="fleet sizes (default 1 8 64 256)",
    )
    p.add_argument(
        "--edges", type=cli.positive_int, nargs="+", default=[1, 4], help="edge counts (default 1 4)"
    )
    p.add_argument(
        "--duration-s", type=cli.positive_float, default=10.0, help="virtual time per cell (default 10)"
    )
    p.add_argument(
        "--drives",
        type=cli.positive_int,
        default=8,
        help="closed-loop drives the vehicles replay (default 8)",
    )
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument(
        "--backend",
        choices=("serial", "process", "dask"),
        default="serial",
        help="where cells run (default serial)",
    )
    p.add_argument(
        "--workers",
        type=cli.positive_int,
        default=default_workers(),
        help="worker processes",
    )
    p.add_argument("--scheduler", default=None, help="Dask scheduler address, needed with --backend dask (default: none)")
    p.add_argument("--out", type=Path, default=None, help="also write fleet_sweep.json and a plot here (default: none, print only)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON (default: a table)")
    return p


def _mapper(args: argparse.Namespace) -> Mapper:
    """The cells on the chosen executor, each Guarded: a cell that fails stops the sweep (issue 20)."""
    if args.backend == "dask":
        inner = dask_map(args.scheduler, args.workers)
    elif args.backend == "process" and args.workers > 1:
        inner = process_map(args.workers)
    else:
        inner = serial_map

    def mapper(fn: Any, items: list[Any], /) -> Any:
        return inner(executors.Guarded(fn, None), items)

    return mapper


def table(rows: Sequence[dict[str, Any]]) -> str:
    head = f"{'vehicles':>8}{'edges':>6}{'accept':>8}{'gain':>8}{'gating':>8}{'late':>6}{'fair':>7}{'util':>7}{'refused':>9}"
    lines = [head]
    for r in rows:
        refused = r["would_miss"] + r["expired"] + r["overloaded"]
        lines.append(
            f"{r['vehicles']:>8}{r['edges']:>6}{r['acceptance']:>8.1%}{r['gain']:>8.1%}{r['gain_gating']:>8.1%}"
            f"{r['late_outputs']:>6}{r['fairness']:>7.3f}{r['utilisation']:>7.1%}{refused:>9}"
        )
    return "\n".join(lines)


def plot(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for m in sorted({r["edges"] for r in rows}):
        sel = sorted((r for r in rows if r["edges"] == m), key=lambda r: r["vehicles"])
        xs = [r["vehicles"] for r in sel]
        ax1.plot(xs, [r["acceptance"] for r in sel], marker="o", label=f"{m} edge{'s' if m > 1 else ''}")
        ax2.plot(
            xs, [r["gain"] for r in sel], marker="o", label=f"offloading, {m} edge{'s' if m > 1 else ''}"
        )
    gating = sorted(
        {(r["vehicles"], r["gain_gating"]) for r in rows if r["edges"] == min(x["edges"] for x in rows)}
    )
    ax2.plot([v for v, _ in gating], [g for _, g in gating], "k--", label="gating (same drives)")
    for ax, label in ((ax1, "acceptance (edge outputs / opportunities)"), (ax2, "fleet energy gain")):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("vehicles")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax1.set_ylim(0, 1.05)
    fig.suptitle("seo-eval fleet: one PX2-class server per edge (T_N = 16.2 ms), Rayleigh uplink 20 Mbps")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv: list[str]) -> int:
    return cli.run(parser(), run_fleet, argv)


def run_fleet(args: argparse.Namespace) -> int:
    if args.backend != "dask" and args.scheduler:
        raise cli.UsageError("--scheduler needs --backend dask")
    load_config(args.config)  # fail early, with the config's own error
    start = time.perf_counter()
    try:
        results = fleet_sweep.sweep(
            args.vehicles,
            args.edges,
            duration_s=args.duration_s,
            seed=args.seed,
            drives=args.drives,
            config_path=args.config,
            mapper=_mapper(args),
        )
    except ValueError as exc:  # a config the fleet cannot drive
        print(f"seo-eval fleet: {exc}", file=sys.stderr)
        return 2
    except executors.BackendUnavailable as exc:
        raise cli.UsageError(str(exc)) from None
    except executors.TaskFailed as exc:  # a cell that raised in a worker
        if exc.usage or exc.error_type in ("ConfigError", "ValueError"):
            raise cli.UsageError(str(exc)) from None
        raise cli.JobFailed(str(exc)) from None
    wall = time.perf_counter() - start
    rows = [r.row() for r in results]
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        document = {
            "settings": {
                "config": portable_name(args.config),
                "duration_s": args.duration_s,
                "drives": args.drives,
                "seed": args.seed,
            },
            "rows": rows,
            "cells": [r.row() | {"per_vehicle": r.per_vehicle, "per_edge": r.per_edge} for r in results],
        }
        (args.out / "fleet_sweep.json").write_text(json.dumps(document, indent=1) + "\n")
        plot(rows, args.out / "fleet_capacity.png")
    if args.json:
        print(json.dumps(rows))
    else:
        print(table(rows))
        print(f"{len(rows)} cells, {args.duration_s:g} s of virtual time each, {wall:.1f} s wall")
        if args.out is not None:
            print(f"wrote {args.out / 'fleet_sweep.json'}, {args.out / 'fleet_capacity.png'}")
    return 0
