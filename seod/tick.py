"""One tick of Algorithm 1, the single sequence every caller runs (no I/O).

`run_tick` — state_update, controls_update, send the command, optimize_update — is used by the daemon
(`Seod.step`, real drivers, real or virtual clock) and by every simulated drive
(`seod_experiments.closed_loop`: evaluation, DAgger training, tests).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from seod.drivers import ActuatorCommand, Frame, RadarScan
from seod.loop import SeoLoop
from seod.records import TickRecord
from seod.scheduler import TickPlan


def run_tick(
    loop: SeoLoop,
    radar: RadarScan | None,
    frames: Mapping[str, Frame],
    send: Callable[[ActuatorCommand], None],
    *,
    critical_fault: bool = False,
) -> tuple[TickPlan, TickRecord]:
    """One iteration of Algorithm 1: x ← radar; u' ← Ψ(π(Θ)) sent at once; then the window logic."""
    loop.state_update(radar, frames, critical_fault=critical_fault)
    send(loop.controls_update())
    return loop.optimize_update()
