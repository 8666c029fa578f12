"""seod/realtime.py on this machine: what it applies, to which thread, and how it gives it back."""

from __future__ import annotations

import gc
import os
import threading

from seod.realtime import Realtime


def _policy(pid: int = 0) -> int:
    return os.sched_getscheduler(pid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)


def test_fifo_applies_to_the_calling_thread_only_and_is_given_back() -> None:
    realtime = Realtime(lock_memory=False)
    report = realtime.apply()
    try:
        assert set(report) >= {"sched_fifo", "mlockall", "gc", "switch_interval_ms"}
        seen: list[int] = []
        later = threading.Thread(target=lambda: seen.append(_policy()))
        later.start()
        later.join()
        if report["sched_fifo"].startswith("on"):
            assert _policy() == os.SCHED_FIFO
            assert seen == [os.SCHED_OTHER]  # a thread started afterwards is not real-time
        else:
            assert report["sched_fifo"].startswith(("not permitted", "unsupported", "failed"))
            assert _policy() == os.SCHED_OTHER
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    finally:
        realtime.restore()
    assert _policy() == os.SCHED_OTHER and gc.isenabled() and gc.get_freeze_count() == 0


def test_young_garbage_is_collected_in_slack_time_only() -> None:
    realtime = Realtime(lock_memory=False, warmup_ticks=1)
    realtime.apply()
    try:
        realtime.in_slack(0.0)  # the warm-up tick: a second freeze, nothing collected
        threshold0 = gc.get_threshold()[0]

        def cycles(n: int) -> None:
            for _ in range(n):
                a: list[object] = []
                a.append(a)  # garbage only a collection frees

        cycles(threshold0 + 10)
        realtime.in_slack(0.001)  # no slack: left for later
        assert realtime.collections == 0
        realtime.in_slack(0.010)
        assert realtime.collections == 1 and gc.get_count()[0] < threshold0
        cycles(25 * threshold0)  # never any slack: collected anyway, memory stays bounded
        realtime.in_slack(0.0)
        assert realtime.collections == 2
    finally:
        realtime.restore()
