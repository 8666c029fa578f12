"""The loop's own account of SEO.md §5's promise: every window's due output in Θ by its deadline
(`late_outputs`), and how many (window, model) pairs could offload (`offload_opportunities`)."""

from __future__ import annotations

from typing import Any

from seod_experiments.closed_loop import LazyFrames, simulate
from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator

from seod.clock import VirtualClock
from seod.config import load_config
from seod.runtime import build_detectors, build_loop


def test_a_drive_with_offloading_delivers_every_output_in_time() -> None:
    config = load_config()
    _, loop = simulate(config, "straight_2", seed=0, offload=True)
    c = loop.counters
    assert c.late_outputs == 0
    assert 0 < c.accepted_offloads <= c.offload_opportunities
    # opportunities are counted at the due tick: the last window, cut by the end, adds offloads only
    assert c.offloads <= c.offload_opportunities + len(config.optimizable)
    summary = loop.summary()
    assert summary["late_outputs"] == 0 and summary["offload_opportunities"] == c.offload_opportunities


class SlowDetector:
    """A detector on a machine so loaded that each local run takes `seconds` of (virtual) wall time."""

    def __init__(self, inner: Any, clock: VirtualClock, seconds: float) -> None:
        self.inner, self.clock, self.seconds = inner, clock, seconds

    def prepare(self, frame: Any) -> Any:
        return self.inner.prepare(frame)

    def infer(self, feeds: Any) -> Any:
        self.clock.advance(self.seconds)
        return self.inner.infer(feeds)

    @property
    def last_latency_ms(self) -> float:
        return self.seconds * 1000.0


class FixedExpiration:
    """The real Ψ, but Δmax fixed at `seconds` (windows of a known length)."""

    def __init__(self, inner: Any, seconds: float) -> None:
        self.inner, self.seconds = inner, seconds

    def shield(self, *args: Any, **kwargs: Any) -> Any:
        return self.inner.shield(*args, **kwargs)

    def expiration_s(self, obstacles: Any, steering_rad: float, speed_mps: float) -> float:
        return self.seconds


def _drive(
    config: Any, clock: VirtualClock, detectors: Any, ticks: int, drop: str | None = None, delta_max_s: float = 0.25
) -> Any:
    loop = build_loop(config, clock, detectors=detectors)
    loop.safety = FixedExpiration(loop.safety, delta_max_s)  # δmax = 12: the camera is due at n = 11
    sim = Simulator(load_scenario("straight_2"), seed=0, sensors=("radar",))
    names = [p.name for p in config.optimizable]
    frames = LazyFrames(sim, names)
    radar = sim.observe().radar
    start = clock.now()
    for k in range(ticks):
        loop.state_update(radar, {n: frames[n] for n in names if n != drop})
        command = loop.controls_update()
        loop.optimize_update()
        out = sim.step(command, config.runtime.tau_s)
        # the next tick starts on time again, or late if this one overran (as a Ratekeeper would)
        clock.advance(max(0.0, start + (k + 1) * config.runtime.tau_s - clock.now()))
        radar = out.radar
    return loop


def test_an_output_computed_after_the_deadline_is_late() -> None:
    config = load_config()
    clock = VirtualClock()
    detectors: dict[str, Any] = dict(build_detectors(config))
    # 60 ms per local run: at n = 11 (220 ms) it ends at 280 ms, past Δmax = 250 ms; short of the
    # fail-safe's 100 ms, so the radar stays fresh
    detectors["camera"] = SlowDetector(detectors["camera"], clock, 0.06)
    loop = _drive(config, clock, detectors, 150)
    assert loop.counters.stale_critical_ticks == 0
    assert loop.counters.late_outputs > 0


def test_the_same_drive_on_time_has_no_late_output() -> None:
    config = load_config()
    clock = VirtualClock()
    detectors: dict[str, Any] = dict(build_detectors(config))
    detectors["camera"] = SlowDetector(detectors["camera"], clock, 0.015)  # inside the 30 ms of slack
    loop = _drive(config, clock, detectors, 150)
    assert loop.counters.late_outputs == 0 and loop.counters.offload_opportunities > 0


def test_an_output_never_delivered_is_late() -> None:
    config = load_config()
    loop = _drive(config, VirtualClock(), build_detectors(config), 150, drop="camera")
    assert loop.counters.missing_frames["camera"] > 0
    assert loop.counters.late_outputs > 0
