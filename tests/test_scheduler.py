"""Algorithm 1 (SEO.md §5): invariants over random δmax sequences, and hand-checked windows."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seod.scheduler import Decision, ModelSpec, Scheduler, TickPlan, delta_max_ticks, last_sample_tick

TAU = 0.02


@dataclass
class Window:
    start: int
    delta_max: int
    plans: list[TickPlan] = field(default_factory=list)


def run(models: list[ModelSpec], deltas: list[int], ticks: int, **step_kwargs: object) -> Iterator[Window]:
    """Run the scheduler; Δmax for the k-th window is deltas[k % len] ticks (exactly, in seconds)."""
    scheduler = Scheduler(models, TAU, max_window=64)
    windows: list[Window] = []
    for _ in range(ticks):
        delta_s = (deltas[len(windows) % len(deltas)] + 0.5) * TAU
        plan = scheduler.step(lambda d=delta_s: d, **step_kwargs)  # type: ignore[arg-type, misc]
        if plan.new_window:
            windows.append(Window(plan.tick, plan.delta_max))
        windows[-1].plans.append(plan)
    return iter(windows[:-1])  # the last window may be cut off by the end of the run


model_specs = st.lists(
    st.builds(
        ModelSpec,
        name=st.sampled_from(["a", "b", "c", "d"]),
        period_ticks=st.integers(1, 5),
        optimization=st.sampled_from(["gating", "sensor_gating", "offload", "none"]),
        phase_ticks=st.integers(0, 4),
    ),
    min_size=1,
    max_size=4,
    unique_by=lambda m: m.name,
)


@settings(max_examples=300, deadline=None)
@given(models=model_specs, deltas=st.lists(st.integers(0, 20), min_size=1, max_size=12))
def test_every_model_is_fresh_by_delta_max_and_never_runs_more_than_baseline(
    models: list[ModelSpec], deltas: list[int]
) -> None:
    for window in run(models, deltas, ticks=200):
        length = len(window.plans)
        assert window.plans[-1].window_ends, "a window ends only when every model is done"
        assert length <= max(1, window.delta_max), "windows always end, by δmax at the latest"
        for m in models:
            decisions = [(p.window_tick, p.tick, p.decisions[m.name]) for p in window.plans]
            for _, tick, decision in decisions:
                # Only sample ticks ever do anything: never more computing than the baseline.
                assert decision.is_sample == m.is_sample_tick(tick)
            computed = [n for n, _, d in decisions if d.runs_locally]
            unoptimized = all(d in (Decision.COMPUTE, Decision.IDLE) for _, _, d in decisions)
            if unoptimized:
                continue  # runs at every sample tick: as fresh as the baseline
            assert computed, f"{m.name} was optimized in a window but never produced an output"
            assert computed[-1] + m.period_ticks <= window.delta_max, "output must be ready by δmax"


@settings(max_examples=200, deadline=None)
@given(models=model_specs, deltas=st.lists(st.integers(0, 20), min_size=1, max_size=12))
def test_no_stuck_window(models: list[ModelSpec], deltas: list[int]) -> None:
    windows = list(run(models, deltas, ticks=300))
    # Every window is at most max(1, δmax) long, so 300 ticks always contain many windows.
    assert len(windows) >= 300 // (max(deltas) + 1) - 1


def test_camera_gated_over_window_of_four() -> None:
    camera = ModelSpec("camera", 1, "gating")
    window = next(run([camera], [4], ticks=10))
    assert [p.decisions["camera"] for p in window.plans] == [Decision.GATE] * 3 + [Decision.COMPUTE]
    assert window.plans[-1].window_ends


def test_lidar_at_two_ticks_computes_at_its_last_sample_tick() -> None:
    lidar = ModelSpec("lidar", 2, "gating")
    window = next(run([lidar], [5], ticks=10))
    # samples at n = 0, 2, 4; last_i = largest sample n ≤ 5 − 2 = 3 → 2: output ready at 4 ≤ 5.
    assert [p.decisions["lidar"] for p in window.plans] == [Decision.GATE, Decision.IDLE, Decision.COMPUTE]


def test_model_done_early_is_gated_for_the_rest_of_the_window() -> None:
    camera, lidar = ModelSpec("camera", 1, "gating"), ModelSpec("lidar", 2, "gating")
    window = next(run([camera, lidar], [6], ticks=12))
    # last_camera = 5, last_lidar = 4: at n = 4 lidar computes; nothing after; camera computes at 5.
    lidar_decisions = [p.decisions["lidar"] for p in window.plans]
    assert lidar_decisions == [
        Decision.GATE,
        Decision.IDLE,
        Decision.GATE,
        Decision.IDLE,
        Decision.COMPUTE,
        Decision.IDLE,
    ]
    assert [p.decisions["camera"] for p in window.plans][-1] is Decision.COMPUTE


def test_delta_max_zero_runs_everything_at_full_rate_and_resamples_every_tick() -> None:
    samples = 0

    def delta_max() -> float:
        nonlocal samples
        samples += 1
        return 0.0

    scheduler = Scheduler([ModelSpec("camera", 1, "gating"), ModelSpec("lidar", 2, "gating")], TAU, 50)
    plans = [scheduler.step(delta_max) for _ in range(6)]
    assert samples == 6 and all(p.new_window and p.window_ends for p in plans)
    assert [p.decisions["camera"] for p in plans] == [Decision.COMPUTE] * 6
    assert [p.decisions["lidar"] for p in plans] == [Decision.COMPUTE, Decision.IDLE] * 3


def test_period_at_least_delta_max_is_done_at_once() -> None:
    lidar = ModelSpec("lidar", 2, "gating")
    assert last_sample_tick(lidar, 0, 2) is None
    assert last_sample_tick(lidar, 0, 3) == 0
    assert last_sample_tick(lidar, 1, 3) == 1  # samples at n = 1, 3: n = 1 ≤ 3 − 2, ready at 3
    slow = ModelSpec("slow", 3, "gating")
    assert last_sample_tick(slow, 1, 4) is None  # first sample at n = 2 > 4 − 3: no sample fits


def test_offload_starts_at_first_sample_when_reply_expected_before_fallback() -> None:
    camera = ModelSpec("camera", 1, "offload")
    ready: set[str] = set()
    scheduler = Scheduler([camera], TAU, 50)
    plans = []
    for n in range(5):
        if n == 2:
            ready.add("camera")
        plans.append(scheduler.step(lambda: 5.5 * TAU, offload_eta_ticks=lambda _: 2, offload_ready=ready))
    assert [p.decisions["camera"] for p in plans] == [
        Decision.OFFLOAD_START,
        Decision.GATE,
        Decision.GATE,
        Decision.GATE,
        Decision.ACCEPT_OFFLOAD,
    ]


def test_offload_falls_back_without_reply_and_is_not_started_when_too_slow() -> None:
    camera = ModelSpec("camera", 1, "offload")
    late = [
        d
        for d in (
            p.decisions["camera"]
            for w in run([camera], [5], 12, offload_eta_ticks=lambda _: 2)
            for p in w.plans
        )
    ]
    assert late[:5] == [Decision.OFFLOAD_START] + [Decision.GATE] * 3 + [Decision.FALLBACK]
    slow = next(run([camera], [5], 12, offload_eta_ticks=lambda _: 5))  # δ̂ = 5 > last_i − n_0 = 4
    assert [p.decisions["camera"] for p in slow.plans] == [Decision.GATE] * 4 + [Decision.COMPUTE]


def test_stale_critical_state_forces_full_rate_and_ends_the_window() -> None:
    scheduler = Scheduler([ModelSpec("camera", 1, "gating")], TAU, 50)
    first = scheduler.step(lambda: 1.0)
    assert first.decisions["camera"] is Decision.GATE and first.delta_max == 50
    stale = scheduler.step(lambda: 1.0, critical_stale=True)
    assert stale.stale and stale.delta_max == 0 and stale.decisions["camera"] is Decision.COMPUTE
    fresh = scheduler.step(lambda: 1.0)
    assert fresh.new_window and fresh.window == stale.window + 1


@pytest.mark.parametrize(
    ("delta_s", "expected"),
    [(0.0, 0), (-1.0, 0), (math.nan, 0), (math.inf, 50), (0.079, 3), (0.0801, 4), (100.0, 50)],
)
def test_delta_max_ticks(delta_s: float, expected: int) -> None:
    assert delta_max_ticks(delta_s, TAU, 50) == expected
