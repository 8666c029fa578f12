"""Building the expiration table T offline (SEO.md §4): the certified walks over each cell's sub-grid
(``path``) or the closed-form Lipschitz bound (``lipschitz``), saved as one `.npz` that
`seod.safety.table.load_table` checks and probes. What a cell stores is explained in `seod.safety.table`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from seod.config import SafetyConfig
from seod.safety.expiration import BoundMethod, band_of, certified_arclength, lipschitz_bound
from seod.safety.model import Array, r_min_np
from seod.safety.table import _CHUNK, FORMAT, ExpirationTable, Grid, _digest, bound_parameters, load_table


def _node_axes(grid: Grid) -> tuple[Array, Array, Array]:
    m = grid.refine
    d = grid.offset_min + np.arange(grid.n_offset * m + 1) * (grid.offset_step / m)
    xi = np.arange(grid.n_xi * m + 1) * (grid.xi_step / m)
    xi[-1] = math.pi
    beta = -grid.beta_max + np.arange(grid.n_beta * m + 1) * (grid.beta_step / m)
    beta[-1] = grid.beta_max
    return d.astype(np.float64), xi.astype(np.float64), beta.astype(np.float64)


def _walk_chunk(args: tuple[Array, Array, Array, Array, float, SafetyConfig]) -> Array:
    r, xi, beta, slack, beta_slack, cfg = args
    return certified_arclength(
        r, xi, beta, cfg, position_slack=slack, beta_slack=beta_slack, min_step=cfg.grid.min_step_m
    )


def _block_min(nodes: Array, grid: Grid) -> Array:
    """Min over each cell's (refine + 1)³ block of nodes (neighbouring cells share their faces)."""
    m = grid.refine
    out = nodes
    for axis, n in enumerate(grid.shape):
        parts = [np.take(out, np.arange(o, o + n * m, m), axis=axis) for o in range(m + 1)]
        out = np.minimum.reduce(parts)
    return out


def _path_cells(cfg: SafetyConfig, grid: Grid, workers: int, progress: Callable[[int], None] | None) -> Array:
    d, xi, beta = _node_axes(grid)
    m = grid.refine
    half_d, half_xi, half_beta = grid.offset_step / (2 * m), grid.xi_step / (2 * m), grid.beta_step / (2 * m)
    # |dr_min/dξ| ≤ r̄·σ/(2·(1 − σ)²): a node's neighbours differ in r by at most dr.
    dr = half_d + cfg.r_bar_m * cfg.sigma / (2.0 * (1.0 - cfg.sigma) ** 2) * half_xi
    dd, xx, bb = np.meshgrid(d, xi, beta, indexing="ij")
    r = (dd + r_min_np(xx, cfg)).ravel()
    # Position distance to any neighbour: radially dr, then along an arc of radius ≤ r + dr.
    slack = dr + (r + dr) * half_xi
    xs, bs = xx.ravel(), bb.ravel()
    jobs = [
        (r[i : i + _CHUNK], xs[i : i + _CHUNK], bs[i : i + _CHUNK], slack[i : i + _CHUNK], half_beta, cfg)
        for i in range(0, r.size, _CHUNK)
    ]
    results: list[Array] = []
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for res in pool.map(_walk_chunk, jobs):
                results.append(res)
                if progress:
                    progress(res.size)
    else:
        for job in jobs:
            results.append(_walk_chunk(job))
            if progress:
                progress(results[-1].size)
    nodes = np.concatenate(results).reshape(dd.shape)
    return np.maximum(_block_min(nodes, grid) - cfg.margin_m, 0.0)


def _lipschitz_cells(cfg: SafetyConfig, grid: Grid, progress: Callable[[int], None] | None) -> Array:
    n_d, n_x, n_b = grid.shape
    d_lo = grid.offset_min + np.arange(n_d) * grid.offset_step
    xi_lo = np.arange(n_x) * grid.xi_step
    xi_hi = np.minimum(xi_lo + grid.xi_step, math.pi)
    b_lo = -grid.beta_max + np.arange(n_b) * grid.beta_step
    sin_b = np.maximum(np.abs(np.sin(b_lo)), np.abs(np.sin(b_lo + grid.beta_step)))
    dd, xl, sb = np.meshgrid(d_lo, xi_lo, sin_b, indexing="ij")
    xh = np.broadcast_to(xi_hi[None, :, None], dd.shape)
    # Smallest h in the cell: h rises with d and falls with |ξ| → corner (d_lo, |ξ|_hi).
    c_hi = cfg.sigma * np.cos(xh / 2.0) + 1.0 - cfg.sigma
    h_lo = c_hi / cfg.r_bar_m - 1.0 / (cfg.r_bar_m / c_hi + dd)
    # ‖f‖/v ≤ √(1 + (1/r + |sin β|/l_r)²) with the cell's smallest r (r_min rises with |ξ|).
    r_lo = r_min_np(xl, cfg) + dd
    speed = cfg.v_max_mps * np.sqrt(1.0 + (1.0 / r_lo + sb / cfg.l_r_m) ** 2)
    cells = lipschitz_bound(h_lo, speed, band_of(dd, cfg), cfg)
    if progress:
        progress(cells.size)
    return np.maximum(cells - cfg.margin_m / cfg.v_max_mps, 0.0)


def build_cells(
    cfg: SafetyConfig,
    method: BoundMethod,
    *,
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
) -> tuple[Grid, Array]:
    """Compute the table's cell values (float64) for `cfg`; `progress(n)` reports work done."""
    grid = Grid.for_config(cfg)
    if method == "path":
        cells = _path_cells(cfg, grid, workers, progress)
    else:
        cells = _lipschitz_cells(cfg, grid, progress)
    return grid, cells


def build_work(cfg: SafetyConfig, method: BoundMethod) -> int:
    """Units `build_cells` reports through `progress` in total (for a progress bar)."""
    grid = Grid.for_config(cfg)
    if method == "lipschitz":
        return grid.n_offset * grid.n_xi * grid.n_beta
    m = grid.refine
    return (grid.n_offset * m + 1) * (grid.n_xi * m + 1) * (grid.n_beta * m + 1)


def _round_down(values: Array) -> np.ndarray[Any, np.dtype[np.float32]]:
    f32 = values.astype(np.float32)
    too_big = f32.astype(np.float64) > values
    f32[too_big] = np.nextafter(f32[too_big], np.float32(0.0))
    return f32


def save_table(path: Path, cfg: SafetyConfig, method: BoundMethod, grid: Grid, cells: Array) -> Path:
    """Write one `.npz`: float32 values (rounded down), parameters and grid as JSON, and their hash."""
    values = _round_down(cells)
    meta = {
        "format": FORMAT,
        "parameters": bound_parameters(cfg, method),
        "build": {"margin_m": cfg.margin_m, "min_step_m": cfg.grid.min_step_m},
        "grid": {
            "offset_min": grid.offset_min,
            "offset_step": grid.offset_step,
            "n_offset": grid.n_offset,
            "n_xi": grid.n_xi,
            "n_beta": grid.n_beta,
            "beta_max": grid.beta_max,
            "refine": grid.refine,
        },
    }
    meta_json = json.dumps(meta, sort_keys=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp, values=values, meta=np.array(meta_json), sha256=np.array(_digest(values, meta_json))
    )
    tmp.replace(path)
    return path


def build_table(
    cfg: SafetyConfig,
    method: BoundMethod,
    out: Path,
    *,
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
) -> ExpirationTable:
    """Build T for `cfg` and `method`, save it to `out` and return it loaded back."""
    grid, cells = build_cells(cfg, method, workers=workers, progress=progress)
    save_table(out, cfg, method, grid, cells)
    return load_table(out, cfg, method)


