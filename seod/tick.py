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
    whole_tick: bool = True,
) -> tuple[TickPlan, TickRecord]:
    """One iteration of Algorithm 1: x ← radar; u' ← Ψ(π(Θ)) sent at once; then the window logic.

    Each part is a lap of the loop's phase timer (seod.phases). `whole_tick`: this call is the whole
    tick (the timer starts here and `end_tick` charges the runtime's CPU time); the daemon passes False
    and times its drivers and telemetry around it."""
    phases = loop.phases
    if whole_tick:
        phases.start()
    else:
        phases.lap("drivers")
    loop.state_update(radar, frames, critical_fault=critical_fault)
    phases.lap("sense")
    command = loop.controls_update()
    phases.lap("control")
    send(command)
    phases.lap("actuate")
    result = loop.optimize_update()
    if whole_tick:
        loop.end_tick()
    return result
