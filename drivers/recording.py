"""Writing and reading recordings (the format: `seod_drivers.recording_format`).

`RecordingWriter` writes a drive as it happens; `RecordingReader` reads a directory back, frame for
frame identical to what was recorded. A truncated or corrupt file is read up to the damage; `damage`
then names the file, the byte offset where the readable part ends and why. Reading is bounded whatever
the bytes: a can.log line longer than `MAX_LINE_BYTES` or stamped with a non-finite time is damage; an
MCAP chunk is inflated by this module, never beyond its declared size nor beyond `MAX_CHUNK_BYTES` (a
crafted lz4 chunk whose declared size is ignored would otherwise inflate to gigabytes); meta.yaml is
bounded in size (`RecordingError`, naming the file).
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
from seod_drivers.ars408_codec import Ars408Decoder, Ars408Options
from seod_drivers.can_codec import ActuatorCodec, CanCodec, ErrorCounts, RadarScanDecoder
from seod_drivers.recording_format import (
    CAN_CHANNEL,
    CAN_LOG,
    FORMAT,
    FOXGLOVE_SCHEMAS,
    INFO_SCHEMA,
    INFO_TOPIC,
    MAX_CHUNK_BYTES,
    MAX_LINE_BYTES,
    MAX_META_BYTES,
    META,
    METADATA_NAME,
    SENSORS_MCAP,
    STREAMS,
    TOPICS,
    TRUTH_SCHEMA,
    OldLayoutError,
    StreamDecoder,
    foxglove_message,
    frame_info,
    ns,
    stream_of,
    truth_json,
)

from seod.drivers import ActuatorCommand, CameraFrame, Frame, GroundTruth, LidarFrame


class RecordingWriter:
    """Writes one recording directory; use as a context manager (files are closed and finished).

    sensors.mcap is written by the Foxglove SDK's MCAP writer on a context of its own (so two
    recordings in one process never share a channel); `start_unix_ns` is the drive's wall-clock start
    (default: now), the origin of every MCAP timestamp.
    """

    def __init__(
        self, out_dir: Path | str, chunk_size: int = 256 * 1024, start_unix_ns: int | None = None
    ) -> None:
        import foxglove
        from foxglove.channels import LaserScanChannel, RawImageChannel
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.start_unix_ns = time.time_ns() if start_unix_ns is None else start_unix_ns
        self.can_logger = can.Logger(str(self.dir / CAN_LOG))
        self._context = foxglove.Context()
        options = MCAPWriteOptions(
            compression=MCAPCompression.Zstd, profile="", chunk_size=chunk_size, compression_threads=0
        )
        self.mcap = foxglove.open_mcap(
            self.dir / SENSORS_MCAP, allow_overwrite=True, context=self._context, writer_options=options
        )
        self.mcap.write_metadata(METADATA_NAME, {"format": FORMAT, "start_unix_ns": str(self.start_unix_ns)})
        ctx = self._context
        self._info = foxglove.Channel(INFO_TOPIC, schema=INFO_SCHEMA, context=ctx)
        self._channels: dict[str, Any] = {
            "camera": RawImageChannel(TOPICS["camera"], context=ctx),
            "lidar": LaserScanChannel(TOPICS["lidar"], context=ctx),
            "truth": foxglove.Channel(TOPICS["truth"], schema=TRUTH_SCHEMA, context=ctx),
        }
        self.counts: dict[str, int] = {"can_frames": 0, **dict.fromkeys(STREAMS, 0)}

    def write_can(self, msg: can.Message) -> None:
        msg.channel = CAN_CHANNEL
        self.can_logger(msg)
        self.counts["can_frames"] += 1

    def write_frame(self, frame: Frame) -> None:
        stream = stream_of(frame)
        stamp = self.start_unix_ns + ns(frame.timestamp)
        if isinstance(frame, GroundTruth):
            self._channels[stream].log(truth_json(frame), log_time=stamp)
        else:
            assert isinstance(frame, CameraFrame | LidarFrame)
            self._info.log(frame_info(frame, TOPICS[stream]), log_time=stamp)
            self._channels[stream].log(foxglove_message(frame, stamp), log_time=stamp)
        self.counts[stream] += 1

    def close(self) -> None:
        self.can_logger.stop()
        for channel in (self._info, *self._channels.values()):
            channel.close()
        self.mcap.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Damage:
    """Where a recording file stops being readable."""

    file: str
    offset: int  # bytes of the file read successfully before the damage
    reason: str

    def __str__(self) -> str:
        return f"{self.file}: damaged at byte {self.offset}: {self.reason}"


@dataclass
class ReadResult:
    frames: list[tuple[float, Frame]] = field(default_factory=list)
    damage: Damage | None = None


class RecordingError(ValueError):
    """A recording file that cannot be read at all (names the file and why)."""


class _Lines:
    """Iterates the complete lines of a text file, remembering where the current one starts.

    Streams the file (bounded memory per line): a line longer than `MAX_LINE_BYTES` ends the
    iteration and is reported in `problem` with its offset; so is a last line without its newline.
    """

    def __init__(self, stream: io.BufferedIOBase) -> None:
        self.stream = stream
        self.offset = 0  # start of the line being parsed
        self.problem: tuple[int, str] | None = None

    def __iter__(self) -> Iterator[str]:
        pos = 0
        while True:
            line = self.stream.readline(MAX_LINE_BYTES + 1)
            self.offset = pos
            if not line:
                return
            if not line.endswith(b"\n"):
                # the writer ends every line: a last line without one was cut off
                long = len(line) > MAX_LINE_BYTES
                self.problem = (
                    pos,
                    f"line longer than {MAX_LINE_BYTES} bytes" if long else "last line cut off",
                )
                return
            yield line[:-1].decode("ascii")
            pos += len(line)

    def close(self) -> None:
        pass


class _ClampedReads:
    """A file whose reads never ask for more than what is left: a length field inside a record (not
    bounded by the record size limit) must not make the reader allocate gigabytes."""

    def __init__(self, f: io.BufferedReader, size: int) -> None:
        self.f = f
        self.size = size

    def read(self, n: int = -1) -> bytes:
        left = max(0, self.size - self.f.tell())
        return self.f.read(left if n is None or n < 0 else min(n, left))

    def tell(self) -> int:
        return self.f.tell()


def _inflate(chunk: Any) -> bytes:
    """A chunk's records, inflated by us with the output capped at its declared size."""
    size = chunk.uncompressed_size
    if size > MAX_CHUNK_BYTES:
        raise RecordingError(f"chunk declares {size} bytes uncompressed, more than {MAX_CHUNK_BYTES}")
    if chunk.compression == "":
        data = bytes(chunk.data)
    elif chunk.compression == "zstd":
        import zstandard

        reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data))
        data = reader.read(size + 1)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.LZ4FrameDecompressor().decompress(bytes(chunk.data), max_length=size + 1)
    else:
        raise RecordingError(f"unsupported chunk compression {chunk.compression!r}")
    if len(data) != size:
        raise RecordingError(
            f"chunk inflates to {len(data)}{'+' if len(data) > size else ''} bytes, declared {size}"
        )
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise RecordingError("chunk CRC mismatch")
    return data


def _chunk_records(chunk: Any) -> list[Any]:
    from mcap.stream_reader import breakup_chunk

    inflated = dataclasses.replace(chunk, compression="", data=_inflate(chunk), uncompressed_crc=0)
    return list(breakup_chunk(inflated))


@functools.lru_cache(maxsize=8)
def _codec(dbc: str | None) -> CanCodec:
    return CanCodec(dbc)


class RecordingReader:
    """Reads a recording directory (see the module doc). Nothing is read until asked for."""

    def __init__(self, directory: Path | str, dbc: Path | str | None = None) -> None:
        self.dir = Path(directory)
        if not self.dir.is_dir():
            raise FileNotFoundError(f"{self.dir}: not a recording directory")
        self._dbc = dbc
        self._codec: CanCodec | None = None
        self.damage: list[Damage] = []

    @property
    def codec(self) -> CanCodec:
        """The DBC, loaded when can.log is first read (it costs more than reading a small MCAP)."""
        if self._codec is None:
            self._codec = _codec(str(self._dbc) if self._dbc is not None else None)
        return self._codec

    def meta(self) -> dict[str, Any]:
        """meta.yaml as a mapping; `RecordingError` (naming the file) when it cannot be read as one."""
        import yaml

        path = self.dir / META
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise RecordingError(f"{path}: {exc.strerror}") from None
        if len(raw) > MAX_META_BYTES:
            raise RecordingError(f"{path}: {len(raw)} bytes, more than {MAX_META_BYTES}")
        # libyaml's safe loader where present: ~10× faster, and its scanner refuses deep nesting at
        # once (the pure-Python one recurses for a second before a RecursionError). Aliases are never
        # expanded into copies (they share one object), so an alias "bomb" costs no memory here.
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        try:
            data = yaml.load(raw.decode("utf-8"), Loader=loader)
        except (yaml.YAMLError, UnicodeDecodeError, RecursionError, ValueError) as exc:
            raise RecordingError(f"{path}: not valid YAML: {str(exc)[:200]}") from None
        if not isinstance(data, dict):
            raise RecordingError(f"{path}: expected a mapping, got {type(data).__name__}")
        return data

    def can_messages(self) -> tuple[list[can.Message], Damage | None]:
        """The frames of can.log up to any damage (parsed by python-can's candump reader)."""
        path = self.dir / CAN_LOG
        out: list[can.Message] = []
        damage: Damage | None = None
        with open(path, "rb") as stream:
            lines = _Lines(stream)
            try:
                for msg in can.io.CanutilsLogReader(lines):  # type: ignore[arg-type]
                    if not math.isfinite(msg.timestamp):
                        damage = Damage(CAN_LOG, lines.offset, f"non-finite timestamp {msg.timestamp}")
                        break
                    out.append(msg)
            except (ValueError, IndexError, TypeError, UnicodeDecodeError, OverflowError) as exc:
                damage = Damage(CAN_LOG, lines.offset, f"unparsable line: {str(exc)[:200]}")
        if damage is None and lines.problem is not None:
            damage = Damage(CAN_LOG, *lines.problem)
        if damage is not None:
            self._note(damage)
        return out, damage

    def radar(self) -> ReadResult:
        """Radar scans decoded from can.log, each stamped with the time of its last frame."""
        msgs, damage = self.can_messages()
        decoder: RadarScanDecoder | Ars408Decoder = RadarScanDecoder(self.codec, ErrorCounts())
        try:  # which radar protocol can.log holds (meta.yaml's own damage is reported where it is read)
            radar = self.meta().get("radar") if (self.dir / META).exists() else None
        except RecordingError:
            radar = None
        if isinstance(radar, dict) and radar.get("protocol") == "ars408":  # seo-record --radar ars408
            options = radar.get("options")
            try:
                decoder = Ars408Decoder(Ars408Options.parse(options if isinstance(options, dict) else {}), ErrorCounts())
            except (TypeError, ValueError) as exc:
                raise RecordingError(f"{self.dir / META}: radar.options: {exc}") from None
        result = ReadResult(damage=damage)
        for m in msgs:
            scan = decoder.feed(m, m.timestamp)
            if scan is not None:
                result.frames.append((m.timestamp, scan))
        self.radar_errors = decoder.errors.as_dict()
        return result

    def commands(self) -> list[tuple[float, ActuatorCommand]]:
        msgs, _ = self.can_messages()
        codec = ActuatorCodec(self.codec, ErrorCounts())
        out = []
        for m in msgs:
            if m.arbitration_id == self.codec.frame_id("ActuatorCommand"):
                cmd = codec.decode(m)
                if cmd is not None:
                    out.append((m.timestamp, cmd))
        return out

    def sensors(self, stream: str) -> ReadResult:
        """Frames of one MCAP stream (camera, lidar, truth) in log order, up to any damage.

        Chunks are inflated here (`_inflate`, bounded) and their frames kept only once the whole
        chunk has checked out, so `damage.offset` is the start of the first record that did not. A
        recording of the old layout raises `OldLayoutError` (it is not damage: nothing of it reads).
        """
        from mcap.exceptions import EndOfFile
        from mcap.stream_reader import StreamReader

        result = ReadResult()
        path = self.dir / SENSORS_MCAP
        size = path.stat().st_size
        decoder = StreamDecoder(stream, path)
        good = 0
        footer = False
        with open(path, "rb") as raw:
            f = _ClampedReads(raw, size)
            reader = StreamReader(f, emit_chunks=True, validate_crcs=True, record_size_limit=size)  # type: ignore[arg-type]  # a file-like clamp
            try:
                for record in reader.records:
                    kind = type(record).__name__
                    records: list[Any] = _chunk_records(record) if kind == "Chunk" else [record]
                    frames = [frame for r in records if (frame := decoder.feed(r)) is not None]
                    result.frames.extend(frames)
                    good = f.tell()
                    footer = footer or kind == "Footer"
            except OldLayoutError:
                raise
            except EndOfFile:
                result.damage = Damage(SENSORS_MCAP, good, "file ends inside a record (truncated)")
            except Exception as exc:  # the mcap reader raises many kinds on damage; the reason is kept
                reason = f"{type(exc).__name__}: {str(exc)[:200]}"
                result.damage = Damage(SENSORS_MCAP, good, reason)
        if result.damage is None and not footer:
            result.damage = Damage(SENSORS_MCAP, good, "no footer: the file was not finished")
        if result.damage is not None:
            self._note(result.damage)
        return result

    def check_layout(self) -> None:
        """`OldLayoutError` when sensors.mcap is of the old layout (read up to its first channels; a
        damaged or unreadable file is left to `sensors`, which reports where)."""
        from mcap.stream_reader import StreamReader

        path = self.dir / SENSORS_MCAP
        decoder = StreamDecoder("truth", path)
        try:
            size = path.stat().st_size
            with open(path, "rb") as raw:
                f = _ClampedReads(raw, size)
                reader = StreamReader(f, emit_chunks=True, validate_crcs=True, record_size_limit=size)  # type: ignore[arg-type]  # a file-like clamp
                for record in reader.records:
                    records = _chunk_records(record) if type(record).__name__ == "Chunk" else [record]
                    for r in records:
                        decoder.feed(r)
                    if decoder.sensor_channels >= len(FOXGLOVE_SCHEMAS):
                        return
        except OldLayoutError:
            raise
        except Exception:  # damage: `sensors` says what and where
            return

    def read(self, stream: str) -> ReadResult:
        return self.radar() if stream == "radar" else self.sensors(stream)

    def _note(self, damage: Damage) -> None:
        if damage not in self.damage:
            self.damage.append(damage)
