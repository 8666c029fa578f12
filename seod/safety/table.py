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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from seod.config import SafetyConfig
from seod.safety.expiration import (
    BoundMethod,
    beyond_horizon_arclength_np,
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


def _digest(values: np.ndarray[Any, Any], meta_json: str) -> str:
    h = hashlib.sha256()
    h.update(meta_json.encode("utf-8"))
    h.update(np.ascontiguousarray(values).tobytes())
    return h.hexdigest()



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


ProbeFn = Callable[[Iterable[tuple[float, float]], float, float], float]


class ExpirationTable:
    """A loaded table T. `delta_max` is the per-tick probe: plain float arithmetic, O(1) per obstacle.

    The probe is written for the interpreter (`_make_probe`): a closure over the constants, one pass
    with the beyond-horizon bound and the speed bound inlined, no call but cos and floor for a state
    inside the table. The vectorised `cell_values_np` / `delta_max_np` are the reference the tests
    compare it with.
    """

    delta_max: ProbeFn
    """Δmax in seconds for control (v, β) held constant: min over obstacles (r, ξ) of T.

    No obstacles → inf. Any bad value (NaN/inf/negative r or v, NaN β) → 0.0. inf means no crossing
    ever (the held path never comes near an obstacle); callers cap it (`max_window`).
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
        # What config validation ensures and the probe relies on: d ≥ 0 implies r > 0, and a bound
        # beyond the horizon is > 0. A NaN cell would be skipped by the probe's min (a corrupt table).
        if not (cfg.r_bar_m > 0.0 and 0.0 <= cfg.sigma <= 1.0 and grid.offset_min >= 0.0):
            raise LutError(f"{path}: the probe needs r_bar_m > 0, 0 <= sigma <= 1 and bands >= 0")
        if not (cfg.horizon_m > 0.0 and cfg.v_max_mps > 0.0) or np.isnan(values).any():
            raise LutError(f"{path}: the probe needs horizon_m > 0, v_max_mps > 0 and no NaN cell")
        self._b_lim = grid.beta_max * (1.0 + 1e-12)
        self._inv_dd = 1.0 / grid.offset_step
        self._inv_dxi = 1.0 / grid.xi_step
        self._inv_db = 1.0 / grid.beta_step
        self._is_path = method == "path"
        self._v_max = cfg.v_max_mps
        flat = _padded(values)
        self.delta_max = _make_probe(self, flat, as_time=True)
        self._arclength = _make_probe(self, flat, as_time=False)  # the stored unit, min over obstacles

    def cell_value(self, r: float, xi: float, beta: float) -> float:
        """The stored bound for one obstacle: arc length (path) or time at v_max (lipschitz).

        0.0 below the smallest band, for |β| > β_max (outside the steering range: the caller clips
        to the actuator limit) and for bad input. Beyond the horizon: `beyond_horizon_arclength` (as a
        time at v_max for lipschitz), inf only where no crossing is possible at all.
        """
        return self._arclength(((r, xi),), beta, 0.0)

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


def _padded(values: Array) -> array[float]:
    """The float32 values, flat, with a guard cell on each edge the probe's floors reach: j = n_ξ
    (ξ = π) copies n_ξ − 1, k = n_β (β up to β_max·(1 + 10⁻¹²)) copies n_β − 1, and k = −1 (β a hair
    below −β_max) lands on the previous row's last slot, which holds this row's k = 0 (row 0: index
    −1, the buffer's last slot). So the probe needs no clamp. One contiguous buffer: one cache line."""
    n_d, n_xi, n_b = values.shape
    padded = np.empty((n_d, n_xi + 1, n_b + 2), dtype=np.float32)
    padded[:, :n_xi, :n_b] = values
    padded[:, n_xi, :n_b] = values[:, n_xi - 1, :]
    padded[:, :, n_b] = padded[:, :, n_b - 1]
    rows = padded.reshape(-1, n_b + 2)
    rows[:, n_b + 1] = np.roll(rows[:, 0], -1)
    return array("f", rows.tobytes())


def _fold(xi: float, beta: float) -> tuple[float, float] | None:
    """(|ξ|, ±β) for ξ outside [−π, π] (wrapped first); None if ξ is ±inf. The rare case, out of line."""
    if not (-_INF < xi < _INF):
        return None
    xi = math.atan2(math.sin(xi), math.cos(xi))
    return (-xi, -beta) if xi < 0.0 else (xi, beta)


def _make_probe(table: ExpirationTable, flat: array[float], as_time: bool) -> ProbeFn:
    """The probe as a closure (its constants are cell variables: cheaper than attribute reads).

    Per obstacle: fold ξ to [0, π] (the mirror symmetry), the offset band, one table read; an inf cell or
    a state beyond the last band takes the beyond-horizon bound of `beyond_horizon_arclength` with the
    arithmetic of `never_unsafe` (the same floats as before, bit for bit). `as_time`: Δmax in seconds
    (`time_from_arclength` inlined), else the min of the stored unit (`cell_value`). A cell ≤ 0 makes
    Δmax 0.0; the min keeps it and the end says so.
    """
    cfg, grid = table.cfg, table.grid
    b_lim, nb_lim = table._b_lim, -table._b_lim
    r_bar, sigma, one_minus_sigma = cfg.r_bar_m, cfg.sigma, 1.0 - cfg.sigma
    d_min, inv_dd, n_d = grid.offset_min, table._inv_dd, float(grid.n_offset)
    row_b = grid.n_beta + 2
    row_xi = (grid.n_xi + 1) * row_b
    inv_dxi, b_max, inv_db = table._inv_dxi, grid.beta_max, table._inv_db
    r_min_pi = r_min(math.pi, cfg)
    limit = r_min_pi * (1.0 + 1e-9)  # as in `never_unsafe`
    half_curvature = 1.0 / (2.0 * cfg.l_r_m)
    horizon = cfg.horizon_m
    # Beyond the horizon: an arc length (path), or divided by v_max, a time at v_max (lipschitz);
    # never below horizon / div, so a min already there needs no beyond-horizon test.
    div = 1.0 if table._is_path else cfg.v_max_mps
    least_beyond = horizon / div
    is_path, vmax, a = table._is_path, cfg.v_max_mps, cfg.a_max_mps2
    vmax2, two_a = vmax * vmax, 2.0 * a  # the same floats the per-call arithmetic gave
    wide = 1.0 + 1e-9  # |sin| ≤ 1, with room for any libm's last bit
    floor, sin, cos, sqrt, fold, inf, pi, npi = math.floor, math.sin, math.cos, math.sqrt, _fold, _INF, _PI, -_PI

    def probe(obstacles: Iterable[tuple[float, float]], beta: float, v: float) -> float:
        if not (v >= 0.0 and v < inf):
            return 0.0
        if not (beta >= nb_lim and beta <= b_lim):  # outside the steering range: 0.0 for any obstacle
            for _ in obstacles:
                return 0.0
            return inf
        best = inf
        for r, xi in obstacles:
            if xi < 0.0:
                if xi < npi:
                    folded = fold(xi, beta)
                    if folded is None:
                        return 0.0
                    xi, b = folded
                else:
                    xi, b = -xi, -beta
            elif xi > pi:
                folded = fold(xi, beta)
                if folded is None:
                    return 0.0
                xi, b = folded
            else:
                b = beta
            d = r - r_bar / (sigma * cos(0.5 * xi) + one_minus_sigma) - d_min  # NaN for a NaN r or ξ
            if d < 0.0:  # also r < 0 (r_min > 0, d_min ≥ 0)
                return 0.0
            band = d * inv_dd  # inf for a huge r: beyond the horizon
            if band < n_d:
                # floor = int here (all ≥ 0, or k ∈ (−1, 0) where the guard cell equals k = 0), 4× cheaper
                value = flat[floor(band) * row_xi + floor(xi * inv_dxi) * row_b + floor((b + b_max) * inv_db)]
                if value < best:  # a cell ≤ 0 too: kept, and the end answers 0.0
                    best = value
                    continue
                if value != inf:
                    continue
            elif not (r < inf and xi == xi):
                return 0.0
            if best <= least_beyond:
                continue
            # Beyond the horizon (r > 0 finite, ξ ∈ [0, π], β finite here): inf if `never_unsafe`.
            sb = sin(b)
            u = sb if sb > 0.0 else -sb
            if u < 1e-12:
                sd = sin(xi - b)
                if (r if cos(xi - b) >= 0.0 else abs(r * sd)) > limit:
                    continue
            else:
                u = u * half_curvature
                w = u * r * r
                ul2 = u * limit * limit
                outside = limit + ul2
                # W ≥ u·r² − r·|sin(ξ − β)| and rounding is monotone: if this holds, so does `w > outside`
                if w - r * wide > outside:
                    continue
                sd = sin(xi - b)
                w = w + (r * sd if sb > 0.0 else -r * sd)
                if w > outside or (u * limit < 0.5 and w < ul2 - limit):
                    continue
            s = r - r_min_pi
            value = (s if s > horizon else horizon) / div
            if value < best:
                best = value
        if best == inf or not as_time:
            return best
        if best <= 0.0:
            return 0.0
        if not is_path:
            return best if v <= vmax else best * vmax / v
        # Inlined `time_from_arclength` (best > 0 finite here).
        if v >= vmax:
            return best / v
        if a <= 0.0:
            return best / v if v > 0.0 else inf
        s_ramp = (vmax2 - v * v) / two_a
        if best <= s_ramp:
            return 2.0 * best / (v + sqrt(v * v + two_a * best))
        return (vmax - v) / a + (best - s_ramp) / vmax

    return probe


def default_table(cfg: SafetyConfig) -> ExpirationTable:
    """The configured table (`SafetyConfig.lut_path`), checked against `cfg`."""
    return load_table(cfg.lut_path, cfg, cfg.method)
