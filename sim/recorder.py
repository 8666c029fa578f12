"""Recording a closed-loop scenario run (seo-record): the built-in policy drives, everything the
vehicle's buses would carry is written to a recording directory (see seod_drivers.recording).

Per tick of `dt`: the policy's command is encoded as an ActuatorCommand frame (timestamp = the time
it is sent), the simulator steps, and the radar scan due at the end of the step is encoded into
EgoSpeed / RadarStatus / RadarObject frames; camera, LiDAR (when due) and ground truth (every tick)
go to sensors.mcap, stamped with the drive's wall-clock start plus the simulated time. The run ends
with the episode (finish, collision, road departure), at `max_time_s`, or when `stop` is set
(seo-record sets it on SIGTERM/SIGINT) — the files are finished in every case: can.log flushed, the
MCAP summary and footer written, meta.yaml saying why it ended.

Pacing: ``asap`` (default) runs the simulator as fast as it goes; ``realtime`` holds each tick to the
drive's own time (one tick of `dt` per `dt` of wall time), as the buses of a vehicle would carry it.
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import platform
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from seod_drivers.ars408_codec import Ars408Options
from seod_drivers.ars408_emulator import Ars408Emulator
from seod_drivers.can_codec import ActuatorCodec, CanCodec, RadarScanEncoder
from seod_drivers.recording import RecordingWriter
from seod_drivers.recording_format import CAN_LOG, FORMAT, META, SENSORS_MCAP, asdict_scenario
from seod_sim.autopilot import GroundTruthPolicy
from seod_sim.scenario import Scenario
from seod_sim.worlds import make_world

from seod.resources import portable_name


@dataclass
class RecordSummary:
    directory: Path
    ticks: int
    t: float
    finished: bool
    collided: bool
    off_road: bool
    counts: dict[str, int]
    interrupted: bool = False


Pace = Literal["asap", "realtime"]
PACES: tuple[Pace, ...] = ("asap", "realtime")


def _version(pkg: str) -> str:
    try:
        return importlib.metadata.version(pkg)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def record_scenario(
    scenario: Scenario,
    out_dir: Path | str,
    seed: int | None = None,
    dt: float = 0.02,
    max_time_s: float = 60.0,
    dbc: Path | None = None,
    *,
    pace: Pace = "asap",
    stop: threading.Event | None = None,
    world: str = "sim",
    ars408: Ars408Options | None = None,
) -> RecordSummary:
    """`ars408`: the radar is an ARS 408-21 with these options (its frames, config/ars408.dbc, in
    can.log; meta.yaml names the protocol and the options so the replay decodes it the same way)."""
    if pace not in PACES:
        raise ValueError(f"pace {pace!r}: expected one of {', '.join(PACES)}")
    out = Path(out_dir)
    sim = make_world(world, scenario, seed=seed, tau_s=dt)  # highway-env steps at dt
    policy = GroundTruthPolicy.for_simulator(sim)
    codec = CanCodec(dbc)
    actuator = ActuatorCodec(codec)
    radar: RadarScanEncoder | Ars408Emulator = RadarScanEncoder(codec)
    if ars408 is not None:
        radar = Ars408Emulator.configured(ars408)
    truth = sim.ground_truth()
    ticks = 0
    interrupted = False
    wall_start = time.monotonic()
    start_unix_ns = time.time_ns()  # the drive's wall-clock start: the origin of sensors.mcap's stamps
    with RecordingWriter(out, start_unix_ns=start_unix_ns) as writer:
        writer.write_frame(truth)
        while not truth.done and sim.t < max_time_s - 1e-9:
            if stop is not None and stop.is_set():
                interrupted = True
                break
            if pace == "realtime":
                left = wall_start + sim.t - time.monotonic()
                if left > 0:
                    (stop.wait if stop is not None else time.sleep)(left)
            command = policy.act(truth)
            writer.write_can(actuator.encode(command, timestamp=sim.t))
            step = sim.step(command, dt)
            truth = step.truth
            if step.radar is not None:
                for frame in radar.encode(step.radar, step.radar.timestamp):
                    writer.write_can(frame)
            for sensor_frame in (step.camera, step.lidar, truth):
                if sensor_frame is not None:
                    writer.write_frame(sensor_frame)
            ticks += 1
        counts = dict(writer.counts)
    meta: dict[str, Any] = {
        "format": FORMAT,
        "start_unix_ns": start_unix_ns,
        "start_utc": datetime.datetime.fromtimestamp(start_unix_ns / 1e9, datetime.UTC).isoformat(),
        "scenario": {"name": scenario.name, "file": portable_name(scenario.source) if scenario.source else None},
        "scenario_parameters": asdict_scenario(sim.scenario),  # as the world drove it
        "seed": sim.seed,
        "world": world,
        "dt_s": dt,
        "pace": pace,
        "target_speed_mps": sim.target_speed_mps,
        "obstacles": [
            {"id": o.id, "x_m": o.x_m, "y_m": o.y_m, "radius_m": o.radius_m} for o in sim.obstacles
        ],
        "files": {"can": CAN_LOG, "sensors": SENSORS_MCAP},
        "counts": counts,
        "result": {
            "ticks": ticks,
            "t_s": sim.t,
            "finished": truth.finished,
            "collided": truth.collided,
            "off_road": truth.off_road,
            "interrupted": interrupted,  # stopped by a signal: the files are complete up to here
        },
        "versions": {
            "seod": _version("seod"),
            "python": platform.python_version(),
            "numpy": _version("numpy"),
            "python-can": _version("python-can"),
            "cantools": _version("cantools"),
            "mcap": _version("mcap"),
            "foxglove-sdk": _version("foxglove-sdk"),
        },
        "dbc": portable_name(codec.path),
    }
    if ars408 is not None:
        meta["radar"] = {"protocol": "ars408", "options": dataclasses.asdict(ars408)}
    tmp = out / (META + ".tmp")
    tmp.write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
    tmp.replace(out / META)
    return RecordSummary(
        out, ticks, sim.t, truth.finished, truth.collided, truth.off_road, counts, interrupted
    )
