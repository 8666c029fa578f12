"""Real-time settings for the loop thread (issue 13): applied by seod itself, each only when permitted.

- SCHED_FIFO for the loop thread only (with SCHED_RESET_ON_FORK, so a thread it starts later runs
  normally): Zenoh's, Rerun's, CAN's and the offload client's threads stay under the normal
  scheduler and off the loop's critical path. The unit grants LimitRTPRIO and CAP_SYS_NICE for this
  instead of CPUSchedulingPolicy=, which made every thread of the process FIFO.
- The process's other threads (Zenoh's, Rerun's, CAN's, the telemetry writer) at SCHED_FIFO priority
  `helper_priority`, below the loop's: any of them may hold the GIL when the loop thread wakes, and a
  GIL holder that a CPU hog preempts stalls the loop for the hog's whole time slice (a priority
  inversion on the GIL, measured as 4–13 overruns a minute beside two hogs). At a real-time priority
  the holder runs on the other core at once and hands the GIL over within the switch interval.
  Threads they start later run normally (SCHED_RESET_ON_FORK).
- mlockall(MCL_CURRENT | MCL_FUTURE): no page fault on the loop's path (needs LimitMEMLOCK).
- The garbage collector: a full collection and gc.freeze() before the first tick (models, table,
  drivers are then never scanned again), a second freeze after the warm-up ticks (the loop's own
  buffers), automatic collection off, and young generations collected by `in_slack()` when the
  tick has time left — never in the middle of a tick.
- sys.setswitchinterval: the GIL is handed over every `switch_interval_s` (default 5 ms in CPython),
  so a loop thread that wakes while a Zenoh callback holds the GIL gets it back promptly.

`Realtime.apply()` never raises: what could not be done is reported (`report`), e.g. "not
permitted: RLIMIT_RTPRIO is 0" on a machine that grants no real-time priority.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import logging
import os
import resource
import sys
import threading
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4


@dataclass
class Realtime:
    """The settings; `apply()` from the loop thread once every other thread is started."""

    priority: int = 50
    helper_priority: int = 1  # the process's other threads: above every normal thread, below the loop
    lock_memory: bool = True
    switch_interval_s: float = 0.001
    warmup_ticks: int = 50  # ticks before gc.freeze(): the first ones allocate what the loop keeps
    slack_s: float = 0.004  # collect only with at least this much of the tick left
    report: dict[str, str] = field(default_factory=dict)
    _ticks: int = 0
    _frozen: bool = False
    _previous_switch: float | None = None
    collections: int = 0
    _helpers: list[int] = field(default_factory=list)

    def apply(self) -> dict[str, str]:
        self.report["sched_fifo"] = self._fifo()
        if self.report["sched_fifo"].startswith("on"):
            self.report["helper_threads"] = self._helpers_fifo()
        self.report["mlockall"] = self._mlock() if self.lock_memory else "off"
        self._previous_switch = sys.getswitchinterval()
        sys.setswitchinterval(self.switch_interval_s)
        self.report["switch_interval_ms"] = f"{self.switch_interval_s * 1e3:g}"
        # The full collection here, before the first tick (it takes tens of ms on a loaded heap);
        # what start-up built is frozen: never scanned again.
        gc.collect()
        gc.freeze()
        gc.disable()
        self._frozen = True
        self.report["gc"] = (
            f"frozen at start and after {self.warmup_ticks} ticks, young generations in slack time"
        )
        log.info("real-time settings: %s", ", ".join(f"{k} {v}" for k, v in self.report.items()))
        return dict(self.report)

    def _fifo(self) -> str:
        if not hasattr(os, "SCHED_FIFO"):
            return "unsupported on this platform"
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        try:
            policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, policy, os.sched_param(self.priority))  # 0: the calling thread
        except PermissionError:
            return f"not permitted (RLIMIT_RTPRIO {soft}, no CAP_SYS_NICE)"
        except OSError as exc:
            return f"failed: {exc.strerror}"
        return f"on, priority {self.priority}, loop thread only"

    def _helpers_fifo(self) -> str:
        """The process's other threads at SCHED_FIFO `helper_priority` (Linux: /proc/self/task)."""
        own = threading.get_native_id()
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            return "unsupported (no /proc/self/task)"
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        raised = 0
        for tid in tids:
            if tid == own:
                continue
            try:
                os.sched_setscheduler(tid, policy, os.sched_param(self.helper_priority))
                raised += 1
            except OSError:  # the thread ended meanwhile, or not permitted
                continue
            self._helpers.append(tid)
        return f"{raised} at SCHED_FIFO priority {self.helper_priority}"

    @staticmethod
    def _mlock() -> str:
        libc_name = ctypes.util.find_library("c")
        if libc_name is None:
            return "unsupported (no libc)"
        libc = ctypes.CDLL(libc_name, use_errno=True)
        # What is mapped now is locked and made resident now (start-up); what is mapped later is locked
        # when first touched (MCL_ONFAULT): with plain MCL_FUTURE every later mapping — a thread's 8 MB
        # stack, a malloc arena — would be populated in full inside the tick that maps it.
        if libc.mlockall(MCL_CURRENT) == 0:
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) == 0:
                return "on (future mappings on fault)"
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:  # a kernel before 4.4
                return "on"
        errno = ctypes.get_errno()
        soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        return f"not permitted ({os.strerror(errno)}; RLIMIT_MEMLOCK {soft} bytes)"

    def in_slack(self, remaining_s: float) -> None:
        """Call once per tick before sleeping, with the time left in the tick."""
        self._ticks += 1
        if not self._frozen:
            return
        if self._ticks == self.warmup_ticks:
            gc.freeze()  # the buffers the first ticks allocated are the loop's: cheap, no collection
            return
        young, middle, old = gc.get_count()
        threshold0, threshold1, threshold2 = gc.get_threshold()
        if young >= 20 * threshold0:  # no slack for a long while: collect anyway, memory stays bounded
            gc.collect(0)
            self.collections += 1
            return
        if remaining_s < self.slack_s:
            return
        if young >= threshold0:
            # The oldest generation holds only what survived since the freeze: small, so collecting
            # it in slack time keeps cyclic garbage from piling up over a drive of days.
            generation = 2 if old >= threshold2 else 1 if middle >= threshold1 else 0
            gc.collect(generation)
            self.collections += 1

    def restore(self) -> None:
        """Back to the interpreter's defaults (for callers that run more than the loop)."""
        if self._frozen:
            gc.unfreeze()
            gc.enable()
            self._frozen = False
        if self._previous_switch is not None:
            sys.setswitchinterval(self._previous_switch)
        if self.report.get("mlockall", "").startswith("on"):
            libc_name = ctypes.util.find_library("c")
            if libc_name is not None:
                ctypes.CDLL(libc_name).munlockall()
        if self.report.get("sched_fifo", "").startswith("on"):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        for tid in self._helpers:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        self._helpers.clear()
