"""seod: the SEO runtime daemon — Algorithm 1 every τ against the configured drivers, in real time.

Nothing is lost on a stop: the signal handlers are installed before anything slow (the heavy imports
included), a SIGTERM during start-up ends it cleanly at the next step with a summary; at the end the
summary is written first, then the rest (Rerun recording, drivers, offload client, Zenoh session) is
closed within CLOSE_TIMEOUT_S, so a close that hangs cannot take the summary with it. With
`--runs-dir` every run gets its own directory (recording and summary), the oldest pruned beyond
`--keep-runs`: a restart never overwrites the evidence of the run before it.
"""

from __future__ import annotations

# Only the standard library and the signal flags before main() has installed the handlers: numpy,
# onnxruntime, rerun and zenoh take a second to import, and a SIGTERM in that second used to kill seod
# with exit 143 and nothing written.
import argparse
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING

from seod_tools.startup import (
    Startup,
    StartupInterrupted,
    prepare_run_dir,
    run_id,
    run_summary,
    write_summary,
)

from seod.service import SignalFlags

if TYPE_CHECKING:
    from seod.config import Config
    from seod.runtime import OffloadFactory

log = logging.getLogger("seod")


def parser() -> argparse.ArgumentParser:
    from seod_tools import cli

    p = cli.parser("seod", __doc__.split("\n\n")[0])
    p.add_argument(
        "--config",
        type=cli.config_file,
        default=None,
        help="vehicle config: a YAML file or shipped:NAME (default: shipped:default.yaml)",
    )
    cli.add_duration(p, "stop after this long (s; default: run until the plant ends the drive or SIGTERM)")
    p.add_argument(
        "--rrd", type=Path, default=None, help="write a Rerun recording here (default: the config's telemetry.rrd, or none)"
    )
    p.add_argument(
        "--summary-json", type=Path, default=None, help="write the run summary here at exit (default: none)"
    )
    p.add_argument(
        "--runs-dir",
        type=Path,
        default=None,
        help="one directory per run here (run.rrd, summary.json; `latest` links the newest; default: none)",
    )
    p.add_argument(
        "--keep-runs",
        type=cli.positive_int,
        default=20,
        help="with --runs-dir: keep the newest N runs (default 20)",
    )
    cli.add_force(p, "replace an existing --rrd / --summary-json file")
    p.add_argument(
        "--no-offload", action="store_true", help="do not connect to seo-edge: offload models are gated"
    )
    p.add_argument(
        "--realtime",
        choices=("auto", "off"),
        default=os.environ.get("SEOD_REALTIME", "auto"),
        help="auto: SCHED_FIFO for the loop thread, mlockall, gc frozen, each when permitted (default; "
        "env SEOD_REALTIME); off: none of them",
    )
    p.add_argument(
        "--start-gate",
        action="store_true",
        help="after start-up (READY), hold the first tick until SIGUSR1: seo-fleet starts its vehicles' "
        "drives together",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    flags = SignalFlags().install()  # first: before any slow start-up step
    from seod_tools import cli

    return cli.run(parser(), lambda args: _start(args, flags), argv)


def _start(args: argparse.Namespace, flags: SignalFlags) -> int:
    from seod_tools import cli

    from seod.config import DEFAULT_CONFIG, load_config

    if args.runs_dir is not None and (args.rrd is not None or args.summary_json is not None):
        raise cli.UsageError("--runs-dir names the recording and summary itself; drop --rrd/--summary-json")
    config = load_config(args.config or DEFAULT_CONFIG)
    rrd, summary_path = args.rrd or config.telemetry.rrd, args.summary_json
    cli.refuse_existing(rrd, args.force, "--rrd")
    cli.refuse_existing(summary_path, args.force, "--summary-json")
    this_run = run_id()
    if args.runs_dir is not None:
        try:
            run_dir = prepare_run_dir(args.runs_dir, args.keep_runs, this_run)
        except OSError as exc:
            raise cli.UsageError(f"--runs-dir {args.runs_dir}: {exc.strerror or exc}") from None
        rrd, summary_path = run_dir / "run.rrd", run_dir / "summary.json"
    return _run(args, config, flags, rrd, summary_path, this_run)


def _run(
    args: argparse.Namespace,
    config: Config,
    flags: SignalFlags,
    rrd: Path | None,
    summary_path: Path | None,
    this_run: str,
) -> int:
    from seod.adapters.telemetry import RerunTelemetry
    from seod.records import NullTelemetry, Telemetry

    if rrd:
        # Rerun converts line strips (the road, the scene) through numpy.ma, which numpy imports lazily:
        # ~20 ms on the first tick that logs a scene, an overrun of tick 1 in every run. Import it now.
        import numpy.ma  # noqa: F401

    # The recording first, so that even a start-up cut short leaves one (with the reason in `events`).
    telemetry: Telemetry = (
        RerunTelemetry(rrd, recording_id=f"{config.vehicle}-{this_run}") if rrd else NullTelemetry()
    )
    startup = Startup(flags, telemetry)
    try:
        from seod.clock import MonotonicClock
        from seod.config import ConfigError
        from seod.daemon import Seod
        from seod.drivers import DriverError
        from seod.runtime import build_drivers, build_loop, zenoh_offload_factory
        from seod.service import ServiceNotifier

        clock = MonotonicClock()
        offload_factory: OffloadFactory | None = None
        wants_offload = any(p.optimization == "offload" for p in config.optimizable)
        if wants_offload and not args.no_offload and config.offload.zenoh is not None:
            startup.step("opening the Zenoh session")
            from seod.offload.session import ZenohConfigError, node_security, open_session

            try:
                security = node_security(config, "vehicle", config.vehicle)
                session = open_session(
                    config.offload.zenoh,
                    connect=config.offload.connect,
                    security=security,
                    remote=config.security.remote_endpoints,
                )
            except (ConfigError, ZenohConfigError) as exc:
                startup.failed(exc)
            startup.opened("the Zenoh session", session.close)
            offload_factory = zenoh_offload_factory(config, clock, session)
        startup.step("loading the models and the table")
        from seod.inference import InferenceError
        from seod.safety.table import LutError

        try:
            loop = build_loop(config, clock, offload_factory=offload_factory)
        except (InferenceError, LutError) as exc:  # a model file or a table that does not fit the config
            startup.failed(exc)
        close_offload = getattr(loop.offload, "close", None)
        if callable(close_offload):
            startup.opened("the offload client", close_offload, first=True)
        startup.step("starting the drivers")
        try:
            drivers = build_drivers(config, clock)
        except (DriverError, ConfigError) as exc:  # ConfigError: a driver option that does not fit
            startup.failed(exc)
        if drivers.road is None and drivers.ground_truth is not None:
            from seod_sim.drivers import scenario_road  # a simulated world run by a separate plant

            drivers.road = scenario_road(config)
        startup.step("starting the loop")
        daemon = Seod.from_drivers(loop, drivers, clock, telemetry=telemetry, notifier=ServiceNotifier())
    except StartupInterrupted as stop:
        log.warning("stop signal during start-up (%s): exiting cleanly", stop)
        telemetry.event(0, f"stopped during start-up ({stop})")
        write_summary(
            summary_path,
            {"run": this_run, "vehicle": config.vehicle, "ticks": 0, "stopped_during_startup": str(stop)},
        )
        startup.close(telemetry)
        print(f"seod: stopped during start-up ({stop})")
        return 0

    log.info(
        "seod %s (run %s): τ = %g ms, %d optimizable models, offloading %s",
        config.vehicle,
        this_run,
        config.runtime.tau_ms,
        len(config.optimizable),
        "on" if offload_factory else "off",
    )
    code = 0
    try:
        from seod.realtime import Realtime

        daemon.run(
            duration_s=args.duration_s,
            flags=flags,
            realtime=Realtime() if args.realtime == "auto" else None,
            start_gate=args.start_gate,
        )
    except Exception:  # the loop itself died: the evidence still goes out, and systemd restarts us
        log.exception("the loop died at tick %d", daemon.stats.ticks)
        code = 1
    summary = run_summary(daemon, loop, this_run, code)
    write_summary(summary_path, summary)  # first: whatever happens while closing, the summary is out
    stuck = startup.close(daemon)
    if stuck is not None:
        summary["close_timed_out"] = stuck
        write_summary(summary_path, summary)
        logging.shutdown()
        os._exit(code)  # a hung close (a Zenoh thread, a bus) must not keep the process past TimeoutStopSec
    if "energy_j" in summary:
        from seod.daemon import format_summary

        print(format_summary(summary))
    if rrd:
        print(f"Rerun recording: {rrd}  (view: rerun {rrd})")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
