"""seo-edge: the edge server that runs offloaded models for vehicles over Zenoh (SEO.md §7).

Models served: every pipeline of the vehicle config (--config) whose optimization is `offload`, under
the pipeline's name, plus each `--model NAME=PATH` (which wins over a pipeline of the same name).
With neither, the default config's pipelines. Prints one line "seo-edge: ready …" once serving;
SIGTERM or SIGINT stops it cleanly (requests in service finish, queued ones are answered "shutting_down").
Under systemd (Type=notify, systemd/seo-edge.service) it sends READY=1, pets the watchdog while every
worker is alive, and STOPPING=1.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import Any

from seod.config import DEFAULT_CONFIG, ConfigError, load_config
from seod.daemon import write_summary
from seod.inference import InferenceError, OnnxRunner
from seod.offload.server import EdgeServer, FaultInjection, ServerLimits, health_key
from seod.offload.session import EDGE_ZENOH, ZenohConfigError, open_session
from seod.service import ServiceNotifier, SignalFlags


def _model_arg(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, Path(path)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="seo-edge", description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, help="vehicle config whose offload pipelines to serve")
    parser.add_argument("--model", type=_model_arg, action="append", default=[], metavar="NAME=PATH")
    parser.add_argument(
        "--zenoh", type=Path, default=EDGE_ZENOH, help="Zenoh JSON5 config (default: %(default)s)"
    )
    parser.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="override listen, e.g. tcp/127.0.0.1:7447"
    )
    parser.add_argument("--id", default="edge0", help="instance id in the health key")
    parser.add_argument("--key-prefix", default="seo")
    parser.add_argument(
        "--workers", type=int, default=1, help="requests served at once, across models (the edge's servers)"
    )
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads per model")
    parser.add_argument(
        "--max-bytes", type=int, default=ServerLimits.max_bytes, help="largest request payload"
    )
    parser.add_argument(
        "--queue", type=int, default=ServerLimits.queue_size, help="queued requests, all vehicles and models"
    )
    parser.add_argument(
        "--vehicle-quota", type=int, default=ServerLimits.vehicle_quota, help="queued requests per vehicle"
    )
    parser.add_argument(
        "--service-ms",
        type=float,
        default=0.0,
        help="each service lasts at least this long: emulates the edge's accelerator (e.g. the platform's T_N)",
    )
    parser.add_argument(
        "--summary-json", type=Path, default=None, help="keep the counters here (rewritten every second, and at exit)"
    )
    parser.add_argument("--log-level", default="INFO")
    faults = parser.add_argument_group("fault injection (tests only; off by default)")
    faults.add_argument("--fault-delay-ms", type=float, default=0.0, help="hold every reply back this long")
    faults.add_argument(
        "--fault", choices=["none", "garbage", "error", "wrong-window"], default="none", help="reply wrongly"
    )
    return parser.parse_args(argv)


def served_models(args: argparse.Namespace) -> dict[str, Path]:
    models: dict[str, Path] = {}
    config_path = args.config if args.config is not None else (DEFAULT_CONFIG if not args.model else None)
    if config_path is not None:
        config = load_config(config_path)
        for p in config.optimizable:
            if p.optimization == "offload" and p.model is not None:
                models[p.name] = p.model
    for name, path in args.model:
        models[name] = path
    return models


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="seo-edge %(levelname)s %(name)s: %(message)s")
    try:
        paths = served_models(args)
        if not paths:
            print("seo-edge: no models to serve (no offload pipelines, no --model)", file=sys.stderr)
            return 2
        runners = {name: OnnxRunner(path, threads=args.threads, name=name) for name, path in paths.items()}
        session: Any = open_session(args.zenoh, listen=args.listen)
    except (ConfigError, InferenceError, ZenohConfigError) as exc:
        print(f"seo-edge: {exc}", file=sys.stderr)
        return 2

    flags = SignalFlags().install()
    server = EdgeServer(
        session,
        runners,
        edge_id=args.id,
        key_prefix=args.key_prefix,
        workers=args.workers,
        limits=ServerLimits(max_bytes=args.max_bytes, queue_size=args.queue, vehicle_quota=args.vehicle_quota),
        faults=FaultInjection(delay_ms=args.fault_delay_ms, mode=args.fault),
        service_ms=args.service_ms,
    )
    try:
        server.start()
        notifier = ServiceNotifier()  # after the environment is final: it connects to $NOTIFY_SOCKET now
        ready = f"serving {', '.join(sorted(runners))} on {', '.join(server.keys)}"
        notifier.ready(ready)
        print(f"seo-edge: ready, {ready}; health on {health_key(server.prefix, args.id)}", flush=True)
        wait_s = min(0.5, notifier.watchdog_interval_s or 0.5)
        last_summary = 0.0
        while not flags.stop.wait(wait_s):
            if args.summary_json is not None and time.monotonic() - last_summary >= 1.0:
                last_summary = time.monotonic()
                write_summary(args.summary_json, server.counters())
            if flags.reload.is_set():
                flags.reload.clear()
                logging.getLogger("seod.offload.server").info(
                    "SIGHUP: nothing to reload; restart to change models"
                )
            if server.healthy():  # a dead worker stops the pets: systemd restarts the service
                counters = server.counters()
                if notifier.watchdog(time.monotonic()):
                    notifier.status(
                        f"{counters['received']} requests, {counters['ok']} ok, {counters['errors']} errors"
                    )
        notifier.stopping()
    finally:
        server.stop()
        session.close()
        if args.summary_json is not None:
            write_summary(args.summary_json, server.counters())
    print(f"seo-edge: stopped; {server.counters()['received']} requests received", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
