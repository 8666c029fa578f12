"""Benchmark of the safety part: table probe and Ψ per tick, and the table's conservativeness.

Prints the median time of one `ExpirationTable.delta_max` probe (baseline in the same run: φ computed
directly, `true_delta_max`), of Ψ for 4 obstacles, and two sweeps comparing the shipped tables with the
exact expiration computed directly (certified walk, no table, over three times the table's horizon,
∞ only where the held path provably never comes near — `never_unsafe`): ≥ 10⁶ random states, and
every state (each obstacle, each tick, ground truth) of protocol drives (`--drives` seeds of every
τ × control × obstacle cell, gating, path expiration). Counted: optimistic states (T > φ, must be 0),
and among them those where T is ∞ but φ finite (must be 0); the median T/φ (what the table gives
away). Last line: one JSON object.

The on-line method (`seod.safety.online`, the certified walk per window with the table as fallback) is
checked the same way: its answer against the exact expiration over `--online-states` of the random
states and of the drive states (optimistic must be 0), and its cost per call at 4 obstacles over the
4-obstacle drives' ticks (p50/p99, beside the table probe and the oracle's full walk on the same ticks).

Times are given twice: wall clock (what a tick sees, inflated by other processes on a shared machine)
and the thread's CPU time (`time.thread_time`: the work itself, what the energy ledger charges).

    .venv/bin/python bench/lut_probe.py [--states N] [--drives N] [--online-states N] [--config F]
        [--json-out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from seod_experiments.closed_loop import simulate
from seod_experiments.grid import MAX_SIM_S, EvaluationGrid, RunSpec, variant

from seod.config import DEFAULT_CONFIG, SafetyConfig, load_config
from seod.drivers import GroundTruth
from seod.safety.expiration import (
    certified_arclength,
    lipschitz_time,
    never_unsafe_np,
    sampled_arclength,
    time_from_arclength,
    time_from_arclength_np,
    true_delta_max,
)
from seod.safety.filter import SafetyFilter
from seod.safety.model import beta_from_steering, beta_max, r_min_np
from seod.safety.online import OnlineExpiration
from seod.safety.table import ExpirationTable, load_table


def median_us(
    fn: object, calls: list[tuple[object, ...]], repeats: int = 15, clock: Any = time.perf_counter
) -> float:
    """Median over `repeats` rounds of the mean time per call (µs), on `clock` (wall or thread CPU)."""
    f = fn  # local name: the loop below is what is measured
    rounds = []
    for _ in range(repeats):
        start = clock()
        for args in calls:
            f(*args)  # type: ignore[operator]
        rounds.append((clock() - start) / len(calls) * 1e6)
    return statistics.median(rounds)


def per_call_us(fn: Any, calls: list[tuple[Any, ...]]) -> dict[str, float]:
    """p50/p99 of single calls, wall and thread CPU time (µs)."""
    wall, cpu = [], []
    for args in calls:
        c0, w0 = time.thread_time(), time.perf_counter()
        fn(*args)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.thread_time() - c0)
    w, c = np.array(wall) * 1e6, np.array(cpu) * 1e6
    return {
        "wall_p50_us": float(np.percentile(w, 50)),
        "wall_p99_us": float(np.percentile(w, 99)),
        "cpu_p50_us": float(np.percentile(c, 50)),
        "cpu_p99_us": float(np.percentile(c, 99)),
        "cpu_mean_us": float(c.mean()),
    }


def random_states(n: int, cfg: SafetyConfig, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    xi = rng.uniform(-math.pi, math.pi, n)
    r = r_min_np(xi, cfg) + rng.uniform(0.0, 60.0, n)
    beta = rng.uniform(-beta_max(cfg), beta_max(cfg), n)
    v = rng.uniform(0.0, cfg.v_max_mps, n)
    return r, xi, beta, v


def _direct_chunk(args: tuple[np.ndarray, np.ndarray, np.ndarray, SafetyConfig]) -> np.ndarray:
    r, xi, beta, cfg = args
    far = dataclasses.replace(cfg, horizon_m=3.0 * cfg.horizon_m)  # beyond what T itself certifies
    s = certified_arclength(r, xi, beta, far, min_step=0.001)
    # A walk that reached the long horizon: ∞ only if the path provably never comes near.
    return np.where(np.isinf(s) & ~never_unsafe_np(r, xi, beta, cfg), far.horizon_m, s)


def _drive_states(spec: RunSpec) -> np.ndarray:
    """(r, ξ, β, v) of every obstacle at every tick of one protocol drive, from the ground truth (the
    rows of one tick are consecutive: every obstacle of the scenario, every tick)."""
    base = load_config(_CONFIG[0])
    config = variant(base, spec)
    rows: list[tuple[float, float, float, float]] = []

    def observe(_loop: object, _plan: object, _record: object, truth: GroundTruth) -> None:
        beta = beta_from_steering(truth.steering_rad)
        rows.extend((o.r, o.xi, beta, truth.speed_mps) for o in truth.obstacles)

    simulate(config, f"straight_{spec.obstacles}", spec.seed, observers=[observe], max_time_s=MAX_SIM_S)
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


_CONFIG: list[Path] = [DEFAULT_CONFIG]


def protocol_states(drives: int, config: Path) -> tuple[tuple[np.ndarray, ...], list[np.ndarray]]:
    """Every drive state, and the per-tick rows (ticks × 4 obstacles × (r, ξ, β, v)) of the 4-obstacle
    drives."""
    _CONFIG[0] = config
    protocol = EvaluationGrid(methods=["gating"], expirations=["path"], runs=drives)
    specs = protocol.specs()
    with ProcessPoolExecutor(max_workers=2) as pool:
        parts = list(pool.map(_drive_states, specs))
    rows = np.concatenate(parts) if parts else np.zeros((0, 4))
    four = [p.reshape(-1, 4, 4) for p, spec in zip(parts, specs, strict=True) if spec.obstacles == 4]
    return (rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]), four


def online_sweep(
    online: OnlineExpiration, phi: np.ndarray, states: tuple[np.ndarray, ...], n: int
) -> dict[str, float]:
    """The on-line answer against φ (computed directly) for n states spread over `states`."""
    r, xi, beta, v = states
    pick = (
        np.unique(np.linspace(0, r.size - 1, min(n, r.size)).astype(np.int64)) if r.size else np.zeros(0, int)
    )
    before = online.stats.fallbacks
    got = np.array(
        [online.delta_max([(float(r[i]), float(xi[i]))], float(beta[i]), float(v[i])) for i in pick]
    )
    ref = phi[pick]
    above = np.flatnonzero(got > ref)
    # φ here is the 1 mm walk, a lower bound too (the on-line walk steps down to 0.5 mm, like the
    # oracle): an answer above it is optimistic only if it is above the true s*. Check each against the
    # fine fixed-step reference (an upper estimate of s*), as `sweep` does for the table.
    cfg = online.cfg
    confirmed = sum(
        got[k] > time_from_arclength(sampled_arclength(r[i], xi[i], beta[i], cfg, step=0.0005), v[i], cfg)
        for k, i in zip(above, pick[above], strict=True)
    )
    both = np.isfinite(ref) & (ref > 0.0) & np.isfinite(got)
    cap = online.cap_s
    below_cap = both & (ref < cap)
    return {
        "states": int(pick.size),
        "above_direct": int(above.size),
        "optimistic": int(confirmed),
        "fallbacks": int(online.stats.fallbacks - before),
        # Below the window cap the on-line answer should be the exact one (T/φ is what the table gives).
        "median_ratio_below_cap": float(np.median(got[below_cap] / ref[below_cap]))
        if np.any(below_cap)
        else 1.0,
    }


def direct_arclength(r: np.ndarray, xi: np.ndarray, beta: np.ndarray, cfg: SafetyConfig) -> np.ndarray:
    """φ_path's arc length for every state, computed directly (2 processes, 50k states a chunk)."""
    chunk = 50_000
    jobs = [(r[i : i + chunk], xi[i : i + chunk], beta[i : i + chunk], cfg) for i in range(0, r.size, chunk)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        s = np.concatenate(list(pool.map(_direct_chunk, jobs)))
    offset = r - r_min_np(xi, cfg)
    return np.where(offset < min(cfg.bands_m), 0.0, s)


def sweep(
    table: ExpirationTable, phi: np.ndarray, states: tuple[np.ndarray, ...], cfg: SafetyConfig
) -> dict[str, float]:
    r, xi, beta, v = states
    t = table.delta_max_np(r, xi, beta, v)
    optimistic = np.flatnonzero(t > phi)
    # Re-check any flagged state with the fine fixed-step reference (an upper estimate of φ).
    confirmed = sum(
        t[i] > time_from_arclength(sampled_arclength(r[i], xi[i], beta[i], cfg, step=0.001), v[i], cfg)
        for i in optimistic[:1000]
    )
    both = np.isfinite(phi) & (phi > 0.0) & np.isfinite(t)
    return {
        "states": int(t.size),
        "optimistic": int(optimistic.size),
        "optimistic_inf": int(np.sum(np.isinf(t) & np.isfinite(phi))),
        "optimistic_confirmed": int(confirmed),
        "median_ratio": float(np.median(t[both] / phi[both])),
        "p10_ratio": float(np.percentile(t[both] / phi[both], 10)),
        "table_finite_phi_inf": int(np.sum(np.isfinite(t) & np.isinf(phi))),
        "table_zero_phi_positive": int(np.sum((t == 0.0) & (phi > 0.0))),
    }


def report(results: dict[str, dict[str, float]]) -> None:
    for m, res in results.items():
        print(
            f"  {m:9s}: optimistic {res['optimistic']} (∞ where φ finite: {res['optimistic_inf']}; confirmed by "
            f"fine sampling: {res['optimistic_confirmed']}), median T/φ {res['median_ratio']:.3f}, 10th pct "
            f"{res['p10_ratio']:.3f}, T finite where φ = ∞: {res['table_finite_phi_inf']}, T = 0 where φ > 0: "
            f"{res['table_zero_phi_positive']}"
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=1_000_000)
    parser.add_argument("--drives", type=int, default=25, help="seeds per protocol cell for the drive sweep")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--online-states", type=int, default=50_000, help="states for the on-line check")
    parser.add_argument("--json-out", type=Path, help="also write the JSON line to this file")
    parser.add_argument("--probe-only", action="store_true", help="only the per-tick costs (no sweeps)")
    args = parser.parse_args()
    config = load_config(args.config)
    cfg = config.safety
    tables = {m: load_table(cfg.lut_path.with_name(f"{m}.npz"), cfg, m) for m in ("path", "lipschitz")}  # type: ignore[arg-type]
    table = tables[cfg.method]
    print(f"table {table.path} ({table.method}), cells {table.values.shape}")

    # --- per-tick costs -------------------------------------------------------------------------------
    r, xi, beta, v = random_states(2000, cfg, seed=1)
    one = [([(float(r[i]), float(xi[i]))], float(beta[i]), float(v[i])) for i in range(2000)]
    four = [
        ([(float(r[(i + k) % 2000]), float(xi[(i + k) % 2000])) for k in range(4)], 0.1, 10.0)
        for i in range(2000)
    ]
    probe = median_us(table.delta_max, one)
    probe_cpu = median_us(table.delta_max, one, clock=time.thread_time)
    probe4 = median_us(table.delta_max, four)
    direct = median_us(lambda o, b, s: true_delta_max(o, b, s, cfg), one[:100], repeats=3)
    psi = SafetyFilter(cfg)
    filter4 = median_us(
        psi.filter_beta, [(obs, 0.3 if i % 2 else -0.3) for i, (obs, _, _) in enumerate(four)]
    )
    print(f"probe, 1 obstacle:   {probe:8.3f} µs (median wall), {probe_cpu:.3f} µs thread CPU")
    print(f"probe, 4 obstacles:  {probe4:8.3f} µs")
    print(f"baseline φ direct:   {direct:8.1f} µs per obstacle  → table {direct / probe:,.0f}× faster")
    print(f"Ψ, 4 obstacles:      {filter4:8.2f} µs per tick")

    if args.probe_only:
        line = json.dumps(
            {
                "probe_median_us": round(probe, 3),
                "probe_cpu_median_us": round(probe_cpu, 3),
                "probe_4_obstacles_us": round(probe4, 3),
                "filter_us_4_obstacles": round(filter4, 2),
                "direct_over_probe": round(direct / probe, 1),
                "load_average_1min": round(os.getloadavg()[0], 2),
            }
        )
        if args.json_out:
            args.json_out.parent.mkdir(parents=True, exist_ok=True)
            args.json_out.write_text(line + "\n", encoding="utf-8")
        print(line)
        return 0

    # --- conservativeness sweep -------------------------------------------------------------------------
    start = time.monotonic()
    states = random_states(args.states, cfg, seed=2)
    r, xi, beta, v = states
    s_direct = direct_arclength(r, xi, beta, cfg)
    phi_path = time_from_arclength_np(s_direct, v, cfg)
    phi_lip = np.where(r - r_min_np(xi, cfg) < min(cfg.bands_m), 0.0, lipschitz_time(r, xi, beta, cfg))
    phi_lip = np.where(v > cfg.v_max_mps, phi_lip * cfg.v_max_mps / np.maximum(v, 1e-300), phi_lip)
    results = {
        "path": sweep(tables["path"], phi_path, states, cfg),
        "lipschitz": sweep(tables["lipschitz"], phi_lip, states, cfg),
    }
    print(f"sweep over {args.states:,} random states ({time.monotonic() - start:.1f} s; φ computed directly)")
    report(results)

    start = time.monotonic()
    driven, four_ticks = protocol_states(args.drives, args.config)
    dr, dxi, dbeta, dv = driven
    ok = (dr > 0) & (np.abs(dbeta) <= beta_max(cfg))
    driven = tuple(a[ok] for a in driven)
    dr, dxi, dbeta, dv = driven
    d_path = time_from_arclength_np(direct_arclength(dr, dxi, dbeta, cfg), dv, cfg)
    d_lip = np.where(dr - r_min_np(dxi, cfg) < min(cfg.bands_m), 0.0, lipschitz_time(dr, dxi, dbeta, cfg))
    d_lip = np.where(dv > cfg.v_max_mps, d_lip * cfg.v_max_mps / np.maximum(dv, 1e-300), d_lip)
    drives = {
        "path": sweep(tables["path"], d_path, driven, cfg),
        "lipschitz": sweep(tables["lipschitz"], d_lip, driven, cfg),
    }
    print(
        f"sweep over every state of {len(EvaluationGrid(methods=['gating'], expirations=['path'], runs=args.drives).specs())} "
        f"protocol drives: {dr.size:,} states ({time.monotonic() - start:.1f} s)"
    )
    report(drives)
    # --- the on-line method ------------------------------------------------------------------------------
    cap_s = (config.runtime.max_window + 1) * config.runtime.tau_s
    online = OnlineExpiration(table, cap_s, clock=time.perf_counter)
    start = time.monotonic()
    on_random = online_sweep(online, phi_path, states, args.online_states)
    on_drive = online_sweep(online, d_path, driven, args.online_states)
    print(
        f"on-line ({time.monotonic() - start:.1f} s; cap {cap_s:.2f} s, budget {online.options.budget_steps} steps / "
        f"{online.options.budget_ms} ms):"
    )
    for name, res in (("random", on_random), ("drives", on_drive)):
        print(
            f"  {name:9s}: optimistic {res['optimistic']} of {res['states']:,}, fallbacks {res['fallbacks']}, "
            f"median online/φ below the cap {res['median_ratio_below_cap']:.4f}"
        )
    margin = cfg.range_margin_m
    ticks4 = [
        ([(max(float(o[0]) - margin, 1e-6), float(o[1])) for o in tick], float(tick[0, 2]), float(tick[0, 3]))
        for part in four_ticks
        for tick in part
    ]
    cost_online = per_call_us(online.delta_max, ticks4)
    cost_table = per_call_us(table.delta_max, ticks4)
    cost_oracle = per_call_us(
        lambda o, b, s: true_delta_max(o, b, s, cfg), ticks4[:: max(1, len(ticks4) // 2000)]
    )
    print(
        f"per call at 4 obstacles over {len(ticks4):,} ticks of the 4-obstacle drives (range margin applied):"
    )
    for name, c in (("on-line", cost_online), ("table", cost_table), ("oracle", cost_oracle)):
        print(
            f"  {name:8s}: CPU p50 {c['cpu_p50_us']:8.1f} µs, p99 {c['cpu_p99_us']:8.1f} µs; "
            f"wall p50 {c['wall_p50_us']:8.1f} µs, p99 {c['wall_p99_us']:8.1f} µs"
        )
    print(
        f"  on-line / table (CPU p50): {cost_online['cpu_p50_us'] / cost_table['cpu_p50_us']:.1f}×; "
        f"on-line / oracle (CPU mean): {cost_online['cpu_mean_us'] / cost_oracle['cpu_mean_us']:.3f}"
    )
    lip_vs_path = float(
        np.median(
            phi_lip[(phi_path > 0) & np.isfinite(phi_path)] / phi_path[(phi_path > 0) & np.isfinite(phi_path)]
        )
    )
    print(f"  median φ_lipschitz/φ_path: {lip_vs_path:.4f}")
    head = results[cfg.method]
    line = json.dumps(
        {
            "probe_median_us": round(probe, 3),
            "probe_cpu_median_us": round(probe_cpu, 3),
            "filter_us_4_obstacles": round(filter4, 2),
            "direct_over_probe": round(direct / probe, 1),
            "states": args.states,
            "optimistic": head["optimistic"],
            "optimistic_inf": head["optimistic_inf"],
            "optimistic_lipschitz": results["lipschitz"]["optimistic"],
            "median_ratio": round(head["median_ratio"], 4),
            "drive_states": drives["path"]["states"],
            "drive_optimistic": drives["path"]["optimistic"],
            "drive_optimistic_inf": drives["path"]["optimistic_inf"],
            "drive_optimistic_lipschitz": drives["lipschitz"]["optimistic"],
            "online_states": on_random["states"] + on_drive["states"],
            "online_optimistic": on_random["optimistic"] + on_drive["optimistic"],
            "online_fallbacks": on_random["fallbacks"] + on_drive["fallbacks"],
            "online_above_1mm_walk": on_random["above_direct"] + on_drive["above_direct"],
            "online_ticks_4_obstacles": len(ticks4),
            "online_cpu_p50_us_4_obstacles": round(cost_online["cpu_p50_us"], 1),
            "online_cpu_p99_us_4_obstacles": round(cost_online["cpu_p99_us"], 1),
            "online_wall_p50_us_4_obstacles": round(cost_online["wall_p50_us"], 1),
            "online_wall_p99_us_4_obstacles": round(cost_online["wall_p99_us"], 1),
            "table_cpu_p50_us_4_obstacles": round(cost_table["cpu_p50_us"], 2),
            "oracle_cpu_p50_us_4_obstacles": round(cost_oracle["cpu_p50_us"], 1),
            "online_over_oracle_cpu_mean": round(cost_online["cpu_mean_us"] / cost_oracle["cpu_mean_us"], 4),
            "load_average_1min": round(os.getloadavg()[0], 2),
        }
    )
    if args.json_out:
        args.json_out.parent.mkdir(parents=True, exist_ok=True)
        args.json_out.write_text(line + "\n", encoding="utf-8")
    print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
