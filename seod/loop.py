"""The runtime loop of SEO.md §5, one tick at a time, with no I/O of its own.

    x, Θ'' ← run every model in Λ''                   # state_update()
    Θ ← aggregate(Θ', Θ'')
    u ← π(Θ);  u' ← Ψ(x, u);  send u' to the actuators  # controls_update()
    window logic of Algorithm 1 for each N_i in Λ'     # optimize_update()

Everything outside — the clock, the sensor frames, the models, the safety filter and table, the
offload client — comes in through the small ports of `seod.loop_ports`, so the daemon (real clock, CAN and Zenoh
drivers), replay (recorded frames) and evaluation (the simulator on a virtual clock) all run this
same code. The caller sends the command that `controls_update()` returns.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field

from seod.aggregate import Aggregate, AggregateError, Lane, RadarState, Theta, kinematic_yaw_rate
from seod.clock import Clock
from seod.config import Config
from seod.counted_log import CountedLog, counters_dict
from seod.critical import check_scan
from seod.drivers import ActuatorCommand, Frame, RadarScan
from seod.due_outputs import DueOutputs, window_deadline
from seod.energy import EnergyLedger
from seod.inference import InferenceError
from seod.loop_ports import (
    ControllerPort,
    DetectorPort,
    Obstacles,
    OffloadPort,
    SafetyPort,
    Shielded,
    Tensors,
)
from seod.phases import BASELINE_PHASES, MODEL_PHASES, PHASES, PhaseTimer
from seod.records import TickRecord
from seod.safety.memory import ObstacleMemory
from seod.safety.road import RoadView
from seod.scheduler import Decision, Scheduler, TickPlan

log = logging.getLogger(__name__)

TRUSTED_LANE_HEADING_RAD = 0.1  # the camera's lane estimate re-anchors the road view only this near alignment


# --- the loop ----------------------------------------------------------------------------------------


@dataclass
class LoopCounters:
    stale_critical_ticks: int = 0
    filter_interventions: int = 0
    braking_ticks: int = 0
    missing_frames: Counter[str] = field(default_factory=Counter)
    bad_outputs: Counter[str] = field(default_factory=Counter)
    offloads: int = 0
    accepted_offloads: int = 0
    fallbacks: int = 0
    fallback_reasons: Counter[str] = field(default_factory=Counter)
    offload_opportunities: int = 0  # (window, offload model) pairs not done at once, counted at the due tick
    late_outputs: int = 0  # a window's due output delivered after its deadline, or not at all
    critical_faults: Counter[str] = field(default_factory=Counter)  # radar scans refused, by reason
    bad_inputs: Counter[str] = field(default_factory=Counter)  # frames a detector could not take


#: The decisions that settle what a window owes a model (its output, from the edge or computed here).
_CONCLUDING = (Decision.COMPUTE, Decision.ACCEPT_OFFLOAD, Decision.FALLBACK)
#: The tick phase (seod.phases) a model's decision is carried out in.
_PHASE_OF = {
    Decision.COMPUTE: "infer",
    Decision.FALLBACK: "infer",
    Decision.OFFLOAD_START: "offload",
    Decision.ACCEPT_OFFLOAD: "offload",
}


class SeoLoop:
    """Algorithm 1 over injected ports; call `state_update`, `controls_update`, `optimize_update` in order."""

    def __init__(
        self,
        config: Config,
        *,
        clock: Clock,
        safety: SafetyPort,
        controller: ControllerPort,
        detectors: Mapping[str, DetectorPort],
        offload: OffloadPort | None = None,
        ledger: EnergyLedger | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.safety = safety
        self.controller = controller
        self.detectors = dict(detectors)
        self.offload = offload
        self.scheduler = Scheduler.from_config(config)
        self.ledger = ledger if ledger is not None else EnergyLedger.from_config(config)
        self.aggregate = Aggregate([m.name for m in self.scheduler.models])
        self.counters = LoopCounters()
        self._faults = CountedLog(log, "critical fault ({kind} #{n}): {detail}; δmax = 0", self.counters.critical_faults)
        self._bad_inputs = CountedLog(log, "{kind}: frame dropped (#{n}): {detail}", self.counters.bad_inputs)
        missing = [m.name for m in self.scheduler.models if m.name not in self.detectors]
        if missing:
            raise ValueError(f"no detector for optimizable model(s): {', '.join(missing)}")
        self._stale_after_s = config.runtime.stale_after_ms / 1000.0
        self._radar: RadarScan | None = None
        self._x: Obstacles = []
        self._memory = ObstacleMemory(config.safety.memory_s)
        self._lane_anchor: tuple[Lane, float] | None = None
        self._frames: Mapping[str, Frame] = {}
        self._critical_fault = False
        self._stale = True
        self._command = ActuatorCommand()
        self._desired = ActuatorCommand()
        self._shielded = Shielded(0.0, False, [])
        self.theta: Theta = self.aggregate.snapshot(clock.now())  # what π saw at the last controls_update
        self.braking = False  # the last command is the braking fallback (no admissible steering)
        self._t0 = clock.now()
        self._was_stale = False
        self._offloaded: dict[str, tuple[float, float]] = {}  # name → (frame stamp, send time)
        self._window = DueOutputs()
        self._offload_models = {m.name for m in self.scheduler.models if m.optimization == "offload"}
        self.phases = PhaseTimer()  # laps of each tick (seod.tick.run_tick, optimize_update, the daemon)

    # -- phase 1 ------------------------------------------------------------------------------------

    def state_update(
        self, radar: RadarScan | None, frames: Mapping[str, Frame], *, critical_fault: bool = False
    ) -> None:
        """The critical state x (radar) and the latest frame of each optimizable sensor.

        `radar` is the newest scan (None: nothing new this tick); `critical_fault` reports a CAN or
        decode error on the critical path; `frames` may be lazy (a simulator renders on access).

        Fail-safe (SEO.md §5), as an invariant: a scan whose stamp or speed is non-finite, whose speed
        is outside [0, v_max], whose stamp goes back in time or lies in the future (more than τ ahead
        of the clock), or with an object closer than 1 cm or without a finite (r, ξ), is a critical
        fault — counted by kind in `counters.critical_faults`, δmax = 0 at this tick, and never taken
        as the critical state (the held one keeps ageing towards `stale_after`). Nothing here raises.
        """
        now = self.clock.now()
        if radar is not None:
            problem = check_scan(radar, self._radar, now, self.config.safety.v_max_mps, self.scheduler.tau_s)
            if problem is None:
                try:
                    state = radar.state  # (r, ξ) per object, computed once per scan
                    r, xi = zip(*state, strict=True) if state else ((), ())
                    self.aggregate.update_radar(
                        RadarState(tuple(r), tuple(xi), radar.ego_speed_mps), radar.timestamp
                    )
                    self._radar = radar
                    self._memory.observe(radar)
                except (AggregateError, ValueError, TypeError, OverflowError) as exc:
                    problem = ("bad_state", f"scan {radar.seq} rejected: {exc}")
            if problem is not None:
                self._fault(*problem)
                critical_fault = True
        # x: the scan's objects and those it no longer sees (left the field of view), dead-reckoned.
        self._x = self._memory.state(self.aggregate, now)
        self._frames = frames
        self._critical_fault = critical_fault
        age = math.inf if self._radar is None else now - self._radar.timestamp
        # `not (age <= limit)`: a NaN age is stale, never fresh.
        self._stale = critical_fault or not (age <= self._stale_after_s)
        if self._stale != self._was_stale:
            log.warning(
                "critical state %s (age %.0f ms)",
                "STALE: δmax = 0" if self._stale else "fresh again",
                age * 1e3,
            )
            self._was_stale = self._stale

    def _fault(self, kind: str, detail: str) -> None:
        self._faults.add(kind, detail)

    @property
    def critical_stale(self) -> bool:
        return self._stale

    def _obstacles(self) -> Obstacles:
        return self._x

    def _speed(self) -> float:
        return self._radar.ego_speed_mps if self._radar is not None else 0.0

    # -- phase 2 ------------------------------------------------------------------------------------

    def controls_update(self) -> ActuatorCommand:
        """u ← π(Θ); u' ← Ψ(x, u). Returns u', the command to send this tick."""
        theta = self.aggregate.snapshot(self.clock.now())
        self.theta = theta
        desired = self.controller.control(theta)
        road = self._road_view(theta)
        shielded = self.safety.shield(self._obstacles(), desired.steering_rad, road)  # passes u if unfiltered
        if shielded.intervened:
            self.counters.filter_interventions += 1
        self.braking = shielded.brake
        if shielded.brake:
            self.counters.braking_ticks += 1
        self._desired = desired
        self._shielded = shielded
        throttle, brake = (0.0, 1.0) if shielded.brake else (desired.throttle, desired.brake)
        self._command = ActuatorCommand(shielded.steering_rad, throttle, brake)
        self._update_odometry(self.clock.now())
        return self._command

    def _update_odometry(self, now: float) -> None:
        """Odometry for the motion compensation of aged outputs and of x: the ego speed and the yaw rate
        of the command being sent now (kinematic bicycle, l_f = l_r; a vehicle with a gyro would feed that).
        The aggregate holds each sample until the next one (zero-order hold), so the sample taken as a
        command leaves describes the tick it is applied in."""
        if self._radar is not None:
            l_r = self.config.safety.l_r_m
            try:
                steering = self._command.steering_rad
                steering = steering if math.isfinite(steering) else 0.0  # sent as straight + full brake
                yaw_rate = kinematic_yaw_rate(self._radar.ego_speed_mps, steering, l_r, l_r)
                self.aggregate.update_odometry(self._radar.ego_speed_mps, yaw_rate, now)
            except (AggregateError, ValueError, OverflowError) as exc:
                # a critical fault: this tick's window logic runs on δmax = 0 (optimize_update follows)
                self._fault("bad_odometry", str(exc))
                self._critical_fault = self._stale = True

    def _road_view(self, theta: Theta) -> RoadView:
        """Where the car is on the road, for the braking fallback (seod.safety.road).

        Dead-reckoned by the odometry (radar ego speed, steering sent) from an anchor: the camera's lane
        estimate, taken as the anchor only while both it and the dead-reckoned heading say the car is
        nearly aligned with the road (|heading| ≤ TRUSTED_LANE_HEADING_RAD) — the lane regression is
        validated near alignment, not in a swerve, where it underestimates the heading.
        """
        lane = Lane(0.0, 0.0)  # until the camera has delivered: centred and aligned (as π assumes)
        if self._lane_anchor is not None:
            anchor, stamp = self._lane_anchor
            m = self.aggregate.motion_since(stamp, theta.now_s)
            c, s = math.cos(anchor.heading_rad), math.sin(anchor.heading_rad)
            lane = Lane(anchor.offset_m + m.dx_m * s + m.dy_m * c, anchor.heading_rad + m.dyaw_rad)
        timed = theta.lane()
        if (
            timed is not None
            and abs(timed.value.heading_rad) <= TRUSTED_LANE_HEADING_RAD
            and abs(lane.heading_rad) <= TRUSTED_LANE_HEADING_RAD
            and (self._lane_anchor is None or timed.stamp_s > self._lane_anchor[1])
        ):
            self._lane_anchor = (timed.value, timed.stamp_s)
            m = timed.motion
            c, s = math.cos(timed.value.heading_rad), math.sin(timed.value.heading_rad)
            lane = Lane(timed.value.offset_m + m.dx_m * s + m.dy_m * c, timed.value.heading_rad + m.dyaw_rad)
        return RoadView(lane.offset_m, lane.heading_rad, self._speed(), self._command.steering_rad)

    # -- phase 3 ------------------------------------------------------------------------------------

    def _delta_max_s(self) -> float:
        return self.safety.expiration_s(self._obstacles(), self._command.steering_rad, self._speed())

    def delta_max_now(self) -> float:
        """Δmax for the current state and command: a probe (the scheduler samples it at window starts
        only); the virtual fleet records it every tick."""
        return self._delta_max_s()

    def optimize_update(self) -> tuple[TickPlan, TickRecord]:
        """The window logic of Algorithm 1 for Λ': gate, offload, accept, or run each model."""
        now = self.clock.now()
        if self._stale:
            self.counters.stale_critical_ticks += 1
        offload = self.offload
        sampled: list[float] = []

        phases = self.phases

        def delta_max() -> float:
            phases.lap("schedule")
            value = self._delta_max_s()
            phases.lap("expiration")
            sampled.append(value)
            return value

        plan = self.scheduler.step(
            delta_max,
            offload_eta_ticks=offload.eta_ticks if offload is not None else (lambda _: None),
            offload_ready=offload.ready_now() if offload is not None else (),
            critical_stale=self._stale,
            now_s=now,  # the wall-clock rule: Δmax is a promise in seconds (SEO.md §5)
        )
        if plan.new_window:
            self._open_window(plan, now, sampled[0] if sampled else 0.0)
        inference_ms: dict[str, float] = {}
        offload_ms: dict[str, float] = {}
        done: dict[str, Decision] = {}  # what actually happened (a bad edge reply becomes a fallback)
        self._outcomes, self._reasons = dict[str, str](), dict[str, str]()  # this tick's, for its record
        for name, decision in plan.decisions.items():
            if decision in _CONCLUDING and self._window.conclude(name) and name in self._offload_models:
                self.counters.offload_opportunities += 1  # (a window cut short by the end is not one)
            if decision is not Decision.IDLE:
                phases.lap("schedule")
                decision = self._execute(name, decision, plan, now, inference_ms, offload_ms)
                phases.lap(_PHASE_OF.get(decision, "schedule"))
            self.ledger.record(name, decision)
            done[name] = decision
        record = TickRecord(
            tick=plan.tick,
            time_s=now - self._t0,
            window=plan.window,
            window_tick=plan.window_tick,
            delta_max_ticks=plan.delta_max,
            new_window=plan.new_window,
            stale=plan.stale,
            decisions={n: d.value for n, d in done.items()},
            delta_max_s=sampled[0] if sampled else None,
            steering_desired_rad=self._desired.steering_rad,
            steering_rad=self._command.steering_rad,
            throttle=self._command.throttle,
            brake=self._command.brake,
            intervened=self._shielded.intervened,
            barrier_h=list(self._shielded.barrier_h),
            energy_seo_j={n: a.seo_j for n, a in self.ledger.accounts.items()},
            energy_baseline_j={n: a.baseline_j for n, a in self.ledger.accounts.items()},
            inference_ms=inference_ms,
            offload_ms=offload_ms,
            offload_outcomes=self._outcomes,
            fallback_reasons=self._reasons,
        )
        phases.lap("schedule")
        return plan, record

    def end_tick(self, other_threads_cpu_s: float = 0.0) -> dict[str, float]:
        """Close the tick's phase timing; charge its runtime CPU time (all phases but inference, plus
        seod's other threads) to the ledger, the baseline's part of it too. Returns wall ms per phase."""
        p = self.phases
        other = max(other_threads_cpu_s, 0.0)
        runtime = p.cpu_of(PHASES) - p.cpu_of(MODEL_PHASES)
        self.ledger.record_runtime(runtime + other, p.cpu_of(BASELINE_PHASES) + other)
        return p.finish()

    def _execute(
        self,
        name: str,
        decision: Decision,
        plan: TickPlan,
        now: float,
        inference_ms: dict[str, float],
        offload_ms: dict[str, float],
    ) -> Decision:
        """Carry out `decision` for `name`; returns the decision that actually happened."""
        if decision in (Decision.GATE, Decision.SENSOR_GATE):
            return decision
        if decision is Decision.ACCEPT_OFFLOAD:
            assert self.offload is not None
            stamp, sent = self._offloaded.pop(name)
            if self._accept(name, self.offload.accept(name), stamp):
                offload_ms[name] = (now - sent) * 1000.0  # send → accepted, on tick resolution
                self.counters.accepted_offloads += 1
                self._delivered(name, plan)
                self._outcomes[name] = "accepted"
                return decision
            decision, self._outcomes[name] = Decision.FALLBACK, "rejected"  # did not fit Θ: run locally
        elif decision is Decision.FALLBACK:
            assert self.offload is not None
            self._offloaded.pop(name, None)
            reason = self._reasons[name] = str(self.offload.fallback(name))
            self._outcomes[name] = "fallback"
            self.counters.fallback_reasons[reason] += 1
        frame = self._frames.get(name)
        if frame is None:  # the sensor has delivered nothing yet: charged as planned (conservative)
            self.counters.missing_frames[name] += 1
            return decision
        detector = self.detectors[name]
        try:
            feeds = detector.prepare(frame)
        except (InferenceError, ValueError, TypeError) as exc:  # e.g. a 10×10 image for a 64×128 model
            self._bad_input(name, exc)
            return decision  # charged as planned, like a missing frame (conservative)
        if decision is Decision.OFFLOAD_START:
            self.phases.lap("infer")  # the frame and its preparation: the model's input, as for local runs
            assert self.offload is not None
            last = plan.last_ticks[name]
            assert last is not None  # offloading only happens for optimized models
            deadline = now + (last - plan.window_tick) * self.scheduler.tau_s
            self.offload.start(name, plan.window, feeds, deadline)
            self._offloaded[name] = (frame.timestamp, now)
            self.counters.offloads += 1
            return decision
        if decision is Decision.FALLBACK:
            self.counters.fallbacks += 1
        try:
            outputs = detector.infer(feeds)
        except InferenceError as exc:
            self._bad_input(name, exc)
            return decision
        inference_ms[name] = detector.last_latency_ms
        if self._accept(name, outputs, frame.timestamp):
            self._delivered(name, plan)
        return decision

    def _open_window(self, plan: TickPlan, now: float, promise_s: float) -> None:
        """A window starts: settle the last one's debts (late_outputs), note this one's.

        The deadline is the promise in seconds, Δmax after it was sampled (SEO.md §5, wall-clock rule);
        with no finite Δmax (nothing in range), the window's own end, tick δmax."""
        due = {n: last for n, last in plan.last_ticks.items() if last is not None}
        deadline = window_deadline(now, promise_s, plan.delta_max, self.scheduler.tau_s)
        self._window.open(due, deadline, superseded=plan.stale)  # (seod.due_outputs, shared with the fleet)
        self.counters.late_outputs = self._window.late

    def _delivered(self, name: str, plan: TickPlan) -> None:
        """`name`'s output entered Θ; the one the window owes must be in by the window's deadline."""
        self._window.deliver(name, self.clock.now())
        self.counters.late_outputs = self._window.late

    def _bad_input(self, name: str, exc: Exception) -> None:
        self._bad_inputs.add(name, exc)

    def _accept(self, name: str, outputs: Tensors, stamp_s: float) -> bool:
        try:
            self.aggregate.update_outputs(name, outputs, stamp_s)
        except AggregateError as exc:
            self.counters.bad_outputs[name] += 1
            log.warning("%s: output dropped: %s", name, exc)
            return False
        return True

    # -- summary ------------------------------------------------------------------------------------

    def summary(self) -> dict[str, object]:
        """The run so far: ticks, windows, the ledger's energy, gains and decisions, and every counter."""
        energy = self.ledger.summary()
        online = getattr(getattr(self.safety, "online", None), "stats", None)  # seod.safety.online
        extra: dict[str, object] = {}
        if online is not None:
            extra["online_expiration"] = {"calls": online.calls, "fallbacks": online.fallbacks, "steps": online.steps}
        return extra | {
            "overhead_j": energy["overhead_j"],
            "baseline_overhead_j": energy["baseline_overhead_j"],
            "runtime_cpu_s": energy["runtime_cpu_s"],
            "net_gain": energy["net_gain"],
            "phases": self.phases.summary(),
            "ticks": self.scheduler.tick,
            "windows": self.scheduler.window + 1,
            "energy_j": energy["energy_j"],
            "gain": energy["gain"],
            "decisions": energy["decisions"],
            "late_window_ends": self.scheduler.late_window_ends,
            **counters_dict(self.counters),
        }
