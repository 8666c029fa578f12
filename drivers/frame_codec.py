"""Binary encoding of frames for Zenoh: a small fixed header, a JSON metadata block, raw array bytes.

Layout (little-endian), version 1::

    offset  size  field
    0       4     magic  b"SEOF"
    4       1     version (1)
    5       1     kind: 1 camera, 2 lidar, 3 radar, 4 ground truth
    6       1     dtype of the array: 0 none, 1 uint8, 2 float32, 3 float64
    7       1     ndim (0..4)
    8       8     seq        u64
    16      8     timestamp  f64 (seconds, sender's clock)
    24      4     meta_len   u32
    28      4·ndim shape     u32 each
    ...     meta_len  metadata: a UTF-8 JSON object (see below)
    ...     rest  the array, C order, prod(shape)·itemsize bytes

Metadata per kind: camera ``{}`` (array: (H, W, 3) uint8); lidar ``{"angle_min", "angle_increment",
"range_max"}`` (array: (beams,) float32); radar ``{"ego_speed_mps"}`` (array: (n, 5) float64 rows
id, x, y, v_rel_x, v_rel_y); ground truth: every GroundTruth field except timestamp/seq, obstacles
as a list of objects (no array). JSON floats round-trip exactly, so decode(encode(f)) == f.
No pickle: a malformed payload raises `FrameFormatError`, nothing is executed — whatever the bytes:
the array size is computed in Python integers and bounded (`MAX_ARRAY_BYTES`), the metadata is bounded
in size and nesting (a 100 000-deep list or a 5000-digit integer is a format error, not a crash).
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

import numpy as np

from seod.drivers import CameraFrame, Frame, GroundTruth, LidarFrame, ObstacleTruth, RadarObject, RadarScan

MAGIC = b"SEOF"
VERSION = 1
HEADER = struct.Struct("<4sBBBBQdI")
KIND_CAMERA, KIND_LIDAR, KIND_RADAR, KIND_TRUTH = 1, 2, 3, 4
KIND_NAMES = {KIND_CAMERA: "camera", KIND_LIDAR: "lidar", KIND_RADAR: "radar", KIND_TRUTH: "truth"}
DTYPES: dict[int, np.dtype[Any] | None] = {
    0: None,
    1: np.dtype("<u1"),
    2: np.dtype("<f4"),
    3: np.dtype("<f8"),
}
MAX_NDIM = 4
MAX_ARRAY_BYTES = 64 * 1024 * 1024  # far above a camera frame; a bigger claim is damage, not data
MAX_META_BYTES = 64 * 1024
MAX_META_DEPTH = 8  # ground truth nests 3 deep ({"obstacles": [{...}]})


class FrameFormatError(ValueError):
    """A payload that is not a valid encoded frame."""


def _dtype_code(dtype: np.dtype[Any]) -> int:
    for code, dt in DTYPES.items():
        if dt is not None and dt == dtype.newbyteorder("<"):
            return code
    raise ValueError(f"unsupported dtype {dtype}")


def _pack(
    kind: int, seq: int, timestamp: float, array: np.ndarray[Any, Any] | None, meta: dict[str, Any]
) -> bytes:
    meta_bytes = json.dumps(meta, separators=(",", ":")).encode()
    if array is None:
        return HEADER.pack(MAGIC, VERSION, kind, 0, 0, seq, timestamp, len(meta_bytes)) + meta_bytes
    code = _dtype_code(array.dtype)
    arr = np.ascontiguousarray(array, dtype=DTYPES[code])
    head = HEADER.pack(MAGIC, VERSION, kind, code, arr.ndim, seq, timestamp, len(meta_bytes))
    return head + struct.pack(f"<{arr.ndim}I", *arr.shape) + meta_bytes + arr.tobytes()


def truth_meta(t: GroundTruth) -> dict[str, Any]:
    return {
        "x_m": t.x_m,
        "y_m": t.y_m,
        "yaw_rad": t.yaw_rad,
        "speed_mps": t.speed_mps,
        "steering_rad": t.steering_rad,
        "collided": t.collided,
        "off_road": t.off_road,
        "finished": t.finished,
        "obstacles": [
            {"id": o.id, "x_m": o.x_m, "y_m": o.y_m, "radius_m": o.radius_m, "r": o.r, "xi": o.xi}
            for o in t.obstacles
        ],
    }


def truth_from_meta(timestamp: float, seq: int, m: dict[str, Any]) -> GroundTruth:
    """Ground truth from its metadata; every number is converted here, so a string or a list where a
    number belongs is a ValueError/TypeError at the boundary, not a crash in whoever uses the frame."""
    raw_obstacles = m["obstacles"]
    if not isinstance(raw_obstacles, list):
        raise TypeError("obstacles must be a list")
    obstacles = tuple(
        ObstacleTruth(
            int(o["id"]),
            float(o["x_m"]),
            float(o["y_m"]),
            float(o["radius_m"]),
            float(o["r"]),
            float(o["xi"]),
        )
        for o in raw_obstacles
    )
    return GroundTruth(
        float(timestamp),
        int(seq),
        float(m["x_m"]),
        float(m["y_m"]),
        float(m["yaw_rad"]),
        float(m["speed_mps"]),
        float(m["steering_rad"]),
        obstacles,
        bool(m["collided"]),
        bool(m["off_road"]),
        bool(m["finished"]),
    )


def encode_frame(frame: Frame) -> bytes:
    if isinstance(frame, CameraFrame):
        return _pack(KIND_CAMERA, frame.seq, frame.timestamp, frame.image, {})
    if isinstance(frame, LidarFrame):
        meta = {
            "angle_min": frame.angle_min,
            "angle_increment": frame.angle_increment,
            "range_max": frame.range_max,
        }
        return _pack(KIND_LIDAR, frame.seq, frame.timestamp, frame.ranges, meta)
    if isinstance(frame, RadarScan):
        rows = np.array(
            [[o.id, o.x_m, o.y_m, o.v_rel_x_mps, o.v_rel_y_mps] for o in frame.objects], dtype=np.float64
        ).reshape(-1, 5)
        return _pack(KIND_RADAR, frame.seq, frame.timestamp, rows, {"ego_speed_mps": frame.ego_speed_mps})
    if isinstance(frame, GroundTruth):
        return _pack(KIND_TRUTH, frame.seq, frame.timestamp, None, truth_meta(frame))
    raise TypeError(f"cannot encode {type(frame).__name__}")


def decode_frame(payload: bytes | bytearray | memoryview) -> Frame:
    buf = memoryview(payload)
    if len(buf) < HEADER.size:
        raise FrameFormatError(f"{len(buf)} bytes: shorter than the {HEADER.size}-byte header")
    magic, version, kind, code, ndim, seq, timestamp, meta_len = HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise FrameFormatError(f"bad magic {bytes(magic)!r}")
    if version != VERSION:
        raise FrameFormatError(f"unsupported version {version}")
    if kind not in KIND_NAMES or code not in DTYPES or ndim > MAX_NDIM:
        raise FrameFormatError(f"bad kind/dtype/ndim {kind}/{code}/{ndim}")
    pos = HEADER.size
    if meta_len > MAX_META_BYTES:
        raise FrameFormatError(f"metadata of {meta_len} bytes exceeds {MAX_META_BYTES}")
    if len(buf) < pos + 4 * ndim + meta_len:
        raise FrameFormatError("truncated header")
    shape = struct.unpack_from(f"<{ndim}I", buf, pos)
    pos += 4 * ndim
    meta = _parse_meta(bytes(buf[pos : pos + meta_len]))
    pos += meta_len
    array: np.ndarray[Any, Any] | None = None
    dtype = DTYPES[code]
    if dtype is not None:
        size = math.prod(shape) * dtype.itemsize  # Python ints: (65536,)*4 must not wrap to 0
        if size > MAX_ARRAY_BYTES:
            raise FrameFormatError(f"array of shape {shape}: {size} bytes exceeds {MAX_ARRAY_BYTES}")
        if len(buf) - pos != size:
            raise FrameFormatError(f"array of shape {shape}: {len(buf) - pos} bytes, expected {size}")
        array = np.frombuffer(buf[pos:], dtype=dtype).reshape(shape).copy()
    elif len(buf) != pos:
        raise FrameFormatError(f"{len(buf) - pos} trailing bytes")
    try:
        return _build(kind, seq, timestamp, array, meta, code)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise FrameFormatError(f"{KIND_NAMES[kind]} frame: {exc!r}") from None


def _depth(value: Any, limit: int) -> int:
    """Nesting depth of parsed JSON, giving up (returning limit + 1) past `limit`."""
    if limit < 0:
        return 1
    if isinstance(value, dict):
        return 1 + max((_depth(v, limit - 1) for v in value.values()), default=0)
    if isinstance(value, list):
        return 1 + max((_depth(v, limit - 1) for v in value), default=0)
    return 0


def _parse_meta(raw: bytes) -> dict[str, Any]:
    # json raises ValueError for a >4300-digit integer and RecursionError for deep nesting: both are
    # damage in the payload, like a syntax error.
    try:
        meta = json.loads(raw)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise FrameFormatError(f"bad metadata: {str(exc)[:120]}") from None
    if not isinstance(meta, dict):
        raise FrameFormatError("metadata is not an object")
    if _depth(meta, MAX_META_DEPTH) > MAX_META_DEPTH:
        raise FrameFormatError(f"metadata nested deeper than {MAX_META_DEPTH}")
    return meta


def _build(
    kind: int, seq: int, ts: float, array: np.ndarray[Any, Any] | None, meta: dict[str, Any], code: int
) -> Frame:
    if kind == KIND_CAMERA:
        if array is None or code != 1 or array.ndim != 3 or array.shape[2] != 3:
            raise ValueError("camera needs an (H, W, 3) uint8 array")
        return CameraFrame(ts, seq, array)
    if kind == KIND_LIDAR:
        if array is None or code != 2 or array.ndim != 1:
            raise ValueError("lidar needs a (beams,) float32 array")
        return LidarFrame(
            ts, seq, array, float(meta["angle_min"]), float(meta["angle_increment"]), float(meta["range_max"])
        )
    if kind == KIND_RADAR:
        if array is None or code != 3 or array.ndim != 2 or array.shape[1] != 5:
            raise ValueError("radar needs an (n, 5) float64 array")
        objects = tuple(
            RadarObject(int(r[0]), float(r[1]), float(r[2]), float(r[3]), float(r[4])) for r in array
        )
        return RadarScan(ts, seq, objects, float(meta["ego_speed_mps"]))
    return truth_from_meta(ts, seq, meta)
