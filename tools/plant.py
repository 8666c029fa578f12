"""seo-plant: the simulated vehicle as its own process — radar out / actuators in over CAN, camera,
LiDAR and ground truth out over Zenoh, in real time. Stops on SIGTERM/SIGINT or after --duration-s.

    python -m can_remote -i virtual -c vbus -H 127.0.0.1 -p 54701 &
    seo-plant --scenario straight_2 --can-interface remote --can-channel ws://127.0.0.1:54701/ \
              --zenoh-listen tls/127.0.0.1:7450 --duration-s 10

Its Zenoh session is mutual TLS with the plant's certificate (`--id`, default: the roster's first
plant; PKI and roster from the config's `security` section or $SEOD_PKI / $SEOD_ROSTER).

Prints one JSON summary line (ticks, commands, frames, errors, final ground truth) when it stops.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path
from types import FrameType

from seod import strict_json
from seod.clock import MonotonicClock
from seod.config import DEFAULT_CONFIG, CanConfig, ConfigError, load_config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="seo-plant", description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="vehicle config (name, τ, CAN)")
    parser.add_argument(
        "--scenario", default=None, help="scenario file or name (default: config's, else straight_0)"
    )
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--vehicle", default=None, help="vehicle name in the Zenoh keys (default: config's)")
    parser.add_argument("--tau-ms", type=float, default=None, help="tick period (default: config's τ)")
    parser.add_argument("--can-interface", choices=["socketcan", "virtual", "remote"], default=None)
    parser.add_argument("--can-channel", default=None)
    parser.add_argument("--zenoh-config", type=Path, default=None, help="default: config/zenoh/plant.json5")
    parser.add_argument("--zenoh-listen", default=None, help="endpoint, e.g. tls/127.0.0.1:7450")
    parser.add_argument("--id", default=None, help="plant id: certificate name (default: the roster's first plant)")
    parser.add_argument("--no-zenoh", action="store_true", help="CAN only")
    parser.add_argument("--duration-s", type=float, default=None)
    parser.add_argument("--command-timeout-ms", type=float, default=200.0)
    parser.add_argument("--until-command", choices=["autopilot", "coast", "brake"], default="autopilot")
    parser.add_argument("--exit-at-end", action="store_true", help="stop when the episode ends")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s"
    )

    from seod_drivers.can_bus import open_bus
    from seod_drivers.zenoh_frames import PLANT_CONFIG, ZenohFramePublisher
    from seod_sim.plant import Plant
    from seod_sim.scenario import load_scenario
    from seod_sim.world import Simulator

    from seod.offload.session import ZenohConfigError, node_security, open_session, roster_of

    try:
        config = load_config(args.config)
        scenario = load_scenario(args.scenario or config.scenario or "straight_0")
        security = None
        if not args.no_zenoh:
            roster = roster_of(config)
            plant_id = args.id or (roster.plants[0] if roster.plants else "")
            security = node_security(config, "plant", plant_id, roster)
    except ConfigError as exc:
        print(f"seo-plant: {exc}", file=sys.stderr)
        return 2
    can_cfg = CanConfig(
        interface=args.can_interface or config.can.interface,
        channel=args.can_channel or config.can.channel,
        dbc=config.can.dbc,
    )
    tau_s = (args.tau_ms or config.runtime.tau_ms) / 1000.0
    try:
        bus = open_bus(can_cfg)
    except Exception as exc:  # python-can raises several kinds (CanError, OSError, ValueError …)
        print(f"seo-plant: cannot open CAN {can_cfg.interface}:{can_cfg.channel}: {exc}", file=sys.stderr)
        return 3
    session = None
    publisher = None
    try:
        if not args.no_zenoh:
            listen = [args.zenoh_listen] if args.zenoh_listen else None
            try:
                session = open_session(args.zenoh_config or PLANT_CONFIG, listen=listen, security=security)
            except ZenohConfigError as exc:
                print(f"seo-plant: {exc}", file=sys.stderr)
                return 2
            publisher = ZenohFramePublisher(
                session, args.vehicle or config.vehicle, config.offload.key_prefix
            )
        from seod_drivers.can_codec import CanCodec

        plant = Plant(
            Simulator(scenario, seed=args.seed),
            bus,
            publisher,
            MonotonicClock(),
            tau_s,
            CanCodec(can_cfg.dbc),
            args.command_timeout_ms / 1000.0,
            args.until_command,
        )

        def stop(signum: int, frame: FrameType | None) -> None:
            plant.stop_event.set()

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)
        print(strict_json.dumps({"event": "ready", "scenario": scenario.name, "seed": plant.sim.seed}), flush=True)
        stats = plant.run(args.duration_s, args.exit_at_end)
        t = plant.truth
        summary = {
            "event": "stopped",
            "ticks": stats.ticks,
            "commands": stats.commands,
            "command_timeouts": stats.command_timeouts,
            "radar_scans": stats.radar_scans,
            "can_frames_sent": stats.can_frames_sent,
            "published": stats.published,
            "overruns": stats.overruns,
            "errors": stats.errors,
            "truth": {
                "t": t.timestamp,
                "x_m": t.x_m,
                "y_m": t.y_m,
                "speed_mps": t.speed_mps,
                "collided": t.collided,
                "off_road": t.off_road,
                "finished": t.finished,
            },
        }
        print(strict_json.dumps(summary), flush=True)
    finally:
        if publisher is not None:
            publisher.close()
        if session is not None:
            session.close()
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
