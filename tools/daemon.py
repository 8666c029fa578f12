"""seod: the SEO runtime daemon — Algorithm 1 every τ against the configured drivers, in real time."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from pathlib import Path
from typing import Any

from seod.clock import MonotonicClock
from seod.config import DEFAULT_CONFIG, ConfigError, load_config
from seod.daemon import Seod, format_summary, now_id, write_summary
from seod.drivers import DriverError
from seod.runtime import build_drivers, build_loop, zenoh_offload_factory
from seod.service import ServiceNotifier, SignalFlags
from seod.telemetry import NullTelemetry, RerunTelemetry, Telemetry

log = logging.getLogger("seod")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="seod", description=__doc__)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="vehicle config (YAML)")
    parser.add_argument(
        "--duration-s",
        type=float,
        default=None,
        help="stop after this long (default: run until the plant ends the drive or SIGTERM)",
    )
    parser.add_argument("--rrd", type=Path, default=None, help="write a Rerun recording here")
    parser.add_argument("--summary-json", type=Path, default=None, help="write the run summary here at exit")
    parser.add_argument(
        "--no-offload", action="store_true", help="do not connect to seo-edge: offload models are gated"
    )
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"seod: {exc}", file=sys.stderr)
        return 2

    clock = MonotonicClock()
    with contextlib.ExitStack() as stack:
        offload_factory = None
        wants_offload = any(p.optimization == "offload" for p in config.optimizable)
        if wants_offload and not args.no_offload and config.offload.zenoh is not None:
            from seod.offload.session import ZenohConfigError, node_security, open_session

            try:
                security = node_security(config, "vehicle", config.vehicle)
                session = open_session(config.offload.zenoh, security=security)
            except (ConfigError, ZenohConfigError) as exc:
                print(f"seod: {exc}", file=sys.stderr)
                return 2
            stack.callback(session.close)
            offload_factory = zenoh_offload_factory(config, clock, session)
        loop = build_loop(config, clock, offload_factory=offload_factory)
        if loop.offload is not None and hasattr(loop.offload, "close"):
            stack.callback(loop.offload.close)
        try:
            drivers = build_drivers(config, clock)
        except DriverError as exc:
            print(f"seod: {exc}", file=sys.stderr)
            return 3
        rrd = args.rrd or config.telemetry.rrd
        telemetry: Telemetry = (
            RerunTelemetry(rrd, recording_id=f"{config.vehicle}-{now_id()}") if rrd else NullTelemetry()
        )
        flags = SignalFlags().install()
        daemon = Seod.from_drivers(loop, drivers, clock, telemetry=telemetry, notifier=ServiceNotifier())
        log.info(
            "seod %s: τ = %g ms, %d optimizable models, offloading %s",
            config.vehicle,
            config.runtime.tau_ms,
            len(config.optimizable),
            "on" if offload_factory else "off",
        )
        try:
            daemon.run(duration_s=args.duration_s, flags=flags)
        finally:
            summary: dict[str, Any] = daemon.summary()
            if loop.offload is not None and hasattr(loop.offload, "counters"):
                summary["offload_client"] = loop.offload.counters()
            daemon.close()
            if args.summary_json:
                write_summary(args.summary_json, summary)
        print(format_summary(summary))
        if rrd:
            print(f"Rerun recording: {rrd}  (view: rerun {rrd})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
