"""Cross-checks of a loaded config, across sections and files: references between them, the window
cap the table certifies, and network endpoints (loopback only)."""

from __future__ import annotations

import math
from pathlib import Path

from seod.config.loader import ConfigError
from seod.config.schema import Config


def check_window(config: Config) -> None:
    """Refuse a cap on δmax longer than the table certifies: max_window·τ ≤ horizon_m / v_max (the
    least Δmax T gives a state it certified safe over its whole horizon, `certified_window_s`)."""
    rt, safety = config.runtime, config.safety
    certified = safety.horizon_m / safety.v_max_mps
    try:
        too_long = rt.max_window * rt.tau_s > certified * (1.0 + 1e-12)
    except OverflowError:  # an integer beyond a float's range (found by make fuzz)
        too_long = True
    if too_long:
        raise ConfigError(
            config.source,
            "runtime.max_window",
            f"at most {math.floor(certified / rt.tau_s + 1e-9)} ticks of τ = {rt.tau_ms:g} ms: the table "
            f"certifies Δmax up to safety.horizon_m / safety.v_max_mps = {certified:g} s",
            rt.max_window,
        )


def check_references(config: Config, path: Path) -> None:
    seen: set[str] = set()
    for i, p in enumerate(config.pipelines):
        key = f"pipelines[{i}]"
        if p.name in seen:
            raise ConfigError(path, f"{key}.name", "a pipeline name used once", p.name)
        seen.add(p.name)
        if p.sensor not in config.sensor_sheets.sensors:
            raise ConfigError(
                path,
                f"{key}.sensor",
                f"a sensor of {config.sensors.name}: {', '.join(config.sensor_sheets.sensors)}",
                p.sensor,
            )
        if p.model is not None and p.power_entry not in config.platform_profile.models:
            raise ConfigError(
                path,
                f"{key}.power",
                f"a model entry of {config.platform.name}: {', '.join(config.platform_profile.models)}",
                p.power_entry,
            )
        if p.subset == "critical" and p.optimization != "none":
            raise ConfigError(path, f"{key}.optimization", "'none' for a critical pipeline", p.optimization)
        if p.optimization != "none" and p.model is None:
            raise ConfigError(path, f"{key}.model", f"a model file for optimization {p.optimization!r}")


def check_network(config: Config, path: Path) -> None:
    """Endpoints parsed at load (seod.endpoints): loopback IP literals only, nothing string-matched."""
    from seod.endpoints import (
        EndpointError,
        check_endpoint,
        parse_remote_endpoint,
        require_loopback,
    )

    remote = config.security.remote_endpoints
    for i, endpoint in enumerate(remote):
        try:
            parse_remote_endpoint(endpoint)
        except EndpointError as exc:
            why = str(exc).split(": ", 1)[-1]
            raise ConfigError(
                path, f"security.remote_endpoints[{i}]", f"tls/IP:PORT, a unicast IP literal ({why})", endpoint
            ) from None
    for i, endpoint in enumerate(config.offload.connect or []):
        try:
            check_endpoint(endpoint, remote)
        except EndpointError as exc:
            why = str(exc).split(": ", 1)[-1].split(" (a site config")[0]
            raise ConfigError(
                path, f"offload.connect[{i}]", f"a loopback endpoint or one of security.remote_endpoints ({why})",
                endpoint,
            ) from None

    if config.can.interface == "remote" and config.can.channel != "unix":  # where seo-run starts the hub
        try:
            if require_loopback(config.can.channel).protocol != "tcp":
                raise EndpointError("not tcp/")
        except EndpointError as exc:
            raise ConfigError(path, "can.channel", "unix or tcp/127.0.0.1:PORT (a loopback IP literal)", str(exc)) from None
    refs = [(f"pipelines[{i}]", p.driver_options) for i, p in enumerate(config.pipelines)]
    if config.ground_truth is not None:
        refs.append(("ground_truth", config.ground_truth.driver_options))
    for key, options in refs:
        connect = options.get("connect")
        if connect is not None and not isinstance(connect, (str, list)):  # found by make fuzz
            raise ConfigError(path, f"{key}.driver_options.connect", "an endpoint or a list of endpoints", connect)
        for endpoint in [connect] if isinstance(connect, str) else (connect or []):
            try:
                require_loopback(endpoint)
            except EndpointError as exc:
                raise ConfigError(
                    path, f"{key}.driver_options.connect", "a loopback endpoint such as tls/127.0.0.1:7450", str(exc)
                ) from None
