"""seo-router: the fleet's Zenoh router on loopback — vehicles and edges connect to it as clients.

Zenoh's own router (a session in router mode), not a home-made broker: it routes each vehicle's
offload queries to the edge they address and carries the edges' liveliness tokens to the vehicles.
Config: config/zenoh/router.json5 (--zenoh), loaded like every Zenoh config of the project (multicast
scouting and gossip off, no wildcard listener). Prints "seo-router: ready, listening on …" once up;
SIGTERM or SIGINT closes it.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from seod.offload.session import ZENOH_CONFIG_DIR, ZenohConfigError, load_zenoh_config
from seod.service import ServiceNotifier, SignalFlags

ROUTER_ZENOH = ZENOH_CONFIG_DIR / "router.json5"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="seo-router", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--zenoh", type=Path, default=ROUTER_ZENOH, help="Zenoh JSON5 config (default: %(default)s)"
    )
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="override listen, e.g. tcp/127.0.0.1:7448"
    )
    parser.add_argument("--log-level", default="INFO")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="seo-router %(levelname)s %(name)s: %(message)s")
    import zenoh

    try:
        config = load_zenoh_config(args.zenoh, listen=args.listen)
        mode = json.loads(config.get_json("mode") or '"peer"')
        if mode != "router":
            print(f'seo-router: {args.zenoh}: mode must be "router", not {mode!r}', file=sys.stderr)
            return 2
        session: Any = zenoh.open(config)
    except ZenohConfigError as exc:
        print(f"seo-router: {exc}", file=sys.stderr)
        return 2
    except zenoh.ZError as exc:
        print(f"seo-router: {args.zenoh}: cannot open the router: {exc}", file=sys.stderr)
        return 2
    flags = SignalFlags().install()
    try:
        endpoints = json.loads(config.get_json("listen/endpoints") or "[]")
        notifier = ServiceNotifier()
        notifier.ready(f"routing on {', '.join(map(str, endpoints))}")
        print(f"seo-router: ready, listening on {', '.join(map(str, endpoints))}", flush=True)
        while not flags.stop.wait(0.5):
            notifier.watchdog(time.monotonic())
        notifier.stopping()
    finally:
        session.close()
    print("seo-router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
