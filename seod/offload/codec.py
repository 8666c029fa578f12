"""The offload message: a JSON header (in Zenoh's attachment) and the tensors' bytes (the payload).

Header, UTF-8 JSON, one object:

    {"seod": 1, "kind": "request" | "reply", "vehicle": str, "model": str, "window": int, "seq": int,
     "encoding": "raw" | "zlib", "tensors": [{"name": str, "dtype": "<f4", "shape": [1, 3, 64, 64]}, …],
     "budget_ms": float (request: time left until the sender's fallback tick, as a duration),
     "server_ms": float (reply: time at the edge, received → reply), "queue_ms": float (reply: the part
     of it spent queued), "backlog_ms": float (reply: the wait a new request would see at the edge now)}

Payload: the tensors' C-order little-endian bytes, concatenated in header order; with "zlib" the
concatenation is one zlib stream. The bits actually sent (payload + header) set the transmission
energy, so the encoding is an energy lever (measured in bench/offload_rtt.py).

Decoding never trusts the header: dtypes come from a whitelist, shapes are bounded, the declared size
must match the payload exactly, and zlib is inflated with an output cap (no decompression bombs).
Every failure is a `CodecError` with a short machine-readable `code`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from seod.inference import TensorSpec

VERSION = 1
Encoding = Literal["raw", "zlib"]
ENCODINGS: tuple[Encoding, ...] = ("raw", "zlib")
Kind = Literal["request", "reply"]
#: The Zenoh encoding string set on offload payloads (informative; the header is authoritative).
ZENOH_ENCODING = "application/x-seod-tensors;v1"
DEFAULT_MAX_BYTES = 16 * 1024 * 1024
MAX_RANK = 8
MAX_TENSORS = 16
MAX_HEADER_BYTES = 16 * 1024
MAX_NAME = 128
MAX_MS = 1e9  # a duration in a header: beyond ~11 days it is damage, not a budget

# Little-endian (or byte-order-free) element types only: no object, string or structured dtypes.
_DTYPES: dict[str, np.dtype[Any]] = {
    np.dtype(t).str: np.dtype(t)
    for t in ("<f4", "<f8", "<f2", "|i1", "<i2", "<i4", "<i8", "|u1", "<u2", "<u4", "<u8", "|b1")
}


class CodecError(ValueError):
    """A message that cannot be decoded; `code` names the kind of damage."""

    def __init__(self, code: str, detail: str) -> None:
        self.code = code
        self.detail = detail
        super().__init__(f"{code}: {detail}")


@dataclass(frozen=True)
class Header:
    kind: Kind
    vehicle: str
    model: str
    window: int
    seq: int
    encoding: Encoding
    tensors: tuple[TensorSpec, ...] = ()
    budget_ms: float | None = None
    server_ms: float | None = None
    queue_ms: float | None = None
    backlog_ms: float | None = None

    @property
    def tag(self) -> tuple[str, str, int, int]:
        """What a reply must echo to be accepted: (vehicle, model, window, seq)."""
        return (self.vehicle, self.model, self.window, self.seq)

    def to_json(self) -> bytes:
        body: dict[str, Any] = {
            "seod": VERSION,
            "kind": self.kind,
            "vehicle": self.vehicle,
            "model": self.model,
            "window": self.window,
            "seq": self.seq,
            "encoding": self.encoding,
            "tensors": [{"name": t.name, "dtype": t.dtype.str, "shape": list(t.shape)} for t in self.tensors],
        }
        if self.budget_ms is not None:
            body["budget_ms"] = self.budget_ms
        for key in ("server_ms", "queue_ms", "backlog_ms"):
            value = getattr(self, key)
            if value is not None:
                body[key] = value
        return json.dumps(body, separators=(",", ":")).encode()


@dataclass(frozen=True)
class Message:
    """An encoded message: `attachment` carries the header, `payload` the data."""

    header: Header
    attachment: bytes
    payload: bytes
    raw_bytes: int = field(default=0)  # tensor bytes before encoding

    @property
    def wire_bytes(self) -> int:
        return len(self.attachment) + len(self.payload)

    @property
    def wire_bits(self) -> int:
        return 8 * self.wire_bytes


def encode(
    kind: Kind,
    tensors: Mapping[str, np.ndarray],
    *,
    vehicle: str,
    model: str,
    window: int,
    seq: int,
    encoding: Encoding = "raw",
    level: int = 1,
    budget_ms: float | None = None,
    server_ms: float | None = None,
    queue_ms: float | None = None,
    backlog_ms: float | None = None,
) -> Message:
    """Encode `tensors` (name → array) into a message; `level` is zlib's (1: fastest)."""
    if encoding not in ENCODINGS:
        raise ValueError(f"unknown encoding {encoding!r}; expected one of {', '.join(ENCODINGS)}")
    specs: list[TensorSpec] = []
    chunks: list[bytes] = []
    for name, array in tensors.items():
        a = np.asarray(array, order="C")  # (ascontiguousarray would make a 0-d array 1-d)
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        if a.dtype.str not in _DTYPES:
            raise ValueError(f"tensor {name!r}: dtype {a.dtype} cannot be sent")
        specs.append(TensorSpec(name, tuple(int(s) for s in a.shape), a.dtype))
        chunks.append(a.tobytes())
    data = b"".join(chunks)
    payload = zlib.compress(data, level) if encoding == "zlib" else data
    header = Header(
        kind, vehicle, model, window, seq, encoding, tuple(specs), budget_ms, server_ms, queue_ms, backlog_ms
    )
    return Message(header, header.to_json(), payload, len(data))


def with_budget(message: Message, budget_ms: float) -> Message:
    """The same message with the request's budget set (the header is re-serialised, the data kept)."""
    header = dataclasses.replace(message.header, budget_ms=round(budget_ms, 3))
    return Message(header, header.to_json(), message.payload, message.raw_bytes)


def _field(body: Mapping[str, Any], name: str, kind: type | tuple[type, ...]) -> Any:
    value = body.get(name)
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise CodecError("bad_header", f"field {name!r} missing or not {getattr(kind, '__name__', kind)}")
    return value


def _optional_ms(body: Mapping[str, Any], name: str) -> float | None:
    value = body.get(name)
    if value is None:
        return None
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value if isinstance(value, float) else 0.0)
        or not 0 <= value <= MAX_MS  # (an int beyond a float's range would raise in math.isfinite)
    ):
        raise CodecError("bad_header", f"field {name!r} must be a finite number in [0, {MAX_MS:g}]")
    return float(value)


def _name(body: Mapping[str, Any], key: str) -> str:
    value = _field(body, key, str)
    if not value or len(value) > MAX_NAME:
        raise CodecError("bad_header", f"field {key!r} must be 1..{MAX_NAME} characters")
    return str(value)


def parse_header(attachment: bytes | None, *, max_bytes: int = DEFAULT_MAX_BYTES) -> Header:
    if attachment is None:
        raise CodecError("no_header", "the message has no attachment (header)")
    if len(attachment) > MAX_HEADER_BYTES:
        raise CodecError("bad_header", f"header of {len(attachment)} bytes exceeds {MAX_HEADER_BYTES}")
    try:
        body = json.loads(attachment)
    except (ValueError, RecursionError) as exc:  # ValueError: also a >4300-digit integer (int_max_str_digits)
        raise CodecError("bad_header", f"not JSON: {str(exc)[:120]}") from None
    if not isinstance(body, dict):
        raise CodecError("bad_header", "not a JSON object")
    if type(body.get("seod")) is not int or body["seod"] != VERSION:  # (True == 1 in Python)
        raise CodecError("bad_version", f"expected seod version {VERSION}, got {body.get('seod')!r}")
    kind = body.get("kind")
    if kind not in ("request", "reply"):
        raise CodecError("bad_header", f"kind must be 'request' or 'reply', got {kind!r}")
    encoding = body.get("encoding")
    if encoding not in ENCODINGS:
        raise CodecError("bad_encoding", f"encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
    window = _field(body, "window", int)
    seq = _field(body, "seq", int)
    if window < 0 or seq < 0 or window >= 2**63 or seq >= 2**63:
        raise CodecError("bad_header", "window and seq must be integers in [0, 2^63)")
    raw_tensors = _field(body, "tensors", list)
    if len(raw_tensors) > MAX_TENSORS:
        raise CodecError("bad_header", f"more than {MAX_TENSORS} tensors")
    specs: list[TensorSpec] = []
    total = 0
    for i, t in enumerate(raw_tensors):
        if not isinstance(t, dict):
            raise CodecError("bad_header", f"tensors[{i}] is not an object")
        name = _name(t, "name")
        dtype_text = t.get("dtype")
        dtype = _DTYPES.get(dtype_text) if isinstance(dtype_text, str) else None
        if dtype is None:
            raise CodecError("bad_dtype", f"tensors[{i}] ({name}): dtype {dtype_text!r} is not allowed")
        shape = t.get("shape")
        if (
            not isinstance(shape, list)
            or len(shape) > MAX_RANK
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= max_bytes for s in shape)
        ):
            raise CodecError("bad_shape", f"tensors[{i}] ({name}): shape {shape!r} is not a list of sizes")
        nbytes = math.prod(shape) * dtype.itemsize
        total += nbytes
        if total > max_bytes:
            raise CodecError("too_large", f"the tensors declare more than {max_bytes} bytes")
        specs.append(TensorSpec(name, tuple(shape), dtype))
    if len({s.name for s in specs}) != len(specs):
        raise CodecError("bad_header", "tensor names repeat")
    return Header(
        kind,
        _name(body, "vehicle"),
        _name(body, "model"),
        window,
        seq,
        encoding,
        tuple(specs),
        _optional_ms(body, "budget_ms"),
        _optional_ms(body, "server_ms"),
        _optional_ms(body, "queue_ms"),
        _optional_ms(body, "backlog_ms"),
    )


def _nbytes(spec: TensorSpec) -> int:
    return math.prod(s or 0 for s in spec.shape) * spec.dtype.itemsize


def decode_payload(
    header: Header, payload: bytes, *, max_bytes: int = DEFAULT_MAX_BYTES
) -> dict[str, np.ndarray]:
    """The tensors of a message whose header was parsed by `parse_header`."""
    total = sum(_nbytes(s) for s in header.tensors)
    if len(payload) > max_bytes:
        raise CodecError("too_large", f"payload of {len(payload)} bytes exceeds {max_bytes}")
    if header.encoding == "zlib":
        inflater = zlib.decompressobj()
        try:
            data = inflater.decompress(payload, total + 1)  # cap: one byte more than declared
        except zlib.error as exc:
            raise CodecError("bad_payload", f"zlib: {exc}") from None
        if len(data) != total or not inflater.eof or inflater.unused_data or inflater.unconsumed_tail:
            raise CodecError("bad_payload", f"zlib stream does not inflate to exactly {total} bytes")
    else:
        data = payload
        if len(data) != total:
            raise CodecError("bad_payload", f"payload has {len(data)} bytes, the header declares {total}")
    tensors: dict[str, np.ndarray] = {}
    offset = 0
    for spec in header.tensors:
        n = _nbytes(spec)
        shape = tuple(s or 0 for s in spec.shape)
        tensors[spec.name] = np.frombuffer(
            data, dtype=spec.dtype, count=n // spec.dtype.itemsize, offset=offset
        ).reshape(shape)
        offset += n
    return tensors


def decode(
    attachment: bytes | None,
    payload: bytes,
    *,
    kind: Kind,
    max_bytes: int = DEFAULT_MAX_BYTES,
    expect: Mapping[str, TensorSpec] | None = None,
) -> tuple[Header, dict[str, np.ndarray]]:
    """Parse and check a whole message of `kind`; `expect` (name → spec) checks names, dtypes, shapes."""
    header = parse_header(attachment, max_bytes=max_bytes)
    if header.kind != kind:
        raise CodecError("bad_header", f"expected a {kind}, got a {header.kind}")
    if expect is not None:
        check_tensors(header.tensors, expect)
    return header, decode_payload(header, payload, max_bytes=max_bytes)


def check_tensors(got: tuple[TensorSpec, ...], expect: Mapping[str, TensorSpec]) -> None:
    """The declared tensors are exactly `expect` by name, with matching dtype and shape."""
    names = [t.name for t in got]
    if sorted(names) != sorted(expect):
        raise CodecError("bad_tensors", f"expected tensors {sorted(expect)}, got {names}")
    for t in got:
        want = expect[t.name]
        concrete = tuple(s or 0 for s in t.shape)
        if t.dtype != want.dtype:
            raise CodecError("bad_dtype", f"{t.name}: expected {want.dtype.name}, got {t.dtype.name}")
        if not want.accepts_shape(concrete):
            raise CodecError("bad_shape", f"{t.name}: expected {want.describe()}, got {list(concrete)}")
