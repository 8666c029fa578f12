"""seo-router: the fleet's Zenoh router on loopback — vehicles and edges connect to it as clients.

Zenoh's own router (a session in router mode), not a home-made broker: it routes each vehicle's
offload queries to the edge they address and carries the edges' liveliness tokens to the vehicles.
Config: config/zenoh/router.json5 (--zenoh), loaded by the project's one loader (multicast scouting and
gossip off, loopback endpoints only, mutual TLS with the router's certificate — the roster id --id,
default "router" — and access control generated from the fleet roster: each vehicle keeps to its own
keys). The PKI and roster come from the vehicle config's `security:` (--config) or $SEOD_PKI /
$SEOD_ROSTER. Prints "seo-router: ready, listening on …" once up; SIGTERM or SIGINT closes it.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from seod.config import DEFAULT_CONFIG, ConfigError, load_config
from seod.names import check_name
from seod.offload.session import ZENOH_CONFIG_DIR, ZenohConfigError, load_zenoh_config, node_security
from seod.service import ServiceNotifier, SignalFlags

ROUTER_ZENOH = ZENOH_CONFIG_DIR / "router.json5"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="seo-router", description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="vehicle config (its security: PKI, roster)")
    parser.add_argument(
        "--zenoh", type=Path, default=ROUTER_ZENOH, help="Zenoh JSON5 config (default: %(default)s)"
    )
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="override listen, e.g. tls/127.0.0.1:7448"
    )
    parser.add_argument("--id", default="router", help="the router's roster id and certificate name")
    parser.add_argument(
        "--allow-plaintext",
        action="store_true",
        help="benchmarks only: a tcp/ listener, no TLS, no access control",
    )
    parser.add_argument("--log-level", default="INFO")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="seo-router %(levelname)s %(name)s: %(message)s")
    import zenoh

    try:
        name = check_name(args.id, "--id")
        config = load_config(args.config)
        security = None if args.allow_plaintext else node_security(config, "router", name)
        zconfig = load_zenoh_config(
            args.zenoh, listen=args.listen, security=security, allow_plaintext=args.allow_plaintext
        )
        mode = json.loads(zconfig.get_json("mode") or '"peer"')
        if mode != "router":
            print(f"seo-router: {args.zenoh}: mode must be \"router\", not {mode!r}", file=sys.stderr)
            return 2
        session: Any = zenoh.open(zconfig)
    except (ConfigError, ZenohConfigError, ValueError) as exc:
        print(f"seo-router: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:
        print(f"seo-router: {args.zenoh}: cannot open the router: {exc}", file=sys.stderr)
        return 2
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
