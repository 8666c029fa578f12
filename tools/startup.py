"""seod's start-up and shut-down (seod_tools.daemon): run directories, the staged start-up and the
bounded close, typed.

A start-up is a sequence of named steps; a stop signal between two steps ends it cleanly, and a user's
mistake found in a step (a Zenoh file, a model, a table, a bus, a driver option) is recorded in the
recording's events, everything opened so far is closed and the command exits 2. At the end the summary
is written first, then everything is closed within CLOSE_TIMEOUT_S, so a close that hangs cannot take
the summary with it.

Only the standard library at import time: seod imports this before its signal handlers are in place.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn, Protocol

if TYPE_CHECKING:
    from seod.daemon import Seod
    from seod.loop import SeoLoop
    from seod.records import Telemetry
    from seod.service import SignalFlags

log = logging.getLogger("seod")

CLOSE_TIMEOUT_S = 3.0  # below the unit's TimeoutStopSec=5s: the summary is out long before SIGKILL
RUN_DIR_PATTERN = re.compile(r"^\d{8}T\d{6}Z-\d+$")

Closer = Callable[[], object]


class Closable(Protocol):
    def close(self) -> None: ...


class StartupInterrupted(Exception):
    """A stop signal arrived while seod was starting."""


def run_id() -> str:
    """UTC start time and pid: sortable, and unique even for a restart within the same second."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + f"-{os.getpid()}"


def prepare_run_dir(runs_dir: Path, keep: int, this_run: str) -> Path:
    """Create runs_dir/this_run, point `latest` at it and prune the oldest runs beyond `keep`."""
    run_dir = runs_dir / this_run
    run_dir.mkdir(parents=True, exist_ok=False)
    runs = sorted(
        p for p in runs_dir.iterdir() if p.is_dir() and not p.is_symlink() and RUN_DIR_PATTERN.match(p.name)
    )
    for old in runs[: max(0, len(runs) - max(1, keep))]:
        if old.name != this_run:
            shutil.rmtree(old, ignore_errors=True)
            log.info("pruned run %s (keeping the newest %d)", old.name, keep)
    latest = runs_dir / "latest"
    tmp = runs_dir / f".latest-{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(this_run)
    tmp.replace(latest)
    return run_dir


def close_within(steps: list[tuple[str, Closer]], timeout_s: float) -> str | None:
    """Run the close steps in order on a helper thread; returns the step still running at the timeout
    (None: all done). A step that raises is logged and the next one runs."""
    current: list[str] = []

    def run() -> None:
        for name, step in steps:
            current[:] = [name]
            try:
                step()
            except Exception:
                log.exception("closing %s failed", name)
        current[:] = []

    closer = threading.Thread(target=run, name="seod-close", daemon=True)
    closer.start()
    closer.join(timeout_s)
    return current[0] if closer.is_alive() and current else None


class Startup:
    """The staged start-up of one run: its recording, what has been opened so far and the step it is in."""

    def __init__(self, flags: SignalFlags, telemetry: Telemetry) -> None:
        self.flags = flags
        self.telemetry = telemetry
        self.closers: list[tuple[str, Closer]] = []
        self.phase = "imports"

    def step(self, name: str) -> None:
        """Enter step `name`, unless a stop signal came during the last one."""
        if self.flags.stop.is_set():
            raise StartupInterrupted(self.phase)
        self.phase = name

    def opened(self, name: str, close: Closer, *, first: bool = False) -> None:
        """`close` closes what was just opened; `first`: before everything opened earlier."""
        if first:
            self.closers.insert(0, (name, close))
        else:
            self.closers.append((name, close))

    def failed(self, exc: Exception) -> NoReturn:
        """A user's mistake found at start-up: recorded in the recording's events, everything opened so
        far closed, then one line and exit 2 (seod_tools.cli)."""
        from seod_tools import cli

        self.telemetry.event(0, f"start-up failed: {exc}")
        self.close(self.telemetry)
        raise cli.UsageError(str(exc)) from None

    def close(self, first: Closable) -> str | None:
        """Close `first`, then everything opened, within CLOSE_TIMEOUT_S; the step that hung, if one did."""
        stuck = close_within([("the daemon", first.close), *self.closers], CLOSE_TIMEOUT_S)
        if stuck is not None:
            log.error("closing %s did not finish within %.0f s: exiting anyway", stuck, CLOSE_TIMEOUT_S)
        return stuck


def run_summary(daemon: Seod, loop: SeoLoop, this_run: str, code: int) -> dict[str, object]:
    """The daemon's summary of the run; a summary with less in it (and why) beats none."""
    summary: dict[str, object] = {"run": this_run}
    try:
        summary.update(daemon.summary())
        counters = getattr(loop.offload, "counters", None)
        if callable(counters):
            summary["offload_client"] = counters()
    except Exception as exc:
        log.exception("building the summary failed")
        summary.update({"ticks": daemon.stats.ticks, "summary_error": f"{type(exc).__name__}: {exc}"})
    if code != 0:
        summary["loop_died"] = True
    return summary


def write_summary(path: Path | None, summary: Mapping[str, object]) -> None:
    """Write the summary (atomically) if a path was given; a failure is logged, never raised."""
    if path is None:
        return
    from seod.daemon import write_summary as write

    try:
        write(path, summary)
    except OSError as exc:
        log.error("could not write the summary to %s: %s", path, exc)
