"""The table T: never optimistic (also near grazing states), O(1) probe semantics, file integrity."""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seod.config import LutGridConfig, SafetyConfig, load_config
from seod.safety.expiration import (
    lipschitz_time,
    path_arclength,
    path_points,
    phi,
    sampled_arclength,
    table_offset_limit,
    time_from_arclength,
)
from seod.safety.model import beta_max, r_min
from seod.safety.table import ExpirationTable, LutError, default_table, load_table
from seod.safety.table_build import build_table

# A small table (coarse cells, 20 m horizon) keeps the build well under a second.
SMALL = SafetyConfig(
    horizon_m=20.0, grid=LutGridConfig(offset_step_m=1.0, xi_cells=24, beta_cells=8, refine=2)
)
SHIPPED = load_config().safety
BMAX = beta_max(SMALL)


@pytest.fixture(scope="module")
def small_tables(tmp_path_factory: pytest.TempPathFactory) -> dict[str, ExpirationTable]:
    d = tmp_path_factory.mktemp("luts")
    return {m: build_table(SMALL, m, d / f"{m}.npz") for m in ("path", "lipschitz")}  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def shipped_tables() -> dict[str, ExpirationTable]:
    return {m: load_table(SHIPPED.lut_path.with_name(f"{m}.npz"), SHIPPED, m) for m in ("path", "lipschitz")}  # type: ignore[arg-type]


def reference_time(cfg: SafetyConfig, r: float, xi: float, beta: float, v: float) -> float:
    """φ_path computed directly with a fine fixed step (an upper estimate of the true expiration)."""
    if r - r_min(xi, cfg) < min(cfg.bands_m):
        return 0.0
    return time_from_arclength(sampled_arclength(r, xi, beta, cfg, step=0.002), v, cfg)


states = st.tuples(
    st.floats(0.0, 60.0),  # offset above r_min
    st.floats(-math.pi, math.pi),
    st.floats(-1.0, 1.0),  # fraction of β_max
    st.floats(0.0, 25.0),
)


def _check_not_optimistic(table: ExpirationTable, cfg: SafetyConfig, state: tuple[float, ...]) -> None:
    offset, xi, frac, v = state
    r, beta = r_min(xi, cfg) + offset, frac * beta_max(cfg)
    got = table.delta_max([(r, xi)], beta, v)
    ref = reference_time(cfg, r, xi, beta, v)
    assert got <= ref, (r, xi, beta, v)
    assert got <= phi(r, xi, beta, v, cfg, table.method)  # also below φ of its own method


@given(states)
@settings(max_examples=300, deadline=None)
def test_small_tables_never_optimistic(
    small_tables: dict[str, ExpirationTable], state: tuple[float, ...]
) -> None:
    for table in small_tables.values():
        _check_not_optimistic(table, SMALL, state)


@given(states)
@settings(max_examples=150, deadline=None)
def test_shipped_tables_never_optimistic(
    shipped_tables: dict[str, ExpirationTable], state: tuple[float, ...]
) -> None:
    for table in shipped_tables.values():
        _check_not_optimistic(table, SHIPPED, state)


def grazing_state(
    cfg: SafetyConfig, xi_b: float, back: float, nudge: float
) -> tuple[float, float, float] | None:
    """A state whose constant-β path touches the barrier tangentially after `back` metres (± nudge).

    At the touching point (r_min(ξ_b), ξ_b) choose β with dh/ds = 0 (A·cos β + B·sin β = 0, see
    seod.safety.filter), then run the closed-form path backwards; `nudge` shifts r so the path either
    just crosses or just misses — the neighbour pairs where sampling alone would fail.
    """
    r_b = r_min(xi_b, cfg)
    s = cfg.sigma * math.sin(xi_b / 2) / (2 * cfg.r_bar_m)
    a = math.cos(xi_b) / r_b**2 + s * math.sin(xi_b) / r_b
    b = math.sin(xi_b) / r_b**2 - s * math.cos(xi_b) / r_b + s / cfg.l_r_m
    beta = math.atan2(-a, b)
    for cand in (beta, beta - math.pi, beta + math.pi):
        if abs(cand) <= beta_max(cfg):
            beta = cand
            break
    else:
        return None
    r0, xi0 = path_points(np.array([r_b]), np.array([xi_b]), np.array([beta]), np.array([-back]), cfg)
    return float(r0[0]) + nudge, float(xi0[0]), beta


@given(st.floats(-math.pi, math.pi), st.floats(1.0, 18.0), st.floats(-0.05, 0.05), st.floats(1.0, 20.0))
@settings(max_examples=300, deadline=None)
def test_tables_never_optimistic_near_grazing_states(
    small_tables: dict[str, ExpirationTable],
    shipped_tables: dict[str, ExpirationTable],
    xi_b: float,
    back: float,
    nudge: float,
    v: float,
) -> None:
    for cfg, tables in ((SMALL, small_tables), (SHIPPED, shipped_tables)):
        state = grazing_state(cfg, xi_b, back, nudge)
        if state is None:
            continue
        r, xi, beta = state
        for table in tables.values():
            assert table.delta_max([(r, xi)], beta, v) <= reference_time(cfg, r, xi, beta, v)


def test_head_on_cells_are_close_below_the_exact_value(shipped_tables: dict[str, ExpirationTable]) -> None:
    path = shipped_tables["path"]
    for r in (12.0, 20.0, 30.0):
        exact = r - r_min(math.pi, SHIPPED)
        got = path.cell_value(r, math.pi, 0.0)
        # Below by at most a cell, the slack of the sub-grid walk (growing with s) and ε.
        assert exact - (0.5 + 0.1 * exact) < got <= exact
        assert path.delta_max([(r, math.pi)], 0.0, 10.0) == pytest.approx(
            time_from_arclength(got, 10.0, SHIPPED)
        )


def test_probe_semantics(small_tables: dict[str, ExpirationTable]) -> None:
    table = small_tables["path"]
    near, far = (12.0, math.pi), (18.0, math.pi)
    assert table.delta_max([], 0.0, 10.0) == math.inf
    assert table.delta_max([near, far], 0.0, 10.0) == table.delta_max([near], 0.0, 10.0)
    assert table.delta_max([near, far], 0.0, 10.0) < table.delta_max([far], 0.0, 10.0)
    assert table.delta_max([(r_min(1.0, SMALL) + 0.5, 1.0)], 0.0, 10.0) == 0.0  # below the first band
    beyond = r_min(math.pi, SMALL) + table_offset_limit(SMALL) + 1.0
    # Beyond the table, head-on: a crossing is possible, so a finite lower bound (|dr/ds| ≤ 1), never inf.
    got = table.delta_max([(beyond, math.pi)], 0.0, 10.0)
    assert got == pytest.approx(time_from_arclength(beyond - r_min(math.pi, SMALL), 10.0, SMALL))
    assert table.delta_max([(beyond, 0.0)], 0.0, 10.0) == math.inf  # heading away on a line: never
    for bad in (
        [(math.nan, 1.0)],
        [(-3.0, 1.0)],
        [(math.inf, 1.0)],
        [(10.0, math.nan)],
        [near, (math.nan, 0)],
    ):
        assert table.delta_max(bad, 0.0, 10.0) == 0.0
    for beta, v in ((math.nan, 10.0), (0.0, math.nan), (0.0, -1.0), (0.0, math.inf), (BMAX * 1.01, 5.0)):
        assert table.delta_max([near], beta, v) == 0.0
    # Mirror symmetry: (ξ, β) and (−ξ, −β) are the same situation.
    assert table.delta_max([(15.0, 2.5)], 0.2, 8.0) == table.delta_max([(15.0, -2.5)], -0.2, 8.0)
    # ξ outside [−π, π] is wrapped.
    assert table.delta_max([(15.0, 2.5 + 2 * math.pi)], 0.2, 8.0) == table.delta_max([(15.0, 2.5)], 0.2, 8.0)


def test_vectorised_probe_matches_scalar(small_tables: dict[str, ExpirationTable]) -> None:
    rng = np.random.default_rng(7)
    n = 400
    r = np.concatenate([rng.uniform(0.0, 40.0, n), [math.nan, -1.0, math.inf]])
    xi = np.concatenate([rng.uniform(-4.0, 4.0, n), [0.0, 0.0, 0.0]])
    beta = np.concatenate([rng.uniform(-BMAX, BMAX, n), [0.0, 0.0, 0.0]])
    v = np.concatenate([rng.uniform(0.0, 25.0, n), [1.0, 1.0, 1.0]])
    for table in small_tables.values():
        vec = table.delta_max_np(r, xi, beta, v)
        scalar = [table.delta_max([(r[i], xi[i])], beta[i], v[i]) for i in range(r.size)]
        assert vec == pytest.approx(scalar)


def test_lipschitz_table_below_direct_bound(small_tables: dict[str, ExpirationTable]) -> None:
    rng = np.random.default_rng(8)
    xi = rng.uniform(-math.pi, math.pi, 2000)
    r = np.array([r_min(x, SMALL) for x in xi]) + rng.uniform(1.0, 22.0, 2000)
    beta = rng.uniform(-BMAX, BMAX, 2000)
    table = small_tables["lipschitz"]
    assert np.all(table.delta_max_np(r, xi, beta, 10.0) <= lipschitz_time(r, xi, beta, SMALL))


def test_shipped_tables_match_default_config() -> None:
    table = default_table(SHIPPED)
    assert table.method == SHIPPED.method and table.path == SHIPPED.lut_path
    assert table.path.stat().st_size < 5_000_000
    assert table.delta_max([(20.0, math.pi)], 0.0, 10.0) > 0.5


# --- file errors ---------------------------------------------------------------------------------------


def test_other_safety_parameters_are_rejected(small_tables: dict[str, ExpirationTable]) -> None:
    path = small_tables["path"].path
    for change in (
        {"sigma": 0.5},
        {"r_bar_m": 5.0},
        {"v_max_mps": 25.0},
        {"l_r_m": 1.5},
        {"horizon_m": 30.0},
    ):
        with pytest.raises(LutError, match=f"other safety parameters.*{next(iter(change))}"):
            load_table(path, dataclasses.replace(SMALL, **change), "path")  # type: ignore[arg-type]
    with pytest.raises(LutError, match="method: table 'path', configured 'lipschitz'"):
        load_table(path, SMALL, "lipschitz")
    # A different grid or margin is fine: the table carries its own.
    load_table(path, dataclasses.replace(SMALL, grid=LutGridConfig(), margin_m=0.2), "path")


def test_corrupted_files_are_rejected(small_tables: dict[str, ExpirationTable], tmp_path: Path) -> None:
    good = small_tables["path"].path
    with np.load(good, allow_pickle=False) as npz:
        values, meta, digest = np.array(npz["values"]), str(npz["meta"]), str(npz["sha256"])

    tampered = tmp_path / "tampered.npz"
    optimistic = values.copy()
    finite = np.argwhere(np.isfinite(values) & (values > 0))[0]
    optimistic[tuple(finite)] += 10.0
    np.savez_compressed(tampered, values=optimistic, meta=np.array(meta), sha256=np.array(digest))
    with pytest.raises(LutError, match="hash mismatch"):
        load_table(tampered, SMALL, "path")

    relabelled = tmp_path / "relabelled.npz"
    forged = json.loads(meta)
    forged["parameters"]["sigma"] = 0.3
    np.savez_compressed(relabelled, values=values, meta=np.array(json.dumps(forged)), sha256=np.array(digest))
    with pytest.raises(LutError, match="hash mismatch"):
        load_table(relabelled, SMALL, "path")

    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(LutError, match="not a readable seod table file"):
        load_table(truncated, SMALL, "path")

    garbage = tmp_path / "garbage.npz"
    garbage.write_text("not a table")
    with pytest.raises(LutError, match="not a readable seod table file"):
        load_table(garbage, SMALL, "path")

    missing_key = tmp_path / "nohash.npz"
    np.savez_compressed(missing_key, values=values, meta=np.array(meta))
    with pytest.raises(LutError, match="not a readable"):
        load_table(missing_key, SMALL, "path")

    with pytest.raises(LutError, match="no such table file"):
        load_table(tmp_path / "absent.npz", SMALL, "path")
    assert zipfile.is_zipfile(good)


def test_certified_direct_path_and_table_agree_on_far_states(
    small_tables: dict[str, ExpirationTable],
) -> None:
    """Heading away: neither the table nor φ sees a crossing."""
    table = small_tables["path"]
    assert path_arclength(15.0, 0.0, 0.0, SMALL) == math.inf
    assert table.delta_max([(15.0, 0.0)], 0.0, 10.0) == math.inf
