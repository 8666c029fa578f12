"""Benchmark of the safety part: table probe and Ψ per tick, and the table's conservativeness.

Prints the median time of one `ExpirationTable.delta_max` probe (baseline in the same run: φ computed
directly, `true_delta_max`), of Ψ for 4 obstacles, and two sweeps comparing the shipped tables with the
exact expiration computed directly (certified walk, no table, over three times the table's horizon,
∞ only where the held path provably never comes near — `never_unsafe`): ≥ 10⁶ random states, and
every state (each obstacle, each tick, ground truth) of protocol drives (`--drives` seeds of every
τ × control × obstacle cell, gating, path expiration). Counted: optimistic states (T > φ, must be 0),
and among them those where T is ∞ but φ finite (must be 0); the median T/φ (what the table gives
away). Last line: one JSON object.

    .venv/bin/python bench/lut_probe.py [--states N] [--drives N] [--config F]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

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
from seod.safety.table import ExpirationTable, load_table


def median_us(fn: object, calls: list[tuple[object, ...]], repeats: int = 15) -> float:
    """Median over `repeats` rounds of the mean time per call (µs)."""
    f = fn  # local name: the loop below is what is measured
    rounds = []
    for _ in range(repeats):
        start = time.perf_counter()
        for args in calls:
            f(*args)  # type: ignore[operator]
        rounds.append((time.perf_counter() - start) / len(calls) * 1e6)
    return statistics.median(rounds)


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
    """(r, ξ, β, v) of every obstacle at every tick of one protocol drive, from the ground truth."""
    base = load_config(_CONFIG[0])
    config = variant(base, spec)
    rows: list[tuple[float, float, float, float]] = []

    def observe(_loop: object, _plan: object, _record: object, truth: GroundTruth) -> None:
        beta = beta_from_steering(truth.steering_rad)
        rows.extend((o.r, o.xi, beta, truth.speed_mps) for o in truth.obstacles)

    simulate(config, f"straight_{spec.obstacles}", spec.seed, observers=[observe], max_time_s=MAX_SIM_S)
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


_CONFIG: list[Path] = [DEFAULT_CONFIG]


def protocol_states(drives: int, config: Path) -> tuple[np.ndarray, ...]:
    _CONFIG[0] = config
    protocol = EvaluationGrid(methods=["gating"], expirations=["path"], runs=drives)
    with ProcessPoolExecutor(max_workers=2) as pool:
        parts = list(pool.map(_drive_states, protocol.specs()))
    rows = np.concatenate(parts) if parts else np.zeros((0, 4))
    return rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]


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
    args = parser.parse_args()
    cfg = load_config(args.config).safety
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
    probe4 = median_us(table.delta_max, four)
    direct = median_us(lambda o, b, s: true_delta_max(o, b, s, cfg), one[:100], repeats=3)
    psi = SafetyFilter(cfg)
    filter4 = median_us(
        psi.filter_beta, [(obs, 0.3 if i % 2 else -0.3) for i, (obs, _, _) in enumerate(four)]
    )
    print(f"probe, 1 obstacle:   {probe:8.3f} µs (median)")
    print(f"probe, 4 obstacles:  {probe4:8.3f} µs")
    print(f"baseline φ direct:   {direct:8.1f} µs per obstacle  → table {direct / probe:,.0f}× faster")
    print(f"Ψ, 4 obstacles:      {filter4:8.2f} µs per tick")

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
    driven = protocol_states(args.drives, args.config)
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
    lip_vs_path = float(
        np.median(
            phi_lip[(phi_path > 0) & np.isfinite(phi_path)] / phi_path[(phi_path > 0) & np.isfinite(phi_path)]
        )
    )
    print(f"  median φ_lipschitz/φ_path: {lip_vs_path:.4f}")
    head = results[cfg.method]
    print(
        json.dumps(
            {
                "probe_median_us": round(probe, 3),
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
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
