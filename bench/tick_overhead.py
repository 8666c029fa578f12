"""Scheduler + energy bookkeeping per tick for 3 models, no inference (issue: core).

Baseline in the same run: a bare loop that charges every sample locally (what the vehicle does without
SEO), so the ratio shows what the window logic itself costs. Also what measuring the runtime costs:
the per-phase timer of a daemon tick (seod.phases: 9 laps, the tick closed, its CPU time charged to
the ledger), per tick. Last line: one JSON object.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from seod.energy import EnergyLedger, ModelEnergy
from seod.phases import BASELINE_PHASES, PHASES, PhaseTimer
from seod.scheduler import Decision, ModelSpec, Scheduler

TAU_S = 0.02
TICKS = 100_000


def main() -> dict[str, float]:
    models = [
        ModelSpec("camera", 1, "gating"),
        ModelSpec("lidar", 2, "sensor_gating"),
        ModelSpec("thermal", 3, "offload"),
    ]
    energy = ModelEnergy(inference_s=0.016211, power_w=7.0, period_s=TAU_S, p_meas_w=9.6, p_mech_w=2.4)
    ledger = EnergyLedger({m.name: energy for m in models})
    scheduler = Scheduler(models, TAU_S, max_window=50)
    rng = np.random.default_rng(0)
    deltas = rng.uniform(0.0, 1.2, size=TICKS).tolist()  # Δmax in s: windows of 0 … 50 ticks
    ready = {"thermal"}
    samples = np.empty(TICKS)
    clock = time.perf_counter_ns
    for k in range(TICKS):
        start = clock()
        plan = scheduler.step(lambda k=k: deltas[k], offload_eta_ticks=lambda _: 2, offload_ready=ready)
        for name, decision in plan.decisions.items():
            ledger.record(name, decision)
        samples[k] = clock() - start

    base_ledger = EnergyLedger({m.name: energy for m in models})
    base = np.empty(TICKS)
    for k in range(TICKS):
        start = clock()
        for m in models:
            base_ledger.record(m.name, Decision.COMPUTE if m.is_sample_tick(k) else Decision.IDLE)
        base[k] = clock() - start

    timer = PhaseTimer()
    timed = np.empty(TICKS // 10)
    for k in range(TICKS // 10):
        start = clock()
        timer.start()
        for phase in PHASES:
            timer.lap(phase)
        ledger.record_runtime(timer.cpu_of(PHASES), timer.cpu_of(BASELINE_PHASES))
        timer.finish()
        timed[k] = clock() - start

    p50, p99 = (float(np.percentile(samples, q)) / 1000.0 for q in (50, 99))
    t50, t99 = (float(np.percentile(timed, q)) / 1000.0 for q in (50, 99))
    b50 = float(np.percentile(base, 50)) / 1000.0
    result = {
        "p50_us": round(p50, 2),
        "p99_us": round(p99, 2),
        "ratio_p99_to_tau": round(p99 * 1e-6 / TAU_S, 6),
        "baseline_p50_us": round(b50, 2),
        "ratio_p50_to_baseline": round(p50 / b50, 2),
        "phase_timing_p50_us": round(t50, 2),
        "phase_timing_p99_us": round(t99, 2),
        "phase_timing_ratio_p50_to_scheduler": round(t50 / p50, 2),
    }
    print(f"ticks: {TICKS}, models: {len(models)}, combined gain over the run: {ledger.gain:.1%}")
    print(
        f"scheduler + ledger per tick: p50 {p50:.1f} µs, p99 {p99:.1f} µs = {result['ratio_p99_to_tau']:.4%} of τ"
    )
    print(f"baseline (local accounting only): p50 {b50:.1f} µs; ratio {result['ratio_p50_to_baseline']}×")
    print(f"per-phase timing of a tick (9 laps, charged): p50 {t50:.1f} µs, p99 {t99:.1f} µs ({t50 / p50:.1f}× the scheduler)")
    line = json.dumps(result)
    if len(sys.argv) > 2 and sys.argv[1] == "--json-out":
        Path(sys.argv[2]).parent.mkdir(parents=True, exist_ok=True)
        Path(sys.argv[2]).write_text(line + "\n", encoding="utf-8")
    print(line)
    return result


if __name__ == "__main__":
    main()
