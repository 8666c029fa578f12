"""A real fleet on one machine (seo-fleet): what each process is given, and what the run adds up to.

seo-fleet (seod_tools.fleet) starts a Zenoh router (seo-router), M edges (seo-edge) and N vehicles
(seod, each with its own in-process simulated drive) on loopback; this module holds the parts that
are not process plumbing, so they are typed and tested on their own:

- `vehicle_config`: a complete, self-contained vehicle config (every path absolute) from a base config,
  with the vehicle's id, its drive's seed, its own Rayleigh seed and fleet offloading (liveliness
  discovery through the router);
- `client_zenoh`: the JSON5 of a client session to the router;
- `parse_kill`: `--kill-edge ID@SECONDS`;
- `fleet_report`: fleet.json from the daemons' and edges' summaries — per vehicle (its summary plus
  `vehicle`, `late_outputs`, `edges_used`), per edge (`edge`, `served`, `would_miss`, `overloaded`,
  `utilisation`) and the aggregate (`gain`, `acceptance`, `late_outputs`, `fairness`: Jain's index
  over the vehicles' served counts).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from seod.config import Config, yaml_fields
from seod.drivers import DriverKind, is_kind
from seod.offload.edges import jain_index


class FleetError(ValueError):
    """A fleet that cannot be started as asked (one line for the user)."""


def config_document(value: Any) -> Any:
    """A loaded config as plain YAML data (every path absolute), for a derived file anywhere."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {name: config_document(getattr(value, name)) for name in yaml_fields(type(value))}
    if isinstance(value, Path):  # a default relative to the working directory stays so, made explicit
        return str(value if value.is_absolute() else value.absolute())
    if isinstance(value, (list, tuple)):
        return [config_document(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): config_document(v) for k, v in value.items()}
    return value


def vehicle_config(
    base: Config, vehicle: str, *, seed: int, zenoh: Path, rrd: Path | None = None
) -> dict[str, Any]:
    """`base` as vehicle `vehicle` of a fleet: its drive (the sim drivers' seed), its channel seed, its
    offload session (`zenoh`, a client of the router) with edges found by liveliness."""
    doc: dict[str, Any] = config_document(base)
    doc["vehicle"] = vehicle
    for ref in [*doc["pipelines"], doc.get("actuator"), doc.get("ground_truth")]:
        if isinstance(ref, dict) and is_kind(str(ref.get("driver", "")), DriverKind.SIMULATOR):
            ref["driver_options"] = {**(ref.get("driver_options") or {}), "seed": seed}
    doc["offload"] = {**doc["offload"], "zenoh": str(zenoh), "discovery": "liveliness", "seed": seed}
    if "telemetry" in doc and isinstance(doc["telemetry"], dict):
        doc["telemetry"] = {**doc["telemetry"], "rrd": str(rrd) if rrd else None}
    return doc


def client_zenoh(router: str, *, max_message_size: int = 1 << 20) -> str:
    """A client session to the router at `router`: no listener, no discovery, retries while it is down."""
    config = {
        "mode": "client",
        "listen": {"endpoints": []},
        "connect": {
            "endpoints": [router],
            "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2},
        },
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"rx": {"max_message_size": max_message_size}}},
    }
    return "// written by seo-fleet: a client of the fleet's router (loopback)\n" + json.dumps(
        config, indent=2
    )


def parse_kill(text: str, edges: Sequence[str]) -> tuple[str, float]:
    """`ID@SECONDS` → (edge id, seconds after the vehicles started)."""
    edge, sep, when = text.partition("@")
    try:
        seconds = float(when)
    except ValueError:
        seconds = math.nan
    if not sep or not edge or not math.isfinite(seconds) or seconds < 0:
        raise FleetError(f"--kill-edge {text!r}: expected ID@SECONDS, e.g. edge1@3")
    if edge not in edges:
        raise FleetError(f"--kill-edge {text!r}: no edge {edge!r} (edges: {', '.join(edges)})")
    return edge, seconds


def _num(value: Any, default: float = 0.0) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else default


def vehicle_entry(vehicle: str, summary: Mapping[str, Any] | None) -> dict[str, Any]:
    """One vehicle of fleet.json: its daemon's summary plus `vehicle`, `late_outputs`, `edges_used`."""
    if summary is None:  # the daemon wrote nothing: say so, count nothing as fine
        return {"vehicle": vehicle, "error": "no summary (the daemon failed; see its log)", "late_outputs": None,
                "edges_used": []}  # fmt: skip
    client = summary.get("offload_client") or {}
    return dict(summary) | {
        "vehicle": vehicle,
        "late_outputs": int(_num(summary.get("late_outputs"))),
        "edges_used": list(client.get("edges_used") or []),
    }


def edge_entry(edge: str, counters: Mapping[str, Any] | None, killed_at_s: float | None) -> dict[str, Any]:
    """One edge of fleet.json (from its last counters; a killed edge's last snapshot)."""
    if counters is None:
        return {"edge": edge, "served": 0, "would_miss": 0, "overloaded": 0, "utilisation": 0.0,
                "error": "no counters (it never started?)", "killed_at_s": killed_at_s}  # fmt: skip
    load = counters.get("load") or {}
    return {
        "edge": edge,
        "served": int(_num(counters.get("served"))),
        "would_miss": int(_num(counters.get("would_miss"))),
        "overloaded": int(_num(counters.get("overloaded"))),
        "expired": int(_num(counters.get("expired"))),
        "utilisation": _num(load.get("utilisation")),
        "served_by_vehicle": dict(counters.get("served_by_vehicle") or {}),
        "killed_at_s": killed_at_s,
    }


def aggregate(vehicles: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Fleet-wide gain (1 − ΣE_SEO/ΣE_baseline), acceptance (Σ accepted / Σ opportunities), late outputs
    (None if any daemon failed to report) and Jain's fairness over the vehicles' served counts."""
    ok = [v for v in vehicles if "error" not in v]
    baseline = sum(_num((v.get("energy_j") or {}).get("baseline")) for v in ok)
    seo = sum(_num((v.get("energy_j") or {}).get("seo")) for v in ok)
    accepted = [int(_num(v.get("accepted_offloads"))) for v in ok]
    opportunities = sum(int(_num(v.get("offload_opportunities"))) for v in ok)
    failed = len(vehicles) - len(ok)
    return {
        "vehicles": len(vehicles),
        "failed_vehicles": failed,
        "gain": 1.0 - seo / baseline if baseline > 0 else None,
        "acceptance": sum(accepted) / opportunities if opportunities else None,
        "accepted": sum(accepted),
        "opportunities": opportunities,
        "late_outputs": None if failed else sum(int(_num(v.get("late_outputs"))) for v in ok),
        "fairness": jain_index(accepted) if accepted else None,
    }


def fleet_report(
    vehicles: Sequence[Mapping[str, Any]], edges: Sequence[Mapping[str, Any]], settings: Mapping[str, Any]
) -> dict[str, Any]:
    return {
        "settings": dict(settings),
        "vehicles": list(vehicles),
        "edges": list(edges),
        "aggregate": aggregate(vehicles),
    }
