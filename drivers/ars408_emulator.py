"""An emulated Continental ARS 408-21 (object mode) for seo-plant: the sensor's side of
config/ars408.dbc, no bus. `on_frame()` takes the frames the sensor receives (``RadarCfg`` for its
sensor ID); `encode(scan, t)` turns a simulator scan (objects in the car's frame) into what the
sensor and the vehicle put on the bus per cycle: ``SpeedInformation`` (the vehicle's speed to the
sensor), ``RadarState`` (once a second), ``Obj_0_Status``, then ``Obj_1_General``, ``Obj_2_Quality``
and ``Obj_3_Extended`` per object as configured — positions in the sensor's frame, from the mounting
position and yaw of `Ars408Options`. Encoding is cantools' from the DBC, values clamped to its ranges.
"""

from __future__ import annotations

import math
from typing import Any

import can
from seod_drivers.ars408_codec import (
    EXTENDED,
    GENERAL,
    MEAS_MEASURED,
    QUALITY,
    RADAR_CFG,
    RADAR_STATE,
    SPEED,
    STATUS,
    Ars408Ids,
    Ars408Options,
    decode,
    load_db,
)

from seod.drivers import RadarScan

MAX_OBJECTS = 100
STATE_PERIOD_S = 1.0


class Ars408Emulator:
    def __init__(self, options: Ars408Options, db: Any = None, prob_of_exist: int = 7) -> None:
        self.db = db or load_db(options.dbc)
        self.options = options
        self.ids = Ars408Ids(self.db, options.sensor_id)
        self.send_quality = True  # the sensor's own setting until a RadarCfg changes it
        self.send_ext_info = True
        self.output_type = 1
        self.max_distance_m = 196.0
        self.prob_of_exist = prob_of_exist
        self.configs = 0
        self._meas = 0
        self._last_state: float | None = None
        yaw = math.radians(options.mount_yaw_deg)
        self._cos, self._sin = math.cos(yaw), math.sin(yaw)

    @staticmethod
    def configured(options: Ars408Options) -> Ars408Emulator:
        """A sensor already set up as `options` ask (what RadarCfg from the driver would do)."""
        emu = Ars408Emulator(options)
        emu.send_quality, emu.send_ext_info = options.send_quality, options.send_ext_info
        emu.max_distance_m = float(options.max_distance_m)
        return emu

    def on_frame(self, msg: can.Message) -> bool:
        """Apply a RadarCfg addressed to this sensor: True if `msg` was one; FrameError if it is bad."""
        if msg.arbitration_id != self.ids.id_of[RADAR_CFG] or msg.is_fd:
            return False
        decoded = decode(self.ids, msg)
        if decoded is None:
            return False
        _, s = decoded
        if s["RadarCfg_OutputType_valid"]:
            self.output_type = int(s["RadarCfg_OutputType"])
        if s["RadarCfg_SendQuality_valid"]:
            self.send_quality = bool(s["RadarCfg_SendQuality"])
        if s["RadarCfg_SendExtInfo_valid"]:
            self.send_ext_info = bool(s["RadarCfg_SendExtInfo"])
        if s["RadarCfg_MaxDistance_valid"]:
            self.max_distance_m = s["RadarCfg_MaxDistance"]
        self.configs += 1
        self._last_state = None  # the sensor reports its new state at once
        return True

    def _frame(self, name: str, signals: dict[str, float], timestamp: float) -> can.Message:
        m = self.db.get_message_by_name(name)
        values = {}
        for sig in m.signals:
            v = float(signals.get(sig.name, 0.0))
            lo = sig.minimum if sig.minimum is not None else -math.inf
            hi = sig.maximum if sig.maximum is not None else math.inf
            values[sig.name] = min(max(v, lo), hi)
        data = m.encode(values, scaling=True, strict=True)
        return can.Message(
            timestamp=timestamp, arbitration_id=self.ids.id_of[name], is_extended_id=False, data=data
        )

    def _state(self, timestamp: float) -> can.Message:
        return self._frame(RADAR_STATE, {
            "RadarState_MaxDistanceCfg": self.max_distance_m, "RadarState_SensorID": self.options.sensor_id,
            "RadarState_OutputTypeCfg": self.output_type, "RadarState_SendQualityCfg": int(self.send_quality),
            "RadarState_SendExtInfoCfg": int(self.send_ext_info), "RadarState_NVMReadStatus": 1,
        }, timestamp)  # fmt: skip

    def encode(self, scan: RadarScan, timestamp: float) -> list[can.Message]:
        v = scan.ego_speed_mps
        direction = 0 if abs(v) < 0.01 else (1 if v > 0 else 2)
        frames = [self._frame(SPEED, {"RadarDevice_SpeedDirection": direction, "RadarDevice_Speed": abs(v)}, timestamp)]
        if self._last_state is None or timestamp - self._last_state >= STATE_PERIOD_S:
            frames.append(self._state(timestamp))
            self._last_state = timestamp
        if self.output_type != 1:
            return frames
        c, s, o = self._cos, self._sin, self.options
        objects = []
        for obj in scan.objects:
            dx, dy = obj.x_m - o.mount_x_m, obj.y_m - o.mount_y_m
            x, y = c * dx + s * dy, -s * dx + c * dy  # into the sensor's frame
            if 0.0 <= x <= self.max_distance_m:
                vx, vy = c * obj.v_rel_x_mps + s * obj.v_rel_y_mps, -s * obj.v_rel_x_mps + c * obj.v_rel_y_mps
                objects.append((obj.id % 256, x, y, vx, vy))
        objects = objects[:MAX_OBJECTS]
        frames.append(self._frame(STATUS, {"Obj_NofObjects": len(objects), "Obj_MeasCounter": self._meas,
                                           "Obj_InterfaceVersion": 0}, timestamp))  # fmt: skip
        for oid, x, y, vx, vy in objects:
            frames.append(self._frame(GENERAL, {"Obj_ID": oid, "Obj_DistLong": x, "Obj_DistLat": y, "Obj_VrelLong": vx,
                                                "Obj_VrelLat": vy, "Obj_DynProp": 1, "Obj_RCS": 10.0}, timestamp))  # fmt: skip
        if self.send_quality:
            for oid, *_ in objects:
                frames.append(self._frame(QUALITY, {"Obj_ID": oid, "Obj_ProbOfExist": self.prob_of_exist,
                                                    "Obj_MeasState": MEAS_MEASURED}, timestamp))  # fmt: skip
        if self.send_ext_info:
            for oid, *_ in objects:
                frames.append(self._frame(EXTENDED, {"Obj_ID": oid, "Obj_Class": 0, "Obj_OrientationAngle": 0.0,
                                                     "Obj_Length": 1.0, "Obj_Width": 1.0}, timestamp))  # fmt: skip
        self._meas = (self._meas + 1) % 65536
        return frames


def radar_cfg(options: Ars408Options, db: Any = None) -> can.Message:
    """The RadarCfg frame that sets `options`' object mode, quality, extended info and range."""
    db = db or load_db(options.dbc)
    ids = Ars408Ids(db, options.sensor_id)
    m = db.get_message_by_name(RADAR_CFG)
    values: dict[str, float] = {s.name: 0 for s in m.signals}
    values.update({
        "RadarCfg_OutputType_valid": 1, "RadarCfg_OutputType": 1,
        "RadarCfg_SendQuality_valid": 1, "RadarCfg_SendQuality": int(options.send_quality),
        "RadarCfg_SendExtInfo_valid": 1, "RadarCfg_SendExtInfo": int(options.send_ext_info),
        "RadarCfg_MaxDistance_valid": 1, "RadarCfg_MaxDistance": options.max_distance_m,
        "RadarCfg_SensorID": options.sensor_id,
    })  # fmt: skip
    return can.Message(arbitration_id=ids.id_of[RADAR_CFG], is_extended_id=False, data=m.encode(values, strict=True))

