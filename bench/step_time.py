"""Work per daemon step, in one process on a virtual clock: the in-process simulator drives, the real
detectors, controller, Ψ and table run, and every tick is logged to a Rerun file.

Baseline, measured in the same run: the same drive with no telemetry, so the ratio is what Rerun
logging costs per tick. Last line: one JSON object.
"""

from __future__ import annotations

import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from seod import resources
from seod.adapters.telemetry import RerunTelemetry
from seod.clock import VirtualClock
from seod.config import load_config
from seod.daemon import Seod
from seod.records import NullTelemetry, Telemetry
from seod.runtime import build_drivers, build_loop

TICKS = 450  # one 100 m drive at ~11 m/s


def drive(telemetry: Telemetry) -> np.ndarray:
    config = load_config(resources.shipped_config("inprocess.yaml"))
    clock = VirtualClock()
    daemon = Seod.from_drivers(
        build_loop(config, clock), build_drivers(config, clock), clock, telemetry=telemetry
    )
    samples = []
    try:
        for _ in range(TICKS):
            start = time.perf_counter()
            daemon.step()
            samples.append(time.perf_counter() - start)
            daemon.keeper.keep_time()
    finally:
        daemon.close()
    return np.array(samples) * 1e3


def main() -> dict[str, float]:
    logging.basicConfig(level=logging.ERROR)
    bare = drive(NullTelemetry())
    with tempfile.TemporaryDirectory() as tmp:
        logged = drive(RerunTelemetry(Path(tmp) / "run.rrd", recording_id="bench"))
    result = {
        "step_p50_ms": round(float(np.percentile(logged, 50)), 3),
        "step_p99_ms": round(float(np.percentile(logged, 99)), 3),
        "bare_p50_ms": round(float(np.percentile(bare, 50)), 3),
        "bare_p99_ms": round(float(np.percentile(bare, 99)), 3),
    }
    result["ratio_p50_to_bare"] = round(result["step_p50_ms"] / result["bare_p50_ms"], 2)
    print(
        f"{TICKS} steps with Rerun telemetry: p50 {result['step_p50_ms']} ms, p99 {result['step_p99_ms']} ms"
    )
    print(f"without telemetry: p50 {result['bare_p50_ms']} ms, p99 {result['bare_p99_ms']} ms "
          f"→ telemetry costs {result['ratio_p50_to_bare']}× at p50")  # fmt: skip
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
