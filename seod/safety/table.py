"""The expiration table T (SEO.md §4): offline build, one `.npz` file, O(1) runtime probe.

Cells cover (d, |ξ|, β) with d = r − r_min(ξ) ∈ [d_min, d_min + n_d·Δd), d_min = the smallest band;
the mirror symmetry (ξ, β) → (−ξ, −β) of the model halves the table. Below d_min Δmax = 0. Beyond the
horizon T stays a finite lower bound (`beyond_horizon_arclength`): a path cell whose walks certified the
whole horizon (stored inf) and any state beyond the last cell (no crossing possible within the horizon,
`table_offset_limit`) are answered with max(horizon, r − r_min(π)) of arc length — inf only when the
state's own path (a circle or a line, closed form) never comes within r_min(π) of the obstacle.

What a cell stores (never more than the true value for any state inside it):

* ``path`` — an arc length (m). The cell is covered by a sub-grid with `refine` steps per axis; each
  sub-grid node's walk (`certified_arclength`) is widened by the position slack D0 and slip slack δβ
  that reach every state within half a sub-step of the node — so the certificate holds for the whole
  neighbourhood, grazing neighbours included (an inflated barrier, not mere sampling). The cell keeps the
  minimum over its (refine + 1)³ nodes minus ε (`margin_m`). At probe time the arc length becomes a
  time with the speed bound (`time_from_arclength`).
* ``lipschitz`` — a time at v_max (s). The bound grows with h and shrinks with ‖f‖ and with lower
  bands, so the cell stores it at the cell's smallest h (corner d_lo, |ξ|_hi), largest ‖f‖ bound and
  the band of d_lo, minus ε/v_max: a closed-form minimum over the cell, tighter than sampling.

Values are float32 rounded down. The file holds the values, the parameters (JSON) and a SHA-256 of
both; `load_table` checks the hash and that the parameters match the configured safety filter.
"""

from __future__ import annotations

import hashlib
import json
import math
import zipfile
from array import array
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from seod.config import SafetyConfig
from seod.safety.expiration import (
    BoundMethod,
    band_of,
    beyond_horizon_arclength_np,
    certified_arclength,
    lipschitz_bound,
    table_offset_limit,
    time_from_arclength_np,
)
from seod.safety.model import Array, beta_max, r_min, r_min_np, wrap_angle_np

FORMAT = "seod-lut/1"
# The safety parameters a table is bound to: a mismatch with the configured filter is an error.
BOUND_KEYS = ("sigma", "r_bar_m", "l_r_m", "delta_f_max_rad", "v_max_mps", "method", "bands_m", "horizon_m")
_CHUNK = 40_000
_INF = math.inf  # module constants: one lookup each in the probe
_PI = math.pi


class LutError(ValueError):
    """A table file is missing, unreadable, corrupted, or built for other safety parameters."""


@dataclass(frozen=True)
class Grid:
    """Cell layout of a table (all that the probe needs besides the values)."""

    offset_min: float
    offset_step: float
    n_offset: int
    n_xi: int
    n_beta: int
    beta_max: float
    refine: int

    @property
    def xi_step(self) -> float:
        return math.pi / self.n_xi

    @property
    def beta_step(self) -> float:
        return 2.0 * self.beta_max / self.n_beta

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.n_offset, self.n_xi, self.n_beta)

    @staticmethod
    def for_config(cfg: SafetyConfig) -> Grid:
        g = cfg.grid
        d_min = min(cfg.bands_m)
        n_offset = max(1, math.ceil((table_offset_limit(cfg) - d_min) / g.offset_step_m))
        return Grid(d_min, g.offset_step_m, n_offset, g.xi_cells, g.beta_cells, beta_max(cfg), g.refine)


def bound_parameters(cfg: SafetyConfig, method: BoundMethod) -> dict[str, Any]:
    return {
        "sigma": cfg.sigma,
        "r_bar_m": cfg.r_bar_m,
        "l_r_m": cfg.l_r_m,
        "delta_f_max_rad": cfg.delta_f_max_rad,
        "v_max_mps": cfg.v_max_mps,
        "method": method,
        "bands_m": sorted(float(b) for b in cfg.bands_m),
        "horizon_m": cfg.horizon_m,
    }


# --- build ------------------------------------------------------------------------------------------------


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


def _digest(values: np.ndarray[Any, Any], meta_json: str) -> str:
    h = hashlib.sha256()
    h.update(meta_json.encode("utf-8"))
    h.update(np.ascontiguousarray(values).tobytes())
    return h.hexdigest()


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


# --- load and probe ---------------------------------------------------------------------------------------


def load_table(path: Path | str, cfg: SafetyConfig, method: BoundMethod | None = None) -> ExpirationTable:
    """Read a table file, check its hash and that it was built for `cfg` (and `method`)."""
    path = Path(path)
    method = method or cfg.method
    try:
        with np.load(path, allow_pickle=False) as npz:
            values = np.array(npz["values"])
            meta_json = str(npz["meta"])
            digest = str(npz["sha256"])
    except FileNotFoundError:
        raise LutError(f"{path}: no such table file (build it with `seo-lut build` or `make luts`)") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise LutError(f"{path}: not a readable seod table file ({type(exc).__name__}: {exc})") from None
    if _digest(values, meta_json) != digest:
        raise LutError(f"{path}: content hash mismatch — the table file is corrupted; rebuild it")
    try:
        meta = json.loads(meta_json)
        if meta.get("format") != FORMAT:
            raise LutError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
        params = meta["parameters"]
        grid = Grid(**meta["grid"])
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise LutError(f"{path}: malformed table metadata ({exc})") from None
    expected = bound_parameters(cfg, method)
    wrong = [k for k in BOUND_KEYS if params.get(k) != expected[k]]
    if wrong:
        detail = ", ".join(f"{k}: table {params.get(k)!r}, configured {expected[k]!r}" for k in wrong)
        raise LutError(f"{path}: built for other safety parameters ({detail}); rebuild with `seo-lut build`")
    if values.shape != grid.shape or values.dtype != np.float32:
        raise LutError(
            f"{path}: values of shape {values.shape} {values.dtype}, expected {grid.shape} float32"
        )
    return ExpirationTable(path, cfg, method, grid, values, meta)


class ExpirationTable:
    """A loaded table T. `delta_max` is the per-tick probe: plain float arithmetic, O(1) per obstacle.

    The probe is written for the interpreter: every constant is an attribute read once, the
    beyond-horizon bound (`beyond_horizon_arclength`, with its closed-form never-unsafe test) and the
    speed bound (`time_from_arclength`) are inlined with the same arithmetic, and no call is made for
    a state inside the table. The vectorised `cell_values_np` / `delta_max_np` are the reference the
    tests compare it with.
    """

    def __init__(
        self, path: Path, cfg: SafetyConfig, method: BoundMethod, grid: Grid, values: Array, meta: dict[str, Any]
    ) -> None:
        self.path = path
        self.cfg = cfg
        self.method: BoundMethod = method
        self.grid = grid
        self.values = values
        self.meta = meta
        # float32 in one contiguous buffer: one cache line per probe (a list of floats costs two misses).
        self._flat = array("f", np.ascontiguousarray(values, dtype=np.float32).tobytes())
        self._sigma = cfg.sigma
        self._one_minus_sigma = 1.0 - cfg.sigma
        self._r_bar = cfg.r_bar_m
        self._d_min = grid.offset_min
        self._inv_dd = 1.0 / grid.offset_step
        self._n_d = grid.n_offset
        self._inv_dxi = 1.0 / grid.xi_step
        self._n_xi = grid.n_xi
        self._b_max = grid.beta_max
        self._b_lim = grid.beta_max * (1.0 + 1e-12)
        self._inv_db = 1.0 / grid.beta_step
        self._n_b = grid.n_beta
        self._is_path = method == "path"
        self._v_max = cfg.v_max_mps
        self._a_max = cfg.a_max_mps2
        self._horizon = cfg.horizon_m
        self._r_min_pi = r_min(math.pi, cfg)
        self._never_limit = self._r_min_pi * (1.0 + 1e-9)  # as in `never_unsafe`
        # Beyond the horizon: an arc length (path), or divided by v_max, a time at v_max (lipschitz).
        self._beyond_div = 1.0 if self._is_path else cfg.v_max_mps
        self._half_curvature = 1.0 / (2.0 * cfg.l_r_m)

    def cell_value(self, r: float, xi: float, beta: float) -> float:
        """The stored bound for one obstacle: arc length (path) or time at v_max (lipschitz).

        0.0 below the smallest band, for |β| > β_max (outside the steering range: the caller clips
        to the actuator limit) and for bad input. Beyond the horizon: `beyond_horizon_arclength` (as a
        time at v_max for lipschitz), inf only where no crossing is possible at all.
        """
        if not (r >= 0.0 and r < _INF and -_INF < xi < _INF and -self._b_lim <= beta <= self._b_lim):
            return 0.0
        if xi > _PI or xi < -_PI:
            xi = math.atan2(math.sin(xi), math.cos(xi))
        if xi < 0.0:
            xi, beta = -xi, -beta
        d = r - self._r_bar / (self._sigma * math.cos(0.5 * xi) + self._one_minus_sigma) - self._d_min
        if d < 0.0:
            return 0.0
        band = d * self._inv_dd  # may overflow to inf for a huge (finite) r: beyond the horizon too
        if band < self._n_d:
            j = int(xi * self._inv_dxi)
            if j >= self._n_xi:
                j = self._n_xi - 1
            k = int((beta + self._b_max) * self._inv_db)
            if k >= self._n_b:
                k = self._n_b - 1
            elif k < 0:
                k = 0
            value = self._flat[(int(band) * self._n_xi + j) * self._n_b + k]
            if value != _INF:
                return value
        # Beyond the horizon: inlined `beyond_horizon_arclength` with `never_unsafe`'s arithmetic
        # (r > 0 finite, ξ ∈ [0, π], β finite here).
        sd = math.sin(xi - beta)
        sb = math.sin(beta)
        limit = self._never_limit
        if -1e-12 < sb < 1e-12:
            never = (r if math.cos(xi - beta) >= 0.0 else abs(r * sd)) > limit
        else:
            u = (sb if sb > 0.0 else -sb) * self._half_curvature
            w = u * r * r + (r * sd if sb > 0.0 else -r * sd)
            ul2 = u * limit * limit
            never = w > limit + ul2 or (u * limit < 0.5 and w < ul2 - limit)
        if never:
            return _INF
        s = r - self._r_min_pi
        return (s if s > self._horizon else self._horizon) / self._beyond_div

    def delta_max(self, obstacles: Iterable[tuple[float, float]], beta: float, v: float) -> float:
        """Δmax in seconds for control (v, β) held constant: min over obstacles (r, ξ) of T.

        No obstacles → inf. Any bad value (NaN/inf/negative r or v, NaN β) → 0.0. inf means no crossing
        ever (the held path never comes near an obstacle); callers cap it (`max_window`).
        """
        if not (0.0 <= v < math.inf):
            return 0.0
        best = _INF
        cell_value = self.cell_value
        for r, xi in obstacles:
            value = cell_value(r, xi, beta)
            if value < best:
                if value <= 0.0:
                    return 0.0
                best = value
        if best == _INF:
            return best
        vmax = self._v_max
        if not self._is_path:
            return best if v <= vmax else best * vmax / v
        # Inlined `time_from_arclength` (best > 0 finite here).
        if v >= vmax:
            return best / v
        a = self._a_max
        if a <= 0.0:
            return best / v if v > 0.0 else math.inf
        s_ramp = (vmax * vmax - v * v) / (2.0 * a)
        if best <= s_ramp:
            return 2.0 * best / (v + math.sqrt(v * v + 2.0 * a * best))
        return (vmax - v) / a + (best - s_ramp) / vmax

    def cell_values_np(self, r: Array, xi: Array, beta: Array) -> Array:
        """Vectorised `cell_value`."""
        r, xi, beta = (np.asarray(a, dtype=np.float64) for a in np.broadcast_arrays(r, xi, beta))
        g = self.grid
        bad = ~(np.isfinite(r) & (r >= 0.0) & np.isfinite(xi) & (np.abs(beta) <= self._b_lim))
        xi = np.nan_to_num(wrap_angle_np(np.nan_to_num(xi)))
        beta = np.where(xi < 0.0, -beta, beta)
        xi = np.abs(xi)
        with np.errstate(invalid="ignore"):
            d = r - r_min_np(xi, self.cfg) - g.offset_min
            i = np.floor(np.nan_to_num(d, nan=-1.0, posinf=1e18) * self._inv_dd)
        j = np.clip((xi * self._inv_dxi).astype(np.int64), 0, g.n_xi - 1)
        k = np.clip(
            np.floor((np.nan_to_num(beta) + g.beta_max) * self._inv_db).astype(np.int64), 0, g.n_beta - 1
        )
        inside = (i >= 0) & (i < g.n_offset)
        ii = np.where(inside, i, 0).astype(np.int64)
        out = self.values[ii, j, k].astype(np.float64)
        out = np.where(i >= g.n_offset, np.inf, out)
        beyond = beyond_horizon_arclength_np(r, xi, beta, self.cfg)
        out = np.where(np.isinf(out), beyond if self._is_path else beyond / self._v_max, out)
        out = np.where(i < 0, 0.0, out)
        return np.where(bad, 0.0, out)

    def delta_max_np(self, r: Array, xi: Array, beta: Array, v: Array) -> Array:
        """Vectorised Δmax for one obstacle per element (bad input → 0.0)."""
        value = self.cell_values_np(r, xi, beta)
        v = np.broadcast_to(np.asarray(v, dtype=np.float64), value.shape)
        ok_v = np.isfinite(v) & (v >= 0.0)
        vv = np.where(ok_v, v, 0.0)
        if self._is_path:
            t = time_from_arclength_np(value, vv, self.cfg)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(vv <= self._v_max, value, value * self._v_max / vv)
        return np.where(ok_v, t, 0.0)


def default_table(cfg: SafetyConfig) -> ExpirationTable:
    """The configured table (`SafetyConfig.lut_path`), checked against `cfg`."""
    return load_table(cfg.lut_path, cfg, cfg.method)
