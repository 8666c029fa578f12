"""The on-line expiration (seod.safety.online): the oracle's certified walk, capped and budgeted, never
optimistic, and the table where the budget runs out."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seod.config import DEFAULT_CONFIG, OnlineExpirationConfig, SafetyConfig, load_config
from seod.safety.expiration import time_from_arclength, true_delta_max
from seod.safety.model import beta_max, r_min
from seod.safety.online import OnlineExpiration, arclength_for_time
from seod.safety.table import ExpirationTable, load_table


@pytest.fixture(scope="module")
def cfg() -> SafetyConfig:
    return load_config(DEFAULT_CONFIG).safety


@pytest.fixture(scope="module")
def table(cfg: SafetyConfig) -> ExpirationTable:
    return load_table(cfg.lut_path, cfg)


def _states(cfg: SafetyConfig, n: int, seed: int) -> list[tuple[list[tuple[float, float]], float, float]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        k = int(rng.integers(1, 5))
        obs = []
        for _ in range(k):
            xi = float(rng.uniform(-math.pi, math.pi))
            obs.append((r_min(xi, cfg) + float(rng.uniform(0.0, 25.0)), xi))
        out.append((obs, float(rng.uniform(-beta_max(cfg), beta_max(cfg))), float(rng.uniform(0.0, 20.0))))
    return out


def test_unbounded_walk_is_the_oracle(cfg: SafetyConfig, table: ExpirationTable) -> None:
    online = OnlineExpiration(table, math.inf, OnlineExpirationConfig(budget_steps=10**9))
    for obs, beta, v in _states(cfg, 300, seed=3):
        assert online.delta_max(obs, beta, v) == true_delta_max(obs, beta, v, cfg)
    assert online.stats.fallbacks == 0 and online.stats.calls == 300 and len(online.stats.cpu_s) == 300


def test_capped_walk_is_never_optimistic_and_keeps_the_window(cfg: SafetyConfig, table: ExpirationTable) -> None:
    cap = 51 * 0.02
    online = OnlineExpiration(table, cap)
    for obs, beta, v in _states(cfg, 300, seed=4):
        got = online.delta_max(obs, beta, v)
        oracle = true_delta_max(obs, beta, v, cfg)
        assert got <= oracle
        # Below the cap the answer is the oracle's; above it, at least the cap (the same window).
        assert got == oracle or got >= cap * (1.0 - 1e-9)
        assert got >= table.delta_max(obs, beta, v)


@settings(max_examples=150, deadline=None)
@given(
    offset=st.floats(0.0, 60.0),
    xi=st.floats(-math.pi, math.pi),
    beta_frac=st.floats(-1.0, 1.0),
    v=st.floats(0.0, 25.0),
    cap=st.floats(0.0, 3.0),
    budget=st.integers(0, 600),
)
def test_never_above_the_oracle(
    cfg: SafetyConfig, table: ExpirationTable, offset: float, xi: float, beta_frac: float, v: float, cap: float,
    budget: int,
) -> None:
    beta = beta_frac * beta_max(cfg)
    obs = [(r_min(xi, cfg) + offset, xi)]
    online = OnlineExpiration(table, cap, OnlineExpirationConfig(budget_steps=budget))
    got = online.delta_max(obs, beta, v)
    assert 0.0 <= got <= true_delta_max(obs, beta, v, cfg)
    assert got >= table.delta_max(obs, beta, v)  # a fallback is at least the table


def test_step_budget_falls_back_to_the_table(cfg: SafetyConfig, table: ExpirationTable) -> None:
    obs = [(20.0, 3.0), (25.0, -2.9)]
    full = OnlineExpiration(table, math.inf).delta_max(obs, 0.05, 10.0)
    online = OnlineExpiration(table, math.inf, OnlineExpirationConfig(budget_steps=3))
    got = online.delta_max(obs, 0.05, 10.0)
    assert online.stats.fallbacks == 1
    assert table.delta_max(obs, 0.05, 10.0) <= got < full


def test_time_budget_falls_back(cfg: SafetyConfig, table: ExpirationTable) -> None:
    ticks = itertools.count()
    clock = lambda: next(ticks) * 1e-4  # noqa: E731 — 0.1 ms per reading: a 1 ms budget is 10 steps
    online = OnlineExpiration(table, math.inf, OnlineExpirationConfig(budget_ms=1.0), clock=clock)
    obs = [(40.0, 3.1)]  # head-on from 40 m: dozens of steps
    got = online.delta_max(obs, 0.0, 10.0)
    assert online.stats.fallbacks == 1 and 0 < online.stats.steps <= 11
    assert table.delta_max(obs, 0.0, 10.0) <= got < true_delta_max(obs, 0.0, 10.0, cfg)


def test_contract_as_the_table(cfg: SafetyConfig, table: ExpirationTable) -> None:
    online = OnlineExpiration(table, math.inf)
    assert online.delta_max([], 0.0, 10.0) == math.inf
    assert online.delta_max([(r_min(1.0, cfg) + 0.5, 1.0)], 0.0, 10.0) == 0.0  # below the first band
    for bad in ([(math.nan, 1.0)], [(-1.0, 1.0)], [(10.0, math.inf)]):
        assert online.delta_max(bad, 0.0, 10.0) == 0.0
    for beta, v in ((math.nan, 10.0), (0.0, -1.0), (0.0, math.nan), (1.0, 10.0)):
        assert online.delta_max([(20.0, 3.0)], beta, v) == 0.0
    assert online.delta_max([(15.0, 0.0)], 0.0, 10.0) == math.inf  # heading away on a line: never


@pytest.mark.parametrize("v", [0.0, 5.0, 19.0, 20.0, 30.0])
def test_arclength_for_time_inverts_the_speed_bound(cfg: SafetyConfig, v: float) -> None:
    for t in (0.0, 0.1, 1.0, 5.0, 20.0):
        s = arclength_for_time(t, v, cfg)
        if v > 0.0 or t > 0.0:
            assert time_from_arclength(s, v, cfg) == pytest.approx(t, rel=1e-9, abs=1e-12)


def test_an_online_drive_makes_the_oracles_windows_and_pays_less_for_them() -> None:
    from seod_experiments.grid import RunSpec
    from seod_experiments.runs import run_one

    base = load_config(DEFAULT_CONFIG)
    runs = {
        e: run_one(RunSpec(20.0, "filtered", 2, "gating", e, 3), base)  # type: ignore[arg-type]
        for e in ("oracle", "online", "path")
    }
    oracle, online = runs["oracle"], runs["online"]
    # Below the window cap the on-line walk is the oracle's walk: the same windows, the same energy.
    assert online.window_delta_max == oracle.window_delta_max
    assert online.gain == oracle.gain and online.online_fallbacks == 0
    # Its CPU time is charged (and is a fraction of the oracle's full walks).
    assert 0.0 < online.expiration_cpu_s < oracle.expiration_cpu_s
    assert online.net_gain["combined"] < online.gain["combined"]
    assert runs["path"].gain["average"] <= online.gain["average"]
