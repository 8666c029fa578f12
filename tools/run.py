"""seo-run: the main job — one 100 m drive in real time across processes, on loopback only.

Every Zenoh link is mutual TLS: on first use a development PKI is created where the config's
`security.pki` points (out/pki/ in the current directory for the shipped config; $SEOD_PKI overrides), with
the identities this run uses (vehicle, edge, plant; seod.pki). Starts, in order: the CAN hub (when the config's CAN interface is `remote`:
seod_drivers.can_hub, on an AF_UNIX socket in this run's private directory or a loopback port it picks
at start-up, with fresh keys; seod and seo-plant each get their own role's 0600 credential file, named
in $SEOD_CAN_CREDENTIAL, and nobody else gets one), `seo-edge` (when a pipeline offloads), `seod` — and
waits for its sd_notify READY on a private socket, exactly as systemd would — then `seo-plant`, the
simulated vehicle. The plant ends the drive (end of road, or its --duration-s counted from its own
start); seod, stopped then by SIGTERM if the plant's last frame did not stop it, writes OUT/run.rrd and
OUT/summary.json and seo-run prints the summary. Any child that fails to start or dies before the drive ends stops the run: exit 1,
naming it and its log. Every process started here is stopped at the end, on error and on Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from seod_drivers.can_hub import CanHub, HubError
from seod_drivers.can_hub_protocol import CREDENTIAL_ENV
from seod_tools import cli
from seod_tools.startup import CLOSE_TIMEOUT_S
from seod_tools.supervise import Supervisor, bin_path

from seod import pki
from seod.config import Config, load_config
from seod.daemon import format_summary
from seod.drivers import DriverKind, is_kind
from seod.offload.session import ZenohConfigError, load_zenoh_config, node_security, pki_dir, roster_of

SEOD_CLOSE_S = 10.0 + CLOSE_TIMEOUT_S  # a stopping seod's last tick, summary and close
PLANT_GRACE_S = 30.0  # beyond the plant's --duration-s: its start-up and its stop, on a slow machine


def plant_endpoint(config: Config) -> str | None:
    """Where seo-plant must listen: the endpoint the Zenoh frame drivers connect to."""
    for p in config.pipelines:
        if is_kind(p.driver, DriverKind.ZENOH) and "connect" in p.driver_options:
            return str(p.driver_options["connect"])
    return None


def edge_endpoints(config: Config) -> list[str]:
    """Where seo-edge must listen: the endpoints the vehicle's offload session connects to."""
    if config.offload.zenoh is None:
        return []
    zconf = load_zenoh_config(config.offload.zenoh, security=node_security(config, "vehicle", config.vehicle))
    endpoints = json.loads(zconf.get_json("connect/endpoints")) or []
    return [str(e) for e in endpoints] if isinstance(endpoints, list) else []


def hub_dbcs(config: Config) -> list[Path] | Path | None:
    """The DBCs the hub learns who sends what from: seod's, plus the ARS 408's when the radar is one."""
    if any(p.driver == "ars408_radar" for p in config.pipelines):
        from seod_drivers.ars408_codec import default_dbc

        from seod import resources

        return [config.can.dbc or resources.dbc(), Path(default_dbc())]
    return config.can.dbc


def ensure_dev_pki(config: Config) -> None:
    """A development PKI where the config points, on first use: the CA and the identities this run
    uses (the vehicle, its edge, the plant; no router)."""
    directory = pki_dir(config)
    roster = roster_of(config)
    nodes: dict[str, pki.Role] = {config.vehicle: "vehicle", config.offload.edge_id: "edge"}
    if roster.plants:
        nodes[roster.plants[0]] = "plant"
    issued = pki.ensure(directory, nodes)
    if issued:
        print(f"seo-run: development PKI in {directory}: issued {', '.join(issued)} (keys 0600)")
    if config.can.secoc:  # SecOC pair keys beside it (seo-pki secoc)
        from seod_drivers.secoc_keys import provision

        created = provision(directory, config.can.dbc, config.can.secoc_keys)
        if created:
            print(f"seo-run: SecOC keys: created {', '.join(created)} (0600)")


def wait_ready(sock: socket.socket, problem: Callable[[], str | None], timeout_s: float) -> None:
    """Wait for READY=1 from the daemon on its NOTIFY_SOCKET; RuntimeError when `problem()` names one."""
    deadline = time.monotonic() + timeout_s
    sock.settimeout(0.2)
    while time.monotonic() < deadline:
        reason = problem()
        if reason is not None:
            raise RuntimeError(reason)
        try:
            message = sock.recv(4096).decode(errors="replace")
        except TimeoutError:
            continue
        if "READY=1" in message.splitlines():
            return
    raise TimeoutError(f"seod did not report READY within {timeout_s:g} s")


def said_stopping(sock: socket.socket) -> bool:
    """Drain seod's non-blocking NOTIFY_SOCKET (a full queue would drop its next message); whether
    one of the messages was STOPPING=1."""
    seen = False
    try:
        while True:
            seen |= "STOPPING=1" in sock.recv(4096).decode(errors="replace").splitlines()
    except BlockingIOError:
        return seen


def stopping_within(sock: socket.socket, daemon: subprocess.Popen[bytes], timeout_s: float) -> bool:
    """Whether seod says STOPPING=1 (or exits) within `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and daemon.poll() is None:
        if said_stopping(sock):
            return True
        time.sleep(0.02)
    return daemon.poll() is not None


def child_error(log_path: Path) -> str | None:
    """The last `PROG: error: …` line a child wrote to its log (the cause of its exit), if any."""
    try:
        lines = log_path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return None
    errors = [line.split(": error: ", 1)[1] for line in lines if ": error: " in line]
    return errors[-1] if errors else None


def start_failure(exc: Exception, death: tuple[str, int] | None, logs: Path) -> Exception:
    """Why the main job could not start, with the dead child's own error line (issue 20: `[Errno 97]`
    for SocketCAN without vcan0); exit 2 when the child's was (a config, a bus it cannot open)."""
    if death is None:
        return cli.JobFailed(f"{exc}; see {logs / 'seod.log'}" if "see " not in str(exc) else str(exc))
    name, code = death
    log_path = logs / f"{name}.log"
    cause = child_error(log_path)
    message = f"{name} exited with code {code}: {cause} (see {log_path})" if cause else str(exc)
    return cli.UsageError(message) if code == cli.EXIT_USAGE else cli.JobFailed(message)


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-run", __doc__.split("\n\n")[0])
    cli.add_config(p)
    p.add_argument(
        "--out", type=Path, default=Path("out"), help="run.rrd, summary.json and logs/ (default: out)"
    )
    cli.add_duration(p, "the plant's safety net for the drive, from its start (s; default 40)")
    p.set_defaults(duration_s=40.0)
    p.add_argument(
        "--seed", type=cli.non_negative_int, default=None, help="scenario seed for the plant (default: the scenario's)"
    )
    p.add_argument(
        "--world",
        choices=("sim", "highway-env"),
        default="sim",
        help="the plant's world: sim or highway-env, with --config config/highway_env.yaml (default: sim)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), run_main_job, argv)


def run_main_job(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
        if args.world != "sim":  # refuse a config of another vehicle before anything starts
            from seod_sim.scenario import load_scenario
            from seod_sim.worlds import check_config

            check_config(args.world, config, load_scenario(config.scenario or "straight_0"))
        ensure_dev_pki(config)
        edge_listen = edge_endpoints(config)
    except (ZenohConfigError, pki.PkiError) as exc:
        raise cli.UsageError(str(exc)) from None
    args.out.mkdir(parents=True, exist_ok=True)
    rrd, summary = args.out / "run.rrd", args.out / "summary.json"
    for stale in (rrd, summary):
        stale.unlink(missing_ok=True)
    config_arg = ["--config", str(args.config)]
    interrupted = False
    failure: str | None = None
    logs = args.out / "logs"

    def on_sigint(_signum: int, _frame: object) -> None:
        nonlocal interrupted
        interrupted = True

    previous = signal.signal(signal.SIGINT, on_sigint)
    with Supervisor(log_dir=logs, withhold=[CREDENTIAL_ENV]) as group, tempfile.TemporaryDirectory() as tmp:

        def child_failure(skip: tuple[str, ...] = ()) -> str | None:
            """A child that died (seo-plant may end the drive with 0), by name and log."""
            death = group.first_death(skip=skip, may_finish=["seo-plant"])
            return (
                None
                if death is None
                else f"{death[0]} exited with code {death[1]}; see {logs / (death[0] + '.log')}"
            )

        try:
            can_env: dict[str, dict[str, str]] = {"seod": {}, "plant": {}}
            if config.can.interface == "remote":
                # Fresh keys every run; each role gets its own credential file, the edge gets none.
                logs.mkdir(parents=True, exist_ok=True)
                hub_dir = Path(tmp) / "can"
                hub_dir.mkdir(mode=0o700)
                hub = CanHub(
                    config.can.channel,
                    ("seod", "plant"),
                    hub_dir,
                    hub_dbcs(config),
                    log_path=logs / "can-hub.log",
                )
                try:
                    hub.start()
                except HubError as exc:
                    raise cli.JobFailed(f"{exc}; see {logs / 'can-hub.log'}") from None
                assert hub.process is not None
                group.adopt("can-hub", hub.process)
                can_env = {role: hub.env(role) for role in can_env}
            if any(p.optimization == "offload" for p in config.optimizable):
                listen = [a for e in edge_listen for a in ("--zenoh-listen", e)]
                group.start("seo-edge", [bin_path("seo-edge"), *config_arg, *listen])
            notify_path = os.path.join(tmp, "notify.sock")
            notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            notify.bind(notify_path)
            seod = group.start(
                "seod",
                [bin_path("seod"), *config_arg, "--rrd", str(rrd), "--summary-json", str(summary), "--force"],
                env={"NOTIFY_SOCKET": notify_path, "WATCHDOG_USEC": "2000000", **can_env["seod"]},
            )  # fmt: skip
            try:
                wait_ready(notify, child_failure, timeout_s=60.0)
            except (RuntimeError, TimeoutError) as exc:  # a child died or seod hung at start-up: relay why
                raise start_failure(exc, group.first_death(may_finish=["seo-plant"]), logs) from None
            notify.setblocking(False)  # read on: STOPPING=1 says seod's loop has ended by itself
            plant_args = [
                bin_path("seo-plant"),
                *config_arg,
                "--exit-at-end",
                "--duration-s",
                str(args.duration_s),
            ]
            if args.seed is not None:
                plant_args += ["--seed", str(args.seed)]
            plant_args += ["--world", args.world]
            endpoint = plant_endpoint(config)
            plant_args += ["--zenoh-listen", endpoint] if endpoint else ["--no-zenoh"]
            plant = group.start("seo-plant", plant_args, env=can_env["plant"])
            # The drive is the plant's: its --duration-s counts from its own start, so a slow start-up
            # of the plant does not eat the drive (seod's ticks before its first radar frame are stale).
            drive_deadline = time.monotonic() + args.duration_s + PLANT_GRACE_S
            names = ", ".join(name for name, _ in group.children)
            print(f"seo-run: {names} running (logs in {logs}); Ctrl-C stops them")
            drive_over = stopped_itself = False
            while seod.poll() is None and not interrupted:
                time.sleep(0.1)
                stopped_itself |= said_stopping(notify)
                failure = child_failure(skip=("seod",))  # seod's own end is the loop's condition
                if failure is not None:  # the vehicle, its bus or its edge is gone: no point driving on
                    print(f"seo-run: {failure}; stopping seod", file=sys.stderr)
                    break
                if plant.poll() == 0:  # the plant ended the drive (end of road, or its duration)
                    # At the end of the road seod sees the plant's last frame and stops itself: a SIGTERM
                    # then could land in its interpreter's exit. Only a drive cut by the plant's duration
                    # (no STOPPING within a second) needs one.
                    drive_over = not (stopped_itself or stopping_within(notify, seod, 1.0))
                    break
                if time.monotonic() > drive_deadline:
                    failure = f"seo-plant did not end the drive within {args.duration_s + PLANT_GRACE_S:g} s"
                    print(f"seo-run: {failure}; stopping seod", file=sys.stderr)
                    break
            if seod.poll() is None:
                if interrupted or failure or drive_over:
                    seod.send_signal(signal.SIGTERM)  # seod finishes its tick and writes the summary
                with contextlib.suppress(subprocess.TimeoutExpired):
                    seod.wait(SEOD_CLOSE_S)  # its summary, recording and drivers; else the supervisor kills it
        finally:
            signal.signal(signal.SIGINT, previous)
    if not summary.exists():
        raise cli.JobFailed(failure or f"seod wrote no summary (exit code {seod.returncode}); see {logs}")
    print(format_summary(json.loads(summary.read_text())))
    print(f"summary: {summary}\nRerun recording: {rrd}  (view: rerun {rrd})")
    if failure is not None:
        raise cli.JobFailed(failure)
    return 0 if seod.returncode == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
