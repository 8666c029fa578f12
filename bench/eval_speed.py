"""Wall time of the full evaluation protocol (SEO.md §9) on this machine.

The whole protocol as `seo-eval` runs it by default: {τ = 20, 25 ms} × {filtered, unfiltered} ×
{0, 2, 4 obstacles} × {offloading, gating} × 25 collision-free runs, plus the oracle cells, fanned
out over processes. Baseline, measured in the same run: one process (serial) on the first 24 drives,
so the ratio says what the fan-out buys. Last line: one JSON object.
"""

from __future__ import annotations

import json
import os
import time

from seod_tools import evaluation as ev

RUNS = int(os.environ.get("SEO_BENCH_RUNS", "25"))


def main() -> dict[str, object]:
    workers = ev.default_workers()
    protocol = ev.Protocol(runs=RUNS)
    sample = [ev.RunSpec(*cell[:4], seed, cell[4]) for cell in protocol.cells()[:12] for seed in range(2)]
    start = time.perf_counter()
    serial = list(ev.serial_map(ev.run_one, sample))
    serial_wall = time.perf_counter() - start
    serial_rate = len(serial) / serial_wall

    start = time.perf_counter()
    results = ev.run_protocol(protocol, ev.process_map(workers) if workers > 1 else ev.serial_map)
    wall = time.perf_counter() - start
    sim_s = sum(r.sim_s for r in results)
    cells = ev.summarise(results, protocol.runs)
    short = [c for c in cells if c.runs < protocol.runs]
    result: dict[str, object] = {
        "wall_s": round(wall, 1),
        "runs": len(results),
        "runs_per_s": round(len(results) / wall, 2),
        "sim_per_wall": round(sim_s / wall, 1),
        "workers": workers,
        "discarded": sum(not r.valid for r in results),
        "cells_short_of_runs": len(short),
        "serial_runs_per_s": round(serial_rate, 2),
        "ratio_to_serial": round(len(results) / wall / serial_rate, 2),
    }
    print(
        f"full protocol: {len(cells)} cells × {protocol.runs} valid runs: {len(results)} drives "
        f"({result['discarded']} discarded) in {wall:.1f} s on {workers} processes (goal ≤ 180 s)"
    )
    print(
        f"{result['runs_per_s']} runs/s, {result['sim_per_wall']} simulated s per wall s; serial baseline "
        f"{result['serial_runs_per_s']} runs/s → {result['ratio_to_serial']}× with the fan-out"
    )
    if short:
        print(f"{len(short)} cells did not reach {protocol.runs} valid runs within the attempt budget")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
