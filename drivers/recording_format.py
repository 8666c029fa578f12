"""The recording format: a directory with ``can.log``, ``sensors.mcap`` and ``meta.yaml``.

``can.log`` — candump format (python-can `can.Logger`; play it with ``python -m can.player``): the
radar frames (EgoSpeed, RadarStatus, RadarObject × n per scan) and one ActuatorCommand frame per
tick, channel ``sim``, timestamps = simulated seconds since the start. Every frame decodes with
config/seod.dbc.

``sensors.mcap`` — MCAP (written with the `mcap` package, zstd chunks), JSON messages
(message encoding ``json``, schema encoding ``jsonschema``; binary data base64, so the encoding is
binary-safe and the files open in Foxglove). log_time = publish_time = round(t · 1e9) ns.

- topic ``/camera``, schema ``foxglove.RawImage``: ``timestamp {sec, nsec}``, ``frame_id``,
  ``width``, ``height``, ``encoding: "rgb8"``, ``step``, ``data`` (base64 of the H×W×3 uint8 bytes),
  plus ``seq`` and ``t`` (the frame's timestamp, exact float seconds);
- topic ``/lidar``, schema ``foxglove.LaserScan``: ``timestamp``, ``frame_id``, ``pose`` (identity),
  ``start_angle``, ``end_angle``, ``ranges`` (float32 values as JSON numbers, exact),
  ``intensities`` (empty), plus ``seq``, ``t``, ``angle_increment``, ``range_max``;
- topic ``/ground_truth``, schema ``seod.GroundTruth``: ``t``, ``seq``, ego ``x_m``, ``y_m``,
  ``yaw_rad``, ``speed_mps``, ``steering_rad``, ``collided``, ``off_road``, ``finished`` and
  ``obstacles`` [{id, x_m, y_m, radius_m, r, xi}].

``meta.yaml`` — scenario (name, file, full parameters), seed, dt, versions, counts and the result.

`seod_drivers.recording.RecordingReader` reads a directory back, frame for frame identical to what was recorded. A
truncated or corrupt file is read up to the damage; `damage` then names the file, the byte offset
where the readable part ends and why. Reading is bounded whatever the bytes: a can.log line longer
than `MAX_LINE_BYTES` or stamped with a non-finite time is damage; an MCAP chunk is inflated by this
module, never beyond its declared size nor beyond `MAX_CHUNK_BYTES` (a crafted lz4 chunk whose
declared size is ignored would otherwise inflate to gigabytes); meta.yaml is bounded in size
(`RecordingError`, naming the file).
"""

from __future__ import annotations

import base64
import dataclasses
from typing import Any

import numpy as np
from seod_drivers.frame_codec import truth_from_meta, truth_meta

from seod.drivers import CameraFrame, Frame, GroundTruth, LidarFrame
from seod.resources import portable_name

CAN_LOG, SENSORS_MCAP, META = "can.log", "sensors.mcap", "meta.yaml"
MAX_LINE_BYTES = 512  # a candump line of a CAN FD frame is ~170 bytes
MAX_CHUNK_BYTES = 64 * 1024 * 1024  # the writer's chunks are 256 KiB; a camera message is ~33 KiB
MAX_META_BYTES = 1024 * 1024
CAN_CHANNEL = "sim"
TOPICS = {"camera": "/camera", "lidar": "/lidar", "truth": "/ground_truth"}

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "camera": (
        "foxglove.RawImage",
        {
            "title": "foxglove.RawImage",
            "type": "object",
            "properties": {
                "timestamp": _TIME,
                "frame_id": {"type": "string"},
                "width": {"type": "integer"},
                "height": {"type": "integer"},
                "encoding": {"type": "string"},
                "step": {"type": "integer"},
                "data": {"type": "string", "contentEncoding": "base64"},
                "seq": {"type": "integer"},
                "t": {"type": "number", "description": "frame timestamp, seconds"},
            },
        },
    ),
    "lidar": (
        "foxglove.LaserScan",
        {
            "title": "foxglove.LaserScan",
            "type": "object",
            "properties": {
                "timestamp": _TIME,
                "frame_id": {"type": "string"},
                "pose": {"type": "object"},
                "start_angle": {"type": "number"},
                "end_angle": {"type": "number"},
                "ranges": {"type": "array", "items": {"type": "number"}},
                "intensities": {"type": "array", "items": {"type": "number"}},
                "seq": {"type": "integer"},
                "t": {"type": "number"},
                "angle_increment": {"type": "number"},
                "range_max": {"type": "number"},
            },
        },
    ),
    "truth": (
        "seod.GroundTruth",
        {
            "title": "seod.GroundTruth",
            "type": "object",
            "properties": {
                "t": {"type": "number"},
                "seq": {"type": "integer"},
                "x_m": {"type": "number"},
                "y_m": {"type": "number"},
                "yaw_rad": {"type": "number"},
                "speed_mps": {"type": "number"},
                "steering_rad": {"type": "number"},
                "collided": {"type": "boolean"},
                "off_road": {"type": "boolean"},
                "finished": {"type": "boolean"},
                "obstacles": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": {
                            k: {"type": "number"} for k in ("id", "x_m", "y_m", "radius_m", "r", "xi")
                        },
                    },
                },
            },
        },
    ),
}


def ns(t: float) -> int:
    return round(t * 1e9)


def _stamp(t: float) -> dict[str, int]:
    whole = ns(t)
    return {"sec": whole // 1_000_000_000, "nsec": whole % 1_000_000_000}


def frame_to_json(frame: Frame) -> tuple[str, dict[str, Any]]:
    """(stream, JSON message) of a camera, LiDAR or ground-truth frame."""
    if isinstance(frame, CameraFrame):
        h, w, _ = frame.image.shape
        return "camera", {
            "timestamp": _stamp(frame.timestamp),
            "frame_id": "camera",
            "width": w,
            "height": h,
            "encoding": "rgb8",
            "step": w * 3,
            "data": base64.b64encode(np.ascontiguousarray(frame.image).tobytes()).decode("ascii"),
            "seq": frame.seq,
            "t": frame.timestamp,
        }
    if isinstance(frame, LidarFrame):
        n = len(frame.ranges)
        return "lidar", {
            "timestamp": _stamp(frame.timestamp),
            "frame_id": "lidar",
            "pose": {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
            "start_angle": frame.angle_min,
            "end_angle": frame.angle_min + frame.angle_increment * (n - 1),
            "ranges": [float(r) for r in frame.ranges],
            "intensities": [],
            "seq": frame.seq,
            "t": frame.timestamp,
            "angle_increment": frame.angle_increment,
            "range_max": frame.range_max,
        }
    if isinstance(frame, GroundTruth):
        return "truth", {"t": frame.timestamp, "seq": frame.seq, **truth_meta(frame)}
    raise TypeError(f"{type(frame).__name__} is not recorded in MCAP")


def frame_from_json(stream: str, m: dict[str, Any]) -> Frame:
    if stream == "camera":
        raw = base64.b64decode(m["data"], validate=True)
        image = np.frombuffer(raw, dtype=np.uint8).reshape(int(m["height"]), int(m["width"]), 3).copy()
        return CameraFrame(float(m["t"]), int(m["seq"]), image)
    if stream == "lidar":
        ranges = np.array(m["ranges"], dtype=np.float32)
        return LidarFrame(
            float(m["t"]),
            int(m["seq"]),
            ranges,
            float(m["start_angle"]),
            float(m["angle_increment"]),
            float(m["range_max"]),
        )
    if stream == "truth":
        return truth_from_meta(float(m["t"]), int(m["seq"]), m)
    raise ValueError(f"unknown stream {stream!r}")


def asdict_scenario(scenario: Any) -> dict[str, Any]:
    d = dataclasses.asdict(scenario)
    d["source"] = portable_name(d["source"]) if d.get("source") is not None else None  # no machine paths
    d["obstacle_zone"] = list(d["obstacle_zone"])
    if isinstance(d["obstacles"], tuple):  # listed obstacles (YAML has no tuples)
        d["obstacles"] = list(d["obstacles"])
    return d
