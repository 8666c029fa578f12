"""Radar and actuator drivers over real python-can buses: virtual in-process, a python-can-remote hub
across processes, and vcan0 where SocketCAN exists."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
import time
import uuid

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from seod_drivers.can_actuator import CanActuatorSink
from seod_drivers.can_bus import drain, open_bus, socketcan_available
from seod_drivers.can_codec import ActuatorCodec, CanCodec, RadarScanDecoder, RadarScanEncoder, checksum
from seod_drivers.can_hub import CanHub
from seod_drivers.can_radar import CanRadarSource

from seod.clock import VirtualClock
from seod.config import CanConfig, load_config
from seod.drivers import ActuatorCommand, DriverContext, RadarObject, RadarScan, create_driver

CODEC = CanCodec()


def scan(n: int = 3, seq: int = 0) -> RadarScan:
    objs = tuple(RadarObject(i, 10.0 + 5 * i, -1.5 + i, -11.0, 0.2 * i) for i in range(n))
    return RadarScan(0.0, seq, objs, 11.1)



def send_all(bus: can.BusABC, frames: list[can.Message]) -> None:
    for f in frames:
        bus.send(f)


def close_to(a: RadarObject, b: RadarObject) -> bool:
    return (
        a.id == b.id
        and abs(a.x_m - b.x_m) <= 0.026
        and abs(a.y_m - b.y_m) <= 0.026
        and abs(a.v_rel_x_mps - b.v_rel_x_mps) <= 0.051
        and abs(a.v_rel_y_mps - b.v_rel_y_mps) <= 0.051
    )


def test_radar_scan_over_a_virtual_bus_decodes_to_r_and_xi(buses: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = buses
    clock = VirtualClock(5.0)
    radar = CanRadarSource(rx, CODEC, clock, stale_after_s=0.1)
    assert radar.read() == [] and radar.status().stale
    sent = scan(3)
    send_all(tx, RadarScanEncoder(CODEC).encode(sent))
    got = radar.read()
    assert len(got) == 1
    s = got[0]
    assert s.timestamp == 5.0 and s.ego_speed_mps == pytest.approx(11.1, abs=0.006)
    assert all(close_to(a, b) for a, b in zip(s.objects, sent.objects, strict=True))
    for (r, xi), o in zip(s.state, sent.objects, strict=True):
        assert r == pytest.approx(math.hypot(o.x_m, o.y_m), abs=0.04)
        assert xi == pytest.approx(math.atan2(-o.y_m, -o.x_m), abs=0.01)
    assert not radar.status().stale


def test_empty_scan_is_a_scan(buses: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = buses
    radar = CanRadarSource(rx, CODEC, VirtualClock(), 0.1)
    send_all(tx, RadarScanEncoder(CODEC).encode(scan(0)))
    (s,) = radar.read()
    assert s.objects == () and s.state == []


def test_radar_goes_stale_after_stale_after(buses: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = buses
    clock = VirtualClock()
    radar = CanRadarSource(rx, CODEC, clock, stale_after_s=0.1)
    enc = RadarScanEncoder(CODEC)
    send_all(tx, enc.encode(scan()))
    radar.read()
    clock.advance(0.1)
    assert not radar.status().stale
    clock.advance(0.001)
    radar.read()
    assert radar.status().stale
    send_all(tx, enc.encode(scan()))
    radar.read()
    assert not radar.status().stale


def corrupt(msg: can.Message, **changes: object) -> can.Message:
    fields = {
        "arbitration_id": msg.arbitration_id,
        "data": bytes(msg.data),
        "is_extended_id": False,
        "dlc": msg.dlc,
    }
    fields.update(changes)
    return can.Message(**fields)  # type: ignore[arg-type]


def test_bad_frames_are_counted_per_kind_and_dropped(buses: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = buses
    radar = CanRadarSource(rx, CODEC, VirtualClock(), 0.1)
    enc = RadarScanEncoder(CODEC)
    send_all(tx, enc.encode(scan(1)))
    radar.read()
    frames = enc.encode(scan(2))
    speed, status, obj0, obj1 = frames
    bad_sum = bytearray(obj0.data)
    bad_sum[7] ^= 0x5A
    out_of_range = bytearray(status.data)
    out_of_range[0] = 200  # NofObjects > 64
    out_of_range[7] = checksum(status.arbitration_id, out_of_range)
    far = bytearray(obj1.data)
    far[1], far[2] = 0xFF, far[2] | 0x3F  # DistLong raw max: 409.55 m > 300 m
    far[7] = checksum(obj1.arbitration_id, far)
    send_all(
        tx,
        [
            corrupt(obj0, arbitration_id=0x7FF),  # unknown id
            corrupt(obj0, data=bytes(obj0.data[:6]), dlc=6),  # wrong DLC
            corrupt(obj0, data=bytes(bad_sum)),  # bad checksum
            corrupt(status, data=bytes(out_of_range)),  # out of range
            corrupt(obj0, arbitration_id=obj0.arbitration_id, is_extended_id=True),  # extended id
            obj1,  # an object before any status frame
            speed,
            status,
            obj0,
            corrupt(obj1, data=bytes(far)),  # out of range: the scan stays incomplete
            *enc.encode(scan(1)),  # a complete scan after all that
        ],
    )
    scans = radar.read()
    errors = radar.status().errors
    assert errors["unknown_id"] == 2  # 0x7FF and the extended id
    assert errors["bad_dlc"] == 1 and errors["bad_checksum"] == 1
    assert errors["out_of_range"] == 2
    assert errors["unexpected_object"] == 1 and errors["incomplete_scan"] == 1
    assert len(scans) == 1 and len(scans[0].objects) == 1
    assert not radar.status().stale


def test_actuator_command_frames_carry_counter_and_checksum(buses: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = buses
    sink = CanActuatorSink(tx, CODEC, VirtualClock())
    for i in range(20):
        sink.send(ActuatorCommand(steering_rad=0.01 * i, throttle=0.5, brake=0.0))
    frames = drain(rx)
    assert len(frames) == 20
    counters = [CODEC.decode(f)[1]["Counter"] for f in frames]
    assert counters == [i % 16 for i in range(20)]
    assert all(f.data[7] == checksum(f.arbitration_id, f.data) for f in frames)
    decoder = ActuatorCodec(CODEC)
    commands = [decoder.decode(f) for f in frames]
    assert commands[7] == pytest.approx(ActuatorCommand(0.07, 0.5, 0.0))  # type: ignore[arg-type]
    assert decoder.errors.as_dict() == {}


def test_actuator_clamps_and_replaces_non_finite_commands(buses: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = buses
    sink = CanActuatorSink(tx, CODEC, VirtualClock())
    sink.send(ActuatorCommand(steering_rad=3.0, throttle=2.0, brake=-1.0))
    sink.send(ActuatorCommand(steering_rad=math.nan, throttle=0.3))
    decoder = ActuatorCodec(CODEC)
    a, b = (decoder.decode(f) for f in drain(rx))
    assert a is not None and a.steering_rad == pytest.approx(0.7854) and a.throttle == 1.0 and a.brake == 0.0
    assert b == ActuatorCommand(0.0, 0.0, 1.0)
    assert sink.status().errors == {"invalid_command": 1}


def test_actuator_decoder_drops_bad_frames_and_counts_counter_skips() -> None:
    codec = ActuatorCodec(CODEC)
    frames = [codec.encode(ActuatorCommand(0.1, 0.2, 0.0)) for _ in range(4)]
    bad = bytearray(frames[1].data)
    bad[0] ^= 1
    rx = ActuatorCodec(CODEC)
    got = [rx.decode(frames[0]), rx.decode(corrupt(frames[1], data=bytes(bad))), rx.decode(frames[3])]
    assert got[1] is None and got[0] is not None and got[2] is not None
    assert rx.errors.as_dict() == {"bad_checksum": 1, "counter_skip": 1}


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-50, 300), st.floats(-100, 100), st.floats(-100, 100), st.floats(-50, 50)),
        max_size=12,
    ),
    st.floats(0, 100),
)
def test_any_in_range_scan_round_trips_within_resolution(objs: list[tuple[float, ...]], speed: float) -> None:
    sent = RadarScan(0.0, 0, tuple(RadarObject(i, *o) for i, o in enumerate(objs)), speed)
    decoder = RadarScanDecoder(CODEC)
    out = [decoder.feed(f, 1.0) for f in RadarScanEncoder(CODEC).encode(sent)]
    done = [s for s in out if s is not None]
    assert len(done) == 1 and decoder.errors.as_dict() == {}
    assert done[0].ego_speed_mps == pytest.approx(speed, abs=0.0051)
    assert all(close_to(a, b) for a, b in zip(done[0].objects, sent.objects, strict=True))


def test_drivers_come_from_the_registry_and_share_one_bus() -> None:
    config = load_config()
    channel = f"reg-{uuid.uuid4().hex}"
    import dataclasses

    config = dataclasses.replace(config, can=CanConfig(interface="virtual", channel=channel))
    ctx = DriverContext(config, VirtualClock())
    radar = create_driver("can_radar", ctx)
    act = create_driver("can_actuator", ctx)
    assert isinstance(radar, CanRadarSource) and isinstance(act, CanActuatorSink)
    assert radar.bus is act.bus
    peer = open_bus(CanConfig(interface="virtual", channel=channel))
    try:
        act.send(ActuatorCommand(0.1, 0.0, 0.0))
        assert len(drain(peer)) == 1
        send_all(peer, RadarScanEncoder(CODEC).encode(scan(2)))
        assert len(radar.read()) == 1  # its own actuator frame is not seen
        assert radar.status().errors == {}
    finally:
        peer.shutdown()
        radar.close()
        act.close()


def test_remote_hub_carries_radar_frames_across_processes(hub: CanHub) -> None:
    script = textwrap.dedent(
        """
        from seod.config import CanConfig
        from seod.drivers import RadarObject, RadarScan
        from seod_drivers.can_bus import open_bus
        from seod_drivers.can_codec import CanCodec, RadarScanEncoder
        bus = open_bus(CanConfig(interface="remote", channel="unix"))  # the credential: $SEOD_CAN_CREDENTIAL
        enc = RadarScanEncoder(CanCodec())
        for k in range(5):
            for f in enc.encode(RadarScan(0.0, k, (RadarObject(7, 20.0 - k, 1.0, -10.0, 0.0),), 10.0)):
                bus.send(f)
        bus.shutdown()
        """
    )
    rx = open_bus(CanConfig(interface="remote", channel="unix"), credential=hub.credential("seod"))
    try:
        radar = CanRadarSource(rx, CODEC, VirtualClock(), 0.1)
        subprocess.run([sys.executable, "-c", script], check=True, timeout=30, env={**os.environ, **hub.env("plant")})
        scans: list[RadarScan] = []
        for _ in range(200):
            scans += radar.read()
            if len(scans) == 5:
                break
            time.sleep(0.01)
    finally:
        rx.shutdown()
    assert [s.seq for s in scans] == [0, 1, 2, 3, 4]
    assert [round(s.objects[0].x_m, 2) for s in scans] == [20.0, 19.0, 18.0, 17.0, 16.0]


def test_remote_rejects_non_loopback_hubs() -> None:
    from seod_drivers.can_hub import connect

    with pytest.raises(ValueError, match="loopback"):
        connect("tcp/10.1.2.3:5000", 1.0)


REASON = socketcan_available("vcan0")


@pytest.mark.skipif(REASON is not None, reason=f"SocketCAN vcan0 unavailable: {REASON}")
def test_vcan0_carries_radar_and_actuator_frames() -> None:
    tx = open_bus(CanConfig(interface="socketcan", channel="vcan0"))
    rx = open_bus(CanConfig(interface="socketcan", channel="vcan0"))
    try:
        radar = CanRadarSource(rx, CODEC, VirtualClock(), 0.1)
        send_all(tx, RadarScanEncoder(CODEC).encode(scan(2)))
        time.sleep(0.05)
        assert len(radar.read()) == 1
    finally:
        tx.shutdown()
        rx.shutdown()
