"""The drives of the virtual fleet: Δmax at every tick of closed-loop drives, as a fleet vehicle drives.

A pool of drives, each exactly as a fleet vehicle drives it (the daemon over the config's in-process
simulator drivers, gating, real detectors, Ψ and the table T, on a virtual clock), records Δmax at
every tick and, from a frame 1 s into the drive, the bits of one request and one reply per model (as
the client encodes them) and the raw input size (δ̂'s size before the first request). The virtual fleet
(seod_experiments.fleet_sim) replays them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from seod import resources
from seod.clock import VirtualClock
from seod.config import Config, load_config
from seod.drivers import DriverKind, is_kind
from seod.offload import codec

#: The fleet's vehicles drive the in-process simulator (as seo-fleet's daemons do).
FLEET_CONFIG = resources.shipped_config("inprocess.yaml")


@dataclass(frozen=True)
class DriveTrace:
    """Δmax (seconds) at every tick of one closed-loop drive, and the bits of one exchange per model."""

    seed: int
    tau_s: float
    delta_max_s: tuple[float, ...]
    request_bits: Mapping[str, int]
    reply_bits: Mapping[str, int]
    raw_bits: Mapping[str, int] = dataclasses.field(default_factory=dict)  # inputs before encoding


def offload_config(config: Config) -> Config:
    """Every optimizable pipeline offloads (the fleet's question); the rest of `config` as is."""
    return config.with_optimization("offload")


def record_drive(config: Config, seed: int, max_s: float = 30.0) -> DriveTrace:
    """One drive exactly as a fleet vehicle drives it — the daemon (`Seod`) over the config's in-process
    simulator drivers with their seed, gating — on a virtual clock, with Δmax probed every tick."""
    from seod_sim.drivers import WORLD_KEY

    from seod.daemon import Seod
    from seod.runtime import build_drivers, build_loop

    sim = [p.name for p in config.pipelines if is_kind(p.driver, DriverKind.SIMULATOR)]
    not_sim = [p.name for p in config.pipelines if p.name not in sim]
    if not_sim:
        raise ValueError(
            f"{config.source}: a fleet's drives need the in-process simulator drivers (sim_*), "
            f"not {', '.join(not_sim)}'s; e.g. {FLEET_CONFIG}"
        )
    gating = config.with_optimization("gating").with_driver_options({"seed": seed}, pipelines=sim)
    tau = gating.runtime.tau_s
    clock = VirtualClock()
    loop = build_loop(gating, clock)
    drivers = build_drivers(gating, clock)
    if drivers.context is None or WORLD_KEY not in drivers.context.shared:
        raise ValueError(f"{config.source}: the fleet's drives need the in-process simulator drivers (sim_*)")
    world = drivers.context.shared[WORLD_KEY]
    daemon = Seod.from_drivers(loop, drivers, clock)
    names = [p.name for p in gating.optimizable]
    trace: list[float] = []
    bits: dict[str, int] = {}
    reply_bits: dict[str, int] = {}
    raw_bits: dict[str, int] = {}
    try:
        while len(trace) * tau < max_s:
            daemon.step()
            trace.append(loop.delta_max_now())
            if (
                not bits and len(trace) * tau >= 1.0
            ):  # one exchange per model, from a frame 1 s into the drive
                for name in names:
                    detector = loop.detectors[name]
                    feeds = detector.prepare(world.sim.render(name))
                    request = codec.encode(
                        "request", feeds, vehicle=config.vehicle, model=name, window=0, seq=0,
                        encoding=config.offload.encoding, level=config.offload.zlib_level, budget_ms=100.0,
                    )  # fmt: skip
                    reply = codec.encode(
                        "reply",
                        detector.infer(feeds),
                        vehicle=config.vehicle,
                        model=name,
                        window=0,
                        seq=0,
                        encoding=config.offload.encoding,
                        server_ms=16.0,
                        queue_ms=0.0,
                        backlog_ms=0.0,
                    )  # fmt: skip  (the edge answers in the request's encoding)
                    bits[name] = request.wire_bits
                    reply_bits[name] = reply.wire_bits
                    raw_bits[name] = 8 * request.raw_bytes
            stats = daemon.stats
            if stats.finished or stats.collisions or stats.off_road:
                break
            clock.advance(tau)
    finally:
        daemon.close()
    if not bits:
        raise ValueError(f"drive {seed} ended before 1 s: no frame to size the requests with")
    return DriveTrace(seed, tau, tuple(trace), bits, reply_bits, raw_bits)


def record_drives(config: Config, seeds: Iterable[int]) -> list[DriveTrace]:
    return [record_drive(config, s) for s in seeds]


_TRACES: dict[tuple[str, int, int], list[DriveTrace]] = {}


def traces_for(config_path: str | Path, drives: int, seed: int) -> list[DriveTrace]:
    """The pool of drives (cached per process: each worker of a sweep records it once)."""
    key = (str(config_path), drives, seed)
    if key not in _TRACES:
        config = offload_config(load_config(config_path))
        _TRACES[key] = record_drives(config, range(seed, seed + drives))
    return _TRACES[key]
