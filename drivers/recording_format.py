"""The recording format: a directory with ``can.log``, ``sensors.mcap`` and ``meta.yaml``.

``can.log`` — candump format (python-can `can.Logger`; play it with ``python -m can.player``): the
radar frames (EgoSpeed, RadarStatus, RadarObject × n per scan) and one ActuatorCommand frame per
tick, channel ``sim``, timestamps = simulated seconds since the start. Every frame decodes with
config/seod.dbc.

``sensors.mcap`` (layout ``seod-recording/2``) — MCAP written by the Foxglove SDK (`foxglove-sdk`,
zstd chunks), camera and LiDAR in the canonical Foxglove schemas of that package, so the file opens in
Foxglove as it is. Time is real: the drive's wall-clock start (``start_unix_ns``, UTC) plus the
simulated time t of the message, in ns; a message's log_time = publish_time = its header timestamp
= ``start_unix_ns + round(t · 1e9)``.

- ``/camera``: ``foxglove.RawImage`` (protobuf): frame_id ``camera``, ``rgb8``, step = 3·width;
- ``/lidar``: ``foxglove.LaserScan`` (protobuf): frame_id ``lidar``, identity pose, ``start_angle``,
  ``end_angle`` (beam k at start + k·(end − start)/(n − 1)), float32 ``ranges``, no intensities;
- ``/seod/frames``: ``seod.FrameInfo`` (JSON), one just before each camera or LiDAR message, with
  the same log_time — what replay needs and the Foxglove messages have no field for: ``topic``, the
  driver's ``seq``, the exact simulated time ``t_s`` (a float64; the ns stamps round it), and for
  LiDAR the sensor's exact ``angle_increment_rad`` and ``range_max_m``;
- ``/ground_truth``: ``seod.GroundTruth`` (JSON): ``t``, ``seq``, ego ``x_m``, ``y_m``,
  ``yaw_rad``, ``speed_mps``, ``steering_rad``, ``collided``, ``off_road``, ``finished`` and
  ``obstacles`` [{id, x_m, y_m, radius_m, r, xi}].

A metadata record ``seod.recording`` holds ``format`` and ``start_unix_ns``. The layout before it,
``seod-recording/1`` (JSON copies of the Foxglove schemas with extra fields, time from epoch 0), is
recognised and refused by name (`OldLayoutError`): re-record such a drive.

``meta.yaml`` — format, the wall-clock start, scenario (name, file, full parameters), seed, dt,
versions, counts and the result.

`seod_drivers.recording.RecordingReader` reads a directory back, frame for frame identical to what was
recorded. A truncated or corrupt file is read up to the damage; `damage` then names the file, the byte
offset where the readable part ends and why.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path
from typing import Any

import numpy as np
from seod_drivers.frame_codec import truth_from_meta, truth_meta

from seod.drivers import CameraFrame, Frame, GroundTruth, LidarFrame
from seod.resources import portable_name

CAN_LOG, SENSORS_MCAP, META = "can.log", "sensors.mcap", "meta.yaml"
FORMAT = "seod-recording/2"
OLD_FORMAT = "seod-recording/1"
METADATA_NAME = "seod.recording"
MAX_LINE_BYTES = 512  # a candump line of a CAN FD frame is ~170 bytes
MAX_CHUNK_BYTES = 64 * 1024 * 1024  # the writer's chunks are 256 KiB; a camera message is ~33 KiB
MAX_META_BYTES = 1024 * 1024
CAN_CHANNEL = "sim"
TOPICS = {"camera": "/camera", "lidar": "/lidar", "truth": "/ground_truth"}
INFO_TOPIC = "/seod/frames"
FOXGLOVE_SCHEMAS = {"camera": "foxglove.RawImage", "lidar": "foxglove.LaserScan"}
STREAMS = tuple(TOPICS)

_NUMBER = {"type": "number"}
INFO_SCHEMA: dict[str, Any] = {
    "title": "seod.FrameInfo",
    "type": "object",
    "description": "replay data of the camera or LiDAR message that follows on `topic` (same log_time)",
    "properties": {
        "topic": {"type": "string"},
        "seq": {"type": "integer", "description": "the driver's frame sequence number"},
        "t_s": {"type": "number", "description": "simulated time of the frame, s (exact float64)"},
        "angle_increment_rad": {"type": "number", "description": "LiDAR only: angle between beams"},
        "range_max_m": {"type": "number", "description": "LiDAR only: what a beam without a return reads"},
    },
    "required": ["topic", "seq", "t_s"],
}
TRUTH_SCHEMA: dict[str, Any] = {
    "title": "seod.GroundTruth",
    "type": "object",
    "properties": {
        "t": _NUMBER,
        "seq": {"type": "integer"},
        "x_m": _NUMBER,
        "y_m": _NUMBER,
        "yaw_rad": _NUMBER,
        "speed_mps": _NUMBER,
        "steering_rad": _NUMBER,
        "collided": {"type": "boolean"},
        "off_road": {"type": "boolean"},
        "finished": {"type": "boolean"},
        "obstacles": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {k: _NUMBER for k in ("id", "x_m", "y_m", "radius_m", "r", "xi")},
            },
        },
    },
}


class OldLayoutError(ValueError):
    """A recording in a layout this seod no longer reads (names the file and what to do)."""


def ns(t: float) -> int:
    return round(t * 1e9)


def stream_of(frame: Frame) -> str:
    if isinstance(frame, CameraFrame):
        return "camera"
    if isinstance(frame, LidarFrame):
        return "lidar"
    if isinstance(frame, GroundTruth):
        return "truth"
    raise TypeError(f"{type(frame).__name__} is not recorded in MCAP")


def foxglove_message(frame: CameraFrame | LidarFrame, log_time: int) -> Any:
    """The canonical Foxglove message of a camera or LiDAR frame stamped `log_time` (ns, Unix)."""
    from foxglove.messages import LaserScan, Pose, Quaternion, RawImage, Timestamp, Vector3

    stamp = Timestamp(log_time // 1_000_000_000, log_time % 1_000_000_000)
    if isinstance(frame, CameraFrame):
        h, w, _ = frame.image.shape
        data = np.ascontiguousarray(frame.image, dtype=np.uint8).tobytes()
        return RawImage(
            timestamp=stamp, frame_id="camera", width=w, height=h, encoding="rgb8", step=w * 3, data=data
        )
    n = len(frame.ranges)
    return LaserScan(
        timestamp=stamp,
        frame_id="lidar",
        pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        start_angle=frame.angle_min,
        end_angle=frame.angle_min + frame.angle_increment * (n - 1),
        ranges=[float(r) for r in frame.ranges],
    )


def frame_info(frame: CameraFrame | LidarFrame, topic: str) -> dict[str, Any]:
    info: dict[str, Any] = {"topic": topic, "seq": frame.seq, "t_s": frame.timestamp}
    if isinstance(frame, LidarFrame):
        info |= {"angle_increment_rad": frame.angle_increment, "range_max_m": frame.range_max}
    return info


def truth_json(frame: GroundTruth) -> dict[str, Any]:
    return {"t": frame.timestamp, "seq": frame.seq, **truth_meta(frame)}


@functools.lru_cache(maxsize=16)
def message_class(name: str, encoding: str, data: bytes) -> Any:
    """The protobuf class of schema `name` from the file's own schema record (a FileDescriptorSet)."""
    if encoding != "protobuf":
        raise ValueError(f"schema {name}: encoding {encoding!r}, expected 'protobuf'")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _check(ok: bool, what: str) -> None:
    if not ok:
        raise ValueError(what)


def decode_sensor(stream: str, message: Any, info: dict[str, Any]) -> CameraFrame | LidarFrame:
    """A camera or LiDAR frame from its decoded Foxglove message and its seod.FrameInfo."""
    seq, t = info.get("seq"), info.get("t_s")
    ok = type(seq) is int and seq >= 0 and type(t) is float and np.isfinite(t)
    _check(ok, f"bad frame info {info!r:.200}")
    assert isinstance(seq, int) and isinstance(t, float)
    if stream == "camera":
        h, w = int(message.height), int(message.width)
        _check(message.encoding == "rgb8", f"image encoding {message.encoding!r:.40}, expected 'rgb8'")
        _check(message.step == 3 * w and len(message.data) == h * w * 3 and h * w > 0, "image size mismatch")
        image = np.frombuffer(message.data, dtype=np.uint8).reshape(h, w, 3).copy()
        return CameraFrame(t, seq, image)
    increment, range_max = info.get("angle_increment_rad"), info.get("range_max_m")
    ok = type(increment) is float and type(range_max) is float
    _check(ok, "LiDAR frame info without its beam geometry")
    assert isinstance(increment, float) and isinstance(range_max, float)
    ranges = np.array(message.ranges, dtype=np.float32)
    return LidarFrame(t, seq, ranges, float(message.start_angle), increment, range_max)


def decode_truth(m: Any) -> GroundTruth:
    _check(isinstance(m, dict), "ground truth is not a JSON object")
    return truth_from_meta(float(m["t"]), int(m["seq"]), m)


class StreamDecoder:
    """Turns the records of sensors.mcap, in file order, into the frames of one stream.

    Camera and LiDAR messages are decoded with the file's own schema record and paired with the
    seod.FrameInfo logged just before them (same topic and log_time); anything else is a ValueError,
    which the reader reports as damage at the record holding it.
    """

    def __init__(self, stream: str, path: Path) -> None:
        if stream not in STREAMS:
            raise ValueError(f"unknown stream {stream!r}: expected one of {', '.join(STREAMS)}")
        self.stream, self.topic, self.path = stream, TOPICS[stream], path
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, str] = {}
        self.message_class: Any = None
        self.pending: tuple[int, dict[str, Any]] | None = None  # (log_time, info) of our topic
        self.sensor_channels = 0

    def feed(self, r: Any) -> tuple[float, Frame] | None:
        kind = type(r).__name__
        if kind == "Schema":
            self.schemas[r.id] = (r.name, r.encoding, bytes(r.data))
        elif kind == "Channel":
            self._channel(r)
        elif kind == "Message":
            topic = self.channels.get(r.channel_id)
            if topic == INFO_TOPIC and self.stream != "truth":
                info = json.loads(r.data)
                if isinstance(info, dict) and info.get("topic") == self.topic:
                    self.pending = (r.log_time, info)
            elif topic == self.topic:
                return self._frame(r)
        return None

    def _channel(self, r: Any) -> None:
        self.channels[r.id] = r.topic
        name, encoding, data = self.schemas.get(r.schema_id, ("", "", b""))
        streams = {TOPICS[s]: s for s in FOXGLOVE_SCHEMAS}
        if r.topic in streams:
            self.sensor_channels += 1
            if name.startswith("foxglove.") and encoding == "jsonschema":  # the old layout's copies
                raise OldLayoutError(
                    f"{self.path}: recorded in the old layout {OLD_FORMAT} (hand-written JSON copies of "
                    f"the Foxglove schemas); this seod reads {FORMAT}: record the drive again with seo-record"
                )
        expected = FOXGLOVE_SCHEMAS.get(self.stream) or TRUTH_SCHEMA["title"]
        if r.topic == self.topic:
            if name != expected:
                raise ValueError(f"channel {r.topic}: schema {name!r:.60}, expected {expected!r}")
            if self.stream != "truth":
                self.message_class = message_class(name, encoding, data)
        elif r.topic == INFO_TOPIC and name != INFO_SCHEMA["title"]:
            raise ValueError(f"channel {r.topic}: schema {name!r:.60}, expected {INFO_SCHEMA['title']!r}")

    def _frame(self, r: Any) -> tuple[float, Frame]:
        if self.stream == "truth":
            frame: Frame = decode_truth(json.loads(r.data))
        else:
            if self.pending is None or self.pending[0] != r.log_time:
                raise ValueError(f"a {self.topic} message without its {INFO_TOPIC} record")
            frame = decode_sensor(self.stream, self.message_class.FromString(bytes(r.data)), self.pending[1])
            self.pending = None
        return ns(frame.timestamp) / 1e9, frame  # the recorded instant, at the log's ns resolution


def asdict_scenario(scenario: Any) -> dict[str, Any]:
    d = dataclasses.asdict(scenario)
    d["source"] = portable_name(d["source"]) if d.get("source") is not None else None  # no machine paths
    d["obstacle_zone"] = list(d["obstacle_zone"])
    if isinstance(d["obstacles"], tuple):  # listed obstacles (YAML has no tuples)
        d["obstacles"] = list(d["obstacles"])
    return d
