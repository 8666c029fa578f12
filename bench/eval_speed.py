"""Wall time of the full evaluation protocol (SEO.md §9) on this machine.

The whole protocol as `seo-eval` runs it by default: {τ = 20, 25 ms} × {filtered, unfiltered} ×
{0, 2, 4 obstacles} × {offloading, gating} × {lipschitz, path, oracle} × 25 drives (every drive
counted), fanned out over processes. Baseline, measured in the same run: one process (serial) on a
sample of 24 drives spread over the cells, so the ratio says what the fan-out buys. Also reports the
CPU seconds (this process and its workers), which do not depend on other load on the machine.
With `--out DIR` it also writes what `seo-eval --out DIR` writes for the same protocol (results.json,
tables.md, plots). Last line: one JSON object.

`--world highway-env` also runs the same protocol in highway-env (config/highway_env.yaml, its
vehicle's tables) in the same run, after the simulator's, and reports its runs/s beside the simulator's
(`highway_env` in the JSON line; `highway_env_speed_ratio` = its runs/s / the simulator's); with
`--out DIR` the two worlds' results go to DIR/sim/ and DIR/highway-env/. `SEO_BENCH_RUNS=N` shortens
every cell to N drives.

    .venv/bin/python bench/eval_speed.py [--out DIR] [--world highway-env]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from pathlib import Path

from seod_experiments.closed_loop import OUTCOMES
from seod_experiments.executors import default_workers, process_map, serial_map
from seod_experiments.grid import EvaluationGrid
from seod_experiments.plots import plot
from seod_experiments.report import CellSummary, markdown_tables, results_document, summarise
from seod_experiments.runs import RunJob, RunResult, run_grid

from seod import resources, strict_json
from seod.config import Config, load_config

RUNS = int(os.environ.get("SEO_BENCH_RUNS", "25"))


def cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main() -> dict[str, object]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=None, help="also write the protocol's results here")
    parser.add_argument(
        "--world", choices=("sim", "highway-env"), default="sim", help="highway-env: both worlds, side by side"
    )
    args = parser.parse_args()
    workers = default_workers()
    base = load_config()
    protocol = EvaluationGrid(runs=RUNS)
    specs = protocol.specs()
    sample = specs[:: max(1, len(specs) // 24)][:24]
    job = RunJob(base)
    start, cpu0 = time.perf_counter(), cpu_s()
    list(serial_map(job, sample))
    serial_wall = time.perf_counter() - start
    serial_rate = len(sample) / serial_wall
    serial_cpu = cpu_s() - cpu0

    start, cpu0 = time.perf_counter(), cpu_s()
    results = run_grid(protocol, base, process_map(workers) if workers > 1 else serial_map)
    wall = time.perf_counter() - start
    cpu = cpu_s() - cpu0
    sim_s = sum(r.sim_s for r in results)
    cells = summarise(results)
    outcomes = {o: sum(c.outcomes[o] for c in cells) for o in OUTCOMES}
    filtered = [c for c in cells if c.control == "filtered"]
    result: dict[str, object] = {
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "runs": len(results),
        "cells": len(cells),
        "runs_per_s": round(len(results) / wall, 2),
        "sim_per_wall": round(sim_s / wall, 1),
        "workers": workers,
        "outcomes": outcomes,
        "filtered_collided": sum(c.outcomes["collided"] for c in filtered),
        "filtered_off_road": sum(c.outcomes["off_road"] for c in filtered),
        "serial_runs_per_s": round(serial_rate, 2),
        "serial_cpu_s_per_run": round(serial_cpu / len(sample), 3),
        "ratio_to_serial": round(len(results) / wall / serial_rate, 2),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    print(
        f"full protocol: {len(cells)} cells × {protocol.runs} drives = {len(results)} drives in {wall:.1f} s wall, "
        f"{cpu:.1f} s CPU on {workers} processes (goal ≤ 180 s); outcomes {outcomes}"
    )
    print(
        f"{result['runs_per_s']} runs/s, {result['sim_per_wall']} simulated s per wall s; serial baseline "
        f"{result['serial_runs_per_s']} runs/s → {result['ratio_to_serial']}× with the fan-out "
        f"(load average {result['load_avg_1min']} on {os.cpu_count()} CPUs: other work inflates the wall time)"
    )
    both = args.world == "highway-env"
    if args.out is not None:
        write(args.out / "sim" if both else args.out, protocol, base, cells, results)
    if both:
        result.update(highway_env(result, workers, args.out))
    print(json.dumps(result))
    return result


def write(
    out: Path, protocol: EvaluationGrid, base: Config, cells: list[CellSummary], results: list[RunResult]
) -> None:
    out.mkdir(parents=True, exist_ok=True)
    document = results_document(protocol, base, cells, results)
    (out / "results.json").write_text(strict_json.dumps(document, indent=1, sort_keys=True) + "\n")
    (out / "tables.md").write_text(markdown_tables(cells, [p.name for p in base.optimizable]))
    plot(cells, out, results)
    print(f"wrote {out}/results.json, tables.md and plots")


def highway_env(sim: dict[str, object], workers: int, out: Path | None) -> dict[str, object]:
    """The same protocol in highway-env, timed the same way, beside the simulator's figures."""
    base = load_config(resources.config_dir() / "highway_env.yaml")
    protocol = EvaluationGrid(runs=RUNS, world="highway-env")
    start, cpu0 = time.perf_counter(), cpu_s()
    results = run_grid(protocol, base, process_map(workers) if workers > 1 else serial_map)
    wall = time.perf_counter() - start
    cpu = cpu_s() - cpu0
    cells = summarise(results)
    filtered = [c for c in cells if c.control == "filtered"]
    runs_per_s = len(results) / wall
    figures: dict[str, object] = {
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "runs": len(results),
        "runs_per_s": round(runs_per_s, 2),
        "cpu_s_per_run": round(cpu / len(results), 3),
        "outcomes": {o: sum(c.outcomes[o] for c in cells) for o in OUTCOMES},
        "filtered_collided": sum(c.outcomes["collided"] for c in filtered),
        "filtered_off_road": sum(c.outcomes["off_road"] for c in filtered),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    sim_rate = sim["runs_per_s"]
    ratio = round(runs_per_s / sim_rate, 2) if isinstance(sim_rate, float) and sim_rate > 0 else None
    print(
        f"highway-env: {len(results)} drives in {wall:.1f} s wall, {cpu:.1f} s CPU: {figures['runs_per_s']} runs/s "
        f"beside {sim_rate} in sim (x{ratio}); outcomes {figures['outcomes']} (highway-env's verdict)"
    )
    if out is not None:
        write(out / "highway-env", protocol, base, cells, results)
    return {"highway_env": figures, "highway_env_speed_ratio": ratio}


if __name__ == "__main__":
    main()
