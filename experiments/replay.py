"""Replay: a recorded drive through seod in lock-step on a virtual clock (open loop).

The recorded radar (decoded from can.log) and camera/LiDAR frames (sensors.mcap) feed the daemon's
own loop — the `Seod` class with replay drivers and a VirtualClock, so every tick runs
`seod.tick.run_tick` like the daemon does — and every tick's decisions are written to a
decision log (`seod_experiments.decisions`). Offloading runs on the virtual edge (seeded channel model), so a
replay is deterministic. The actuator sink keeps seod's commands and drives nothing.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from seod_drivers.recording import RecordingReader
from seod_experiments.decisions import DecisionLogTelemetry
from seod_experiments.virtual_edge import VirtualEdge

from seod.clock import VirtualClock
from seod.config import Config, DriverRef, load_config
from seod.daemon import Seod
from seod.detectors import OnnxDetector
from seod.drivers import (
    ActuatorCommand,
    DriverContext,
    DriverKind,
    DriverSpec,
    DriverStatus,
    NoOptions,
    register,
)
from seod.energy import EnergyLedger
from seod.runtime import build_drivers, build_loop


class CommandLog:
    """The actuator sink of an open-loop replay: keeps seod's commands, drives nothing."""

    def __init__(self) -> None:
        self.commands: list[ActuatorCommand] = []

    def send(self, command: ActuatorCommand) -> None:
        self.commands.append(command)

    def status(self) -> DriverStatus:
        return DriverStatus(stale=False)

    def close(self) -> None:
        pass


def _command_log(_context: DriverContext, _options: NoOptions) -> CommandLog:
    return CommandLog()


register("replay_commands", DriverSpec(DriverKind.MEMORY, NoOptions, _command_log))


def replay_config(base: Config, recording: Path) -> Config:
    """`base` with every sensor read from the recording."""
    options = {"recording": str(recording.resolve()), "pace": "recorded"}
    pipelines = [
        dataclasses.replace(p, driver=f"replay_{p.name}", driver_options=options) for p in base.pipelines
    ]
    return base.replace(
        pipelines=pipelines,
        actuator=DriverRef("replay_commands"),
        ground_truth=DriverRef("replay_truth", options),
    )


def replay(recording: Path, out: Path, config: Config | Path | str) -> dict[str, Any]:
    """Replay `recording`, writing the decision log to `out`; returns the run summary (with "damage"
    listing where a damaged recording stopped)."""
    base = config if isinstance(config, Config) else load_config(config)
    reader = RecordingReader(recording)
    _check_world(reader, base)
    frames = reader.read("radar").frames
    if not frames:
        raise ValueError(f"{recording}: no radar scans to replay")
    duration = frames[-1][0] - frames[0][0]
    replayed = replay_config(base, recording)
    clock = VirtualClock()

    def edge(ledger: EnergyLedger, detectors: Mapping[str, OnnxDetector]) -> VirtualEdge:
        return VirtualEdge(replayed, clock, detectors, ledger)

    loop = build_loop(replayed, clock, offload_factory=edge)
    drivers = build_drivers(replayed, clock)
    telemetry = DecisionLogTelemetry(out, {"recording": recording.name, "config": base.source.name})
    daemon = Seod.from_drivers(loop, drivers, clock, telemetry=telemetry)
    try:
        daemon.run(duration_s=duration)
        summary = daemon.summary()
        sources = [drivers.radar, *drivers.sources.values(), drivers.ground_truth]
        damage = {s.status().detail for s in sources if s is not None and "damaged_log" in s.status().errors}
    finally:
        daemon.close()
    if damage:
        summary["damage"] = sorted(str(d) for d in damage)
    return summary


def _check_world(reader: RecordingReader, config: Config) -> None:
    """A drive recorded in highway-env replays only with a config of its vehicle (ConfigError)."""
    from seod_drivers.recording import RecordingError

    try:
        meta = reader.meta()
    except RecordingError:  # missing or damaged: seo-replay names it (exit 3); the drive replays as sim
        meta = {}
    world = str(meta.get("world", "sim"))
    if world != "sim":
        from seod_sim.worlds import check_config

        check_config(world, config)
