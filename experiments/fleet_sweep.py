"""Sweeps of the virtual fleet (`seo-eval fleet`): one `VirtualFleet` run per (vehicles, edges) cell.

`run_cell` is a module-level function so that process and Dask workers can run it; each worker
records the pool of drives once (seod_experiments.fleet_drives.traces_for).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from seod_experiments.executors import Mapper, serial_map
from seod_experiments.fleet_drives import FLEET_CONFIG, DriveTrace, traces_for
from seod_experiments.fleet_sim import FleetResult, FleetSpec, VirtualFleet

from seod.config import load_config

__all__ = ["FLEET_CONFIG", "SweepCell", "run_cell", "sweep"]


@dataclass(frozen=True)
class SweepCell:
    vehicles: int
    edges: int
    duration_s: float
    seed: int
    config_path: str
    drives: int = 8


def run_cell(cell: SweepCell, traces: Sequence[DriveTrace] | None = None) -> FleetResult:
    """One (vehicles, edges) cell; a module-level function, so process and Dask workers can run it."""
    if traces is None:
        traces = traces_for(cell.config_path, cell.drives, cell.seed)
    config = load_config(cell.config_path)
    spec = FleetSpec(cell.vehicles, cell.edges, duration_s=cell.duration_s, seed=cell.seed)
    return VirtualFleet(config, traces, spec).run()


def sweep(
    vehicles: Sequence[int],
    edges: Sequence[int],
    *,
    duration_s: float = 10.0,
    seed: int = 0,
    drives: int = 8,
    config_path: str | Path = FLEET_CONFIG,
    mapper: Mapper = serial_map,
) -> list[FleetResult]:
    """One FleetResult per (vehicles, edges), vehicles-major. `mapper` (seod_experiments.executors)
    spreads the cells (a process or Dask map for large sweeps); each worker records the drives once."""
    cells = [SweepCell(n, m, duration_s, seed, str(config_path), drives) for n in vehicles for m in edges]
    return list(mapper(run_cell, cells))
