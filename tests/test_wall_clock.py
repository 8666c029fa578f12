"""Issue 13, deadlines in wall-clock time: ticks that wake late end their window early, so no Λ' output
is older than the Δmax it was promised against (plus the lateness of the one tick that woke late)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from seod.clock import VirtualClock
from seod.config import load_config
from seod.drivers import CameraFrame, LidarFrame, RadarObject, RadarScan
from seod.runtime import build_loop
from seod.scheduler import Decision, ModelSpec, Scheduler

TAU = 0.02
DELIVERS = (Decision.COMPUTE, Decision.FALLBACK, Decision.ACCEPT_OFFLOAD)
MODELS = [ModelSpec("camera", 1, "gating"), ModelSpec("lidar", 2, "sensor_gating", phase_ticks=1)]


@dataclass
class Window:
    sampled_at: float
    promise_s: float
    delivered: dict[str, float] = field(default_factory=dict)  # model → time of its fresh output
    late_ticks: list[float] = field(default_factory=list)  # lateness of each tick in the window


def drive(
    promises: list[float], lateness: list[float], *, wall_clock: bool = True
) -> tuple[list[Window], int]:
    """Run the scheduler on a clock whose ticks wake `lateness[k]` late; returns the windows."""
    scheduler = Scheduler(MODELS, TAU, max_window=50)
    t = 0.0
    windows: list[Window] = []
    queue = iter(promises)
    for late in lateness:
        t += TAU + late
        plan = scheduler.step(lambda: next(queue, 0.3), now_s=t if wall_clock else None)
        if plan.new_window:
            windows.append(Window(t, math.inf))
        w = windows[-1]
        if plan.new_window:
            w.promise_s = promises[len(windows) - 1] if len(windows) <= len(promises) else 0.3
        w.late_ticks.append(late)
        for name, decision in plan.decisions.items():
            if decision in DELIVERS and plan.last_ticks[name] is not None:
                w.delivered.setdefault(name, t)
    return windows, scheduler.late_window_ends


def check(windows: list[Window]) -> None:
    for w in windows[:-1]:  # the last window may be cut by the end of the run
        worst = max(w.late_ticks)
        for name, at in w.delivered.items():
            assert at <= w.sampled_at + w.promise_s + worst + 1e-9, (name, at, w)


@settings(max_examples=200, deadline=None)
@given(
    promises=st.lists(st.floats(0.05, 1.2), min_size=1, max_size=20),
    lateness=st.lists(
        st.one_of(st.just(0.0), st.floats(0.0, 0.015), st.floats(0.0, 0.2)), min_size=20, max_size=300
    ),
)
def test_property_no_output_older_than_its_promise(promises: list[float], lateness: list[float]) -> None:
    windows, _ = drive(promises, lateness)
    check(windows)


def test_without_the_rule_a_slipping_loop_holds_outputs_past_the_promise() -> None:
    lateness = [0.005] * 400  # every tick 5 ms late: 25 ms per 20 ms tick
    windows, ends = drive([0.6] * 20, lateness, wall_clock=False)
    late = [w for w in windows[:-1] if max(w.delivered.values()) > w.sampled_at + w.promise_s + 0.005]
    assert late and ends == 0  # ticks only: the windows stretch past Δmax
    windows, ends = drive([0.6] * 20, lateness)
    check(windows)
    assert ends > 0


def test_on_time_ticks_never_end_a_window_early() -> None:
    windows, ends = drive([0.3, 0.61, 1.0, 0.05] * 5, [0.0] * 500)
    assert ends == 0 and len(windows) > 10


def test_the_loop_counts_late_window_ends_on_its_clock() -> None:
    config = load_config()
    clock = VirtualClock()
    loop = build_loop(config, clock)
    camera = CameraFrame(0.0, 0, np.zeros((64, 128, 3), np.uint8))
    lidar = LidarFrame(0.0, 0, np.full(180, 30.0, np.float32), -math.pi / 2, math.pi / 179, 50.0)
    fresh: dict[str, float] = {}
    windows: list[tuple[float, float]] = []  # (sampled at, Δmax)
    for k in range(300):
        now = clock.now()
        loop.state_update(
            RadarScan(now, k, (RadarObject(1, 40.0, 6.0, -8.0, 0.0),), 8.0),
            {"camera": camera, "lidar": lidar},
        )
        loop.controls_update()
        plan, record = loop.optimize_update()
        if plan.new_window:
            windows.append((now, record.delta_max_s or 0.0))
        for name, d in record.decisions.items():
            if d in ("compute", "fallback") and plan.last_ticks[name] is not None:
                fresh[name] = now
                assert now <= windows[-1][0] + windows[-1][1] + 0.04 + 1e-9
        clock.advance(TAU + 0.04)  # every tick wakes 40 ms late: Δmax = 2.76 s, δmax capped at 50
    summary = loop.summary()
    assert summary["late_window_ends"] == loop.scheduler.late_window_ends > 0
    assert fresh  # the models did deliver inside their windows
