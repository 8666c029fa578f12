"""The drives of the protocol: one closed-loop drive per `RunSpec` (`run_one`), all of a grid
(`run_grid`) on an executor of `seod_experiments.executors`. Detectors and tables are shared per
process; every drive counts (none is dropped or replaced).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from seod_experiments import executors
from seod_experiments.closed_loop import Outcome, simulate
from seod_experiments.executors import Mapper, serial_map
from seod_experiments.grid import MAX_SIM_S, EvaluationGrid, RunSpec, variant

from seod.config import Config, ConfigError, SafetyConfig, check_window
from seod.detectors import OnnxDetector
from seod.runtime import build_detectors
from seod.safety.table import ExpirationTable, LutError, default_table


@dataclass
class RunResult:
    spec: RunSpec
    ticks: int
    sim_s: float
    outcome: Outcome
    gain: dict[str, float]  # per model, "average" (mean of the models) and "combined" (energy-weighted)
    energy_j: dict[str, dict[str, float]]  # model → baseline, seo
    window_delta_max: list[int]  # δmax of each window, in ticks
    mean_delta_max: float
    min_barrier_h: float
    ticks_h_negative: int
    min_distance_m: float
    max_output_age_ms: float
    freshness_violations: int
    interventions: int
    braking_ticks: int
    offloads: int
    accepted_offloads: int
    fallbacks: int
    own_verdict: dict[str, bool] = dataclasses.field(default_factory=dict)  # highway-env: our test too
    clipped: dict[str, int] = dataclasses.field(default_factory=dict)  # highway-env: clipped commands
    # The runtime's own energy (measured CPU time per tick at the platform's CPU power) and the net gain
    # that counts it on both sides (seod.energy): per model, "average", "combined".
    overhead_j: float = 0.0
    baseline_overhead_j: float = 0.0
    runtime_cpu_s: float = 0.0
    expiration_cpu_s: float = 0.0
    net_gain: dict[str, float] = field(default_factory=dict)
    online_fallbacks: int = 0

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


_DETECTORS: dict[tuple[str, ...], dict[str, OnnxDetector]] = {}
_TABLES: dict[SafetyConfig, ExpirationTable] = {}


def _shared(config: Config) -> tuple[dict[str, OnnxDetector], ExpirationTable]:
    """Detectors and tables are read-only during a run: one copy per process."""
    key = tuple(f"{p.name}={p.model}" for p in config.optimizable)
    if key not in _DETECTORS:
        _DETECTORS[key] = build_detectors(config)
    return _DETECTORS[key], _shared_table(config)


def run_one(spec: RunSpec, base: Config) -> RunResult:
    """One closed-loop drive for `spec` on the cell variant of `base`, in virtual time."""
    config = variant(base, spec)
    detectors, table = _shared(config)
    drive, loop = simulate(
        config,
        spec.scenario_file,
        spec.seed,
        detectors=detectors,
        table=table,
        oracle=spec.expiration == "oracle",
        offload=spec.method == "offloading",
        max_time_s=MAX_SIM_S,
        world=spec.world,
    )
    ledger = loop.ledger
    gain = {name: a.gain for name, a in ledger.accounts.items()}
    gain["average"] = mean(gain.values())
    gain["combined"] = ledger.gain
    net = ledger.net_gains()
    net_gain = dict(net["per_model"]) | {"average": net["average"], "combined": net["combined"]}
    online = getattr(getattr(loop.safety, "online", None), "stats", None)
    summary = drive.summary
    m = drive.safety
    return RunResult(
        spec=spec,
        ticks=drive.ticks,
        sim_s=drive.sim_s,
        outcome=drive.outcome,
        gain=gain,
        energy_j={n: {"baseline": a.baseline_j, "seo": a.seo_j} for n, a in ledger.accounts.items()},
        window_delta_max=drive.window_delta_max,
        mean_delta_max=mean(drive.window_delta_max),
        min_barrier_h=m.min_barrier_h,
        ticks_h_negative=m.ticks_h_negative,
        min_distance_m=m.min_distance_m,
        max_output_age_ms=m.max_output_age_ms,
        freshness_violations=m.freshness_violations,
        interventions=drive.interventions,
        braking_ticks=drive.braking_ticks,
        offloads=int(summary["offloads"]),
        accepted_offloads=int(summary["accepted_offloads"]),
        fallbacks=int(summary["fallbacks"]),
        own_verdict=drive.own_verdict,
        clipped=drive.clipped,
        overhead_j=ledger.overhead_j,
        baseline_overhead_j=ledger.runtime.baseline_j,
        runtime_cpu_s=ledger.runtime.seo_cpu_s,
        expiration_cpu_s=loop.phases.total_cpu_s["expiration"],
        net_gain=net_gain,
        online_fallbacks=online.fallbacks if online is not None else 0,
    )


@dataclass(frozen=True)
class RunJob:
    """`run_one` bound to a base config (picklable, for process pools and Dask workers)."""

    base: Config

    def __call__(self, spec: RunSpec) -> RunResult:
        return run_one(spec, self.base)


def run_grid(
    grid: EvaluationGrid,
    base: Config,
    mapper: Mapper = serial_map,
    progress: Callable[[int], None] | None = None,
    timeout_s: float | None = executors.TIMEOUT_S,
) -> list[RunResult]:
    """Every drive of the grid on `base`, in cell and seed order. None is dropped or replaced: the first
    drive that raises or runs past `timeout_s` stops the run (executors.TaskFailed; `usage` for a
    config error), on every executor."""
    job = executors.Guarded(RunJob(base), timeout_s, (ConfigError, LutError))
    results: list[RunResult] = []
    for result in mapper(job, grid.specs()):
        results.append(result)
        if progress is not None:
            progress(1)
    results.sort(key=lambda r: (r.spec.cell, r.spec.seed))
    return results


def check_variant(config: Config) -> None:
    """Raise (ConfigError, LutError) if a cell's config cannot run, before any drive: its window cap must
    be certified by the table at the cell's τ, and its table must load."""
    check_window(config)
    _shared_table(config)


def _shared_table(config: Config) -> ExpirationTable:
    safety = dataclasses.replace(config.safety, filtered=True)
    if safety not in _TABLES:
        _TABLES[safety] = default_table(config.safety)
    return _TABLES[safety]


def mean(values: Iterable[float]) -> float:
    items = list(values)
    return sum(items) / len(items) if items else math.nan
