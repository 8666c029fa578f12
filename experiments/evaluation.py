"""The experiment protocol of SEO.md §9 in virtual time, on the daemon's own loop code.

One *run* = one 100 m drive of the simulator through `seod_experiments.closed_loop.ClosedLoop` (the real ONNX
detectors and controller, Ψ and the table T, and — for offloading — the virtual edge with the seeded
Rayleigh channel) on a `VirtualClock`, with the configuration of its cell.

A *cell* = (τ, control, obstacle count, method, expiration). Every cell runs the same seeds
(`seed`, `seed + 1`, … `seed + runs − 1`), so cells are paired, and every drive counts: a drive that
collides, leaves the road or stops is reported with its outcome, never replaced by another seed.

What a cell takes from the base config and what it overrides (`variant`):

* overridden: τ (`runtime.tau_ms`); the optimizable pipelines' periods, scaled with τ (a pipeline at
  p = k·τ in the config stays at k·τ: camera τ, LiDAR 2τ in the shipped config); Ω of the optimizable
  pipelines (`gating` or `offload`); the filter (`safety.filtered`); the expiration (`safety.method`:
  `lipschitz` or `path`, the shipped table of that method unless `safety.lut` names a table of the same
  method; `oracle`: Δmax computed directly by the path method's certified walk, no table).
* kept: everything else — `max_window`, `stale_after_ms`, the safety parameters, the platform profile
  (energy), the sensor data sheets, the radio, the controller, the models, the offload settings.

Mean δmax and its histogram are over windows (the δmax each window started with).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from seod_experiments.closed_loop import OUTCOMES, Outcome, simulate

from seod.config import Config, Optimization, SafetyConfig, check_window
from seod.detectors import OnnxDetector
from seod.energy import EnergyLedger, ModelEnergy
from seod.resources import portable_name
from seod.runtime import build_detectors
from seod.safety.table import ExpirationTable, default_table
from seod.scheduler import ModelSpec, Scheduler

Control = Literal["filtered", "unfiltered"]
Method = Literal["offloading", "gating"]
Expiration = Literal["lipschitz", "path", "oracle", "online"]
CONTROLS: tuple[Control, ...] = ("filtered", "unfiltered")
METHODS: tuple[Method, ...] = ("offloading", "gating")
EXPIRATIONS: tuple[Expiration, ...] = ("lipschitz", "path", "oracle", "online")
DEFAULT_EXPIRATIONS: tuple[Expiration, ...] = ("lipschitz", "path", "oracle")  # `online`: on request
OBSTACLES = (0, 2, 4)
TAUS_MS = (20.0, 25.0)
MAX_SIM_S = 30.0

Cell = tuple[float, str, int, str, str]
# Measured, not computed: the runtime's CPU time differs from run to run and machine to machine (the
# decisions, the detectors' energy and the gross gain do not). `deterministic_part` leaves them out.
MEASURED_KEYS = frozenset(
    {
        "overhead_j",
        "baseline_overhead_j",
        "runtime_cpu_s",
        "expiration_cpu_s",
        "net_gain",
        "runtime_cpu_ms_per_tick",
        "expiration_cpu_ms_per_tick",
    }
)


def deterministic_part(results: Any) -> Any:
    """`results` (results.json's content, or a part of it) without the measured keys."""
    if isinstance(results, dict):
        return {k: deterministic_part(v) for k, v in results.items() if k not in MEASURED_KEYS}
    if isinstance(results, list):
        return [deterministic_part(v) for v in results]
    return results


@dataclass(frozen=True)
class RunSpec:
    tau_ms: float
    control: Control
    obstacles: int
    method: Method
    expiration: Expiration
    seed: int

    @property
    def cell(self) -> Cell:
        return (self.tau_ms, self.control, self.obstacles, self.method, self.expiration)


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


# --- one run ----------------------------------------------------------------------------------------


def variant(base: Config, spec: RunSpec) -> Config:
    """The config of one protocol cell (see the module doc for what is overridden)."""
    optimization: Optimization = "offload" if spec.method == "offloading" else "gating"
    scale = spec.tau_ms / base.runtime.tau_ms
    pipelines = [
        dataclasses.replace(
            p,
            period_ms=p.period_ms * scale,
            optimization=optimization if p.subset == "optimizable" else p.optimization,
        )
        for p in base.pipelines
    ]
    method: Literal["path", "lipschitz"] = "lipschitz" if spec.expiration == "lipschitz" else "path"
    lut = base.safety.lut if method == base.safety.method else None
    safety = dataclasses.replace(
        base.safety,
        filtered=spec.control == "filtered",
        method=method,
        lut=lut,
        expiration="online" if spec.expiration == "online" else "table",
    )
    return base.replace(
        runtime=dataclasses.replace(base.runtime, tau_ms=spec.tau_ms), pipelines=pipelines, safety=safety
    )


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
        f"straight_{spec.obstacles}",
        spec.seed,
        detectors=detectors,
        table=table,
        oracle=spec.expiration == "oracle",
        offload=spec.method == "offloading",
        max_time_s=MAX_SIM_S,
    )
    ledger = loop.ledger
    gain = {name: a.gain for name, a in ledger.accounts.items()}
    gain["average"] = _mean(gain.values())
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
        mean_delta_max=_mean(drive.window_delta_max),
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
        overhead_j=ledger.overhead_j,
        baseline_overhead_j=ledger.runtime.baseline_j,
        runtime_cpu_s=ledger.runtime.seo_cpu_s,
        expiration_cpu_s=loop.phases.total_cpu_s["expiration"],
        net_gain=net_gain,
        online_fallbacks=online.fallbacks if online is not None else 0,
    )


# --- many runs --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Protocol:
    taus_ms: Sequence[float] = TAUS_MS
    controls: Sequence[Control] = CONTROLS
    obstacles: Sequence[int] = OBSTACLES
    methods: Sequence[Method] = METHODS
    expirations: Sequence[Expiration] = DEFAULT_EXPIRATIONS
    runs: int = 25
    seed: int = 0

    def cells(self) -> list[Cell]:
        return [
            (tau, control, n, method, expiration)
            for tau in self.taus_ms
            for control in self.controls
            for n in self.obstacles
            for method in self.methods
            for expiration in self.expirations
        ]

    def specs(self) -> list[RunSpec]:
        """Every drive: each cell on the same seeds."""
        return [
            RunSpec(c[0], c[1], c[2], c[3], c[4], s)  # type: ignore[arg-type]
            for c in self.cells()
            for s in range(self.seed, self.seed + self.runs)
        ]

    def as_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, Sequence) else v for k, v in dataclasses.asdict(self).items()}


Job = Callable[[RunSpec], RunResult]
Mapper = Callable[[Job, list[RunSpec]], Iterable[RunResult]]


@dataclass(frozen=True)
class RunJob:
    """`run_one` bound to a base config (picklable, for process pools and Dask workers)."""

    base: Config

    def __call__(self, spec: RunSpec) -> RunResult:
        return run_one(spec, self.base)


def serial_map(fn: Job, specs: list[RunSpec]) -> Iterable[RunResult]:
    return map(fn, specs)


def process_map(workers: int) -> Mapper:
    def mapper(fn: Job, specs: list[RunSpec]) -> Iterable[RunResult]:
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(workers) as pool:
            yield from pool.imap(fn, specs, chunksize=1)

    return mapper


def dask_map(scheduler: str) -> Mapper:
    """Runs on a Dask distributed cluster at `scheduler` (e.g. tcp://127.0.0.1:8786)."""

    def mapper(fn: Job, specs: list[RunSpec]) -> Iterable[RunResult]:
        from distributed import Client, as_completed

        with Client(scheduler) as client:  # type: ignore[no-untyped-call]
            futures = client.map(fn, specs, pure=False)
            order = {f.key: i for i, f in enumerate(futures)}
            done: dict[int, RunResult] = {}
            for future in as_completed(futures):  # type: ignore[no-untyped-call]
                done[order[future.key]] = future.result()
            yield from (done[i] for i in range(len(specs)))

    return mapper


def run_protocol(
    protocol: Protocol,
    base: Config,
    mapper: Mapper = serial_map,
    progress: Callable[[int], None] | None = None,
) -> list[RunResult]:
    """Every drive of the protocol on `base`, in cell and seed order. None is dropped or replaced."""
    results: list[RunResult] = []
    for result in mapper(RunJob(base), protocol.specs()):
        results.append(result)
        if progress is not None:
            progress(1)
    results.sort(key=lambda r: (r.spec.cell, r.spec.seed))
    return results


# --- reporting --------------------------------------------------------------------------------------


@dataclass
class CellSummary:
    tau_ms: float
    control: str
    obstacles: int
    method: str
    expiration: str
    runs: int
    outcomes: dict[str, int]
    gain: dict[str, float]
    mean_delta_max: float
    min_barrier_h: float
    ticks_h_negative: int
    min_distance_m: float
    max_output_age_ms: float
    freshness_violations: int
    interventions: int
    braking_ticks: int
    delta_max_histogram: dict[int, int] = field(default_factory=dict)
    net_gain: dict[str, float] = field(default_factory=dict)  # as `gain`, the runtime's energy counted
    overhead_j: float = 0.0  # mean per drive
    runtime_cpu_ms_per_tick: float = 0.0
    expiration_cpu_ms_per_tick: float = 0.0
    online_fallbacks: int = 0


def summarise(results: Sequence[RunResult]) -> list[CellSummary]:
    by_cell: dict[Cell, list[RunResult]] = {}
    for r in results:
        by_cell.setdefault(r.spec.cell, []).append(r)
    out = []
    for cell, rs in sorted(by_cell.items()):
        counts = Counter(r.outcome for r in rs)
        models = sorted({m for r in rs for m in r.gain})
        deltas = [d for r in rs for d in r.window_delta_max]
        out.append(
            CellSummary(
                tau_ms=cell[0],
                control=cell[1],
                obstacles=cell[2],
                method=cell[3],
                expiration=cell[4],
                runs=len(rs),
                outcomes={o: counts.get(o, 0) for o in OUTCOMES},
                gain={m: _mean(r.gain[m] for r in rs) for m in models},
                mean_delta_max=_mean(deltas),
                min_barrier_h=min(r.min_barrier_h for r in rs),
                ticks_h_negative=sum(r.ticks_h_negative for r in rs),
                min_distance_m=min(r.min_distance_m for r in rs),
                max_output_age_ms=max(r.max_output_age_ms for r in rs),
                freshness_violations=sum(r.freshness_violations for r in rs),
                interventions=sum(r.interventions for r in rs),
                braking_ticks=sum(r.braking_ticks for r in rs),
                delta_max_histogram=dict(sorted(Counter(deltas).items())),
                net_gain={m: _mean(r.net_gain[m] for r in rs) for m in models if all(m in r.net_gain for r in rs)},
                overhead_j=_mean(r.overhead_j for r in rs),
                runtime_cpu_ms_per_tick=1e3 * sum(r.runtime_cpu_s for r in rs) / max(1, sum(r.ticks for r in rs)),
                expiration_cpu_ms_per_tick=1e3 * sum(r.expiration_cpu_s for r in rs) / max(1, sum(r.ticks for r in rs)),
                online_fallbacks=sum(r.online_fallbacks for r in rs),
            )
        )
    return out


def _mean(values: Iterable[float]) -> float:
    items = list(values)
    return sum(items) / len(items) if items else math.nan


def _pct(value: float | None) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.1%}"


def _num(value: float, fmt: str = ".1f") -> str:
    return "∞" if value == math.inf else "—" if not math.isfinite(value) else format(value, fmt)


def _ratio(a: float | None, b: float | None) -> str:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b <= 0:
        return "—"
    return f"{a / b:.2f}"


def markdown_tables(cells: Sequence[CellSummary], models: Sequence[str] | None = None) -> str:
    """Gains and mean δmax with the expirations side by side, then outcomes and safety per cell."""
    names = list(models) if models else sorted({m for c in cells for m in c.gain} - {"average", "combined"})
    expirations = [e for e in EXPIRATIONS if any(c.expiration == e for c in cells)]
    lines = ["# SEO evaluation (SEO.md §9)", ""]
    for tau in sorted({c.tau_ms for c in cells}):
        index = {(c.control, c.obstacles, c.method, c.expiration): c for c in cells if c.tau_ms == tau}
        rows = sorted({k[:3] for k in index})
        head = " | ".join(f"{e} avg | {e} δmax" for e in expirations)
        lines += [
            f"## τ = {tau:g} ms — average energy gain of {', '.join(names)} and mean δmax (ticks), "
            "per expiration",
            "",
            f"| control | obstacles | method | {head} | path / lipschitz (gain) | path / lipschitz (δmax) |",
            "| --- | ---: | --- |" + " ---: | ---: |" * len(expirations) + " ---: | ---: |",
        ]
        for control, n, method in rows:
            parts = []
            for e in expirations:
                c = index.get((control, n, method, e))
                parts.append(f"{_pct(c.gain.get('average'))} | {_num(c.mean_delta_max)}" if c else "— | —")
            p, lip = index.get((control, n, method, "path")), index.get((control, n, method, "lipschitz"))
            ratio_g = _ratio(p.gain.get("average"), lip.gain.get("average")) if p and lip else "—"
            ratio_d = _ratio(p.mean_delta_max, lip.mean_delta_max) if p and lip else "—"
            lines.append(f"| {control} | {n} | {method} | {' | '.join(parts)} | {ratio_g} | {ratio_d} |")
        model_head = " | ".join(names)
        lines += [
            "",
            f"## τ = {tau:g} ms — per cell: gains per model, outcomes and ground-truth safety",
            "",
            f"| control | obstacles | method | expiration | runs | {model_head} | combined | net (combined) | finished | "
            "stopped | collided | off road | min h | ticks h < 0 | min r (m) | max output age (ms) | "
            "freshness violations | Ψ interventions | braking ticks |",
            "| --- | ---: | --- | --- | ---: |" + " ---: |" * len(names) + " ---: |" * 13,
        ]
        for (control, n, method, expiration), c in sorted(index.items()):
            o = c.outcomes
            gains = " | ".join(_pct(c.gain.get(m)) for m in names)
            lines.append(
                f"| {control} | {n} | {method} | {expiration} | {c.runs} | {gains} | {_pct(c.gain.get('combined'))} | "
                f"{_pct(c.net_gain.get('combined'))} | "
                f"{o['finished']} | {o['stopped']} | {o['collided']} | {o['off_road']} | "
                f"{_num(c.min_barrier_h, '.3f')} | {c.ticks_h_negative} | {_num(c.min_distance_m, '.2f')} | "
                f"{_num(c.max_output_age_ms, '.0f')} | {c.freshness_violations} | {c.interventions} | "
                f"{c.braking_ticks} |"
            )
        lines.append("")
    return "\n".join(lines)


def plot(cells: Sequence[CellSummary], out: Path) -> list[Path]:
    """PNG plots per τ: average gain and mean δmax per cell with the expirations side by side; δmax
    histograms per obstacle count and expiration (filtered control)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    expirations = [e for e in EXPIRATIONS if any(c.expiration == e for c in cells)]
    width = 0.8 / max(1, len(expirations))
    for tau in sorted({c.tau_ms for c in cells}):
        sel = [c for c in cells if c.tau_ms == tau]
        controls = sorted({c.control for c in sel})
        fig, axes = plt.subplots(2, len(controls), figsize=(6 * len(controls), 7), squeeze=False)
        for col, control in enumerate(controls):
            groups = sorted({(c.method, c.obstacles) for c in sel if c.control == control})
            labels = [f"{m}\n{n} obst." for m, n in groups]
            for k, e in enumerate(expirations):
                by = {(c.method, c.obstacles): c for c in sel if c.control == control and c.expiration == e}
                xs = [i + width * (k - (len(expirations) - 1) / 2) for i in range(len(groups))]
                gains = [by[g].gain.get("average", math.nan) if g in by else math.nan for g in groups]
                deltas = [by[g].mean_delta_max if g in by else math.nan for g in groups]
                axes[0][col].bar(xs, gains, width=width, label=e)
                axes[1][col].bar(xs, deltas, width=width, label=e)
            for row, ylabel in ((0, "average energy gain"), (1, "mean δmax (ticks)")):
                ax = axes[row][col]
                ax.set_xticks(range(len(groups)), labels, fontsize=8)
                ax.set_ylabel(ylabel)
                ax.set_title(f"{control}, τ = {tau:g} ms")
                ax.legend(fontsize=8, ncols=len(expirations))
            axes[0][col].set_ylim(0, 1.15)
        fig.tight_layout()
        path = out / f"gains_tau{tau:g}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

        counts = sorted({c.obstacles for c in sel})
        widest = max((max(c.delta_max_histogram, default=0) for c in sel), default=0)
        fig, axes = plt.subplots(
            len(expirations), len(counts), figsize=(4 * len(counts), 3 * len(expirations)), squeeze=False
        )
        for row, e in enumerate(expirations):
            for col, n in enumerate(counts):
                ax = axes[row][col]
                hist: Counter[int] = Counter()
                for c in sel:
                    if c.obstacles == n and c.control == "filtered" and c.expiration == e:
                        hist.update(c.delta_max_histogram)
                if hist:
                    ax.bar(list(hist), list(hist.values()), width=0.9)
                ax.set_xlim(-1, widest + 1)
                ax.set_xlabel("δmax (ticks)")
                ax.set_ylabel("windows")
                ax.set_title(f"{e}: {n} obstacles, τ = {tau:g} ms", fontsize=9)
        fig.tight_layout()
        path = out / f"delta_max_hist_tau{tau:g}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written


# --- sensor gating (SEO.md §6) ----------------------------------------------------------------------


def sensor_gating_gain(config: Config, pipeline: str, period_ticks: int, windows: Iterable[int]) -> float:
    """Gain of sensor gating for one pipeline's sensor at period δ over a sequence of δmax windows.

    Runs the real scheduler and charges the ledger. As in the protocol, a model at p = τ runs beside
    the sensor (it is not accounted): it keeps each window open until δmax, so in a window of W
    ticks the sensor samples ⌈W/δ⌉ times and is measured and computed once (SEO.md §5–§6). The sensor's
    data sheet is the pipeline's `sensor`; the inference power its platform entry (or the first entry
    for a pipeline without a model, e.g. the radar).
    """
    p = config.pipeline(pipeline)
    sheet = config.sensor_sheets.sensors[p.sensor]
    models = config.platform_profile.models
    power = models.get(p.power_entry) or next(iter(models.values()))
    tau = config.runtime.tau_s
    energy = ModelEnergy(
        power.inference_s, power.power_w, period_ticks * tau, sheet.p_meas_w, sheet.p_mech_w, True
    )
    ledger = EnergyLedger({pipeline: energy})
    specs = [ModelSpec(pipeline, period_ticks, "sensor_gating"), ModelSpec("_pace", 1, "gating")]
    scheduler = Scheduler(specs, tau, max_window=10**6)
    for window in windows:
        delta_s = (window + 0.5) * tau  # δmax = ⌊Δmax/τ⌋ = window

        def delta(d: float = delta_s) -> float:
            return d

        while True:
            plan = scheduler.step(delta)
            ledger.record(pipeline, plan.decisions[pipeline])
            if plan.window_ends:
                break
    return ledger.accounts[pipeline].gain


def sensor_gating_table(
    config: Config, window: int, run_windows: Sequence[int] | None = None
) -> list[dict[str, Any]]:
    """One row per pipeline (its sensor) and period τ, 2τ: the gain at δmax = `window` and over runs."""
    rows = []
    for p in config.pipelines:
        for period in (1, 2):
            rows.append(
                {
                    "sensor": p.name,
                    "period_ticks": period,
                    "window": window,
                    "gain_at_window": sensor_gating_gain(config, p.name, period, [window] * 200),
                    "gain_avg": sensor_gating_gain(config, p.name, period, run_windows)
                    if run_windows
                    else None,
                }
            )
    return rows


def default_workers() -> int:
    return max(1, min(len(os.sched_getaffinity(0)), 8))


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


def results_document(
    protocol: Protocol, base: Config, cells: Sequence[CellSummary], results: Sequence[RunResult]
) -> dict[str, Any]:
    """The content of results.json (README: "results.json")."""
    return {
        "protocol": protocol.as_dict() | {"config": portable_name(base.source)},
        "cells": [dataclasses.asdict(c) for c in cells],
        "runs": [r.as_dict() for r in results],
    }
