"""seo-replay: run a recorded drive through seod in lock-step on a virtual clock (open loop).

    seo-replay DIR [--config F] [--out decisions.jsonl] [--ref reference.jsonl]

The recorded radar (decoded from can.log) and camera/LiDAR frames (sensors.mcap) feed the daemon's
own loop — the `Seod` class with replay drivers and a VirtualClock — and every tick's decisions are
written to a decision log. With --ref the log is compared with a reference, ignoring timing fields
(like openpilot's process replay); any difference is printed and the exit code is 1. Offloading runs
on the virtual edge (seeded channel model), so a replay is deterministic.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

from seod_drivers.recording import RecordingReader

from seod.clock import VirtualClock
from seod.config import DEFAULT_CONFIG, Config, ConfigError, DriverRef, load_config
from seod.daemon import Seod
from seod.decisions import DecisionLogTelemetry, compare, read_decisions
from seod.drivers import ActuatorCommand, DriverStatus, register
from seod.energy import EnergyLedger
from seod.offload.virtual_edge import VirtualEdge
from seod.runtime import build_drivers, build_loop

log = logging.getLogger("seo-replay")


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


register("replay_commands", lambda _context: CommandLog())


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


def replay(recording: Path, out: Path, config_path: Path = DEFAULT_CONFIG) -> dict[str, object]:
    """Replay `recording`, writing the decision log to `out`; returns the run summary."""
    reader = RecordingReader(recording)
    frames = reader.read("radar").frames
    if not frames:
        raise ValueError(f"{recording}: no radar scans to replay")
    duration = frames[-1][0] - frames[0][0]
    config = replay_config(load_config(config_path), recording)
    clock = VirtualClock()

    def edge(ledger: EnergyLedger, detectors: dict[str, object]) -> VirtualEdge:
        return VirtualEdge(config, clock, detectors, ledger)  # type: ignore[arg-type]

    loop = build_loop(config, clock, offload_factory=edge)
    drivers = build_drivers(config, clock)
    telemetry = DecisionLogTelemetry(out, {"recording": recording.name, "config": config_path.name})
    daemon = Seod.from_drivers(loop, drivers, clock, telemetry=telemetry)
    try:
        daemon.run(duration_s=duration)
        summary = daemon.summary()
        sources = [drivers.radar, *drivers.sources.values(), drivers.ground_truth]
        damage = {s.status().detail for s in sources if s is not None and "damaged_log" in s.status().errors}
    finally:
        daemon.close()
    if damage:
        summary["damage"] = sorted(damage)
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="seo-replay", description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path, help="a recording directory (seo-record --out)")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--out", type=Path, default=None, help="decision log (default: DIR/decisions.jsonl)")
    parser.add_argument("--ref", type=Path, default=None, help="reference decision log to compare with")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s %(levelname)s %(message)s")
    out = args.out or args.recording / "decisions.jsonl"
    try:
        summary = replay(args.recording, out, args.config)
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        print(f"seo-replay: {exc}", file=sys.stderr)
        return 2
    for problem in summary.get("damage", []):  # type: ignore[attr-defined]
        print(f"seo-replay: damaged recording, replayed up to it: {problem}", file=sys.stderr)
    print(
        f"replayed {summary['ticks']} ticks, combined gain {summary['gain']['combined']:.1%}; decisions: {out}"
    )  # type: ignore[index]
    if args.ref is None:
        return 0
    _, got = read_decisions(out)
    _, expected = read_decisions(args.ref)
    differences = list(compare(got, expected))
    for d in differences[:50]:
        print(f"DIFF {d}")
    if differences:
        print(f"seo-replay: {len(differences)} differences from {args.ref}", file=sys.stderr)
        return 1
    print(f"identical to {args.ref} (timing fields ignored)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
