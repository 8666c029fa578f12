"""On-line expiration (SEO.md §4, beyond the original): φ for the current critical state computed at run
time by the certified walk that builds T, inside a per-call budget; the table where the walk runs out.

What is computed is the path method's certified arc length s* (`seod.safety.expiration`, the walk of
`certified_arclength` without slack, candidate steps min_step·2^k and the largest certified one taken
at each point — the oracle's walk, `path_arclength`), turned into a time with the speed bound. Three
stops keep it cheap without giving anything away:

* the *cap*: δmax is capped at `max_window` ticks, so a walk stops once its certified arc length
  already gives a Δmax beyond (max_window + 1)·τ (the arc length the speed bound covers in that time);
  the answer is still a lower bound of φ, and the window is the same as the oracle's;
* the *minimum*: Δmax is the minimum over obstacles, so the obstacles are walked in the order of their
  table values (a lower bound each) and a walk stops at the smallest arc length found so far;
* the *horizon*: a walk that certifies the whole horizon answers `beyond_horizon_arclength` (inf only
  where the held path never comes near), as T and the oracle do.

The budget: at most `budget_steps` walk steps per call in total (deterministic, so replays and the
evaluation give the same decisions everywhere) and, with a clock, `budget_ms` of it. A walk stopped by
the budget answers max(the arc length it certified, the table's value) for its obstacle — both are lower
bounds — and the call counts as a fallback. (Every obstacle's answer is the larger of its walk and its
table value, and an obstacle whose table value already reaches the cap is not walked.) Every call's thread CPU time is recorded (`cpu_s`), so
the ledger can charge it (SEO.md §6).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from seod.config import OnlineExpirationConfig, SafetyConfig
from seod.safety.expiration import _LEVELS, _MAX_ITERATIONS, beyond_horizon_arclength, time_from_arclength
from seod.safety.model import wrap_angle
from seod.safety.table import ExpirationTable

_INF = math.inf


@dataclass
class OnlineStats:
    """What the on-line method did: calls, calls that fell back to T (budget), CPU time per call."""

    calls: int = 0
    fallbacks: int = 0
    steps: int = 0
    cpu_s: list[float] = field(default_factory=list)


def arclength_for_time(t: float, v: float, cfg: SafetyConfig) -> float:
    """Arc length the speed bound can cover in time t from speed v (inverse of `time_from_arclength`)."""
    if t <= 0.0:
        return 0.0
    a, vmax = cfg.a_max_mps2, cfg.v_max_mps
    v = max(v, 0.0)
    if v >= vmax or a <= 0.0:
        return v * t
    t_ramp = (vmax - v) / a
    if t <= t_ramp:
        return v * t + 0.5 * a * t * t
    return v * t_ramp + 0.5 * a * t_ramp * t_ramp + vmax * (t - t_ramp)


def _certified(r: float, axi: float, d: float, abs_kappa: float, sigma: float, r_bar: float) -> bool:
    """Whether a step of length d from (r, |ξ|) is certified: the inflated barrier H(r, ξ, d, |κ|·d) ≥ 0
    (`seod.safety.expiration._inflated_barrier_scalar`, the same arithmetic)."""
    gap = r - d
    if gap <= 0.0:
        return False
    theta = axi + math.asin(d / r if d < r else 1.0) + abs_kappa * d
    if theta > math.pi:
        theta = math.pi
    return (sigma * math.cos(0.5 * theta) + 1.0 - sigma) / r_bar - 1.0 / gap >= 0.0


class OnlineExpiration:
    """Δmax = φ(x, u) computed per call by the certified walk, with T as the fallback.

    `cap_s` is the longest Δmax that can matter to the caller ((max_window + 1)·τ); `clock` (seconds,
    e.g. `time.perf_counter`) enables the time budget — none in virtual time.
    """

    def __init__(
        self,
        table: ExpirationTable,
        cap_s: float,
        options: OnlineExpirationConfig | None = None,
        *,
        clock: Callable[[], float] | None = None,
        cpu_clock: Callable[[], float] = time.thread_time,
    ) -> None:
        self.table = table
        self.cfg = table.cfg
        self.cap_s = cap_s
        self.options = options if options is not None else table.cfg.online
        self.clock = clock
        self.cpu_clock = cpu_clock
        self.stats = OnlineStats()
        cfg = self.cfg
        self._sigma = cfg.sigma
        self._r_bar = cfg.r_bar_m
        self._l_r = cfg.l_r_m
        self._horizon = cfg.horizon_m
        self._band0 = min(cfg.bands_m)
        self._steps = [self.options.min_step_m * 2.0**k for k in range(_LEVELS)]
        self._table_scale = 1.0 if table.method == "path" else cfg.v_max_mps  # lipschitz: time at v_max

    def delta_max(self, obstacles: Sequence[tuple[float, float]], beta: float, v: float) -> float:
        """Δmax in seconds (same contract as `ExpirationTable.delta_max`: no obstacles → inf, bad → 0)."""
        start_cpu = self.cpu_clock()
        try:
            return self._delta_max(obstacles, beta, v)
        finally:
            self.stats.calls += 1
            self.stats.cpu_s.append(self.cpu_clock() - start_cpu)

    def _delta_max(self, obstacles: Sequence[tuple[float, float]], beta: float, v: float) -> float:
        cfg = self.cfg
        if not 0.0 <= v < _INF:
            return 0.0
        # The table's value of each obstacle (a lower bound of its s*; T of either method is one): the
        # order of the walks, the fallback, and 0 for bad input or β outside the steering range.
        ranked: list[tuple[float, float, float]] = []
        for r, xi in obstacles:
            if not (0.0 <= r < _INF and -_INF < xi < _INF):
                return 0.0
            low = self.table.cell_value(r, xi, beta) * self._table_scale
            if low <= 0.0:
                return 0.0
            ranked.append((low, r, xi))
        if not ranked:
            return _INF
        ranked.sort()
        stop = arclength_for_time(self.cap_s, v, cfg)
        deadline = None
        if self.clock is not None and self.options.budget_ms > 0.0:
            deadline = self.clock() + self.options.budget_ms * 1e-3
        budget = self.options.budget_steps
        best = _INF
        fell_back = False
        for low, r, xi in ranked:  # ascending lower bounds
            if low >= best:
                break  # neither this obstacle nor any after it can lower the minimum
            limit = min(best, stop)
            if low >= limit:
                best = low  # its table value already reaches the cap: no walk needed
                continue
            s, used, finished = self._walk(r, xi, beta, limit, budget, deadline)
            budget -= used
            self.stats.steps += used
            fell_back = fell_back or not finished
            best = min(best, max(s, low))  # two lower bounds of this obstacle's s*: the larger holds
        if fell_back:
            self.stats.fallbacks += 1
        return time_from_arclength(best, v, cfg)

    def _walk(
        self, r0: float, xi0: float, beta: float, limit: float, budget: int, deadline: float | None
    ) -> tuple[float, int, bool]:
        """Certified arc length for one obstacle, stopped at `limit`: (s, steps used, finished).

        Finished: the walk found its first uncertifiable point, reached `limit` or the horizon (then
        `beyond_horizon_arclength`, inf only where never unsafe), or its iteration cap (still a lower
        bound). Not finished: the budget ran out (s is what it certified so far).
        """
        cfg = self.cfg
        xi0 = wrap_angle(xi0)
        rmin = self._r_bar / (self._sigma * math.cos(abs(xi0) / 2.0) + 1.0 - self._sigma)  # as `r_min`
        if r0 - rmin < self._band0:
            return 0.0, 0, True
        kappa = math.sin(beta) / self._l_r
        abs_kappa = abs(kappa)
        px0, py0 = r0 * math.cos(xi0), r0 * math.sin(xi0)
        steps = self._steps
        top = _LEVELS - 1
        sigma, r_bar = self._sigma, self._r_bar
        horizon = self._horizon
        clock = self.clock
        s = 0.0
        level = 0
        used = 0
        for _ in range(_MAX_ITERATIONS):
            if used >= budget or (deadline is not None and clock is not None and clock() > deadline):
                return s, used, False
            used += 1
            half = 0.5 * kappa * s
            chord = s * (math.sin(half) / half if half != 0.0 else 1.0)
            direction = beta + half
            x, y = px0 + chord * math.cos(direction), py0 + chord * math.sin(direction)
            r = math.hypot(x, y)
            xi = math.atan2(y, x) - kappa * s
            axi = abs(math.atan2(math.sin(xi), math.cos(xi)))

            # The largest certified step (the certified steps are a prefix): start from the last one.
            if _certified(r, axi, steps[level], abs_kappa, sigma, r_bar):
                while level < top and _certified(r, axi, steps[level + 1], abs_kappa, sigma, r_bar):
                    level += 1
            else:
                while level > 0:
                    level -= 1
                    if _certified(r, axi, steps[level], abs_kappa, sigma, r_bar):
                        break
                else:
                    return s, used, True  # not even the smallest step: the first h < 0 is within it
            s += steps[level]
            if s >= horizon:
                return beyond_horizon_arclength(r0, xi0, beta, cfg), used, True
            if s >= limit:
                return s, used, True
        return s, used, True
