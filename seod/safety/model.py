"""Relative kinematic bicycle model, barrier h and the control-barrier condition of Ψ (SEO.md §3).

State relative to one static obstacle: r (distance, m) and ξ (relative angle, rad, wrapped to [−π, π];
ξ = ±π heads straight at the obstacle). Inputs: speed v and slip angle β = atan(l_r/(l_f+l_r)·tan δ_f)
(here l_f = l_r, so β = atan(½·tan δ_f)).

    ṙ = v·cos(ξ − β)
    ξ̇ = −(v/r)·sin(ξ − β) − (v/l_r)·sin β

Barrier h(r, ξ) = (σ·cos(ξ/2) + 1 − σ)/r̄ − 1/r; safe iff h ≥ 0 ⇔ r ≥ r_min(ξ).

Scalar functions use `math` (they run every tick); the `*_np` variants take numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from seod.config import SafetyConfig

Array = npt.NDArray[np.float64]


def beta_from_steering(delta_f: float) -> float:
    """Slip angle β of the reference point for front steering angle δ_f (l_f = l_r)."""
    return math.atan(0.5 * math.tan(delta_f))


def steering_from_beta(beta: float) -> float:
    """Front steering angle δ_f that produces slip angle β (inverse of `beta_from_steering`)."""
    return math.atan(2.0 * math.tan(beta))


def beta_max(cfg: SafetyConfig) -> float:
    """β_max = atan(½·tan δ_f,max)."""
    return beta_from_steering(cfg.delta_f_max_rad)


def barrier_gain(cfg: SafetyConfig) -> float:
    """K = max(1, 1/r̄)·(σ/(2·r̄) + 3); α(h) = K·v_max·h."""
    return max(1.0, 1.0 / cfg.r_bar_m) * (cfg.sigma / (2.0 * cfg.r_bar_m) + 3.0)


def wrap_angle(angle: float) -> float:
    """Wrap to [−π, π]."""
    return math.atan2(math.sin(angle), math.cos(angle))


def r_min(xi: float, cfg: SafetyConfig) -> float:
    """Smallest safe distance at relative angle ξ: r̄/(σ·cos(ξ/2) + 1 − σ)."""
    return cfg.r_bar_m / (cfg.sigma * math.cos(abs(wrap_angle(xi)) / 2.0) + 1.0 - cfg.sigma)


def barrier(r: float, xi: float, cfg: SafetyConfig) -> float:
    """h(r, ξ); the safe set is h ≥ 0. ξ is wrapped first (h is even in ξ and minimal at ±π)."""
    return (cfg.sigma * math.cos(abs(wrap_angle(xi)) / 2.0) + 1.0 - cfg.sigma) / cfg.r_bar_m - 1.0 / r


def dynamics(r: float, xi: float, v: float, beta: float, cfg: SafetyConfig) -> tuple[float, float]:
    """(ṙ, ξ̇) of the relative kinematic bicycle model."""
    return (
        v * math.cos(xi - beta),
        -(v / r) * math.sin(xi - beta) - (v / cfg.l_r_m) * math.sin(beta),
    )


def lie_derivative(r: float, xi: float, v: float, beta: float, cfg: SafetyConfig) -> float:
    """L_h = ∇h·f, written as in SEO.md §3 (for ξ in [−π, π])."""
    xi = wrap_angle(xi)
    s = cfg.sigma * math.sin(xi / 2.0) / (2.0 * cfg.r_bar_m)
    return v * (math.cos(xi - beta) / (r * r) + s * math.sin(xi - beta) / r + s * math.sin(beta) / cfg.l_r_m)


def cbf_condition(r: float, xi: float, beta: float, cfg: SafetyConfig) -> float:
    """L_h(v_max, r, ξ, β) + K·v_max·h(r, ξ): β is admissible for this obstacle iff the value is ≥ 0.

    This is the reference definition of admissibility; Ψ checks its output against it.
    """
    v = cfg.v_max_mps
    return lie_derivative(r, xi, v, beta, cfg) + barrier_gain(cfg) * v * barrier(r, xi, cfg)


# --- numpy variants (table build, tests, sweeps) --------------------------------------------------------


def wrap_angle_np(angle: Array) -> Array:
    return np.arctan2(np.sin(angle), np.cos(angle))


def r_min_np(xi: Array, cfg: SafetyConfig) -> Array:
    c = cfg.sigma * np.cos(np.abs(wrap_angle_np(xi)) / 2.0) + 1.0 - cfg.sigma
    return np.asarray(cfg.r_bar_m / c, dtype=np.float64)


def barrier_np(r: Array, xi: Array, cfg: SafetyConfig) -> Array:
    c = cfg.sigma * np.cos(np.abs(wrap_angle_np(xi)) / 2.0) + 1.0 - cfg.sigma
    return np.asarray(c / cfg.r_bar_m - 1.0 / r, dtype=np.float64)
