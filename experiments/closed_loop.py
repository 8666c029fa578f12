"""The one closed loop: Algorithm 1 (`SeoLoop`) driving a world, tick by tick.

Every tick is `seod.tick.run_tick`, the sequence the daemon runs too. `ClosedLoop` steps a `World`
(the simulator, `seod_sim.world.Simulator`, or anything with the same small interface) in lock-step
with a `VirtualClock`: the loop's command is held for one τ, the clock advances by τ, the radar scans and the
frames the models ask for come from the world. Camera and LiDAR frames are rendered lazily, only when a
model actually needs its sample (`LazyFrames`; a gated sample is never looked at), which changes no
decision and saves most of the rendering.

Safety is measured from the world's ground truth, not from the radar (`SafetyMeasures`): the smallest
barrier value h over all obstacles at every tick, the ticks with h < 0, the smallest distance to an
obstacle, and freshness — the largest age of an optimizable model's output when π used it, against the
bound SEO.md §5 promises (see `FreshnessMonitor`).

A drive ends when the world says so (finished, collided, left the road), when the car has stood still
for `stop_hold_s` (a safe stop: "stopped"), or after `max_time_s` ("timed_out").
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from seod.clock import VirtualClock
from seod.config import Config
from seod.drivers import ActuatorCommand, Frame, GroundTruth, RadarScan
from seod.energy import EnergyLedger
from seod.loop import SeoLoop
from seod.loop_ports import ControllerPort
from seod.records import TickRecord
from seod.safety.model import barrier
from seod.safety.table import ExpirationTable
from seod.scheduler import TickPlan
from seod.tick import run_tick

Outcome = Literal["finished", "stopped", "collided", "off_road", "timed_out"]
OUTCOMES: tuple[Outcome, ...] = ("finished", "stopped", "collided", "off_road", "timed_out")


# --- the world ---------------------------------------------------------------------------------------


class StepOutput(Protocol):
    @property
    def truth(self) -> GroundTruth: ...

    @property
    def radar(self) -> RadarScan | None: ...


class World(Protocol):
    """What a closed loop needs of the plant (satisfied by `seod_sim.world.Simulator`)."""

    @property
    def t(self) -> float: ...

    def observe(self) -> StepOutput: ...

    def step(self, command: ActuatorCommand, dt: float) -> StepOutput: ...

    def render(self, name: str) -> Any: ...


class LazyFrames(Mapping[str, Frame]):
    """The latest frame of each optimizable sensor, rendered by the world on first access per tick."""

    def __init__(self, world: World, names: Sequence[str]) -> None:
        self.world = world
        self.names = tuple(names)
        self._cache: dict[str, Frame] = {}
        self._t = -1.0

    def __getitem__(self, name: str) -> Frame:
        if name not in self.names:
            raise KeyError(name)
        if self.world.t != self._t:
            self._cache.clear()
            self._t = self.world.t
        if name not in self._cache:
            frame: Frame = self.world.render(name)
            self._cache[name] = frame
        return self._cache[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)


# --- measures ----------------------------------------------------------------------------------------


@dataclass
class SafetyMeasures:
    """Ground-truth safety of one drive (every tick, all obstacles, the simulator's true state)."""

    min_barrier_h: float = math.inf  # smallest h(r, ξ) of SEO.md §3 (h < 0: inside the unsafe set)
    ticks_h_negative: int = 0
    min_distance_m: float = math.inf  # smallest r: reference point to an obstacle's centre
    max_output_age_ms: float = 0.0  # largest age of a Λ' output when π used it
    max_output_age_excess_ms: float = -math.inf  # largest (age − §5 bound); ≤ 0: the promise held
    freshness_violations: int = 0  # (tick, model) pairs whose output was older than the bound

    def observe_truth(self, truth: GroundTruth, loop: SeoLoop) -> None:
        cfg = loop.config.safety
        lowest = math.inf
        for o in truth.obstacles:
            lowest = min(lowest, barrier(o.r, o.xi, cfg) if o.r > 0.0 else -math.inf)
            self.min_distance_m = min(self.min_distance_m, o.r)
        self.min_barrier_h = min(self.min_barrier_h, lowest)
        self.ticks_h_negative += int(lowest < 0.0)


class FreshnessMonitor:
    """The freshness promise of SEO.md §5, checked at every tick π runs.

    A window w starting at tick s_w with δmax_w obliges each Λ' model i that has a sample tick in
    [s_w, s_w + max(δmax_w − δ_i, 0)] to have an output from a sample taken at or after s_w in Θ by tick
    s_w + δmax_w (a model with no such sample tick runs at its baseline rate: no new obligation). So when
    π runs at tick t, model i's output is at most (t − s_w*)·τ old, w* the latest window obliging i whose
    due tick s_w* + δmax_w* ≤ t. Before the first obligation falls due nothing is checked.
    """

    def __init__(self, loop: SeoLoop) -> None:
        self.tau_ms = loop.config.runtime.tau_ms
        self.models = list(loop.scheduler.models)
        self._windows: list[tuple[int, int]] = []  # (start tick, δmax) not yet due, in order
        self._promised: dict[str, int] = {}  # model → start tick of its latest due obligation

    def window_started(self, tick: int, delta_max: int) -> None:
        self._windows.append((tick, delta_max))

    def check(self, tick: int, ages_s: Mapping[str, float], measures: SafetyMeasures) -> None:
        while self._windows and self._windows[0][0] + self._windows[0][1] <= tick:
            start, delta_max = self._windows.pop(0)
            for m in self.models:
                last = start + max(delta_max - m.period_ticks, 0)
                if any(m.is_sample_tick(n) for n in range(start, last + 1)):
                    self._promised[m.name] = start
        for name, age in ages_s.items():
            age_ms = age * 1000.0
            measures.max_output_age_ms = max(measures.max_output_age_ms, age_ms)
            promised = self._promised.get(name)
            if promised is None:
                continue
            excess = age_ms - (tick - promised) * self.tau_ms
            measures.max_output_age_excess_ms = max(measures.max_output_age_excess_ms, excess)
            if excess > 1e-6:
                measures.freshness_violations += 1


# --- one drive ---------------------------------------------------------------------------------------


@dataclass
class DriveResult:
    ticks: int
    sim_s: float
    outcome: Outcome
    window_delta_max: list[int]  # δmax of each window, in ticks
    safety: SafetyMeasures
    interventions: int  # ticks on which Ψ changed π's steering
    braking_ticks: int  # ticks on which the braking fallback was applied
    summary: dict[str, Any] = field(default_factory=dict)  # SeoLoop.summary()
    # highway-env: our simulator's geometric verdict on the same drive (`outcome` is highway-env's),
    # and the commands its ContinuousAction clipped, by kind. Empty in `sim`.
    own_verdict: dict[str, bool] = field(default_factory=dict)
    clipped: dict[str, int] = field(default_factory=dict)


TickObserver = Callable[[SeoLoop, TickPlan, TickRecord, GroundTruth], None]


class ClosedLoop:
    """`loop` drives `world` on `clock` (a VirtualClock at the world's time), one τ per tick."""

    def __init__(
        self,
        loop: SeoLoop,
        world: World,
        clock: VirtualClock,
        *,
        max_time_s: float = 30.0,
        stop_hold_s: float = 1.0,
        observers: Sequence[TickObserver] = (),
    ) -> None:
        self.loop = loop
        self.world = world
        self.clock = clock
        self.max_time_s = max_time_s
        self.stop_hold_s = stop_hold_s
        self.observers = list(observers)
        self.frames = LazyFrames(world, [p.name for p in loop.config.optimizable])

    def run(self) -> DriveResult:
        loop, world, clock = self.loop, self.world, self.clock
        tau = loop.config.runtime.tau_s
        measures = SafetyMeasures()
        freshness = FreshnessMonitor(loop)
        windows: list[int] = []
        braking = 0
        still_s = 0.0
        first = world.observe()
        radar, truth = first.radar, first.truth
        measures.observe_truth(truth, loop)
        command = ActuatorCommand()

        def send(c: ActuatorCommand) -> None:
            nonlocal command
            command = c
            ages = {n: timed.age_s for n, timed in loop.theta.detections.items()}
            freshness.check(loop.scheduler.tick, ages, measures)

        outcome: Outcome = "timed_out"
        while True:
            if truth.done:
                outcome = "collided" if truth.collided else "off_road" if truth.off_road else "finished"
                break
            if still_s >= self.stop_hold_s:
                outcome = "stopped"
                break
            if world.t >= self.max_time_s:
                break
            plan, record = run_tick(loop, radar, self.frames, send)
            if plan.new_window:
                windows.append(plan.delta_max)
                freshness.window_started(plan.tick, plan.delta_max)
            braking += int(loop.braking)
            out = world.step(command, tau)
            clock.advance(tau)
            radar, truth = out.radar, out.truth
            measures.observe_truth(truth, loop)
            still_s = still_s + tau if truth.speed_mps < 0.05 else 0.0
            for observer in self.observers:
                observer(loop, plan, record, truth)
        return DriveResult(
            ticks=loop.scheduler.tick,
            sim_s=world.t,
            outcome=outcome,
            window_delta_max=windows,
            safety=measures,
            interventions=loop.counters.filter_interventions,
            braking_ticks=braking,
            summary=loop.summary(),
        )


def simulate(
    config: Config,
    scenario: Any,
    seed: int,
    *,
    detectors: Mapping[str, Any] | None = None,
    table: ExpirationTable | None = None,
    oracle: bool = False,
    offload: bool = False,
    controller: Callable[[ControllerPort], ControllerPort] | None = None,
    observers: Sequence[TickObserver] = (),
    max_time_s: float = 30.0,
    world: str = "sim",
) -> tuple[DriveResult, SeoLoop]:
    """One drive of the simulator (`seod_sim`) on `scenario` (a Scenario or a scenario name/path) and
    `seed`, by the loop built from `config` — its τ, periods, Ω, filter, table, max_window, platform.
    `world`: "sim" or "highway-env" (`seod_sim.worlds`; the config must fit its vehicle).

    The radar scans at the critical pipeline's period. `offload`: the optimizable models with
    `optimization: offload` offload to the virtual edge (seeded channel model; else they are gated).
    `controller` wraps π (e.g. steering perturbations, recording what π saw). Returns the drive's
    result and the loop (its ledger and counters).
    """
    from seod_experiments.virtual_edge import VirtualEdge
    from seod_sim.scenario import Scenario, load_scenario
    from seod_sim.worlds import check_config, make_world

    from seod.runtime import build_loop

    world_spec = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    radar_ms = config.critical[0].period_ms if config.critical else config.runtime.tau_ms
    world_spec = dataclasses.replace(world_spec, radar=dataclasses.replace(world_spec.radar, period_ms=radar_ms))
    sim = make_world(world, world_spec, seed=seed, sensors=("radar",), tau_s=config.runtime.tau_s)
    check_config(world, config, world_spec)
    clock = VirtualClock()

    def edge(ledger: EnergyLedger, dets: Mapping[str, Any]) -> VirtualEdge:
        return VirtualEdge(config, clock, dets, ledger, seed=seed)

    loop = build_loop(
        config,
        clock,
        offload_factory=edge if offload else None,
        oracle=oracle,
        detectors=detectors,
        table=table,
    )
    if controller is not None:
        loop.controller = controller(loop.controller)
    result = ClosedLoop(loop, sim, clock, max_time_s=max_time_s, observers=observers).run()
    result.own_verdict = dict(getattr(sim, "own_verdict", {}))
    result.clipped = dict(getattr(getattr(sim, "actions", None), "clipped", {}))
    return result, loop
