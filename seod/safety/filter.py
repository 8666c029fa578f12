"""The safety filter Ψ (SEO.md §3), solved in closed form for several obstacles at once.

For one obstacle the control-barrier condition divided by v_max is, with s = σ·sin(ξ/2)/(2·r̄),

    g(β) = cos(ξ−β)/r² + s·sin(ξ−β)/r + s·sin β/l_r + K·h = A·cos β + B·sin β + C
    A = cos ξ/r² + s·sin ξ/r,   B = sin ξ/r² − s·cos ξ/r + s/l_r,   C = K·h,

i.e. R·cos(β − θ) + C with R = √(A² + B²), θ = atan2(B, A). Its admissible set is the arc
|β − θ| ≤ acos(−C/R) (everything if −C/R ≤ −1, nothing if > 1), intersected with [−β_max, β_max].
Ψ intersects these intervals over the obstacles and returns the point nearest the controller's β.

Admissibility is always re-checked with the reference definition (`cbf_condition`, evaluated in the
§3 form) so rounding at an interval's end can never hand out a non-admissible β: end points are moved
inwards until the check passes. If no admissible β exists at all (an obstacle already too close), Ψ
says so (`feasible=False`) and returns the β in [−β_max, β_max] that maximises the worst obstacle's
condition min_j g_j(β) (a dense grid, then a local refinement) — the least unsafe choice.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from seod.config import SafetyConfig
from seod.safety.model import (
    barrier,
    barrier_gain,
    beta_from_steering,
    beta_max,
    cbf_condition,
    steering_from_beta,
)

_NUDGES = (0.0, 1e-13, 1e-11, 1e-9, 1e-7)
_FALLBACK_GRID = 257  # then golden-section refinement; keeps the infeasible case ~1 ms

Interval = tuple[float, float]


@dataclass(frozen=True)
class FilterResult:
    """Ψ's output: `beta` to apply; `intervened` = it differs from the input; `feasible` = `beta` is
    admissible for every obstacle; `h` = barrier value per obstacle (input order)."""

    beta: float
    intervened: bool
    feasible: bool
    h: tuple[float, ...]

    @property
    def steering(self) -> float:
        """`beta` as a front steering angle δ_f."""
        return steering_from_beta(self.beta)


def _check_obstacles(obstacles: Sequence[tuple[float, float]]) -> None:
    for r, xi in obstacles:
        if not (0.0 < r < math.inf and math.isfinite(xi)):
            raise ValueError(
                f"safety filter: obstacle (r={r!r}, xi={xi!r}) is not a finite state with r > 0; "
                "treat the critical state as stale (Δmax = 0) instead of filtering with it"
            )


class SafetyFilter:
    """Ψ for one set of safety parameters. `filter_beta` runs every tick (pure float arithmetic)."""

    def __init__(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg
        self.beta_max = beta_max(cfg)
        self._k = barrier_gain(cfg)
        self._half_sigma_over_rbar = cfg.sigma / (2.0 * cfg.r_bar_m)
        self._inv_lr = 1.0 / cfg.l_r_m

    def admissible(self, obstacles: Sequence[tuple[float, float]], beta: float) -> bool:
        """β in [−β_max, β_max] and cbf_condition ≥ 0 for every obstacle."""
        if not -self.beta_max <= beta <= self.beta_max:
            return False
        return all(cbf_condition(r, xi, beta, self.cfg) >= 0.0 for r, xi in obstacles)

    def _coefficients(self, r: float, xi: float) -> tuple[float, float, float]:
        """(A, B, C) of g(β) = A·cos β + B·sin β + C for one obstacle (module doc)."""
        xi = math.atan2(math.sin(xi), math.cos(xi))
        s = self._half_sigma_over_rbar * math.sin(0.5 * xi)
        sx, cx = math.sin(xi), math.cos(xi)
        a_ = cx / (r * r) + s * sx / r
        b_ = sx / (r * r) - s * cx / r + s * self._inv_lr
        return a_, b_, self._k * barrier(r, xi, self.cfg)

    def _arc(self, r: float, xi: float) -> list[Interval]:
        """Admissible β of one obstacle inside [−β_max, β_max], as sorted disjoint intervals."""
        b = self.beta_max
        a_, b_, c_ = self._coefficients(r, xi)
        radius = math.hypot(a_, b_)
        if radius <= 1e-300:
            return [(-b, b)] if c_ >= 0.0 else []
        q = -c_ / radius
        if q <= -1.0:
            return [(-b, b)]
        if q > 1.0:
            return []
        theta, gamma = math.atan2(b_, a_), math.acos(q)
        out: list[Interval] = []
        for shift in (-2.0 * math.pi, 0.0, 2.0 * math.pi):
            lo, hi = max(theta - gamma + shift, -b), min(theta + gamma + shift, b)
            if lo <= hi:
                out.append((lo, hi))
        out.sort()
        return out

    @staticmethod
    def _intersect(a: list[Interval], b: list[Interval]) -> list[Interval]:
        out: list[Interval] = []
        for lo1, hi1 in a:
            for lo2, hi2 in b:
                lo, hi = max(lo1, lo2), min(hi1, hi2)
                if lo <= hi:
                    out.append((lo, hi))
        out.sort()
        return out

    def _nearest_admissible(self, obstacles: Sequence[tuple[float, float]], beta: float) -> float | None:
        allowed: list[Interval] = [(-self.beta_max, self.beta_max)]
        for r, xi in obstacles:
            allowed = self._intersect(allowed, self._arc(r, xi))
            if not allowed:
                return None
        target = min(max(beta, -self.beta_max), self.beta_max)
        # Candidates by distance; each one is nudged inwards until the reference check passes.
        candidates: list[tuple[float, float, float]] = []  # (distance, point, direction inwards)
        for lo, hi in allowed:
            if lo <= target <= hi:
                candidates.append((0.0, target, 0.0))
            candidates.append((abs(target - lo), lo, 1.0))
            candidates.append((abs(target - hi), hi, -1.0))
        candidates.sort()
        for _, point, inwards in candidates:
            for nudge in _NUDGES:
                p = min(max(point + inwards * nudge, -self.beta_max), self.beta_max)
                if self.admissible(obstacles, p):
                    return p
        return None

    def admissible_candidates(
        self, obstacles: Sequence[tuple[float, float]], beta: float, per_interval: int = 16
    ) -> list[float]:
        """Admissible β (reference-checked) spread over the admissible set, nearest to `beta` first:
        in each admissible interval its end points, the point nearest `beta` and `per_interval` points
        between. Empty when nothing is admissible. For choosing an admissible β that also satisfies a
        constraint Ψ does not know (the road: `seod.safety.road`)."""
        allowed: list[Interval] = [(-self.beta_max, self.beta_max)]
        for r, xi in obstacles:
            allowed = self._intersect(allowed, self._arc(r, xi))
            if not allowed:
                return []
        target = min(max(beta, -self.beta_max), self.beta_max)
        points: list[float] = []
        for lo, hi in allowed:
            points += [lo, hi, min(max(target, lo), hi)]
            points += [lo + (hi - lo) * (k + 1) / (per_interval + 1) for k in range(per_interval)]
        out: list[float] = []
        for p in sorted(points, key=lambda p: abs(p - target)):
            tries = (min(max(p + sign * nudge, -self.beta_max), self.beta_max) for nudge in _NUDGES for sign in (1, -1))
            q = next((q for q in tries if self.admissible(obstacles, q)), None)  # end points: nudged inwards
            if q is not None:
                out.append(q)
        return out

    def _least_unsafe(self, obstacles: Sequence[tuple[float, float]]) -> float:
        b = self.beta_max
        coefficients = [self._coefficients(r, xi) for r, xi in obstacles]

        def worst(beta: float) -> float:
            c, s = math.cos(beta), math.sin(beta)
            return min(a_ * c + b_ * s + c_ for a_, b_, c_ in coefficients)

        step = 2.0 * b / (_FALLBACK_GRID - 1)
        best = max((-b + i * step for i in range(_FALLBACK_GRID)), key=worst)
        lo, hi = max(best - step, -b), min(best + step, b)
        for _ in range(40):  # golden-section refinement around the grid maximum
            m1, m2 = hi - 0.618 * (hi - lo), lo + 0.618 * (hi - lo)
            if worst(m1) < worst(m2):
                lo = m1
            else:
                hi = m2
        refined = 0.5 * (lo + hi)
        return refined if worst(refined) >= worst(best) else best

    def filter_beta(self, obstacles: Sequence[tuple[float, float]], beta: float) -> FilterResult:
        """Ψ(x, β): β unchanged if admissible, else the nearest admissible β (see the module doc).

        With `SafetyConfig.filtered` false, β passes through; `feasible` still tells whether it was
        admissible. Obstacles are (r, ξ) pairs; a non-finite or non-positive r raises ValueError.
        """
        if not math.isfinite(beta):
            raise ValueError(f"safety filter: steering input beta={beta!r} is not finite")
        _check_obstacles(obstacles)
        h = tuple(barrier(r, xi, self.cfg) for r, xi in obstacles)
        ok = self.admissible(obstacles, beta)
        if ok or not self.cfg.filtered:
            return FilterResult(beta, False, ok, h)
        nearest = self._nearest_admissible(obstacles, beta)
        if nearest is not None:
            return FilterResult(nearest, True, True, h)
        fallback = self._least_unsafe(obstacles)
        return FilterResult(fallback, fallback != beta, self.admissible(obstacles, fallback), h)

    def filter_steering(
        self, obstacles: Sequence[tuple[float, float]], delta_f: float
    ) -> tuple[float, FilterResult]:
        """Ψ on a front steering angle δ_f: (δ_f to apply, result); δ_f itself when not intervened."""
        result = self.filter_beta(obstacles, beta_from_steering(delta_f))
        return (steering_from_beta(result.beta) if result.intervened else delta_f), result


def filter_beta(obstacles: Sequence[tuple[float, float]], beta: float, cfg: SafetyConfig) -> FilterResult:
    """One-off Ψ (builds a `SafetyFilter`; keep one instance for the tick loop)."""
    return SafetyFilter(cfg).filter_beta(obstacles, beta)
