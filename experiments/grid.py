"""The experiment protocol of SEO.md §9 in virtual time, on the daemon's own loop code.

The grid of the protocol: its cells, the drives of each and the config of a cell (`variant`).
The drives run in `seod_experiments.runs`, are summarised in `seod_experiments.report` and drawn in
`seod_experiments.plots`.

One *run* = one 100 m drive of the simulator through `seod_experiments.closed_loop.ClosedLoop` (the real ONNX
detectors and controller, Ψ and the table T, and — for offloading — the virtual edge with the seeded
Rayleigh channel) on a `VirtualClock`, with the configuration of its cell.

A *cell* = (τ, control, obstacle count, technique — the `method` of the results —, expiration). Every cell runs the same seeds
(`seed`, `seed + 1`, … `seed + runs − 1`), so cells are paired, and every drive counts: a drive that
collides, leaves the road or stops is reported with its outcome, never replaced by another seed.

What a cell takes from the base config and what it overrides (`variant`):

* overridden: τ (`runtime.tau_ms`); the optimizable pipelines' periods, scaled with τ (a pipeline at
  p = k·τ in the config stays at k·τ: camera τ, LiDAR 2τ in the shipped config); Ω of the optimizable
  pipelines (`gating` or `offload`); the filter (`safety.filtered`); the expiration (`safety.method`:
  `lipschitz` or `path`, the shipped table of that method unless `safety.lut` names a table of the same
  method; `oracle`: Δmax computed directly by the path method's certified walk, no table; `online`:
  `safety.expiration: online`, the same walk per window within its step budget, stopped at the window
  cap, the path table as its fallback; every other expiration runs with `safety.expiration: table`).
* kept: everything else — `max_window`, `stale_after_ms`, the safety parameters, the platform profile
  (energy), the sensor data sheets, the radio, the controller, the models, the offload settings.

Mean δmax and its histogram are over windows (the δmax each window started with).

Two options (`seo-eval --world`, `--scenario`; `EvaluationGrid.world`, `.scenarios`): the world that
drives (`sim`, or `highway-env` with a config of its vehicle, e.g. config/highway_env.yaml), and
scenario files in place of the `straight_N` grid — the obstacle column is then the scenario's name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from seod.config import Config, Optimization

Control = Literal["filtered", "unfiltered"]
Technique = Literal["offloading", "gating"]  # how Λ' saves energy (`method` in the results)
Expiration = Literal["lipschitz", "path", "oracle", "online"]
CONTROLS: tuple[Control, ...] = ("filtered", "unfiltered")
TECHNIQUES: tuple[Technique, ...] = ("offloading", "gating")
EXPIRATIONS: tuple[Expiration, ...] = ("lipschitz", "path", "oracle", "online")
DEFAULT_EXPIRATIONS: tuple[Expiration, ...] = ("lipschitz", "path", "oracle")  # `online`: on request
OBSTACLES = (0, 2, 4)
TAUS_MS = (20.0, 25.0)
MAX_SIM_S = 30.0

Cell = tuple[float, str, int | str, str, str]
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
    obstacles: int | str  # the count of straight_N, or the name of a scenario file (`scenario`)
    method: Technique
    expiration: Expiration
    seed: int
    world: str = "sim"
    scenario: str | None = None  # the scenario file; None: straight_<obstacles>

    @property
    def cell(self) -> Cell:
        return (self.tau_ms, self.control, self.obstacles, self.method, self.expiration)

    @property
    def scenario_file(self) -> str:
        return self.scenario or f"straight_{self.obstacles}"

    def __str__(self) -> str:
        obstacles = f"{self.obstacles} obstacles" if isinstance(self.obstacles, int) else str(self.obstacles)
        return (
            f"drive τ = {self.tau_ms:g} ms, {self.control}, {obstacles}, {self.method}, {self.expiration}, "
            f"seed {self.seed}" + ("" if self.world == "sim" else f", {self.world}")
        )


@dataclass(frozen=True)
class EvaluationGrid:
    """The cells of the protocol (SEO.md §9) and the seeds each runs; `as_dict()` is results.json's
    `protocol`."""


    taus_ms: Sequence[float] = TAUS_MS
    controls: Sequence[Control] = CONTROLS
    obstacles: Sequence[int] = OBSTACLES
    methods: Sequence[Technique] = TECHNIQUES
    expirations: Sequence[Expiration] = DEFAULT_EXPIRATIONS
    runs: int = 25
    seed: int = 0
    world: str = "sim"
    scenarios: dict[str, str] = dataclasses.field(default_factory=dict)  # name → file, replaces obstacles

    def cells(self) -> list[Cell]:
        rows: Sequence[int | str] = list(self.scenarios) if self.scenarios else self.obstacles
        return [
            (tau, control, n, method, expiration)
            for tau in self.taus_ms
            for control in self.controls
            for n in rows
            for method in self.methods
            for expiration in self.expirations
        ]

    def specs(self) -> list[RunSpec]:
        """Every drive: each cell on the same seeds."""
        return [
            RunSpec(c[0], c[1], c[2], c[3], c[4], s, self.world, self.scenarios.get(str(c[2])))  # type: ignore[arg-type]
            for c in self.cells()
            for s in range(self.seed, self.seed + self.runs)
        ]

    def as_dict(self) -> dict[str, Any]:
        return {
            k: list(v) if isinstance(v, Sequence) and not isinstance(v, str) else v
            for k, v in dataclasses.asdict(self).items()
        }


def variant(base: Config, spec: RunSpec) -> Config:
    """The config of one protocol cell (see the module doc for what is overridden)."""
    optimization: Optimization = "offload" if spec.method == "offloading" else "gating"
    cell = base.with_tau(spec.tau_ms, scale_periods=True).with_optimization(optimization)
    method: Literal["path", "lipschitz"] = "lipschitz" if spec.expiration == "lipschitz" else "path"
    lut = base.safety.lut if method == base.safety.method else sibling_table(base.safety.lut, method)
    safety = dataclasses.replace(
        base.safety,
        filtered=spec.control == "filtered",
        method=method,
        lut=lut,
        expiration="online" if spec.expiration == "online" else "table",
    )
    return cell.replace(safety=safety)


def sibling_table(lut: Path | None, method: str) -> Path | None:
    """The table of `method` beside a configured table of the other method, named the same way
    (`highway_path.npz` → `highway_lipschitz.npz`); None (the shipped table) if there is none."""
    if lut is None:
        return None
    for other in ("path", "lipschitz"):
        if lut.stem.endswith(other) and other != method:
            candidate = lut.with_name(lut.stem[: -len(other)] + method + lut.suffix)
            return candidate if candidate.exists() else None
    return None
