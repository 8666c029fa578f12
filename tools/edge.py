"""seo-edge: the edge server that runs offloaded models for vehicles over Zenoh (SEO.md §7).

Models served: every pipeline of the vehicle config (--config) whose optimization is `offload`, under
the pipeline's name, plus each `--model NAME=PATH` (which wins over a pipeline of the same name).
With neither, the default config's pipelines. The config (default: the shipped one) also gives the
key prefix, the edge id (`offload.edge_id`), the Zenoh file (`offload.edge_zenoh`), the PKI and the
fleet roster (`security`): the session is mutual TLS with DIR/<edge id>.pem, access control (default
deny) generated from the roster; options override each. Prints one line "seo-edge: ready …" once serving;
SIGTERM or SIGINT stops it cleanly (requests in service finish, queued ones are answered "shutting_down").
Under systemd (Type=notify, systemd/seo-edge.service) it sends READY=1, pets the watchdog while every
worker is alive, and STOPPING=1.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import resource
import time
from pathlib import Path
from typing import Any

from seod_tools import cli

from seod.config import DEFAULT_CONFIG, Config, load_config
from seod.daemon import write_summary
from seod.inference import InferenceError, OnnxRunner
from seod.names import check_name
from seod.offload.listen_backlog import DEFAULT_BACKLOG, shorten_accept_queue
from seod.offload.server import EdgeServer, FaultInjection, ServerLimits, health_key
from seod.offload.session import ZenohConfigError, node_security, open_session, roster_of
from seod.offload.session_cap import DEFAULT_PER_IDENTITY, SessionCap, sizing_problem
from seod.service import ServiceNotifier, SignalFlags


def _model_arg(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, Path(path)


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-edge", __doc__.split("\n\n")[0])
    p.add_argument(
        "--config",
        type=cli.config_file,
        default=None,
        help="vehicle config whose offload pipelines to serve: a YAML file or shipped:NAME (default: shipped:default.yaml)",
    )
    p.add_argument(
        "--model",
        type=_model_arg,
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="also serve this model (repeatable; default: only the config's offload pipelines)",
    )
    p.add_argument(
        "--zenoh-config",
        type=cli.existing_file,
        default=None,
        help="Zenoh JSON5 config (default: the config's)",
    )
    p.add_argument(
        "--zenoh-listen",
        action="append",
        type=cli.zenoh_endpoint,
        metavar="ENDPOINT",
        help="listen here (repeatable), e.g. tls/127.0.0.1:7447 (default: the Zenoh config's endpoints)",
    )
    p.add_argument("--id", default=None, help="edge id: health key and certificate (default: the config's)")
    p.add_argument(
        "--key-prefix", default=None, help="first key chunk (default: the config's offload.key_prefix)"
    )
    p.add_argument(
        "--workers",
        type=cli.positive_int,
        default=1,
        help="requests served at once, across models (the edge's servers; default 1)",
    )
    p.add_argument(
        "--threads",
        type=cli.positive_int,
        default=1,
        help="onnxruntime intra-op threads per model (default 1)",
    )
    p.add_argument(
        "--max-bytes",
        type=cli.positive_int,
        default=ServerLimits.max_bytes,
        help="largest request payload (bytes)",
    )
    p.add_argument(
        "--queue",
        type=cli.positive_int,
        default=ServerLimits.queue_size,
        help="queued requests, all vehicles and models",
    )
    p.add_argument(
        "--vehicle-quota",
        type=cli.positive_int,
        default=ServerLimits.vehicle_quota,
        help="queued requests per vehicle",
    )
    p.add_argument(
        "--service-ms",
        type=cli.non_negative_float,
        default=0.0,
        help="each service lasts at least this long: emulates the edge's accelerator (e.g. the platform's T_N)",
    )
    p.add_argument(
        "--summary-json",
        type=Path,
        default=None,
        help="keep the counters here (rewritten every second, and at exit; default: none)",
    )
    p.add_argument(
        "--allow-plaintext",
        action="store_true",
        help="benchmarks only: accept a tcp/ listen endpoint, no TLS, no access control, no identity check",
    )
    p.add_argument(
        "--health-probe-s",
        type=cli.non_negative_float,
        default=0.0,
        help="every this many s open a fresh mutual-TLS session to the own listener; after "
        "--health-probe-failures misses in a row stop petting the systemd watchdog (0: off)",
    )
    p.add_argument(
        "--health-probe-failures",
        type=cli.positive_int,
        default=3,
        help="misses in a row that make it unhealthy",
    )
    p.add_argument(
        "--sessions-per-identity",
        type=cli.non_negative_int,
        default=DEFAULT_PER_IDENTITY,
        help=f"Zenoh sessions one certificate may hold here (default {DEFAULT_PER_IDENTITY}; 0: no cap); "
        "the newest past it are closed (seod.offload.session_cap)",
    )
    p.add_argument(
        "--listen-backlog",
        type=cli.non_negative_int,
        default=DEFAULT_BACKLOG,
        help=f"accept queue of the listeners (default {DEFAULT_BACKLOG}; 0: Zenoh's 1,024): a short one bounds "
        "a connect+close churn (seod.offload.listen_backlog)",
    )
    faults = p.add_argument_group("fault injection (tests only; off by default)")
    faults.add_argument(
        "--fault-delay-ms", type=cli.non_negative_float, default=0.0, help="hold every reply back this long"
    )
    faults.add_argument(
        "--fault", choices=["none", "garbage", "error", "wrong-window"], default="none", help="reply wrongly"
    )
    return p


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    return parser().parse_args(argv)


def served_models(args: argparse.Namespace, config: Config) -> dict[str, Path]:
    models: dict[str, Path] = {}
    if args.config is not None or not args.model:
        for p in config.optimizable:
            if p.optimization == "offload" and p.model is not None:
                models[p.name] = p.model
    for name, path in args.model:
        models[name] = path
    return models


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), serve, argv)


def raise_file_limit() -> tuple[int, int]:
    """Soft RLIMIT_NOFILE up to the hard limit (issue 23): Zenoh's TLS acceptor leaves churned
    connections in CLOSE-WAIT, and at the usual soft limit of 1,024 a burst of connect+close from
    anyone on the host locks every vehicle out for minutes. Returns the limits before."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    target = hard if hard != resource.RLIM_INFINITY else 1 << 20
    if soft != resource.RLIM_INFINITY and soft < target:
        resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
    return soft, hard


def serve(args: argparse.Namespace) -> int:
    raise_file_limit()
    try:
        config = load_config(args.config or DEFAULT_CONFIG)
        edge_id = check_name(args.id or config.offload.edge_id, "--id")
        prefix = check_name(args.key_prefix or config.offload.key_prefix, "--key-prefix")
        if prefix != config.offload.key_prefix:
            config = config.replace(offload=dataclasses.replace(config.offload, key_prefix=prefix))
        paths = served_models(args, config)
        if not paths:
            raise cli.UsageError("no models to serve (no offload pipelines, no --model)")
        runners = {name: OnnxRunner(path, threads=args.threads, name=name) for name, path in paths.items()}
        security = None if args.allow_plaintext else node_security(config, "edge", edge_id)
        session: Any = open_session(
            args.zenoh_config or config.offload.edge_zenoh,
            listen=args.zenoh_listen,
            security=security,
            allow_plaintext=args.allow_plaintext,
            remote=config.security.remote_endpoints,
        )
    except (InferenceError, ZenohConfigError, ValueError) as exc:  # a model file, a Zenoh file, a name
        raise cli.UsageError(str(exc)) from None
    if args.listen_backlog:
        _shorten_backlog(args, config)

    flags = SignalFlags().install()
    server = EdgeServer(
        session,
        runners,
        edge_id=edge_id,
        key_prefix=prefix,
        workers=args.workers,
        limits=ServerLimits(
            max_bytes=args.max_bytes, queue_size=args.queue, vehicle_quota=args.vehicle_quota
        ),
        faults=FaultInjection(delay_ms=args.fault_delay_ms, mode=args.fault),
        service_ms=args.service_ms,
        check_identity=not args.allow_plaintext,
        roster=None if args.allow_plaintext else roster_of(config),
    )
    prober = None
    cap = None
    if not args.allow_plaintext:
        roster = roster_of(config)
        import zenoh

        cap = SessionCap(
            session,
            args.sessions_per_identity or None,
            allowed=roster.nodes(),
            delete_kind=zenoh.SampleKind.DELETE,
        )
        if args.sessions_per_identity:
            _check_sizing(args, config)

    def summary() -> dict[str, Any]:
        return server.counters() | (cap.counters() if cap is not None else {})

    try:
        server.start()
        if cap is not None:
            cap.start()
        if args.health_probe_s > 0:
            prober = _health_probe(args, config, edge_id)
        notifier = ServiceNotifier()  # after the environment is final: it connects to $NOTIFY_SOCKET now
        ready = f"serving {', '.join(sorted(runners))} on {', '.join(server.keys)}"
        notifier.ready(ready)
        print(f"seo-edge: ready, {ready}; health on {health_key(server.prefix, edge_id)}", flush=True)
        wait_s = min(0.5, notifier.watchdog_interval_s or 0.5)
        last_summary = 0.0
        while not flags.stop.wait(wait_s):
            if args.summary_json is not None and time.monotonic() - last_summary >= 1.0:
                last_summary = time.monotonic()
                write_summary(args.summary_json, summary())
            if flags.reload.is_set():
                flags.reload.clear()
                logging.getLogger("seod.offload.server").info(
                    "SIGHUP: nothing to reload; restart to change models"
                )
            # A dead worker, or a listener no fresh session reaches, stops the pets: systemd restarts it.
            if server.healthy() and (prober is None or prober.healthy()):
                counters = server.counters()
                if notifier.watchdog(time.monotonic()):
                    notifier.status(
                        f"{counters['received']} requests, {counters['ok']} ok, {counters['errors']} errors"
                    )
        notifier.stopping()
    finally:
        if prober is not None:
            prober.stop()
        if cap is not None:
            cap.stop()
        server.stop()
        session.close()
        if args.summary_json is not None:
            write_summary(args.summary_json, summary())
    print(f"seo-edge: stopped; {server.counters()['received']} requests received", flush=True)
    return 0


def _check_sizing(args: argparse.Namespace, config: Config) -> None:
    """Warn when max_sessions cannot give every roster id its session cap."""
    import json

    import zenoh

    path = Path(args.zenoh_config or config.offload.edge_zenoh)
    try:
        raw = zenoh.Config.from_json5(path.read_text(encoding="utf-8")).get_json(
            "transport/unicast/max_sessions"
        )
        max_sessions = int(json.loads(raw))
    except (OSError, ValueError, TypeError, zenoh.ZError):  # the session opened with it: Zenoh's default then
        max_sessions = 1000
    problem = sizing_problem(len(roster_of(config).nodes()), args.sessions_per_identity, max_sessions)
    if problem is not None:
        logging.getLogger("seod.offload.session_cap").warning("%s (%s)", problem, path)


def _shorten_backlog(args: argparse.Namespace, config: Config) -> None:
    from seod_tools.service_probe import listen_endpoints

    from seod.endpoints import parse_locator

    endpoints = listen_endpoints(
        args.zenoh_config or config.offload.edge_zenoh, args.zenoh_listen, config.security.remote_endpoints
    )
    ports = {parse_locator(e).port for e in endpoints} - {0}
    changed = shorten_accept_queue(ports, args.listen_backlog)
    log = logging.getLogger("seod.offload.server")
    if ports and changed < len(ports):
        log.warning("accept queue shortened on %d of the listeners on ports %s", changed, sorted(ports))
    else:
        log.info("accept queue of %d listener(s) set to %d", changed, args.listen_backlog)


def _health_probe(args: argparse.Namespace, config: Config, edge_id: str) -> Any:
    from seod_tools.service_probe import HealthProbe, listen_endpoints, probe, probe_target

    if args.allow_plaintext:
        raise cli.UsageError("--health-probe-s needs mutual TLS (not with --allow-plaintext)")
    remote = config.security.remote_endpoints
    try:
        endpoint = probe_target(
            listen_endpoints(args.zenoh_config or config.offload.edge_zenoh, args.zenoh_listen, remote)
        )
    except ValueError as exc:
        raise cli.UsageError(f"--health-probe-s: {exc}") from None
    timeout_s = min(5.0, max(1.0, args.health_probe_s))

    def run() -> Any:
        return probe(config, role="edge", name=edge_id, endpoint=endpoint, timeout_s=timeout_s)

    return HealthProbe(run, period_s=args.health_probe_s, failures=args.health_probe_failures).start()


if __name__ == "__main__":
    raise SystemExit(main())
