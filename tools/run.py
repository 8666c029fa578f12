"""seo-run: the main job — one 100 m drive in real time across processes, on loopback only.

Every Zenoh link is mutual TLS: on first use a development PKI is created where the config's
`security.pki` points (out/pki/ in the current directory for the shipped config; $SEOD_PKI overrides), one certificate per
node of the fleet roster. Starts, in order: a python-can-remote hub on 127.0.0.1 (when the config's CAN interface is `remote`;
it serves only clients holding this run's secret token, passed to the children in $SEOD_CAN_HUB_TOKEN),
`seo-edge` (when a pipeline offloads), `seod` — and waits for its sd_notify READY on a private
socket, exactly as systemd would — then `seo-plant`, the simulated vehicle. When the plant ends the
drive, seod writes OUT/run.rrd and OUT/summary.json and prints the summary; every process started
here is stopped at the end, on error and on Ctrl-C.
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
from pathlib import Path

from seod_drivers.can_hub import TOKEN_ENV, CanHub, new_token
from seod_tools import cli
from seod_tools.supervise import Supervisor, bin_path, wait_for_port

from seod import pki
from seod.config import Config, load_config
from seod.daemon import format_summary
from seod.drivers import DriverKind, driver_kind
from seod.endpoints import parse_hub_url
from seod.offload.session import ZenohConfigError, load_zenoh_config, node_security, pki_dir, roster_of


def plant_endpoint(config: Config) -> str | None:
    """Where seo-plant must listen: the endpoint the Zenoh frame drivers connect to."""
    for p in config.pipelines:
        if driver_kind(p.driver) is DriverKind.ZENOH and "connect" in p.driver_options:
            return str(p.driver_options["connect"])
    return None


def edge_endpoints(config: Config) -> list[str]:
    """Where seo-edge must listen: the endpoints the vehicle's offload session connects to."""
    if config.offload.zenoh is None:
        return []
    zconf = load_zenoh_config(config.offload.zenoh, security=node_security(config, "vehicle", config.vehicle))
    endpoints = json.loads(zconf.get_json("connect/endpoints")) or []
    return [str(e) for e in endpoints] if isinstance(endpoints, list) else []


def ensure_dev_pki(config: Config) -> None:
    """A development PKI (CA + a certificate per roster node) where the config points, on first use."""
    directory = pki_dir(config)
    issued = pki.ensure(directory, roster_of(config).nodes())
    if issued:
        print(f"seo-run: development PKI in {directory}: issued {', '.join(issued)} (keys 0600)")


def wait_ready(sock: socket.socket, proc_alive: object, timeout_s: float) -> None:
    """Wait for READY=1 from the daemon on its NOTIFY_SOCKET."""
    deadline = time.monotonic() + timeout_s
    sock.settimeout(0.2)
    while time.monotonic() < deadline:
        if callable(proc_alive) and not proc_alive():
            raise RuntimeError("seod exited before it was ready")
        try:
            message = sock.recv(4096).decode(errors="replace")
        except TimeoutError:
            continue
        if "READY=1" in message.splitlines():
            return
    raise TimeoutError(f"seod did not report READY within {timeout_s:g} s")


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-run", __doc__.split("\n\n")[0])
    cli.add_config(p)
    p.add_argument(
        "--out", type=Path, default=Path("out"), help="run.rrd, summary.json and logs/ (default: out)"
    )
    cli.add_duration(p, "safety net for the whole drive (s; default 40)")
    p.set_defaults(duration_s=40.0)
    p.add_argument("--seed", type=int, default=None, help="scenario seed for the plant")
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), run_main_job, argv)


def run_main_job(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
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
    plant_failed = False

    def on_sigint(_signum: int, _frame: object) -> None:
        nonlocal interrupted
        interrupted = True

    previous = signal.signal(signal.SIGINT, on_sigint)
    with Supervisor(log_dir=args.out / "logs") as group, tempfile.TemporaryDirectory() as tmp:
        try:
            if config.can.interface == "remote":
                # The hub serves only this run: a fresh secret in the children's environment.
                hub_address = parse_hub_url(config.can.channel)
                os.environ[TOKEN_ENV] = hub_address.token or new_token()
                hub_cmd = CanHub(hub_address.port, "seo-run", token=os.environ[TOKEN_ENV]).command()
                hub = group.start("can-hub", [*hub_cmd, "--host", hub_address.host])
                wait_for_port(hub_address.host, hub_address.port, proc=hub)
            if any(p.optimization == "offload" for p in config.optimizable):
                listen = [a for e in edge_listen for a in ("--zenoh-listen", e)]
                group.start("seo-edge", [bin_path("seo-edge"), *config_arg, *listen])
            notify_path = os.path.join(tmp, "notify.sock")
            notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            notify.bind(notify_path)
            seod = group.start(
                "seod",
                [bin_path("seod"), *config_arg, "--rrd", str(rrd), "--summary-json", str(summary),
                 "--duration-s", str(args.duration_s)],
                env={"NOTIFY_SOCKET": notify_path, "WATCHDOG_USEC": "2000000"},
            )  # fmt: skip
            try:
                wait_ready(notify, lambda: seod.poll() is None, timeout_s=60.0)
            except (RuntimeError, TimeoutError) as exc:  # seod died or hung at start-up: its log says why
                raise cli.JobFailed(f"{exc}; see {args.out / 'logs' / 'seod.log'}") from None
            notify.close()  # nothing reads it from now on; seod drops further messages
            plant_args = [
                bin_path("seo-plant"),
                *config_arg,
                "--exit-at-end",
                "--duration-s",
                str(args.duration_s),
            ]
            if args.seed is not None:
                plant_args += ["--seed", str(args.seed)]
            endpoint = plant_endpoint(config)
            plant_args += ["--zenoh-listen", endpoint] if endpoint else ["--no-zenoh"]
            plant = group.start("seo-plant", plant_args)
            names = ", ".join(name for name, _ in group.children)
            print(f"seo-run: {names} running (logs in {args.out / 'logs'}); Ctrl-C stops them")
            while seod.poll() is None and not interrupted:
                time.sleep(0.1)
                if plant.poll() not in (None, 0):
                    plant_failed = True  # the vehicle is gone: no point driving on stale radar
                    print(
                        f"seo-run: seo-plant exited with code {plant.returncode}; stopping seod",
                        file=sys.stderr,
                    )
                    break
            if (interrupted or plant_failed) and seod.poll() is None:
                seod.send_signal(signal.SIGTERM)  # seod finishes its tick and writes the summary
                with contextlib.suppress(subprocess.TimeoutExpired):
                    seod.wait(10)  # else the supervisor kills it
        finally:
            signal.signal(signal.SIGINT, previous)
    if not summary.exists():
        raise cli.JobFailed(f"seod wrote no summary (exit code {seod.returncode}); see {args.out / 'logs'}")
    print(format_summary(json.loads(summary.read_text())))
    print(f"summary: {summary}\nRerun recording: {rrd}  (view: rerun {rrd})")
    return 0 if seod.returncode == 0 and not plant_failed else 1


if __name__ == "__main__":
    raise SystemExit(main())
