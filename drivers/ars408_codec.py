"""The Continental ARS 408-21 object protocol (config/ars408.dbc) — decoding and emulation, no bus.

`Ars408Decoder.feed(msg, t)` assembles one measurement cycle — ``Obj_0_Status`` (NofObjects,
MeasCounter), then NofObjects × ``Obj_1_General``, then as many ``Obj_2_Quality`` and
``Obj_3_Extended`` as the sensor is configured to send — into a `RadarScan` in the **car's** frame:
each object is moved from the sensor's frame by the mounting position and yaw of `Ars408Options`.
Objects below `min_prob_of_exist` or in an invalid measurement state (deleted, deleted for merge;
predicted too unless `accept_predicted`) are dropped and counted (``low_probability``,
``invalid_meas_state``). A cycle is used only when it is complete and intact: fewer
``Obj_1_General`` than announced (the next status, or a quality frame, arrives first), a jump of
MeasCounter, or any frame of the sensor that fails its checks (DLC, decoding, an object id not in
the cycle) invalidates the cycle, which is dropped with a log line saying why. The ego speed v comes
from the vehicle's ``SpeedInformation`` frame (0x300), which the sensor needs as well.

Several sensors on one bus: every message ID + 0x10 · `sensor_id`.
`Ars408Emulator` is the sensor's side for seo-plant: it answers ``RadarCfg`` (output type, max
distance, quality and extended information) and turns the simulator's scans into the frames above,
with ``RadarState`` once a second. The ARS 408 has no message authentication (no SecOC).
"""

from __future__ import annotations

import logging
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools
import cantools.database
from seod_drivers.can_codec import ErrorCounts, FrameError

from seod import resources
from seod.config import meta
from seod.drivers import RadarObject, RadarScan

log = logging.getLogger(__name__)
SENSOR_ID_STEP = 0x10
# Obj_ProbOfExist class k means a probability of at least PROB_LOWER_BOUND[k] (class 0: invalid).
PROB_LOWER_BOUND = (-1.0, 0.0, 0.25, 0.5, 0.75, 0.9, 0.99, 0.999)
MEAS_DELETED, MEAS_NEW, MEAS_MEASURED, MEAS_PREDICTED, MEAS_DELETED_MERGE, MEAS_NEW_MERGE = range(6)
STATUS, GENERAL, QUALITY, EXTENDED = "Obj_0_Status", "Obj_1_General", "Obj_2_Quality", "Obj_3_Extended"
RADAR_STATE, RADAR_CFG, SPEED = "RadarState", "RadarCfg", "SpeedInformation"
SENSOR_MESSAGES = (STATUS, GENERAL, QUALITY, EXTENDED, RADAR_STATE, RADAR_CFG)


def default_dbc() -> str:
    return str(resources.config_dir() / "ars408.dbc")


def _sensor_id(v: Any) -> str | None:
    return None if isinstance(v, int) and 0 <= v <= 7 else "an integer 0..7"


def _finite(v: Any) -> str | None:
    return None if math.isfinite(v) else "a finite number"


def _probability(v: Any) -> str | None:
    return None if 0 <= v <= 1 else "a number in [0, 1]"


def _range(v: Any) -> str | None:
    return None if 90 <= v <= 1000 else "90..1000 m"


def _positive(v: Any) -> str | None:
    return None if v > 0 and math.isfinite(v) else "a finite number > 0"


@dataclass(frozen=True)
class Ars408Options:
    """``driver_options`` of the ``ars408_radar`` driver (and the sensor seo-plant emulates)."""

    sensor_id: int = field(default=0, metadata=meta(check=_sensor_id, doc="0..7: message IDs + 0x10·sensor_id"))
    mount_x_m: float = field(default=3.7, metadata=meta(check=_finite, doc="sensor position in the car's frame, x forward (m)"))
    mount_y_m: float = field(default=0.0, metadata=meta(check=_finite, doc="sensor position, y left (m)"))
    mount_yaw_deg: float = field(default=0.0, metadata=meta(check=_finite, doc="sensor boresight, left positive (°)"))
    min_prob_of_exist: float = field(
        default=0.75, metadata=meta(check=_probability, doc="drop objects of a lower existence class (Obj_2_Quality)")
    )
    accept_predicted: bool = field(default=True, metadata=meta(doc="keep objects in MeasState 'predicted'"))
    send_quality: bool = field(default=True, metadata=meta(doc="RadarCfg_SendQuality: Obj_2_Quality per object"))
    send_ext_info: bool = field(default=False, metadata=meta(doc="RadarCfg_SendExtInfo: Obj_3_Extended per object"))
    max_distance_m: float = field(default=196.0, metadata=meta(check=_range, doc="RadarCfg_MaxDistance"))
    configure: bool = field(default=True, metadata=meta(doc="send RadarCfg at start-up (and while RadarState disagrees)"))
    stale_after_ms: float | None = field(
        default=None, metadata=meta(check=_positive, doc="default: runtime.stale_after_ms")
    )
    dbc: str | None = field(default=None, metadata=meta(doc="default: config/ars408.dbc"))

    def __post_init__(self) -> None:
        if self.min_prob_of_exist > 0 and not self.send_quality:
            raise ValueError(
                "ars408_radar: min_prob_of_exist > 0 needs send_quality: true (the probability is in Obj_2_Quality)"
            )

    @staticmethod
    def parse(raw: Mapping[str, Any], where: str = "driver_options", file: str = "<options>") -> Ars408Options:
        """`raw` as options; ValueError (ConfigError: file, key, what was expected) if they don't fit."""
        from seod.config.loader import build

        if not isinstance(raw, Mapping):
            raise ValueError(f"{file}: {where}: expected a mapping, got {type(raw).__name__}")
        return build(Ars408Options, dict(raw), file=Path(file), key=where)


def load_db(path: str | None = None) -> cantools.database.can.Database:
    db = cantools.database.load_file(path or default_dbc())
    if not isinstance(db, cantools.database.can.Database):
        raise ValueError(f"{path}: not a CAN database")
    return db


class Ars408Ids:
    """The sensor's message IDs for one sensor_id (SpeedInformation is the vehicle's: no offset)."""

    def __init__(self, db: cantools.database.can.Database, sensor_id: int) -> None:
        offset = SENSOR_ID_STEP * sensor_id
        self.by_id: dict[int, cantools.database.can.Message] = {}
        self.id_of: dict[str, int] = {}
        for m in db.messages:
            fid = m.frame_id + (offset if m.name in SENSOR_MESSAGES else 0)
            self.by_id[fid] = m
            self.id_of[m.name] = fid


def decode(ids: Ars408Ids, msg: can.Message) -> tuple[str, dict[str, float]] | None:
    """(name, signals) of a frame of the sensor, None for other traffic; FrameError when it is bad."""
    m = ids.by_id.get(msg.arbitration_id)
    if m is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
        return None
    data = bytes(msg.data)
    if len(data) != m.length:
        raise FrameError("bad_dlc", f"{m.name}: {len(data)} bytes, expected {m.length}")
    try:
        decoded = m.decode(data, decode_choices=False, scaling=True)
    except (cantools.database.DecodeError, ValueError) as exc:
        raise FrameError("decode_error", f"{m.name}: {exc}") from None
    return m.name, {k: float(v) for k, v in typing.cast(Mapping[str, Any], decoded).items()}


@dataclass
class _Cycle:
    meas: int
    expected: int
    general: dict[int, dict[str, float]] = field(default_factory=dict)
    quality: dict[int, dict[str, float]] = field(default_factory=dict)
    extended: int = 0
    invalid: str | None = None


class Ars408Decoder:
    def __init__(self, options: Ars408Options, errors: ErrorCounts | None = None, db: Any = None) -> None:
        self.options = options
        self.errors = errors or ErrorCounts(log)
        self.ids_db = db or load_db(options.dbc)
        self.ids = Ars408Ids(self.ids_db, options.sensor_id)
        self.ego_speed_mps: float | None = None
        self.radar_state: dict[str, float] | None = None
        self.state_ok: bool | None = None  # the sensor's RadarState matches the options (None: not seen yet)
        self.states = 0
        self.cycles_dropped = 0
        self.invalid = False
        self._cycle: _Cycle | None = None
        self._last_meas: int | None = None
        yaw = math.radians(options.mount_yaw_deg)
        self._cos, self._sin = math.cos(yaw), math.sin(yaw)

    def feed(self, msg: can.Message, timestamp: float) -> RadarScan | None:
        try:
            decoded = decode(self.ids, msg)
        except FrameError as exc:
            self.errors.add(exc.kind, exc.detail)
            self._fail(f"{exc.kind}: {exc.detail}")
            return None
        if decoded is None:
            return None
        name, sig = decoded
        if name == SPEED:
            direction = int(sig["RadarDevice_SpeedDirection"])
            self.ego_speed_mps = 0.0 if direction == 0 else sig["RadarDevice_Speed"] * (-1.0 if direction == 2 else 1.0)
        elif name == RADAR_STATE:
            self._check_state(sig)
        elif name == STATUS:
            return self._start(int(sig["Obj_MeasCounter"]), int(sig["Obj_NofObjects"]), timestamp)
        elif name in (GENERAL, QUALITY, EXTENDED):
            return self._object(name, sig, timestamp)
        return None

    def _fail(self, why: str) -> None:
        self.invalid = True
        if self._cycle is not None:
            self._cycle.invalid = self._cycle.invalid or why

    def _drop(self, cycle: _Cycle, why: str) -> None:
        self.cycles_dropped += 1
        self.invalid = True
        if self.cycles_dropped <= 5 or self.cycles_dropped % 100 == 0:
            log.warning(
                "ARS 408 cycle %d dropped (#%d; Obj_0_Status + %d Obj_1_General, %d Obj_2_Quality): %s",
                cycle.meas, self.cycles_dropped, len(cycle.general), len(cycle.quality), why,
            )  # fmt: skip

    def _check_state(self, sig: dict[str, float]) -> None:
        self.radar_state = sig
        self.states += 1
        o = self.options
        self.state_ok = (
            int(sig["RadarState_OutputTypeCfg"]) == 1
            and bool(sig["RadarState_SendQualityCfg"]) == o.send_quality
            and bool(sig["RadarState_SendExtInfoCfg"]) == o.send_ext_info
        )
        if not self.state_ok:
            self.errors.add(
                "config_mismatch",
                f"RadarState: output type {int(sig['RadarState_OutputTypeCfg'])}, quality "
                f"{int(sig['RadarState_SendQualityCfg'])}, extended {int(sig['RadarState_SendExtInfoCfg'])} "
                f"(expected objects, {int(o.send_quality)}, {int(o.send_ext_info)})",
            )

    def _start(self, meas: int, n: int, timestamp: float) -> RadarScan | None:
        if self._cycle is not None:
            c = self._cycle
            detail = f"cycle {c.meas}: {len(c.general)} of {c.expected} Obj_1_General, {len(c.quality)} Obj_2_Quality"
            self.errors.add("incomplete_scan", detail)
            self._drop(c, c.invalid or f"incomplete_scan: {detail}")
        self._cycle = _Cycle(meas, n)
        if self._last_meas is not None and meas != (self._last_meas + 1) % 65536:
            detail = f"Obj_0_Status: MeasCounter {self._last_meas} -> {meas}"
            self.errors.add("counter_skip", detail)
            self._fail(f"counter_skip: {detail}")
        self._last_meas = meas
        return self._complete(timestamp)

    def _object(self, name: str, sig: dict[str, float], timestamp: float) -> RadarScan | None:
        c = self._cycle
        oid = int(sig["Obj_ID"])
        if c is None:
            self.errors.add("unexpected_object", f"{name} of object {oid} outside a cycle")
            return None
        if name == GENERAL:
            if c.quality or oid in c.general or len(c.general) >= c.expected:
                self.errors.add("unexpected_object", f"Obj_1_General of object {oid} out of order in cycle {c.meas}")
                self._fail(f"unexpected_object: Obj_1_General {oid}")
            c.general[oid] = sig
        elif oid not in c.general or len(c.general) < c.expected:
            self.errors.add("incomplete_scan", f"{name} of object {oid} before the general list of cycle {c.meas} was complete")
            self._fail(f"incomplete_scan: {name} {oid} with {len(c.general)} of {c.expected} Obj_1_General")
        elif name == QUALITY:
            c.quality[oid] = sig
        else:
            c.extended += 1
        return self._complete(timestamp)

    def _complete(self, timestamp: float) -> RadarScan | None:
        c, o = self._cycle, self.options
        if c is None or len(c.general) < c.expected:
            return None
        if (o.send_quality and len(c.quality) < c.expected) or (o.send_ext_info and c.extended < c.expected):
            return None
        self._cycle = None
        if c.invalid is not None:
            self._drop(c, c.invalid)
            return None
        if self.ego_speed_mps is None:
            self._drop(c, "no SpeedInformation frame received yet")
            return None
        objects = []
        for oid, g in c.general.items():
            q = c.quality.get(oid)
            if q is not None and not self._usable(oid, q):
                continue
            objects.append(self._to_car(oid, g))
        self.invalid = False
        return RadarScan(timestamp, c.meas, tuple(objects), self.ego_speed_mps)

    def _usable(self, oid: int, q: dict[str, float]) -> bool:
        state, prob = int(q["Obj_MeasState"]), int(q["Obj_ProbOfExist"])
        bad_states = {MEAS_DELETED, MEAS_DELETED_MERGE} | (set() if self.options.accept_predicted else {MEAS_PREDICTED})
        if state in bad_states or state > MEAS_NEW_MERGE:
            self.errors.add("invalid_meas_state", f"object {oid}: Obj_MeasState {state}")
            return False
        if PROB_LOWER_BOUND[prob] < self.options.min_prob_of_exist:
            self.errors.add("low_probability", f"object {oid}: Obj_ProbOfExist class {prob}")
            return False
        return True

    def _to_car(self, oid: int, g: dict[str, float]) -> RadarObject:
        """Sensor frame → car frame: rotate by the mounting yaw, then shift by the mounting position."""
        c, s, o = self._cos, self._sin, self.options
        x, y = g["Obj_DistLong"], g["Obj_DistLat"]
        vx, vy = g["Obj_VrelLong"], g["Obj_VrelLat"]
        return RadarObject(oid, o.mount_x_m + c * x - s * y, o.mount_y_m + s * x + c * y, c * vx - s * vy, s * vx + c * vy)
