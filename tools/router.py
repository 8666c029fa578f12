"""seo-router: the fleet's Zenoh router on loopback — vehicles and edges connect to it as clients.

Zenoh's own router (a session in router mode), not a home-made broker: it routes each vehicle's
offload queries to the edge they address and carries the edges' liveliness tokens to the vehicles.
Config: config/zenoh/router.json5 (--zenoh-config), loaded by the project's one loader (multicast scouting and
gossip off, loopback endpoints only, mutual TLS with the router's certificate — the roster id --id,
default "router" — and access control generated from the fleet roster: each vehicle keeps to its own
keys). The PKI and roster come from the vehicle config's `security:` (--config) or $SEOD_PKI /
$SEOD_ROSTER. Prints "seo-router: ready, listening on …" once up; SIGTERM or SIGINT closes it.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from seod_tools import cli

from seod.config import load_config
from seod.names import check_name
from seod.offload.session import ZENOH_CONFIG_DIR, ZenohConfigError, load_zenoh_config, node_security
from seod.service import ServiceNotifier, SignalFlags

ROUTER_ZENOH = ZENOH_CONFIG_DIR / "router.json5"


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-router", __doc__.split("\n\n")[0])
    cli.add_config(p)
    cli.add_zenoh(p, ROUTER_ZENOH)
    p.add_argument("--id", default="router", help="the router's roster id and certificate name (default router)")
    p.add_argument(
        "--allow-plaintext",
        action="store_true",
        help="benchmarks only: a tcp/ listener, no TLS, no access control",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), route, argv)


def route(args: argparse.Namespace) -> int:
    import zenoh

    try:
        name = check_name(args.id, "--id")
        config = load_config(args.config)
        security = None if args.allow_plaintext else node_security(config, "router", name)
        zconfig = load_zenoh_config(
            args.zenoh_config, listen=args.zenoh_listen, security=security, allow_plaintext=args.allow_plaintext
        )
        mode = json.loads(zconfig.get_json("mode") or '"peer"')
        if mode != "router":
            raise cli.UsageError(f'{args.zenoh_config}: mode must be "router", not {mode!r}')
        session: Any = zenoh.open(zconfig)
    except (ZenohConfigError, ValueError) as exc:
        raise cli.UsageError(str(exc)) from None
    except zenoh.ZError as exc:
        raise cli.UsageError(f"{args.zenoh_config}: cannot open the router: {exc}") from None
    flags = SignalFlags().install()
    try:
        endpoints = ", ".join(map(str, json.loads(zconfig.get_json("listen/endpoints") or "[]")))
        notifier = ServiceNotifier()
        notifier.ready(f"routing on {endpoints}")
        print(f"seo-router: ready, listening on {endpoints}", flush=True)
        while not flags.stop.wait(0.5):
            notifier.watchdog(time.monotonic())
        notifier.stopping()
    finally:
        session.close()
    print("seo-router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
