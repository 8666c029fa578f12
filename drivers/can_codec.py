"""CAN frames of config/seod.dbc: encoding with rolling counter and checksum, checked decoding.

`CanCodec.decode(msg)` either returns (message name, signals) or raises `FrameError` whose `kind`
says what was wrong — one of `FRAME_ERROR_KINDS`. Drivers count the kinds, log and drop the frame.
`RadarScanEncoder` / `RadarScanDecoder` turn a `RadarScan` into frames and back (status frame, then
one object frame per object, with the ego speed frame before them); `ActuatorCodec` does the same for
actuator commands. They hold no bus: the live drivers, the plant, the recorder and the replay source
all share them, so a recorded log decodes exactly as the live bus did.
"""

from __future__ import annotations

import logging
import math
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import cantools.database

from seod import resources
from seod.counted_log import CountedLog
from seod.drivers import ActuatorCommand, RadarObject, RadarScan

DEFAULT_DBC = resources.dbc()
RADAR_STATUS, RADAR_OBJECT, EGO_SPEED, ACTUATOR = "RadarStatus", "RadarObject", "EgoSpeed", "ActuatorCommand"
SECURED_RADAR = ("SecuredRadarStatus", "SecuredRadarObject", "SecuredEgoSpeed")
FRAME_ERROR_KINDS = (
    "unknown_id",  # an id the DBC does not know
    "bad_frame",  # extended id, remote or error frame where a data frame was expected
    "bad_dlc",  # wrong data length for the message
    "bad_checksum",
    "out_of_range",  # a signal outside its DBC [min, max]
    "decode_error",  # cantools could not decode
    "unexpected_object",  # an object frame outside a scan
    "incomplete_scan",  # a scan cut short by the next status frame
    "counter_skip",  # rolling counter jumped: frames were lost or injected (the scan is not used)
    "bus_error",  # the bus raised on receive or send
    "invalid_command",  # a non-finite actuator command (sent as straight + full brake instead)
    # SecOC (seod_drivers.secoc, seod_drivers.can_secoc): refused authenticated frames
    "forged",  # the MAC does not verify: forged or altered
    "replayed",  # a freshness value already used, or of an earlier epoch
    "reordered",  # older than the newest accepted frame of its ID
    "stale",  # older than can.secoc.max_delay_ms by the sender's clock: delayed
    "unsynced",  # no freshness sync yet with its sender (start-up, restart): asked for one
    "malformed",  # a secured or freshness frame of the wrong length
    "unauthenticated",  # a plain frame of a message that must come secured
)
# A check that fails on a radar frame invalidates the scan the frame belongs to (the fail-safe).
Gate = Callable[[can.Message], "can.Message | None"]

log = logging.getLogger(__name__)


class FrameError(ValueError):
    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


def checksum(arbitration_id: int, data: bytes | bytearray) -> int:
    """0xFF − (sum of bytes 0..6 + id low byte + id high byte) mod 256 (see the DBC comment)."""
    return 0xFF - ((sum(data[:7]) + (arbitration_id & 0xFF) + (arbitration_id >> 8)) & 0xFF)


class CanCodec:
    """The DBC, plus checksum/counter handling and signal range checks."""

    def __init__(self, dbc: Path | str | None = None) -> None:
        self.path = Path(dbc) if dbc is not None else DEFAULT_DBC
        db = cantools.database.load_file(str(self.path))
        if not isinstance(db, cantools.database.can.Database):
            raise ValueError(f"{self.path}: not a CAN database")
        self.db = db
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._by_name = {m.name: m for m in self.db.messages}
        # SecOC's own frames (Secured*, Freshness*) have no checksum of their own: the MAC covers them
        self._checksummed = {m.name: {"Checksum"} for m in self.db.messages if any(s.name == "Checksum" for s in m.signals)}
        self._checksummed = {k: v for k, v in self._checksummed.items() if not k.startswith("Secured")}

    def frame_id(self, name: str) -> int:
        return int(self._by_name[name].frame_id)

    def encode(self, name: str, signals: Mapping[str, float], timestamp: float = 0.0) -> can.Message:
        """Encode `signals` (Checksum filled in here). Values are clamped to the DBC range first."""
        message = self._by_name[name]
        values: dict[str, float] = {}
        for sig in message.signals:
            if sig.name == "Checksum":
                values[sig.name] = 0
                continue
            v = float(signals[sig.name])
            lo = sig.minimum if sig.minimum is not None else -math.inf
            hi = sig.maximum if sig.maximum is not None else math.inf
            values[sig.name] = min(max(v, lo), hi)
        data = bytearray(message.encode(values, scaling=True, strict=True))
        if name in self._checksummed:
            data[7] = checksum(message.frame_id, data)
        return can.Message(
            timestamp=timestamp,
            arbitration_id=message.frame_id,
            is_extended_id=False,
            dlc=len(data),
            data=data,
        )

    def decode(self, msg: can.Message) -> tuple[str, dict[str, float]]:
        if msg.is_error_frame or msg.is_remote_frame:
            raise FrameError("bad_frame", f"id 0x{msg.arbitration_id:x}: error or remote frame")
        message = self._by_id.get(msg.arbitration_id)
        if message is None or msg.is_extended_id:
            raise FrameError("unknown_id", f"id 0x{msg.arbitration_id:x} (extended={msg.is_extended_id})")
        data = bytes(msg.data)
        if len(data) != message.length:
            raise FrameError("bad_dlc", f"{message.name}: {len(data)} bytes, expected {message.length}")
        if "Checksum" in self._checksummed.get(message.name, ()) and data[7] != checksum(message.frame_id, data):
            raise FrameError(
                "bad_checksum", f"{message.name}: 0x{data[7]:02x} != 0x{checksum(message.frame_id, data):02x}"
            )
        try:
            decoded = message.decode(data, decode_choices=False, scaling=True)
            signals: dict[str, Any] = dict(typing.cast(Mapping[str, Any], decoded))
        except (cantools.database.DecodeError, ValueError) as exc:
            raise FrameError("decode_error", f"{message.name}: {exc}") from None
        for sig in message.signals:
            v = float(signals[sig.name])
            # Half a resolution step of tolerance: the decoded value of an in-range raw value.
            tol = abs(sig.scale) / 2
            if (sig.minimum is not None and v < sig.minimum - tol) or (
                sig.maximum is not None and v > sig.maximum + tol
            ):
                raise FrameError(
                    "out_of_range", f"{message.name}.{sig.name} = {v} not in [{sig.minimum}, {sig.maximum}]"
                )
            signals[sig.name] = v
        return message.name, signals


class ErrorCounts(CountedLog):
    """Dropped CAN frames per kind, logged rate-limited (seod.counted_log)."""

    def __init__(self, logger: logging.Logger = log) -> None:
        super().__init__(logger, "dropped CAN frame ({kind}, #{n}): {detail}")


class RadarScanEncoder:
    """A `RadarScan` → [EgoSpeed, RadarStatus, RadarObject × n] frames."""

    def __init__(self, codec: CanCodec) -> None:
        self.codec = codec
        self._speed_counter = 0
        self._status_counter = 0
        self._meas = 0

    def encode(self, scan: RadarScan, timestamp: float = 0.0) -> list[can.Message]:
        objects = scan.objects[:64]  # NofObjects is at most 64
        frames = [
            self.codec.encode(
                EGO_SPEED, {"Speed": scan.ego_speed_mps, "Counter": self._speed_counter}, timestamp
            ),
            self.codec.encode(
                RADAR_STATUS,
                {"NofObjects": len(objects), "MeasCounter": self._meas, "Counter": self._status_counter},
                timestamp,
            ),
        ]
        for o in objects:
            frames.append(
                self.codec.encode(
                    RADAR_OBJECT,
                    {
                        "ObjectID": o.id,
                        "DistLong": o.x_m,
                        "DistLat": o.y_m,
                        "VrelLong": o.v_rel_x_mps,
                        "VrelLat": o.v_rel_y_mps,
                    },
                    timestamp,
                )
            )
        self._speed_counter = (self._speed_counter + 1) % 16
        self._status_counter = (self._status_counter + 1) % 16
        self._meas = (self._meas + 1) % 65536
        return frames


@dataclass
class _PendingScan:
    meas: int
    expected: int
    objects: list[RadarObject]
    invalid: str | None = None  # why the scan will not be used
    frames: int = 1


class RadarScanDecoder:
    """Assembles radar frames into `RadarScan`s. `feed(msg, timestamp)` returns a scan when one is
    complete (its timestamp is the one given with its last frame); bad frames raise nothing — they
    are counted in `errors`, logged and dropped. Frames of other DBC messages (e.g. the actuator
    command on the same bus) are ignored.

    The fail-safe: any radar frame that fails a check (checksum, DLC, range, rolling counter, SecOC
    …) invalidates the scan it belongs to — the scan in progress, or the next one when it falls
    between scans (an EgoSpeed frame) — and that scan is dropped with a log line naming the frame
    and the reason. `invalid` stays true from then until a scan completes intact, so a stream of bad
    frames reads as stale, never as an empty road. `gate` (SecOC: `SecOcNode.receive`) sees every
    frame first and returns the plain frame, None (consumed) or raises FrameError."""

    RADAR_MESSAGES = (RADAR_STATUS, RADAR_OBJECT, EGO_SPEED)

    def __init__(self, codec: CanCodec, errors: ErrorCounts | None = None, gate: Gate | None = None) -> None:
        self.codec = codec
        self.errors = errors or ErrorCounts()
        self.gate = gate
        self.ego_speed_mps: float | None = None
        self.scans_before_ego_speed = 0
        self.scans_dropped = 0
        self.invalid = False
        self.frames = 0
        self._pending: _PendingScan | None = None
        self._taint: str | None = None
        self._counters: dict[str, int] = {}
        self._radar_ids = {
            m.frame_id for m in codec.db.messages if m.name in self.RADAR_MESSAGES or m.name in SECURED_RADAR
        }

    def feed(self, msg: can.Message, timestamp: float) -> RadarScan | None:
        self.frames += 1
        radar = msg.arbitration_id in self._radar_ids
        try:
            if self.gate is not None:
                gated = self.gate(msg)
                if gated is None:
                    return None
                msg = gated
            name, sig = self.codec.decode(msg)
        except FrameError as exc:
            self.errors.add(exc.kind, exc.detail)
            if radar:
                self._fail(f"{exc.kind}: {exc.detail}")
            return None
        if name not in self.RADAR_MESSAGES:
            return None
        if name == EGO_SPEED:
            self._check_counter(name, int(sig["Counter"]), next_scan=True)
            self.ego_speed_mps = sig["Speed"]
            return None
        if name == RADAR_STATUS:
            if self._pending is not None:
                p = self._pending
                self.errors.add("incomplete_scan", f"scan {p.meas}: {len(p.objects)} of {p.expected} objects")
                self._drop(p, p.invalid or f"incomplete_scan: {len(p.objects)} of {p.expected} RadarObject frames")
            self._pending = _PendingScan(int(sig["MeasCounter"]), int(sig["NofObjects"]), [], self._taint)
            self._taint = None
            self._check_counter(name, int(sig["Counter"]))
            return self._complete(timestamp)
        if self._pending is None:
            self.errors.add("unexpected_object", f"object {int(sig['ObjectID'])} outside a scan")
            return None
        self._pending.frames += 1
        self._pending.objects.append(
            RadarObject(
                int(sig["ObjectID"]), sig["DistLong"], sig["DistLat"], sig["VrelLong"], sig["VrelLat"]
            )
        )
        return self._complete(timestamp)

    def _fail(self, why: str, next_scan: bool = False) -> None:
        """A radar frame failed a check: the scan it belongs to is not used."""
        self.invalid = True
        if self._pending is not None and not next_scan:
            self._pending.invalid = self._pending.invalid or why
        else:
            self._taint = self._taint or why

    def _drop(self, p: _PendingScan, why: str) -> None:
        self.scans_dropped += 1
        self.invalid = True
        if self.scans_dropped <= 5 or self.scans_dropped % 100 == 0:
            log.warning(
                "radar scan %d dropped (#%d; RadarStatus + %d RadarObject frames): %s",
                p.meas, self.scans_dropped, len(p.objects), why,
            )  # fmt: skip

    def _complete(self, timestamp: float) -> RadarScan | None:
        p = self._pending
        if p is None or len(p.objects) < p.expected:
            return None
        self._pending = None
        if p.invalid is not None:
            self._drop(p, p.invalid)
            return None
        if self.ego_speed_mps is None:
            # x without v is no critical state: dropped. Not an error — a receiver that joins the bus
            # between an EgoSpeed frame and its scan sees exactly this once — but counted, and a radar
            # whose EgoSpeed never comes delivers no scan at all, so the fail-safe's staleness trips.
            self.scans_before_ego_speed += 1
            if self.scans_before_ego_speed == 1:
                log.info("radar scan %d dropped: no EgoSpeed frame received yet", p.meas)
            return None
        self.invalid = False
        return RadarScan(timestamp, p.meas, tuple(p.objects), self.ego_speed_mps)

    def _check_counter(self, name: str, counter: int, next_scan: bool = False) -> None:
        last = self._counters.get(name)
        if last is not None and counter != (last + 1) % 16:
            detail = f"{name}: counter {last} -> {counter}"
            self.errors.add("counter_skip", detail)
            self._fail(f"counter_skip: {detail}", next_scan)
        self._counters[name] = counter


class ActuatorCodec:
    """Actuator commands ↔ ActuatorCommand frames, with a rolling counter on the way out."""

    def __init__(self, codec: CanCodec, errors: ErrorCounts | None = None, gate: Gate | None = None) -> None:
        self.codec = codec
        self.errors = errors or ErrorCounts()
        self.gate = gate
        self._counter = 0
        self._last_rx: int | None = None

    def encode(self, command: ActuatorCommand, timestamp: float = 0.0) -> can.Message:
        values = (command.steering_rad, command.throttle, command.brake)
        if not all(math.isfinite(v) for v in values):
            # A broken command must not become a random one: straight and full brake.
            self.errors.add("invalid_command", f"non-finite command {command}")
            command = ActuatorCommand(0.0, 0.0, 1.0)
        msg = self.codec.encode(
            ACTUATOR,
            {
                "SteeringAngle": command.steering_rad,
                "Throttle": command.throttle,
                "Brake": command.brake,
                "Counter": self._counter,
            },
            timestamp,
        )
        self._counter = (self._counter + 1) % 16
        return msg

    def decode(self, msg: can.Message) -> ActuatorCommand | None:
        """The command in `msg`, or None (counted) when the frame is bad or not a command."""
        try:
            if self.gate is not None:
                gated = self.gate(msg)
                if gated is None:
                    return None
                msg = gated
            name, sig = self.codec.decode(msg)
        except FrameError as exc:
            self.errors.add(exc.kind, exc.detail)
            return None
        if name != ACTUATOR:
            return None
        counter = int(sig["Counter"])
        if self._last_rx is not None and counter != (self._last_rx + 1) % 16:
            self.errors.add("counter_skip", f"{ACTUATOR}: counter {self._last_rx} -> {counter}")
        self._last_rx = counter
        return ActuatorCommand(sig["SteeringAngle"], sig["Throttle"], sig["Brake"])
