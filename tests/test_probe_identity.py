"""The table probe (`ExpirationTable.delta_max`, `cell_value`) gives exactly the answers of the probe
it replaced (issue 22 item 5), on every input: the previous code is kept below, verbatim, as the oracle.

Compared bit for bit (sign of zero included; NaN equal to NaN) over the shipped tables, small built
tables and synthetic ones (random cells: inf, 0, −0, negative, tiny), for random states and for the
edges: NaN/inf/negative/huge r, ξ outside [−π, π], |β| at and beyond β_max, the cells' boundaries,
v at 0/v_max/inf/NaN, empty and longer obstacle lists.
"""

from __future__ import annotations

import itertools
import math
import struct
from array import array
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seod.config import LutGridConfig, SafetyConfig, load_config
from seod.safety.model import r_min
from seod.safety.table import ExpirationTable, Grid, LutError, load_table
from seod.safety.table_build import build_table

_INF = math.inf
_PI = math.pi
SMALL = SafetyConfig(horizon_m=20.0, grid=LutGridConfig(offset_step_m=1.0, xi_cells=24, beta_cells=8, refine=2))
SHIPPED = load_config().safety


class OldProbe:
    """seod/safety/table.py's probe before issue 22 item 5 (commit 149f87e), verbatim but for the
    constructor's first lines: the oracle."""

    def __init__(self, table: ExpirationTable) -> None:
        cfg, grid, values, method = table.cfg, table.grid, table.values, table.method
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


def _synthetic(cfg: SafetyConfig, method: str, seed: int) -> ExpirationTable:
    """A table of the configured layout with random cells: what the probe must not assume about values."""
    grid = Grid.for_config(cfg)
    rng = np.random.default_rng(seed)
    kinds = rng.integers(0, 8, grid.shape)
    values = np.where(kinds < 3, np.inf, rng.uniform(0.0, 60.0, grid.shape))
    values = np.where(kinds == 3, 0.0, np.where(kinds == 4, -0.0, values))
    values = np.where(kinds == 5, -rng.uniform(0.0, 1.0, grid.shape), values)
    values = np.where(kinds == 6, rng.uniform(0.0, 1e-30, grid.shape), values)
    return ExpirationTable(Path("synthetic"), cfg, method, grid, values.astype(np.float32), {})  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def tables(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[ExpirationTable, OldProbe]]:
    d = tmp_path_factory.mktemp("luts")
    out = [load_table(SHIPPED.lut_path.with_name(f"{m}.npz"), SHIPPED, m) for m in ("path", "lipschitz")]  # type: ignore[arg-type]
    out += [build_table(SMALL, m, d / f"{m}.npz") for m in ("path", "lipschitz")]  # type: ignore[arg-type]
    out += [_synthetic(cfg, m, seed) for seed, (cfg, m) in enumerate(itertools.product((SMALL, SHIPPED), ("path", "lipschitz")))]
    out.append(_synthetic(SafetyConfig(a_max_mps2=0.0, grid=SMALL.grid), "path", 9))  # no acceleration
    return [(t, OldProbe(t)) for t in out]


def same(a: float, b: float) -> bool:
    """Bit for bit (−0.0 is not 0.0), NaN equal to NaN."""
    return (a != a and b != b) or struct.pack("<d", a) == struct.pack("<d", b)


def _ulps(x: float, n: int = 1) -> list[float]:
    out = [x]
    for direction in (_INF, -_INF):
        y = x
        for _ in range(n):
            y = math.nextafter(y, direction)
            out.append(y)
    return out


def edge_states(t: ExpirationTable) -> tuple[list[float], list[float], list[float]]:
    """(r, ξ, β) values at and around every edge the probe branches on, for table t."""
    cfg, g = t.cfg, t.grid
    xis = [0.0, -0.0, _PI, -_PI, 2 * _PI, -2 * _PI, 7.0, -7.0, 1e10, -1e300, _INF, -_INF, math.nan]
    for j in (0, 1, g.n_xi // 2, g.n_xi - 1, g.n_xi):
        xis += _ulps(j * g.xi_step) + [-x for x in _ulps(j * g.xi_step)]
    xis += _ulps(_PI) + [-x for x in _ulps(_PI)]
    b_lim = g.beta_max * (1.0 + 1e-12)
    betas = [0.0, -0.0, 1e-13, -1e-13, 5e-12, -5e-12, 1.0, -1.0, _INF, -_INF, math.nan]
    betas += _ulps(b_lim) + [-x for x in _ulps(b_lim)] + _ulps(g.beta_max) + [-x for x in _ulps(g.beta_max)]
    for k in (1, g.n_beta // 2, g.n_beta - 1):
        betas += _ulps(-g.beta_max + k * g.beta_step, 1)
    rs = [0.0, -0.0, -1.0, 5e-324, 1e-300, 3.0, 1e6, 1e300, 1.7e308, _INF, -_INF, math.nan]
    for xi in (0.0, 1.0, _PI):
        base = r_min(xi, cfg) + g.offset_min
        for i in (0, 1, g.n_offset - 1, g.n_offset, g.n_offset + 3):
            rs += _ulps(base + i * g.offset_step, 2)
    return rs, xis, betas


V_EDGES = [0.0, -0.0, 1e-300, 5.0, 20.0, math.nextafter(20.0, 0.0), math.nextafter(20.0, _INF), 1e300, _INF, -1.0, math.nan]


def test_edges_bit_identical(tables: list[tuple[ExpirationTable, OldProbe]]) -> None:
    for t, old in tables:
        rs, xis, betas = edge_states(t)
        for r, xi, beta in itertools.product(rs, xis, betas):
            assert same(t.cell_value(r, xi, beta), old.cell_value(r, xi, beta)), (t.path, r, xi, beta)
        for v in [*V_EDGES, t.cfg.v_max_mps, math.nextafter(t.cfg.v_max_mps, 0.0)]:
            for beta in betas:
                assert same(t.delta_max([], beta, v), old.delta_max([], beta, v)), (t.path, beta, v)
                for r, xi in zip(rs, itertools.cycle(xis), strict=False):
                    obs = [(r, xi)]
                    assert same(t.delta_max(obs, beta, v), old.delta_max(obs, beta, v)), (t.path, obs, beta, v)


def test_random_states_bit_identical(tables: list[tuple[ExpirationTable, OldProbe]]) -> None:
    """5000 random states per table over the whole table and beyond it, 1 and 4 obstacles."""
    rng = np.random.default_rng(22)
    n = 5000
    for t, old in tables:
        cfg, g = t.cfg, t.grid
        xi = rng.uniform(-1.1 * _PI, 1.1 * _PI, n)
        r = np.array([r_min(x, cfg) for x in xi]) + rng.uniform(-2.0, g.offset_min + g.n_offset * g.offset_step + 30.0, n)
        beta = rng.uniform(-1.05, 1.05, n) * g.beta_max
        v = rng.uniform(0.0, 1.2 * cfg.v_max_mps, n)
        for i in range(n):
            ri, xii, bi, vi = float(r[i]), float(xi[i]), float(beta[i]), float(v[i])
            assert same(t.cell_value(ri, xii, bi), old.cell_value(ri, xii, bi)), (t.path, ri, xii, bi)
            assert same(t.delta_max([(ri, xii)], bi, vi), old.delta_max([(ri, xii)], bi, vi)), (t.path, ri, xii, bi, vi)
            obs = [(float(r[(i + k) % n]), float(xi[(i + k) % n])) for k in range(4)]
            assert same(t.delta_max(obs, bi, vi), old.delta_max(obs, bi, vi)), (t.path, obs, bi, vi)
            assert same(t.delta_max(iter(obs), bi, vi), old.delta_max(obs, bi, vi)), "any iterable"


any_float = st.floats(allow_nan=True, allow_infinity=True)
near_float = st.floats(-80.0, 80.0)
obstacle = st.tuples(st.one_of(near_float, any_float), st.one_of(st.floats(-4.0, 4.0), any_float))


@given(
    st.integers(0, 8),
    st.lists(obstacle, max_size=5),
    st.one_of(st.floats(-0.5, 0.5), any_float),
    st.one_of(st.floats(0.0, 30.0), any_float),
)
@settings(max_examples=1500, deadline=None)
def test_any_input_bit_identical(
    tables: list[tuple[ExpirationTable, OldProbe]],
    which: int,
    obstacles: list[tuple[float, float]],
    beta: float,
    v: float,
) -> None:
    t, old = tables[which]
    assert same(t.delta_max(obstacles, beta, v), old.delta_max(obstacles, beta, v))
    for r, xi in obstacles:
        assert same(t.cell_value(r, xi, beta), old.cell_value(r, xi, beta))


def test_guard_cells_hold_the_edge_values(tables: list[tuple[ExpirationTable, OldProbe]]) -> None:
    """ξ = π and β a hair beyond ±β_max read the edge cells (the probe's padding), not a neighbour."""
    for t, old in tables[4:6]:  # synthetic: neighbouring cells differ
        g = t.grid
        b_lim = g.beta_max * (1.0 + 1e-12)
        for i in range(g.n_offset):
            r = r_min(_PI, t.cfg) + g.offset_min + (i + 0.5) * g.offset_step
            for beta in (b_lim, -b_lim, g.beta_max, -g.beta_max, 0.0):
                assert same(t.cell_value(r, _PI, beta), old.cell_value(r, _PI, beta))
                assert same(t.cell_value(r, -_PI, beta), old.cell_value(r, -_PI, beta))


def test_nan_cell_refused() -> None:
    grid = Grid.for_config(SMALL)
    values = np.ones(grid.shape, dtype=np.float32)
    values[1, 2, 3] = np.nan
    with pytest.raises(LutError, match="NaN"):
        ExpirationTable(Path("nan.npz"), SMALL, "path", grid, values, {})
