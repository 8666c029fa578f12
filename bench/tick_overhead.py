"""Scheduler + energy bookkeeping per tick for 3 models, no inference (issue: core).

Baseline in the same run: a bare loop that charges every sample locally (what the vehicle does without
SEO), so the ratio shows what the window logic itself costs. Last line: one JSON object.
"""

from __future__ import annotations

import json
import time

import numpy as np

from seod.energy import EnergyLedger, ModelEnergy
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

    p50, p99 = (float(np.percentile(samples, q)) / 1000.0 for q in (50, 99))
    b50 = float(np.percentile(base, 50)) / 1000.0
    result = {
        "p50_us": round(p50, 2),
        "p99_us": round(p99, 2),
        "ratio_p99_to_tau": round(p99 * 1e-6 / TAU_S, 6),
        "baseline_p50_us": round(b50, 2),
        "ratio_p50_to_baseline": round(p50 / b50, 2),
    }
    print(f"ticks: {TICKS}, models: {len(models)}, combined gain over the run: {ledger.gain:.1%}")
    print(
        f"scheduler + ledger per tick: p50 {p50:.1f} µs, p99 {p99:.1f} µs = {result['ratio_p99_to_tau']:.4%} of τ"
    )
    print(f"baseline (local accounting only): p50 {b50:.1f} µs; ratio {result['ratio_p50_to_baseline']}×")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
