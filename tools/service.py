"""seo-service: install seod and seo-edge as systemd services, and probe a running edge.

  seo-service install --wheel dist/seod-*.whl [--prefix /opt/seod] [--root /]
  seo-service probe [--config /etc/seod/site.yaml] [--role edge|vehicle]

`install` (as root, on the target): the service users, a venv from the wheel, /etc/seod/site.yaml
(extends the shipped default.yaml: SocketCAN can0, the edge over mutual TLS), the PKI in /etc/seod/pki,
state in /var/lib, the units in /etc/systemd/system; then `systemctl daemon-reload` and
`systemctl enable --now seo-edge seod` are yours. `--root DIR` installs into a scratch root instead.
`probe` opens a fresh mutual-TLS session to the edge (exit 0: it opened, 1: it did not).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from seod_tools import cli
from seod_tools.service_install import DEFAULT_PREFIX, InstallError, InstallOptions, install


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-service", __doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1])
    sub = cli.subparsers(p)
    inst = sub.add_parser("install", help="install the services (see seo-service install --help)")
    inst.add_argument("--wheel", type=cli.existing_file, default=None, help="the seod wheel to install (required unless --no-venv)")
    inst.add_argument("--no-venv", action="store_true", help="do not create PREFIX/.venv (it exists)")
    inst.add_argument("--prefix", type=Path, default=DEFAULT_PREFIX, help="installation directory")
    inst.add_argument("--root", type=cli.existing_dir, default=Path("/"), help="file-system root to install into")
    inst.add_argument("--vehicle", default="ego1", help="the vehicle's id (its certificate's CN)")
    inst.add_argument("--edge", default="edge0", help="the edge's id (its certificate's CN)")
    inst.add_argument(
        "--pki-from",
        type=cli.existing_dir,
        default=None,
        help="copy ca.pem and the two identities from here (issued by the fleet's CA); "
        "default: a new CA of this host in /etc/seod/ca",
    )
    inst.add_argument(
        "--edge-san", action="append", default=[], help="an address of the edge for its certificate (repeatable; default: loopback only)"
    )
    inst.add_argument(
        "--pip-arg", action="append", default=[], help="passed to pip install (repeatable), e.g. --pip-arg=--no-index (default: none)"
    )
    probe = sub.add_parser("probe", help="open a fresh session to the edge (exit 0 ok, 1 not)")
    probe.add_argument("--config", type=cli.config_file, default=Path("/etc/seod/site.yaml"), help="site config")
    probe.add_argument(
        "--role",
        choices=("edge", "vehicle"),
        default="edge",
        help="edge: as the edge itself (a new session opens); vehicle: as the config's vehicle, and its "
        "health key must answer",
    )
    probe.add_argument("--endpoint", default=None, help="dial this (default: the edge's listen endpoint, or the vehicle's edge)")
    probe.add_argument("--timeout-s", type=cli.positive_float, default=5.0, help="give up after this long")
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), job, argv)


def job(args: argparse.Namespace) -> int:
    if args.command == "install":
        return run_install(args)
    return run_probe(args)


def run_install(args: argparse.Namespace) -> int:
    if args.wheel is None and not args.no_venv:
        raise cli.UsageError("--wheel WHEEL is needed (or --no-venv where PREFIX/.venv exists)")
    from seod.names import check_name

    try:
        vehicle, edge = check_name(args.vehicle, "--vehicle"), check_name(args.edge, "--edge")
        done = install(
            InstallOptions(
                root=args.root.resolve(),
                wheel=None if args.no_venv else args.wheel,
                prefix=args.prefix,
                vehicle=vehicle,
                edge=edge,
                pki_from=args.pki_from,
                pip_args=tuple(args.pip_arg),
                edge_sans=tuple(args.edge_san),
            )
        )
    except (InstallError, ValueError) as exc:
        raise cli.UsageError(str(exc)) from None
    except PermissionError as exc:
        raise cli.UsageError(f"{exc} (install as root)") from None
    for line in done:
        print(f"seo-service: {line}")
    if args.root == Path("/"):
        print("seo-service: next: systemctl daemon-reload && systemctl enable --now seo-edge seod")
    return 0


def run_probe(args: argparse.Namespace) -> int:
    from seod_tools.service_probe import listen_endpoints, probe, probe_target

    from seod.config import load_config
    from seod.offload.server import health_key
    from seod.offload.session import VEHICLE_ZENOH, ZenohConfigError

    config = load_config(args.config)
    remote = config.security.remote_endpoints
    try:
        if args.endpoint is not None:
            endpoint = args.endpoint
        elif args.role == "edge":
            endpoint = probe_target(listen_endpoints(config.offload.edge_zenoh, None, remote))
        else:
            dialled = config.offload.connect or listen_endpoints(
                config.offload.zenoh or VEHICLE_ZENOH, None, remote, section="connect"
            )
            endpoint = probe_target(dialled)
    except (ValueError, ZenohConfigError) as exc:
        raise cli.UsageError(str(exc)) from None
    name = config.offload.edge_id if args.role == "edge" else config.vehicle
    key = None if args.role == "edge" else health_key(config.offload.key_prefix, config.offload.edge_id)
    result = probe(config, role=args.role, name=name, endpoint=endpoint, timeout_s=args.timeout_s, health_key=key)
    print(f"seo-service probe: {'ok' if result.ok else 'FAILED'}: {result.what} ({result.seconds * 1000:.0f} ms)")
    return cli.EXIT_OK if result.ok else cli.EXIT_FAILED


if __name__ == "__main__":
    raise SystemExit(main())
