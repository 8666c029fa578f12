"""Work per daemon step, in one process on a virtual clock: the in-process simulator drives, the real
detectors, controller, Ψ and table run, and every tick is logged to a Rerun file.

Three variants of the same drive, interleaved (`--rounds` times each, so a change in the machine's load
hits all of them alike): no telemetry (the baseline), Rerun written on the loop thread (`threaded=False`,
the old way) and Rerun handed to the writer thread (the default). Per step: wall time (what the tick
takes) and the loop thread's CPU time (`time.thread_time`: the work itself, blind to other processes;
the writer thread's CPU is not in it, the wait for the GIL is in the wall time). `ratio_p50_to_bare` is
the writer-thread variant's wall p50 over the baseline's. `--pace` sleeps out each tick's τ after the
step, as the daemon does (telling the telemetry it sleeps: the writer works in the slack); without it steps run back to back and the
writer competes with the loop for the GIL. Last line: one JSON object (also `--json-out FILE`).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from seod import resources
from seod.adapters.rrd_reader import entity_paths
from seod.adapters.telemetry import RerunTelemetry
from seod.clock import VirtualClock
from seod.config import load_config
from seod.daemon import Seod
from seod.records import NullTelemetry, Telemetry
from seod.runtime import build_drivers, build_loop

TICKS = 450  # one 100 m drive at ~11 m/s


def drive(telemetry: Telemetry, pace: bool) -> tuple[np.ndarray, np.ndarray]:
    """Wall and loop-thread CPU time per step (ms)."""
    config = load_config(resources.shipped_config("inprocess.yaml"))
    clock = VirtualClock()
    daemon = Seod.from_drivers(
        build_loop(config, clock), build_drivers(config, clock), clock, telemetry=telemetry
    )
    tau = config.runtime.tau_s
    wall, cpu = [], []
    try:
        for _ in range(TICKS):
            c0, w0 = time.thread_time(), time.perf_counter()
            daemon.step()
            w1 = time.perf_counter()
            wall.append(w1 - w0)
            cpu.append(time.thread_time() - c0)
            daemon.keeper.keep_time()
            if pace:  # as the daemon does: the loop says it sleeps, the writer works meanwhile
                telemetry.slack(True)
                time.sleep(max(0.0, tau - (time.perf_counter() - w0)))
                telemetry.slack(False)
    finally:
        daemon.close()
    return np.array(wall) * 1e3, np.array(cpu) * 1e3


def main() -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2, help="drives per variant, interleaved")
    parser.add_argument("--pace", action="store_true", help="sleep out τ after each step, as the daemon does")
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    samples: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {"bare": [], "inline": [], "threaded": []}
    contents: dict[str, dict[str, int]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            for variant in samples:
                rrd = Path(tmp) / f"{variant}-{k}.rrd"
                telemetry: Telemetry = (
                    NullTelemetry()
                    if variant == "bare"
                    else RerunTelemetry(rrd, recording_id="bench", threaded=variant == "threaded")
                )
                samples[variant].append(drive(telemetry, args.pace))
                dropped = getattr(telemetry, "dropped", 0)
                if variant != "bare":
                    contents[variant] = dict(entity_paths(rrd)) | {"__dropped__": dropped}
    result: dict[str, float | int | bool | str] = {"ticks": TICKS, "rounds": args.rounds, "paced": args.pace}
    for variant, runs in samples.items():
        wall = np.concatenate([w for w, _ in runs])
        cpu = np.concatenate([c for _, c in runs])
        result[f"{variant}_p50_ms"] = round(float(np.percentile(wall, 50)), 3)
        result[f"{variant}_p99_ms"] = round(float(np.percentile(wall, 99)), 3)
        result[f"{variant}_cpu_p50_ms"] = round(float(np.percentile(cpu, 50)), 3)
        result[f"{variant}_cpu_p99_ms"] = round(float(np.percentile(cpu, 99)), 3)
    result["step_p50_ms"] = result["threaded_p50_ms"]
    result["step_p99_ms"] = result["threaded_p99_ms"]
    result["ratio_p50_to_bare"] = round(float(result["threaded_p50_ms"]) / float(result["bare_p50_ms"]), 2)
    result["ratio_cpu_p50_to_bare"] = round(
        float(result["threaded_cpu_p50_ms"]) / float(result["bare_cpu_p50_ms"]), 2
    )
    result["inline_ratio_p50_to_bare"] = round(
        float(result["inline_p50_ms"]) / float(result["bare_p50_ms"]), 2
    )
    result["dropped_ticks"] = int(contents.get("threaded", {}).get("__dropped__", 0))
    same = {k: v for k, v in contents.get("inline", {}).items() if k != "__dropped__"} == {
        k: v for k, v in contents.get("threaded", {}).items() if k != "__dropped__"
    }
    result["same_entities_and_rows"] = same
    result["load_average_1min"] = round(os.getloadavg()[0], 2)
    for variant in samples:
        print(
            f"{variant:8s}: wall p50 {result[f'{variant}_p50_ms']} ms, p99 {result[f'{variant}_p99_ms']} ms; "
            f"loop-thread CPU p50 {result[f'{variant}_cpu_p50_ms']} ms, p99 {result[f'{variant}_cpu_p99_ms']} ms"
        )
    print(
        f"writer thread vs no telemetry: {result['ratio_p50_to_bare']}× wall p50, {result['ratio_cpu_p50_to_bare']}× "
        f"CPU p50 (on the loop thread: {result['inline_ratio_p50_to_bare']}× wall p50); dropped "
        f"{result['dropped_ticks']}; same entities and rows as on the loop thread: {same}"
    )
    line = json.dumps(result)
    if args.json_out:
        args.json_out.parent.mkdir(parents=True, exist_ok=True)
        args.json_out.write_text(line + "\n", encoding="utf-8")
    print(line)
    return result


if __name__ == "__main__":
    main()
