"""seo-plant: the simulated vehicle as its own process — radar out / actuators in over CAN, camera,
LiDAR and ground truth out over Zenoh, in real time. Stops on SIGTERM/SIGINT or after --duration-s.

    # the CAN hub: seod_drivers.can_hub.CanHub (or seo-run) writes DIR/plant.credential (0600)
    SEOD_CAN_CREDENTIAL=DIR/plant.credential seo-plant --scenario straight_2 --can-interface remote \
              --zenoh-listen tls/127.0.0.1:7450 --duration-s 10

Its Zenoh session is mutual TLS with the plant's certificate (`--id`, default: the roster's first
plant; PKI and roster from the config's `security` section or $SEOD_PKI / $SEOD_ROSTER).

Prints one JSON summary line (ticks, commands, frames, errors, final ground truth) when it stops.
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType

from seod_tools import cli

from seod import strict_json
from seod.clock import MonotonicClock
from seod.config import CanConfig, load_config


def parser() -> argparse.ArgumentParser:
    from seod_drivers.zenoh_frames import PLANT_CONFIG

    p = cli.parser("seo-plant", __doc__.split("\n\n")[0])
    cli.add_config(p)
    p.add_argument(
        "--scenario", default=None, help="scenario file or name (default: the config's, else straight_0)"
    )
    p.add_argument("--seed", type=cli.non_negative_int, default=None, help="obstacle seed (default: the scenario's)")
    p.add_argument(
        "--world",
        choices=("sim", "highway-env"),
        default="sim",
        help="sim: the project's simulator (default); highway-env: highway-env stepped at τ (the config's "
        "safety parameters must be its vehicle's: config/highway_env.yaml)",
    )
    p.add_argument("--vehicle", default=None, help="vehicle name in the Zenoh keys (default: the config's)")
    cli.add_tau(p)
    p.add_argument(
        "--can-interface",
        choices=["socketcan", "virtual", "remote"],
        default=None,
        help="default: the config's",
    )
    p.add_argument(
        "--can-channel",
        default=None,
        help="vcan0 or a virtual channel; remote: the hub named by $SEOD_CAN_CREDENTIAL (default: the config's)",
    )
    cli.add_zenoh(p, PLANT_CONFIG)
    p.add_argument(
        "--id", default=None, help="plant id: certificate name (default: the roster's first plant)"
    )
    p.add_argument("--no-zenoh", action="store_true", help="CAN only: no camera, LiDAR or ground truth out")
    cli.add_duration(
        p, "stop after this long (s; default: until SIGTERM or the episode's end with --exit-at-end)"
    )
    p.add_argument(
        "--command-timeout-ms",
        type=cli.positive_float,
        default=200.0,
        help="no actuator command for this long: --until-command takes over (default: 200)",
    )
    p.add_argument(
        "--until-command",
        choices=["autopilot", "coast", "brake"],
        default="autopilot",
        help="who drives before the first command and after a timeout (default: autopilot)",
    )
    p.add_argument("--exit-at-end", action="store_true", help="stop when the episode ends")
    p.add_argument(
        "--radar",
        choices=["seod", "ars408"],
        default=None,
        help="radar protocol: seod (config/seod.dbc) or an emulated Continental ARS 408-21 "
        "(config/ars408.dbc; its options from the config's ars408_radar pipeline); default: the config's",
    )
    p.add_argument(
        "--stop-brake",
        type=cli.positive_float,
        default=0.5,
        help="controlled stop after --command-timeout-ms: this fraction of full braking (default 0.5)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), plant, argv)


def plant(args: argparse.Namespace) -> int:
    from seod_drivers.can_bus import open_bus
    from seod_drivers.zenoh_frames import ZenohFramePublisher
    from seod_sim.plant import Plant
    from seod_sim.scenario import load_scenario
    from seod_sim.worlds import check_config, make_world

    from seod.names import check_name
    from seod.offload.session import ZenohConfigError, node_security, open_session, roster_of

    config = load_config(args.config)
    scenario = load_scenario(args.scenario or config.scenario or "straight_0")
    try:
        vehicle = check_name(args.vehicle or config.vehicle, "--vehicle")
    except ValueError as exc:
        raise cli.UsageError(str(exc)) from None
    security = None
    if not args.no_zenoh:
        roster = roster_of(config)
        plant_id = args.id or (roster.plants[0] if roster.plants else "")
        security = node_security(config, "plant", plant_id, roster)
    can_cfg = CanConfig(
        interface=args.can_interface or config.can.interface,
        channel=args.can_channel or config.can.channel,
        dbc=config.can.dbc,
        secoc=config.can.secoc,
        secoc_keys=config.can.secoc_keys,
        secoc_max_delay_ms=config.can.secoc_max_delay_ms,
    )
    tau_s = (args.tau_ms or config.runtime.tau_ms) / 1000.0
    world = make_world(args.world, scenario, seed=args.seed, tau_s=tau_s)
    check_config(args.world, config, world.scenario)
    try:
        bus = open_bus(can_cfg)
    except Exception as exc:  # python-can raises several kinds (CanError, OSError, ValueError …)
        raise cli.UsageError(f"cannot open CAN {can_cfg.interface}:{can_cfg.channel}: {exc}") from None
    session = None
    publisher = None
    try:
        if not args.no_zenoh:
            try:
                session = open_session(args.zenoh_config, listen=args.zenoh_listen, security=security)
            except ZenohConfigError as exc:
                raise cli.UsageError(str(exc)) from None
            publisher = ZenohFramePublisher(session, vehicle, config.offload.key_prefix)
        from seod_drivers.can_codec import CanCodec
        from seod_sim.plant import radar_protocol, secoc_node

        codec = CanCodec(can_cfg.dbc)
        try:
            radar = radar_protocol(config, args.radar)
            clock = MonotonicClock()
            secoc = secoc_node(config, codec, clock, radar)
        except ValueError as exc:
            raise cli.UsageError(str(exc)) from None
        plant = Plant(
            world,
            bus,
            publisher,
            clock,
            tau_s,
            codec,
            args.command_timeout_ms / 1000.0,
            args.until_command,
            radar,
            secoc,
            min(args.stop_brake, 1.0),
        )

        def stop(signum: int, frame: FrameType | None) -> None:
            plant.stop_event.set()

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)
        print(
            strict_json.dumps(
                {"event": "ready", "scenario": scenario.name, "seed": plant.sim.seed, "world": args.world}
            ),
            flush=True,
        )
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
