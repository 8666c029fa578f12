"""Clocks and the Ratekeeper: the same loop code on virtual and real time."""

from __future__ import annotations

import time

import pytest

from seod.clock import MonotonicClock, Ratekeeper, VirtualClock


def test_virtual_ratekeeper_ticks_exactly_on_period() -> None:
    clock = VirtualClock()
    keeper = Ratekeeper(0.02, clock)
    for _ in range(50):
        assert keeper.keep_time() is False
    assert clock.now() == pytest.approx(50 * 0.02)
    assert len(keeper.stats.lags_s) == 50 and keeper.stats.overruns == 0
    assert keeper.stats.percentile_ms(99) == 0.0


def test_overrun_is_counted_and_the_keeper_reanchors_instead_of_bursting() -> None:
    clock = VirtualClock()
    keeper = Ratekeeper(0.02, clock)
    keeper.keep_time()
    clock.advance(0.05)  # the tick's work took 2.5 periods
    assert keeper.lagging and keeper.remaining < 0
    assert keeper.keep_time() is True
    assert keeper.stats.overruns == 1
    start = clock.now()
    assert keeper.keep_time() is False  # next deadline one period after re-anchoring, not in the past
    assert clock.now() == pytest.approx(start + 0.02)


def test_virtual_clock_never_goes_back() -> None:
    clock = VirtualClock(5.0)
    clock.sleep_until(1.0)
    assert clock.now() == 5.0
    with pytest.raises(ValueError):
        clock.advance(-1)


def test_monotonic_clock_sleeps_until_the_deadline() -> None:
    clock = MonotonicClock()
    deadline = clock.now() + 0.01
    clock.sleep_until(deadline)
    assert time.monotonic() >= deadline


def test_lag_statistics_are_bounded_and_overruns_count_from_the_start() -> None:
    clock = VirtualClock()
    keeper = Ratekeeper(0.02, clock, max_samples=100)
    for _ in range(500):
        keeper.keep_time()
    clock.advance(0.05)  # the last tick is late
    keeper.keep_time()
    assert len(keeper.stats.lags_s) == 100
    assert keeper.stats.overruns == 1  # counted since the start, whatever the window
