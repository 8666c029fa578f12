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


def test_threads_already_running_are_raised_below_the_loop_and_given_back() -> None:
    """Every other thread that may hold the GIL runs at the helper priority, so a CPU hog cannot keep
    a GIL holder off the CPU while the loop thread waits for it (a priority inversion on the GIL)."""
    started, stop = threading.Event(), threading.Event()
    tid: list[int] = []

    def helper() -> None:
        tid.append(threading.get_native_id())
        started.set()
        stop.wait(10.0)

    thread = threading.Thread(target=helper, daemon=True)
    thread.start()
    started.wait(5.0)
    realtime = Realtime(lock_memory=False, helper_priority=3)
    report = realtime.apply()
    try:
        if not report["sched_fifo"].startswith("on"):
            assert "helper_threads" not in report  # nothing raised where the loop could not be
            return
        assert _policy(tid[0]) == os.SCHED_FIFO
        assert os.sched_getparam(tid[0]).sched_priority == 3 < realtime.priority
        assert report["helper_threads"].endswith("at SCHED_FIFO priority 3")
    finally:
        realtime.restore()
        try:
            assert _policy() == os.SCHED_OTHER and _policy(tid[0]) == os.SCHED_OTHER
        finally:
            stop.set()
            thread.join(5.0)
