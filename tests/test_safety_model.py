"""The kinematic model, barrier, conversions and the expiration numbers that are known in closed form."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seod.config import SafetyConfig
from seod.safety.expiration import (
    certified_arclength,
    lipschitz_time,
    never_unsafe,
    path_arclength,
    path_points,
    phi,
    phi_np,
    sampled_arclength,
    table_offset_limit,
    time_from_arclength,
    time_from_arclength_np,
    true_delta_max,
)
from seod.safety.model import (
    barrier,
    beta_from_steering,
    beta_max,
    dynamics,
    lie_derivative,
    r_min,
    steering_from_beta,
)

CFG = SafetyConfig()
BMAX = beta_max(CFG)
angles = st.floats(-math.pi, math.pi)
betas = st.floats(-BMAX, BMAX)


def test_r_min_numbers() -> None:
    assert r_min(math.pi, CFG) == pytest.approx(4.0 / (1.0 - 0.48))
    assert round(r_min(math.pi, CFG), 2) == 7.69
    assert r_min(-math.pi, CFG) == pytest.approx(r_min(math.pi, CFG))
    assert r_min(0.0, CFG) == pytest.approx(CFG.r_bar_m)
    assert barrier(r_min(2.0, CFG), 2.0, CFG) == pytest.approx(0.0, abs=1e-15)
    assert beta_max(CFG) == pytest.approx(math.atan(0.5))


@given(st.floats(-1.5, 1.5))
def test_steering_beta_round_trip(delta_f: float) -> None:
    beta = beta_from_steering(delta_f)
    assert abs(beta) <= abs(delta_f) + 1e-15  # l_r/(l_f + l_r) = ½ shrinks the angle
    assert steering_from_beta(beta) == pytest.approx(delta_f, abs=1e-12)


@given(st.floats(4.0, 60.0), angles, betas, st.floats(0.5, 20.0))
def test_lie_derivative_is_gradient_times_dynamics(r: float, xi: float, beta: float, v: float) -> None:
    """L_h as written in SEO.md §3 equals ∇h·f (central differences; away from the kink of h at ±π)."""
    if abs(abs(xi) - math.pi) < 1e-3:
        xi = math.copysign(math.pi - 1e-3, xi)
    eps = 1e-6
    dh_dr = (barrier(r + eps, xi, CFG) - barrier(r - eps, xi, CFG)) / (2 * eps)
    dh_dxi = (barrier(r, xi + eps, CFG) - barrier(r, xi - eps, CFG)) / (2 * eps)
    rdot, xidot = dynamics(r, xi, v, beta, CFG)
    assert lie_derivative(r, xi, v, beta, CFG) == pytest.approx(dh_dr * rdot + dh_dxi * xidot, abs=1e-6)


@given(st.floats(4.0, 40.0), angles, betas, st.floats(0.5, 30.0))
@settings(max_examples=50, deadline=None)
def test_closed_form_path_matches_ode(r0: float, xi0: float, beta: float, s_end: float) -> None:
    """The circle/line used for φ_path is the solution of dr/ds, dξ/ds (RK4 with a small step)."""

    def f(state: np.ndarray) -> np.ndarray:
        r, xi = state
        return np.array([math.cos(xi - beta), -math.sin(xi - beta) / r - math.sin(beta) / CFG.l_r_m])

    n = int(s_end / 0.01) + 1
    ds = s_end / n
    x = np.array([r0, xi0])
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * ds * k1)
        k3 = f(x + 0.5 * ds * k2)
        k4 = f(x + ds * k3)
        x = x + ds / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if x[0] < 0.5:  # passing through the obstacle: the (r, ξ) ODE is singular there
            return
    r, xi = path_points(np.array([r0]), np.array([xi0]), np.array([beta]), np.array([s_end]), CFG)
    assert float(r[0]) == pytest.approx(x[0], abs=1e-5)
    assert math.remainder(float(xi[0]) - x[1], 2 * math.pi) == pytest.approx(0.0, abs=1e-5)


@pytest.mark.parametrize("r", [9.0, 12.5, 20.0, 35.0])
def test_head_on_expiration_is_distance_to_r_min(r: float) -> None:
    """ξ = π, β = 0: the vehicle drives straight at the obstacle, s* = r − r_min(π)."""
    exact = r - r_min(math.pi, CFG)
    assert sampled_arclength(r, math.pi, 0.0, CFG) == pytest.approx(exact, abs=1e-9)
    certified = path_arclength(r, math.pi, 0.0, CFG)
    assert exact - 0.002 <= certified <= exact
    v = 10.0
    # Constant speed would take exact/v; the path method assumes acceleration at a_max: shorter.
    t = phi(r, math.pi, 0.0, v, CFG, "path")
    assert t == pytest.approx(time_from_arclength(certified, v, CFG))
    assert t < exact / v
    assert v * t + 0.5 * CFG.a_max_mps2 * t * t == pytest.approx(certified, rel=1e-12)


def test_head_on_expiration_without_acceleration() -> None:
    no_accel = SafetyConfig(a_max_mps2=0.0)
    r, v = 20.0, 8.0
    assert phi(r, math.pi, 0.0, v, no_accel, "path") == pytest.approx((r - r_min(math.pi, CFG)) / v, abs=3e-4)
    assert phi(r, math.pi, 0.0, 0.0, no_accel, "path") == math.inf  # standing still, forever


def test_time_from_arclength_speed_bound() -> None:
    cfg = SafetyConfig(a_max_mps2=2.0, v_max_mps=20.0)
    assert time_from_arclength(0.0, 5.0, cfg) == 0.0
    assert time_from_arclength(math.inf, 5.0, cfg) == math.inf
    # From rest: ½·a·t² = s until v_max.
    assert time_from_arclength(16.0, 0.0, cfg) == pytest.approx(4.0)
    # Reaches v_max = 20 after 10 s and 100 m, then cruises.
    assert time_from_arclength(300.0, 0.0, cfg) == pytest.approx(10.0 + 200.0 / 20.0)
    assert time_from_arclength(40.0, 25.0, cfg) == pytest.approx(40.0 / 25.0)  # above v_max: constant
    s = np.array([0.0, 16.0, 300.0, 40.0, math.inf])
    v = np.array([5.0, 0.0, 0.0, 25.0, 3.0])
    expected = [time_from_arclength(float(a), float(b), cfg) for a, b in zip(s, v, strict=True)]
    assert time_from_arclength_np(s, v, cfg) == pytest.approx(expected)


def test_zero_below_smallest_band_and_inf_when_never_crossed() -> None:
    xi = 2.0
    inside = r_min(xi, CFG) + 0.99 * min(CFG.bands_m)
    assert phi(inside, xi, 0.1, 10.0, CFG, "path") == 0.0
    assert phi(inside, xi, 0.1, 10.0, CFG, "lipschitz") == 0.0
    # Heading away (ξ = 0, β = 0): r grows forever.
    assert phi(10.0, 0.0, 0.0, 10.0, CFG, "path") == math.inf
    # Head-on from beyond the horizon: a crossing is possible, so a finite lower bound, never inf.
    far = r_min(math.pi, CFG) + table_offset_limit(CFG) + 0.1
    exact = (far - r_min(math.pi, CFG)) / 10.0
    for method in ("path", "lipschitz"):
        assert 0.0 < phi(far, math.pi, 0.0, 10.0, CFG, method) <= exact  # type: ignore[arg-type]


def test_a_crossing_beyond_the_horizon_is_a_finite_bound_not_inf() -> None:
    """The state of issue 11: its first unsafe point lies ~58 m of arc away, beyond horizon_m = 50 m."""
    r, xi, beta, v = 13.9, -0.02, 0.17, 19.0
    exact = time_from_arclength(sampled_arclength(r, xi, beta, dataclasses.replace(CFG, horizon_m=200.0)), v, CFG)
    assert 2.9 < exact < 3.3
    for method in ("path", "lipschitz"):
        got = phi(r, xi, beta, v, CFG, method)  # type: ignore[arg-type]
        assert 0.0 < got <= exact, method


@given(st.floats(5.0, 80.0), angles, betas)
@settings(max_examples=150, deadline=None)
def test_never_unsafe_only_where_the_held_path_never_crosses(r: float, xi: float, beta: float) -> None:
    long = dataclasses.replace(CFG, horizon_m=150.0)  # > one full circle (2π·l_r/sin β ≥ 28 m) and any line
    if never_unsafe(r, xi, beta, CFG):
        assert sampled_arclength(r, xi, beta, long, step=0.01) == math.inf


@given(st.floats(5.0, 60.0), angles, betas, st.floats(0.0, 25.0))
@settings(max_examples=150, deadline=None)
def test_lipschitz_never_above_path(r: float, xi: float, beta: float, v: float) -> None:
    lip = phi(r, xi, beta, v, CFG, "lipschitz")
    reference = time_from_arclength(sampled_arclength(r, xi, beta, CFG), v, CFG)
    certified = phi(r, xi, beta, v, CFG, "path")
    assert lip <= reference
    assert lip <= certified


@given(st.floats(5.0, 60.0), angles, betas)
@settings(max_examples=150, deadline=None)
def test_certified_path_never_above_reference(r: float, xi: float, beta: float) -> None:
    certified = path_arclength(r, xi, beta, CFG)
    assert certified <= sampled_arclength(r, xi, beta, CFG, step=0.002)


def test_certified_walk_is_tight() -> None:
    """The certified bound is a lower bound within a few mm of the crossing on transversal crossings."""
    rng = np.random.default_rng(3)
    r = rng.uniform(9.0, 25.0, 40)
    xi = rng.uniform(3.0, math.pi, 40)
    beta = rng.uniform(-0.05, 0.05, 40)
    cert = certified_arclength(r, xi, beta, CFG, min_step=0.0005)
    ref = np.array([sampled_arclength(*z, CFG, step=0.002) for z in zip(r, xi, beta, strict=True)])
    finite = np.isfinite(ref)
    assert finite.sum() > 20
    assert np.all(cert[finite] <= ref[finite])
    assert np.median(ref[finite] - cert[finite]) < 0.01


def test_lipschitz_vectorised_matches_scalar() -> None:
    rng = np.random.default_rng(4)
    r, xi, beta = rng.uniform(5, 60, 50), rng.uniform(-3, 3, 50), rng.uniform(-0.4, 0.4, 50)
    vec = lipschitz_time(r, xi, beta, CFG)
    for i in range(50):
        assert vec[i] == pytest.approx(phi(r[i], xi[i], beta[i], 5.0, CFG, "lipschitz"))


def test_true_delta_max_oracle() -> None:
    obstacles = [(20.0, math.pi), (12.0, math.pi)]
    assert true_delta_max(obstacles, 0.0, 10.0, CFG) == pytest.approx(phi(12.0, math.pi, 0.0, 10.0, CFG))
    assert true_delta_max([], 0.0, 10.0, CFG) == math.inf
    assert true_delta_max([(math.nan, 0.0)], 0.0, 10.0, CFG) == 0.0
    assert true_delta_max([(-1.0, 0.0)], 0.0, 10.0, CFG) == 0.0
    assert true_delta_max([(20.0, 0.0)], 0.0, -1.0, CFG) == 0.0
    assert true_delta_max([(20.0, 0.0)], 0.0, math.inf, CFG) == 0.0


@pytest.mark.parametrize("method", ["path", "lipschitz"])
def test_vectorised_phi_matches_scalar(method: str) -> None:
    rng = np.random.default_rng(11)
    n = 60
    r = np.concatenate([rng.uniform(4.0, 70.0, n), [math.nan, -1.0, 10.0, 10.0]])
    xi = np.concatenate([rng.uniform(-4.0, 4.0, n), [0.0, 0.0, math.inf, 3.0]])
    beta = np.concatenate([rng.uniform(-BMAX, BMAX, n), [0.0, 0.0, 0.0, 0.0]])
    v = np.concatenate([rng.uniform(0.0, 25.0, n), [1.0, 1.0, 1.0, -1.0]])
    vec = phi_np(r, xi, beta, v, CFG, method)  # type: ignore[arg-type]
    scalar = [true_delta_max([(r[i], xi[i])], beta[i], v[i], CFG, method) for i in range(r.size)]  # type: ignore[arg-type]
    assert vec == pytest.approx(scalar)
    assert list(vec[-4:]) == [0.0, 0.0, 0.0, 0.0]


def test_horizon_covers_the_default_window_cap() -> None:
    """The table certifies Δmax up to horizon/v_max: the default cap on δmax lies within it."""
    from seod.config import load_config
    from seod.safety.expiration import certified_window_s

    config = load_config()
    assert config.runtime.max_window * config.runtime.tau_s <= certified_window_s(config.safety)


def test_scalar_walk_agrees_with_vectorised_walk() -> None:
    from seod.safety.expiration import certified_arclength_scalar

    rng = np.random.default_rng(12)
    xi = rng.uniform(-math.pi, math.pi, 300)
    r = np.array([r_min(x, CFG) for x in xi]) + rng.uniform(1.0, 55.0, 300)
    beta = rng.uniform(-BMAX, BMAX, 300)
    vec = certified_arclength(r, xi, beta, CFG, min_step=0.0005)
    scalar = [certified_arclength_scalar(r[i], xi[i], beta[i], CFG, 0.0005) for i in range(300)]
    assert np.isfinite(vec).sum() > 20  # both crossing and never-crossing states
    assert list(vec) == scalar
