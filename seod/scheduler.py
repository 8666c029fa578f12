"""Algorithm 1 of SEO.md §5 as a pure state machine: no I/O, no clock, one `step()` per tick τ.

    if new_window:
        Δmax ← T(x, u);  δmax ← min(⌊Δmax/τ⌋, max_window);  n ← 0;  done_i ← False for all i
    for each N_i in Λ':
        if δ_i ≥ δmax:            run N_i normally (at its own period); done_i ← True
        elif n == last_i:         run N_i (or accept its offload result, §7); done_i ← True
        else:                     apply Ω (gate, sensor-gate, or offload in flight)
    if all done_i: new_window ← True
    n ← n + 1

The critical pipelines (Λ'') always run at full rate and are not scheduled here. The caller (the
daemon, replay or evaluation) provides Δmax lazily — it is sampled only when a window starts — and,
for offloading models, the estimated response time and whether a reply has arrived.

Wall-clock rule (SEO.md §5): Δmax is a promise in seconds, windows count ticks. Given the clock
(`now_s`), a window whose ticks run late ends early: when the time elapsed since Δmax was sampled
plus the ticks still to come, (δmax − n)·τ, would pass Δmax, every model still owing its output
computes at this tick (or takes its offload reply, or falls back), and `late_window_ends` counts it.
A model done this way delivers no later than Δmax plus the lateness of the one tick that woke late.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Container, Mapping, Sequence
from dataclasses import dataclass

from seod.config import Config, Optimization


class Decision(enum.Enum):
    IDLE = "idle"  # not a sample tick of this model: nothing to do
    COMPUTE = "compute"  # run locally: unoptimized, or at its fallback tick last_i
    GATE = "gate"  # model gating Ω: the sample is skipped, the sensor stays on
    SENSOR_GATE = "sensor_gate"  # sensor gating Ω: the sample is not even measured
    OFFLOAD_START = "offload_start"  # this sample goes to the edge server
    ACCEPT_OFFLOAD = "accept_offload"  # at last_i: the edge's reply is the output, no local run
    FALLBACK = "fallback"  # at last_i: no usable reply, run locally

    @property
    def runs_locally(self) -> bool:
        return self in (Decision.COMPUTE, Decision.FALLBACK)

    @property
    def is_sample(self) -> bool:
        return self is not Decision.IDLE


@dataclass(frozen=True)
class ModelSpec:
    """What the scheduler needs of one optimizable model N_i."""

    name: str
    period_ticks: int  # δ_i
    optimization: Optimization
    phase_ticks: int = 0  # its sensor samples at global ticks k ≡ phase (mod δ_i)

    def __post_init__(self) -> None:
        if self.period_ticks < 1:
            raise ValueError(f"{self.name}: period must be at least one tick")

    def is_sample_tick(self, tick: int) -> bool:
        return (tick - self.phase_ticks) % self.period_ticks == 0


def delta_max_ticks(delta_max_s: float, tau_s: float, max_window: int) -> int:
    """δmax = min(⌊Δmax/τ⌋, max_window); NaN or negative Δmax (bad state) counts as 0."""
    if math.isnan(delta_max_s) or delta_max_s <= 0:
        return 0
    if math.isinf(delta_max_s):
        return max_window
    return min(math.floor(delta_max_s / tau_s), max_window)


def last_sample_tick(spec: ModelSpec, window_start: int, delta_max: int) -> int | None:
    """last_i: the last sample tick n (window-relative) with n ≤ δmax − δ_i; None means done at once."""
    d = spec.period_ticks
    if d >= delta_max:
        return None
    first = (spec.phase_ticks - window_start) % d
    latest = delta_max - d
    if first > latest:
        return None
    return first + ((latest - first) // d) * d


@dataclass(frozen=True)
class TickPlan:
    """What to do at one tick, and where the tick stands in its window."""

    tick: int  # global tick k
    window: int  # window index, counts from 0
    window_tick: int  # n
    delta_max: int  # δmax of the current window, in ticks
    new_window: bool  # Δmax was sampled at this tick
    decisions: Mapping[str, Decision]
    last_ticks: Mapping[str, int | None]  # last_i per model (None: done at once)
    window_ends: bool  # every model is done: the next tick starts a new window
    stale: bool = False  # the fail-safe forced δmax = 0 at this tick
    late_end: bool = False  # the wall-clock rule ended this window early


OffloadEstimate = Callable[[str], "int | None"]
LATE_TOLERANCE_S = 1e-6  # float noise of a virtual clock summing τ: not lateness


def _no_offload(_: str) -> int | None:
    return None


class Scheduler:
    """The window state machine of Algorithm 1 over the optimizable models."""

    def __init__(self, models: Sequence[ModelSpec], tau_s: float, max_window: int) -> None:
        names = [m.name for m in models]
        if len(set(names)) != len(names):
            raise ValueError("model names must be unique")
        self.models = tuple(models)
        self.tau_s = tau_s
        self.max_window = max_window
        self.tick = 0  # the next tick to plan
        self.window = -1
        self._window_start = 0
        self._delta_max = 0
        self._new_window = True
        self._last: dict[str, int | None] = {}
        self._done: dict[str, bool] = {}
        self._offload_decided: dict[str, bool] = {}
        self._offloaded: dict[str, bool] = {}
        self._sampled_at: float | None = None  # clock time Δmax of this window was sampled
        self._promise_s = math.inf  # that Δmax, in seconds
        self.late_window_ends = 0

    @classmethod
    def from_config(cls, config: Config) -> Scheduler:
        specs = [
            ModelSpec(p.name, config.period_ticks(p), p.optimization, p.phase_ticks)
            for p in config.optimizable
        ]
        return cls(specs, config.runtime.tau_s, config.runtime.max_window)

    def _start_window(self, delta_max: int, promise_s: float = 0.0, now_s: float | None = None) -> None:
        self.window += 1
        self._promise_s = promise_s
        self._sampled_at = now_s
        self._window_start = self.tick
        self._delta_max = delta_max
        self._new_window = False
        for m in self.models:
            last = None if m.optimization == "none" else last_sample_tick(m, self.tick, delta_max)
            self._last[m.name] = last
            self._done[m.name] = last is None
            self._offload_decided[m.name] = False
            self._offloaded[m.name] = False

    def step(
        self,
        delta_max_s: Callable[[], float],
        *,
        offload_eta_ticks: OffloadEstimate = _no_offload,
        offload_ready: Container[str] = (),
        critical_stale: bool = False,
        now_s: float | None = None,
    ) -> TickPlan:
        """Plan the current tick and advance to the next.

        delta_max_s: called once, only when a window starts, for Δmax in seconds (T(x, u)).
        offload_eta_ticks: δ̂ for a model at its first sample tick (None: cannot offload now).
        offload_ready: models whose edge reply for this window has arrived.
        critical_stale: the fail-safe: end the current window and use δmax = 0 for this tick.
        now_s: the clock time of this tick, for the wall-clock rule (None: ticks only, no rule).
        """
        started = False
        if critical_stale:
            self._start_window(0, 0.0, now_s)
            started = True
        elif self._new_window:
            promise = delta_max_s()
            self._start_window(delta_max_ticks(promise, self.tau_s, self.max_window), promise, now_s)
            started = True
        n = self.tick - self._window_start
        late = not started and self._late(n, now_s)
        decisions: dict[str, Decision] = {}
        for m in self.models:
            if late and not self._done[m.name]:
                decisions[m.name] = self._owed_now(m, offload_ready)
            else:
                decisions[m.name] = self._decide(m, n, offload_eta_ticks, offload_ready)
        if late:
            self.late_window_ends += 1
        window_ends = all(self._done.values())
        plan = TickPlan(
            tick=self.tick,
            window=self.window,
            window_tick=n,
            delta_max=self._delta_max,
            new_window=started,
            decisions=decisions,
            last_ticks=dict(self._last),
            window_ends=window_ends,
            stale=critical_stale,
            late_end=late,
        )
        self._new_window = window_ends
        self.tick += 1
        return plan

    def _late(self, n: int, now_s: float | None) -> bool:
        """The wall-clock rule: would the rest of this window, at τ per tick, end after Δmax?"""
        if now_s is None or self._sampled_at is None or not math.isfinite(self._promise_s):
            return False
        if all(self._done.values()):
            return False
        remaining = (self._delta_max - n) * self.tau_s
        return (now_s - self._sampled_at) + remaining > self._promise_s + LATE_TOLERANCE_S

    def _owed_now(self, m: ModelSpec, offload_ready: Container[str]) -> Decision:
        """A model still owing its output when its window ends early: it delivers at this tick."""
        self._done[m.name] = True
        if self._offloaded[m.name]:
            return Decision.ACCEPT_OFFLOAD if m.name in offload_ready else Decision.FALLBACK
        return Decision.COMPUTE

    def _decide(
        self, m: ModelSpec, n: int, offload_eta_ticks: OffloadEstimate, offload_ready: Container[str]
    ) -> Decision:
        if not m.is_sample_tick(self.tick):
            return Decision.IDLE
        last = self._last[m.name]
        if last is None:  # δ_i ≥ δmax, unoptimized, or no sample tick fits: baseline rate
            return Decision.COMPUTE
        if self._done[m.name]:  # done at last_i already: later samples of this window are gated
            return self._omega(m)
        if n == last:
            self._done[m.name] = True
            if self._offloaded[m.name]:
                return Decision.ACCEPT_OFFLOAD if m.name in offload_ready else Decision.FALLBACK
            return Decision.COMPUTE
        if m.optimization == "offload" and not self._offload_decided[m.name]:
            # First sample tick n_0 of the window: offload iff δ̂ ≤ last_i − n_0 (SEO.md §7).
            self._offload_decided[m.name] = True
            eta = offload_eta_ticks(m.name)
            if eta is not None and eta <= last - n:
                self._offloaded[m.name] = True
                return Decision.OFFLOAD_START
        return self._omega(m)

    @staticmethod
    def _omega(m: ModelSpec) -> Decision:
        return Decision.SENSOR_GATE if m.optimization == "sensor_gating" else Decision.GATE
