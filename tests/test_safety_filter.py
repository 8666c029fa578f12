"""Ψ: admissible output, identity on admissible input, nearest correction, and closed-loop safety.

Closed-loop rollouts (the discretisation): the world is the kinematic bicycle in Cartesian coordinates
(ẋ = v·cos(ψ+β), ẏ = v·sin(ψ+β), ψ̇ = v·sin β/l_r) with static obstacles, integrated by RK4 with
dt = 1 ms; the controller's β is resampled every 10 ms (half random, half steering at the obstacle)
and Ψ runs at every step, its β held over the step (zero-order hold). The speed is constant, drawn in
[1, v_max]. Rollouts start from safe states, many just outside the barrier.
"""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seod.config import SafetyConfig
from seod.safety.filter import SafetyFilter, filter_beta
from seod.safety.model import barrier, beta_from_steering, beta_max, cbf_condition, r_min

CFG = SafetyConfig()
PSI = SafetyFilter(CFG)
BMAX = beta_max(CFG)
GRID = np.linspace(-BMAX, BMAX, 2001)

obstacle = st.tuples(st.floats(3.0, 40.0), st.floats(-math.pi, math.pi))
obstacles = st.lists(obstacle, min_size=1, max_size=4)


def admissible_on_grid(obs: list[tuple[float, float]]) -> np.ndarray:
    return np.array([all(cbf_condition(r, xi, float(b), CFG) >= 0.0 for r, xi in obs) for b in GRID])


@given(obstacles, st.floats(-0.8, 0.8))
@settings(max_examples=400, deadline=None)
def test_output_is_admissible_or_infeasibility_is_reported(
    obs: list[tuple[float, float]], beta: float
) -> None:
    res = PSI.filter_beta(obs, beta)
    assert -BMAX <= res.beta <= BMAX
    assert res.h == tuple(barrier(r, xi, CFG) for r, xi in obs)
    if res.feasible:
        assert all(cbf_condition(r, xi, res.beta, CFG) >= 0.0 for r, xi in obs)
    else:
        assert not admissible_on_grid(obs).any()  # truly no admissible β (on a fine grid)


@given(obstacles, st.floats(-BMAX, BMAX))
@settings(max_examples=400, deadline=None)
def test_admissible_input_is_returned_unchanged(obs: list[tuple[float, float]], beta: float) -> None:
    res = PSI.filter_beta(obs, beta)
    if PSI.admissible(obs, beta):
        assert res.beta == beta and not res.intervened and res.feasible
    else:
        # Changed, or — when no β is admissible at all — the input already was the least unsafe β.
        assert res.intervened or not res.feasible


@given(obstacles, st.floats(-0.8, 0.8))
@settings(max_examples=200, deadline=None)
def test_correction_is_the_nearest_admissible(obs: list[tuple[float, float]], beta: float) -> None:
    res = PSI.filter_beta(obs, beta)
    ok = admissible_on_grid(obs)
    if not (res.intervened and res.feasible and ok.any()):
        return
    target = min(max(beta, -BMAX), BMAX)
    closest_on_grid = float(np.min(np.abs(GRID[ok] - target)))
    assert abs(res.beta - target) <= closest_on_grid + 1e-12


def test_head_on_close_obstacle_forces_a_turn() -> None:
    r = r_min(math.pi, CFG) + 0.1  # head-on: β = 0 is admissible only from 1/K ≈ 0.33 m on
    res = filter_beta([(r, math.pi - 0.01)], 0.0, CFG)
    assert res.intervened and res.feasible and res.beta != 0.0
    assert cbf_condition(r, math.pi - 0.01, 0.0, CFG) < 0.0  # the input really was not admissible


def test_infeasible_returns_least_unsafe_beta() -> None:
    obs = [(4.5, math.pi), (4.5, 2.0), (4.5, -2.0)]  # deep inside the barrier of all three
    res = PSI.filter_beta(obs, 0.3)
    assert not res.feasible and not admissible_on_grid(obs).any()
    worst = [min(cbf_condition(r, xi, float(b), CFG) for r, xi in obs) for b in GRID]
    assert min(cbf_condition(r, xi, res.beta, CFG) for r, xi in obs) >= max(worst) - 1e-9


def test_steering_interface_and_pass_through() -> None:
    delta_f, res = PSI.filter_steering([(50.0, 0.5)], 0.3)
    assert delta_f == 0.3 and not res.intervened
    close = [(r_min(math.pi, CFG) + 0.1, math.pi - 0.01)]
    delta_f, res = PSI.filter_steering(close, 0.0)
    assert res.intervened and beta_from_steering(delta_f) == pytest.approx(res.beta)
    unfiltered = SafetyFilter(dataclasses.replace(CFG, filtered=False)).filter_beta(close, 0.0)
    assert unfiltered.beta == 0.0 and not unfiltered.intervened and not unfiltered.feasible


@pytest.mark.parametrize("bad", [[(math.nan, 0.0)], [(math.inf, 0.0)], [(-1.0, 0.0)], [(10.0, math.nan)]])
def test_bad_obstacle_is_a_clear_error(bad: list[tuple[float, float]]) -> None:
    with pytest.raises(ValueError, match="stale"):
        PSI.filter_beta(bad, 0.0)


def test_no_obstacles_passes_everything_in_range() -> None:
    assert PSI.filter_beta([], 0.2).beta == 0.2
    clipped = PSI.filter_beta([], 1.0)
    assert clipped.beta == pytest.approx(BMAX) and clipped.intervened


# --- closed loop ------------------------------------------------------------------------------------------


def _relative(x: float, y: float, psi: float, o: tuple[float, float]) -> tuple[float, float]:
    xi = math.atan2(y - o[1], x - o[0]) - psi
    return math.hypot(x - o[0], y - o[1]), math.atan2(math.sin(xi), math.cos(xi))


def rollout(
    psi_filter: SafetyFilter,
    obs: list[tuple[float, float]],
    start: tuple[float, float, float],
    v: float,
    seed: int,
) -> tuple[float, bool]:
    """(min h over the run and obstacles, whether Ψ ever reported infeasibility)."""
    rnd = random.Random(seed)
    dt, steps, l_r = 0.001, 1500, psi_filter.cfg.l_r_m
    x, y, psi = start
    h_min, infeasible, beta_u = math.inf, False, 0.0
    for k in range(steps):
        if k % 10 == 0:
            if rnd.random() < 0.5:
                beta_u = rnd.uniform(-0.6, 0.6)
            else:  # adversarial: steer at the first obstacle
                beta_u = -0.6 if _relative(x, y, psi, obs[0])[1] > 0 else 0.6
        res = psi_filter.filter_beta([_relative(x, y, psi, o) for o in obs], beta_u)
        h_min, infeasible = min(h_min, *res.h), infeasible or not res.feasible
        b = res.beta

        def f(s: tuple[float, float, float], b: float = b) -> tuple[float, float, float]:
            return (v * math.cos(s[2] + b), v * math.sin(s[2] + b), v * math.sin(b) / l_r)

        s0 = (x, y, psi)
        k1 = f(s0)
        k2 = f(tuple(a + 0.5 * dt * c for a, c in zip(s0, k1, strict=True)))  # type: ignore[arg-type]
        k3 = f(tuple(a + 0.5 * dt * c for a, c in zip(s0, k2, strict=True)))  # type: ignore[arg-type]
        k4 = f(tuple(a + dt * c for a, c in zip(s0, k3, strict=True)))  # type: ignore[arg-type]
        x, y, psi = (
            a + dt / 6 * (p + 2 * q + 2 * r + w) for a, p, q, r, w in zip(s0, k1, k2, k3, k4, strict=True)
        )
    return h_min, infeasible


def start_near(o: tuple[float, float], xi0: float, gap: float, bearing: float) -> tuple[float, float, float]:
    """A pose at relative angle ξ0 and distance r_min(ξ0) + gap from obstacle o."""
    r = r_min(xi0, CFG) + gap
    return o[0] + r * math.cos(bearing), o[1] + r * math.sin(bearing), bearing - xi0


@given(
    st.floats(-math.pi, math.pi),
    st.floats(0.01, 6.0),
    st.floats(-math.pi, math.pi),
    st.floats(1.0, CFG.v_max_mps),
    st.integers(0, 2**31),
)
@settings(max_examples=40, deadline=None)
def test_closed_loop_one_obstacle_stays_safe(
    xi0: float, gap: float, bearing: float, v: float, seed: int
) -> None:
    obs = [(0.0, 0.0)]
    h_min, infeasible = rollout(PSI, obs, start_near(obs[0], xi0, gap, bearing), v, seed)
    assert not infeasible
    assert h_min >= 0.0


@given(st.integers(0, 2**31), st.integers(2, 4))
@settings(max_examples=15, deadline=None)
def test_closed_loop_several_obstacles_stay_safe(seed: int, count: int) -> None:
    rnd = random.Random(seed)
    obs = [(0.0, 0.0)]
    while len(obs) < count:  # obstacles well apart, as on the §9 road
        o = (rnd.uniform(-40.0, 40.0), rnd.uniform(-40.0, 40.0))
        if all(math.hypot(o[0] - p[0], o[1] - p[1]) > 30.0 for p in obs):
            obs.append(o)
    while True:
        start = start_near(obs[0], rnd.uniform(-math.pi, math.pi), rnd.uniform(0.05, 5.0), rnd.uniform(-3, 3))
        if all(barrier(*_relative(*start, o), CFG) > 0.0 for o in obs):
            break
    h_min, infeasible = rollout(PSI, obs, start, rnd.uniform(1.0, CFG.v_max_mps), seed)
    assert not infeasible
    assert h_min >= 0.0


def test_closed_loop_without_filter_does_collide() -> None:
    """The rollout can fail: the same adversarial controller unfiltered enters the unsafe set."""
    off = SafetyFilter(dataclasses.replace(CFG, filtered=False))
    obs = [(0.0, 0.0)]
    h_min, _ = rollout(off, obs, start_near(obs[0], math.pi - 0.05, 2.0, 0.0), 10.0, 1)
    assert h_min < 0.0
