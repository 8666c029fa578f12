"""The experiment protocol of SEO.md §9 in virtual time, on the daemon's own loop code.

One *run* = one 100 m drive of the simulator, closed loop through `seod.loop.SeoLoop` (the real ONNX
detectors and controller, Ψ and the table T, and — for offloading — the virtual edge with the seeded
Rayleigh channel) on a `VirtualClock`. Only the frames differ from the daemon: camera and LiDAR are
rendered lazily, when a model actually needs its sample (a gated sample is never looked at), which
changes nothing in the decisions and saves most of the rendering.

A *cell* of the protocol = (τ, control, obstacle count, method[, oracle]); it holds the first `runs`
collision-free drives by seed order (the same seeds in every cell, so cells are paired); drives that
collide or leave the road are discarded and counted. The oracle cells use the true Δmax (φ computed
directly) instead of the table: the limit SEO can approach.

Mean δmax and its histogram are over windows (the δmax each window started with).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator

from seod.clock import VirtualClock
from seod.config import DEFAULT_CONFIG, Config, load_config
from seod.detectors import OnnxDetector
from seod.drivers import Frame
from seod.energy import EnergyLedger, ModelEnergy
from seod.offload.virtual_edge import VirtualEdge
from seod.runtime import build_detectors, build_loop
from seod.safety.table import ExpirationTable, default_table
from seod.scheduler import ModelSpec, Scheduler

Control = Literal["filtered", "unfiltered"]
Method = Literal["offloading", "gating"]
CONTROLS: tuple[Control, ...] = ("filtered", "unfiltered")
METHODS: tuple[Method, ...] = ("offloading", "gating")
OBSTACLES = (0, 2, 4)
TAUS_MS = (20.0, 25.0)
MAX_SIM_S = 30.0


@dataclass(frozen=True)
class RunSpec:
    tau_ms: float
    control: Control
    obstacles: int
    method: Method
    seed: int
    oracle: bool = False

    @property
    def cell(self) -> tuple[float, str, int, str, bool]:
        return (self.tau_ms, self.control, self.obstacles, self.method, self.oracle)


@dataclass
class RunResult:
    spec: RunSpec
    ticks: int
    sim_s: float
    collided: bool
    off_road: bool
    finished: bool
    gain: dict[str, float]  # per model and "combined"
    energy_j: dict[str, dict[str, float]]  # model → baseline, seo
    window_delta_max: list[int]  # δmax of each window, in ticks
    offloads: int
    accepted_offloads: int
    fallbacks: int
    filter_interventions: int

    @property
    def valid(self) -> bool:
        return self.finished and not self.collided and not self.off_road

    def as_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["valid"] = self.valid
        return data


# --- one run ----------------------------------------------------------------------------------------


def variant(base: Config, spec: RunSpec) -> Config:
    """The config of one protocol cell: τ, the detectors' periods (τ and 2τ), Ω and the filter."""
    optimization = "offload" if spec.method == "offloading" else "gating"
    periods = {"camera": spec.tau_ms, "lidar": 2 * spec.tau_ms}
    pipelines = [
        dataclasses.replace(
            p,
            period_ms=periods.get(p.name, spec.tau_ms),
            optimization=optimization if p.subset == "optimizable" else p.optimization,
        )
        for p in base.pipelines
    ]
    return base.replace(
        runtime=dataclasses.replace(base.runtime, tau_ms=spec.tau_ms),
        pipelines=pipelines,
        safety=dataclasses.replace(base.safety, filtered=spec.control == "filtered"),
    )


class LazyFrames(Mapping[str, Frame]):
    """The latest frame of each optimizable sensor, rendered by the simulator on first access per tick."""

    def __init__(self, sim: Simulator, names: Sequence[str]) -> None:
        self.sim = sim
        self.names = tuple(names)
        self._cache: dict[str, Frame] = {}
        self._t = -1.0

    def __getitem__(self, name: str) -> Frame:
        if name not in self.names:
            raise KeyError(name)
        if self.sim.t != self._t:
            self._cache.clear()
            self._t = self.sim.t
        if name not in self._cache:
            self._cache[name] = self.sim.render(name)
        return self._cache[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)


_CACHE: dict[str, Any] = {}


def _shared(config: Config) -> tuple[dict[str, OnnxDetector], ExpirationTable]:
    """Detectors and the table are read-only during a run: one copy per process."""
    if "detectors" not in _CACHE:
        _CACHE["detectors"] = build_detectors(config)
        _CACHE["table"] = default_table(config.safety)
    return _CACHE["detectors"], _CACHE["table"]


def run_one(spec: RunSpec, base_config: Path | str = DEFAULT_CONFIG) -> RunResult:
    """One closed-loop drive for `spec`, in virtual time."""
    key = f"config:{base_config}"
    if key not in _CACHE:
        _CACHE[key] = load_config(base_config)
    config = variant(_CACHE[key], spec)
    detectors, table = _shared(config)
    tau = config.runtime.tau_s
    clock = VirtualClock()
    scenario = load_scenario(f"straight_{spec.obstacles}")
    scenario = dataclasses.replace(scenario, radar=dataclasses.replace(scenario.radar, period_ms=spec.tau_ms))
    sim = Simulator(scenario, seed=spec.seed, sensors=("radar",))

    def edge(ledger: EnergyLedger, dets: Mapping[str, OnnxDetector]) -> VirtualEdge:
        return VirtualEdge(config, clock, dets, ledger, seed=spec.seed)

    loop = build_loop(
        config,
        clock,
        offload_factory=edge if spec.method == "offloading" else None,
        oracle=spec.oracle,
        detectors=detectors,
        table=table,
    )
    frames = LazyFrames(sim, [p.name for p in config.optimizable])
    radar = sim.observe().radar
    windows: list[int] = []
    while not sim.done and sim.t < MAX_SIM_S:
        loop.state_update(radar, frames)
        command = loop.controls_update()
        plan, _ = loop.optimize_update()
        if plan.new_window:
            windows.append(plan.delta_max)
        out = sim.step(command, tau)
        clock.advance(tau)
        radar = out.radar
    truth = sim.ground_truth()
    summary = loop.summary()
    ledger = loop.ledger
    gain = {name: a.gain for name, a in ledger.accounts.items()} | {"combined": ledger.gain}
    return RunResult(
        spec=spec,
        ticks=loop.scheduler.tick,
        sim_s=sim.t,
        collided=truth.collided,
        off_road=truth.off_road,
        finished=truth.finished,
        gain=gain,
        energy_j={n: {"baseline": a.baseline_j, "seo": a.seo_j} for n, a in ledger.accounts.items()},
        window_delta_max=windows,
        offloads=int(summary["offloads"]),  # type: ignore[call-overload]
        accepted_offloads=int(summary["accepted_offloads"]),  # type: ignore[call-overload]
        fallbacks=int(summary["fallbacks"]),  # type: ignore[call-overload]
        filter_interventions=int(summary["filter_interventions"]),  # type: ignore[call-overload]
    )


# --- many runs --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Protocol:
    taus_ms: Sequence[float] = TAUS_MS
    controls: Sequence[Control] = CONTROLS
    obstacles: Sequence[int] = OBSTACLES
    methods: Sequence[Method] = METHODS
    runs: int = 25
    seed: int = 0
    oracle: bool = True
    max_attempts_factor: float = 3.0  # give up on a cell after this many × runs drives (reported)

    def cells(self) -> list[tuple[float, Control, int, Method, bool]]:
        oracles = (False, True) if self.oracle else (False,)
        return [
            (tau, control, n, method, oracle)
            for tau in self.taus_ms
            for control in self.controls
            for n in self.obstacles
            for method in self.methods
            for oracle in oracles
        ]


Mapper = Callable[[Callable[[RunSpec], RunResult], list[RunSpec]], Iterable[RunResult]]


def serial_map(fn: Callable[[RunSpec], RunResult], specs: list[RunSpec]) -> Iterable[RunResult]:
    return map(fn, specs)


def process_map(workers: int) -> Mapper:
    def mapper(fn: Callable[[RunSpec], RunResult], specs: list[RunSpec]) -> Iterable[RunResult]:
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(workers) as pool:
            yield from pool.imap(fn, specs, chunksize=1)

    return mapper


def dask_map(scheduler: str) -> Mapper:
    """Runs on a Dask distributed cluster at `scheduler` (e.g. tcp://127.0.0.1:8786)."""

    def mapper(fn: Callable[[RunSpec], RunResult], specs: list[RunSpec]) -> Iterable[RunResult]:
        from distributed import Client, as_completed

        with Client(scheduler) as client:
            futures = client.map(fn, specs, pure=False)
            order = {f.key: i for i, f in enumerate(futures)}
            done: dict[int, RunResult] = {}
            for future in as_completed(futures):
                done[order[future.key]] = future.result()
            yield from (done[i] for i in range(len(specs)))

    return mapper


def run_protocol(
    protocol: Protocol, mapper: Mapper = serial_map, progress: Callable[[int], None] | None = None
) -> list[RunResult]:
    """Every cell's first `runs` valid drives by seed order; more seeds are drawn while some are missing."""
    results: list[RunResult] = []
    cells = protocol.cells()
    valid: Counter[tuple[Any, ...]] = Counter()
    next_seed = dict.fromkeys(cells, protocol.seed)
    limit = protocol.seed + math.ceil(protocol.runs * protocol.max_attempts_factor)
    while True:
        batch: list[RunSpec] = []
        for cell in cells:
            missing = protocol.runs - valid[cell]
            seeds = range(next_seed[cell], min(limit, next_seed[cell] + missing))
            batch.extend(RunSpec(cell[0], cell[1], cell[2], cell[3], s, cell[4]) for s in seeds)
            next_seed[cell] = seeds.stop
        if not batch:
            break
        for result in mapper(run_one, batch):
            results.append(result)
            if result.valid:
                valid[result.spec.cell] += 1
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
    oracle: bool
    runs: int
    discarded: int
    gain: dict[str, float]
    mean_delta_max: float
    delta_max_histogram: dict[int, int] = field(default_factory=dict)


def summarise(results: Sequence[RunResult], runs: int) -> list[CellSummary]:
    by_cell: dict[tuple[Any, ...], list[RunResult]] = {}
    for r in results:
        by_cell.setdefault(r.spec.cell, []).append(r)
    out = []
    for cell, rs in sorted(by_cell.items()):
        rs.sort(key=lambda r: r.spec.seed)
        kept = [r for r in rs if r.valid][:runs]
        discarded = sum(1 for r in rs if not r.valid)
        models = sorted({m for r in kept for m in r.gain})
        gain = {m: _mean(r.gain[m] for r in kept) for m in models}
        deltas = [d for r in kept for d in r.window_delta_max]
        out.append(
            CellSummary(
                cell[0],
                cell[1],
                cell[2],
                cell[3],
                cell[4],
                len(kept),
                discarded,
                gain,
                _mean(deltas),
                dict(sorted(Counter(deltas).items())),
            )
        )
    return out


def _mean(values: Iterable[float]) -> float:
    items = list(values)
    return sum(items) / len(items) if items else math.nan


def markdown_tables(cells: Sequence[CellSummary]) -> str:
    lines = ["# SEO evaluation (SEO.md §9)", ""]
    for tau in sorted({c.tau_ms for c in cells}):
        lines += [
            f"## τ = {tau:g} ms — energy gain per model (camera p = τ, LiDAR p = 2τ) and their average",
            "",
            "| control | obstacles | method | runs | discarded | camera | LiDAR | average | combined | oracle average |",
            "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        index = {(c.control, c.obstacles, c.method, c.oracle): c for c in cells if c.tau_ms == tau}
        for (control, n, method, oracle), c in sorted(index.items()):
            if oracle:
                continue
            o = index.get((control, n, method, True))
            avg = (c.gain.get("camera", math.nan) + c.gain.get("lidar", math.nan)) / 2
            oavg = (o.gain.get("camera", math.nan) + o.gain.get("lidar", math.nan)) / 2 if o else math.nan
            lines.append(
                f"| {control} | {n} | {method} | {c.runs} | {c.discarded} | {_pct(c.gain.get('camera'))} | "
                f"{_pct(c.gain.get('lidar'))} | {_pct(avg)} | {_pct(c.gain.get('combined'))} | {_pct(oavg)} |"
            )
        lines += [
            "",
            f"## τ = {tau:g} ms — average gain and mean δmax (ticks) per obstacle count",
            "",
            "| control | method | obstacles | average gain | mean δmax | oracle mean δmax |",
            "| --- | --- | ---: | ---: | ---: | ---: |",
        ]
        for (control, n, method, oracle), c in sorted(
            index.items(), key=lambda kv: (kv[0][0], kv[0][2], kv[0][1])
        ):
            if oracle:
                continue
            o = index.get((control, n, method, True))
            avg = (c.gain.get("camera", math.nan) + c.gain.get("lidar", math.nan)) / 2
            lines.append(
                f"| {control} | {method} | {n} | {_pct(avg)} | {c.mean_delta_max:.1f} | "
                f"{o.mean_delta_max if o else math.nan:.1f} |"
            )
        lines.append("")
    return "\n".join(lines)


def _pct(value: float | None) -> str:
    return "—" if value is None or math.isnan(value) else f"{value:.1%}"


def plot(cells: Sequence[CellSummary], out: Path) -> list[Path]:
    """PNG plots: gains per model and method; δmax histograms per obstacle count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for tau in sorted({c.tau_ms for c in cells}):
        sel = [c for c in cells if c.tau_ms == tau and not c.oracle]
        fig, axes = plt.subplots(1, len({c.control for c in sel}) or 1, figsize=(11, 4), squeeze=False)
        for ax, control in zip(axes[0], sorted({c.control for c in sel}), strict=False):
            groups = sorted({(c.method, c.obstacles) for c in sel if c.control == control})
            labels = [f"{m}\n{n} obst." for m, n in groups]
            for k, model in enumerate(("camera", "lidar", "combined")):
                values = [
                    next(
                        c.gain.get(model, math.nan)
                        for c in sel
                        if (c.control, c.method, c.obstacles) == (control, m, n)
                    )
                    for m, n in groups
                ]
                ax.bar([i + 0.27 * (k - 1) for i in range(len(groups))], values, width=0.27, label=model)
            ax.set_xticks(range(len(groups)), labels, fontsize=8)
            ax.set_ylim(0, 1.15)
            ax.set_ylabel("energy gain")
            ax.set_title(f"{control}, τ = {tau:g} ms")
            ax.legend(fontsize=8, loc="upper center", ncols=3)
        fig.tight_layout()
        path = out / f"gains_tau{tau:g}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

        obstacle_counts = sorted({c.obstacles for c in sel})
        widest = max((max(c.delta_max_histogram, default=0) for c in sel), default=0)
        fig, axes = plt.subplots(
            1, len(obstacle_counts), figsize=(4 * len(obstacle_counts), 3.5), squeeze=False
        )
        for ax, n in zip(axes[0], obstacle_counts, strict=True):
            hist: Counter[int] = Counter()
            for c in sel:
                if c.obstacles == n and c.control == "filtered":
                    hist.update(c.delta_max_histogram)
            if hist:
                ax.bar(list(hist), list(hist.values()), width=0.9)
            ax.set_xlim(-1, widest + 1)
            ax.set_xlabel("δmax (ticks)")
            ax.set_ylabel("windows")
            ax.set_title(f"{n} obstacles, τ = {tau:g} ms (filtered)")
        fig.tight_layout()
        path = out / f"delta_max_hist_tau{tau:g}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written


# --- sensor gating (SEO.md §6) ----------------------------------------------------------------------

SENSOR_PIPELINES = {"camera": "zed", "radar": "navtech_cts350x", "lidar": "velodyne_hdl32e"}


def sensor_gating_gain(config: Config, sensor: str, period_ticks: int, windows: Iterable[int]) -> float:
    """Gain of sensor gating for one sensor at period δ over a sequence of δmax windows.

    Runs the real scheduler and charges the ledger. As in the protocol, a model at p = τ runs beside
    the sensor (it is not accounted): it keeps each window open until δmax, so in a window of W
    ticks the sensor samples ⌈W/δ⌉ times and is measured and computed once (SEO.md §5–§6).
    """
    sheet = config.sensor_sheets.sensors[SENSOR_PIPELINES[sensor]]
    power = config.platform_profile.models.get(sensor) or next(iter(config.platform_profile.models.values()))
    tau = config.runtime.tau_s
    energy = ModelEnergy(
        power.inference_s, power.power_w, period_ticks * tau, sheet.p_meas_w, sheet.p_mech_w, True
    )
    ledger = EnergyLedger({sensor: energy})
    models = [ModelSpec(sensor, period_ticks, "sensor_gating"), ModelSpec("_pace", 1, "gating")]
    scheduler = Scheduler(models, tau, max_window=10**6)
    for window in windows:
        delta_s = (window + 0.5) * tau  # δmax = ⌊Δmax/τ⌋ = window
        while True:
            plan = scheduler.step(lambda d=delta_s: d)  # type: ignore[misc]
            ledger.record(sensor, plan.decisions[sensor])
            if plan.window_ends:
                break
    return ledger.accounts[sensor].gain


def sensor_gating_table(
    config: Config, window: int, run_windows: Sequence[int] | None = None
) -> list[dict[str, Any]]:
    rows = []
    for sensor in ("camera", "radar", "lidar"):
        for period in (1, 2):
            rows.append(
                {
                    "sensor": sensor,
                    "period_ticks": period,
                    "window": window,
                    "gain_at_window": sensor_gating_gain(config, sensor, period, [window] * 200),
                    "gain_avg": sensor_gating_gain(config, sensor, period, run_windows)
                    if run_windows
                    else None,
                }
            )
    return rows


def default_workers() -> int:
    return max(1, min(len(os.sched_getaffinity(0)), 8))
