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
import re
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from seod.service import SignalFlags

log = logging.getLogger("seod")

CLOSE_TIMEOUT_S = 3.0  # below the unit's TimeoutStopSec=5s: the summary is out long before SIGKILL
RUN_DIR_PATTERN = re.compile(r"^\d{8}T\d{6}Z-\d+$")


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


def close_within(steps: list[tuple[str, Callable[[], Any]]], timeout_s: float) -> str | None:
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


def parser() -> argparse.ArgumentParser:
    from seod_tools import cli

    p = cli.parser("seod", __doc__.split("\n\n")[0])
    p.add_argument(
        "--config",
        type=cli.existing_file,
        default=None,
        help="vehicle config (YAML; default: the shipped one)",
    )
    cli.add_duration(p, "stop after this long (s; default: run until the plant ends the drive or SIGTERM)")
    p.add_argument("--rrd", type=Path, default=None, help="write a Rerun recording here")
    p.add_argument("--summary-json", type=Path, default=None, help="write the run summary here at exit")
    p.add_argument(
        "--runs-dir",
        type=Path,
        default=None,
        help="one directory per run here (run.rrd, summary.json; `latest` links the newest)",
    )
    p.add_argument(
        "--keep-runs",
        type=cli.positive_int,
        default=20,
        help="with --runs-dir: keep the newest N runs (default 20)",
    )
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
    config: Any,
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
    closers: list[tuple[str, Callable[[], Any]]] = []
    phase = "imports"

    def step(name: str) -> None:
        nonlocal phase
        if flags.stop.is_set():
            raise StartupInterrupted(phase)
        phase = name

    daemon: Any = None
    loop: Any = None
    try:
        from seod.clock import MonotonicClock
        from seod.config import ConfigError
        from seod.daemon import Seod
        from seod.drivers import DriverError
        from seod.runtime import build_drivers, build_loop, zenoh_offload_factory
        from seod.service import ServiceNotifier

        clock = MonotonicClock()
        offload_factory = None
        wants_offload = any(p.optimization == "offload" for p in config.optimizable)
        if wants_offload and not args.no_offload and config.offload.zenoh is not None:
            step("opening the Zenoh session")
            from seod.offload.session import ZenohConfigError, node_security, open_session

            try:
                security = node_security(config, "vehicle", config.vehicle)
                session = open_session(config.offload.zenoh, security=security)
            except (ConfigError, ZenohConfigError) as exc:
                _startup_failed(telemetry, closers, exc)
            closers.append(("the Zenoh session", session.close))
            offload_factory = zenoh_offload_factory(config, clock, session)
        step("loading the models and the table")
        from seod.inference import InferenceError
        from seod.safety.table import LutError

        try:
            loop = build_loop(config, clock, offload_factory=offload_factory)
        except (InferenceError, LutError) as exc:  # a model file or a table that does not fit the config
            _startup_failed(telemetry, closers, exc)
        if loop.offload is not None and hasattr(loop.offload, "close"):
            closers.insert(0, ("the offload client", loop.offload.close))
        step("starting the drivers")
        try:
            drivers = build_drivers(config, clock)
        except (DriverError, ConfigError) as exc:  # ConfigError: a driver option that does not fit
            _startup_failed(telemetry, closers, exc)
        if drivers.road is None and drivers.ground_truth is not None:
            from seod_sim.drivers import scenario_road  # a simulated world run by a separate plant

            drivers.road = scenario_road(config)
        step("starting the loop")
        daemon = Seod.from_drivers(loop, drivers, clock, telemetry=telemetry, notifier=ServiceNotifier())
    except StartupInterrupted as stop:
        log.warning("stop signal during start-up (%s): exiting cleanly", stop)
        telemetry.event(0, f"stopped during start-up ({stop})")
        summary = {
            "run": this_run,
            "vehicle": config.vehicle,
            "ticks": 0,
            "stopped_during_startup": str(stop),
        }
        _write(summary_path, summary)
        _close(telemetry, closers)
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
            duration_s=args.duration_s, flags=flags, realtime=Realtime() if args.realtime == "auto" else None
        )
    except Exception:  # the loop itself died: the evidence still goes out, and systemd restarts us
        log.exception("the loop died at tick %d", daemon.stats.ticks)
        code = 1
    summary = _summary(daemon, loop, this_run, code)
    _write(summary_path, summary)  # first: whatever happens while closing, the summary is out
    stuck = _close(daemon, closers)
    if stuck is not None:
        summary["close_timed_out"] = stuck
        _write(summary_path, summary)
        logging.shutdown()
        os._exit(code)  # a hung close (a Zenoh thread, a bus) must not keep the process past TimeoutStopSec
    if "energy_j" in summary:
        from seod.daemon import format_summary

        print(format_summary(summary))
    if rrd:
        print(f"Rerun recording: {rrd}  (view: rerun {rrd})")
    return code


def _startup_failed(telemetry: Any, closers: list[tuple[str, Callable[[], Any]]], exc: Exception) -> NoReturn:
    """A user's mistake found at start-up (a Zenoh file, a model, a table, a bus): recorded in the
    recording's events, everything opened so far closed, then one line and exit 2 (seod_tools.cli)."""
    from seod_tools import cli

    telemetry.event(0, f"start-up failed: {exc}")
    _close(telemetry, closers)
    raise cli.UsageError(str(exc)) from None


def _summary(daemon: Any, loop: Any, this_run: str, code: int) -> dict[str, Any]:
    summary: dict[str, Any] = {"run": this_run}
    try:
        summary.update(daemon.summary())
        if loop.offload is not None and hasattr(loop.offload, "counters"):
            summary["offload_client"] = loop.offload.counters()
    except Exception as exc:  # a summary with less in it beats none
        log.exception("building the summary failed")
        summary.update({"ticks": daemon.stats.ticks, "summary_error": f"{type(exc).__name__}: {exc}"})
    if code != 0:
        summary["loop_died"] = True
    return summary


def _write(path: Path | None, summary: dict[str, Any]) -> None:
    if path is None:
        return
    from seod.daemon import write_summary

    try:
        write_summary(path, summary)
    except OSError as exc:
        log.error("could not write the summary to %s: %s", path, exc)


def _close(first: Any, closers: list[tuple[str, Callable[[], Any]]]) -> str | None:
    stuck = close_within([("the daemon", first.close), *closers], CLOSE_TIMEOUT_S)
    if stuck is not None:
        log.error("closing %s did not finish within %.0f s: exiting anyway", stuck, CLOSE_TIMEOUT_S)
    return stuck


if __name__ == "__main__":
    raise SystemExit(main())
