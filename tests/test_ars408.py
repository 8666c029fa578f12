"""The Continental ARS 408-21 driver (object mode): frames from an independent encoder (cantools on
config/ars408.dbc, and bytes built by hand from the protocol's bit layout), the car-frame transform,
the probability / measurement-state filter, incomplete and mutated cycles (hypothesis), the sensor-ID
offset, RadarCfg/RadarState, the emulated sensor of seo-plant over a virtual bus, and a closed loop."""

from __future__ import annotations

import dataclasses
import math
import uuid

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from seod_drivers.ars408_codec import Ars408Decoder, Ars408Options, default_dbc
from seod_drivers.ars408_emulator import Ars408Emulator, radar_cfg
from seod_drivers.ars408_radar import Ars408RadarSource
from seod_drivers.can_bus import open_bus
from seod_sim.plant import Plant, radar_protocol
from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator

from seod.clock import VirtualClock
from seod.config import CanConfig, load_config
from seod.drivers import ActuatorCommand, DriverContext, RadarObject, RadarScan, create_driver

DB = cantools.database.load_file(default_dbc())
OPTS = Ars408Options(mount_x_m=0.0)


def frame(name: str, signals: dict[str, float], sensor_id: int = 0) -> can.Message:
    m = DB.get_message_by_name(name)
    offset = 0x10 * sensor_id if name != "SpeedInformation" else 0
    full = {s.name: 0 for s in m.signals} | signals
    return can.Message(arbitration_id=m.frame_id + offset, is_extended_id=False, data=m.encode(full))


def cycle(
    objects: list[tuple[int, float, float, float, float]],
    meas: int = 0,
    prob: int = 7,
    state: int = 2,
    sensor_id: int = 0,
    speed: float = 10.0,
) -> list[can.Message]:
    out = [frame("SpeedInformation", {"RadarDevice_SpeedDirection": 1, "RadarDevice_Speed": speed})]
    out.append(frame("Obj_0_Status", {"Obj_NofObjects": len(objects), "Obj_MeasCounter": meas}, sensor_id))
    for oid, x, y, vx, vy in objects:
        out.append(frame("Obj_1_General", {"Obj_ID": oid, "Obj_DistLong": x, "Obj_DistLat": y,
                                           "Obj_VrelLong": vx, "Obj_VrelLat": vy}, sensor_id))  # fmt: skip
    for oid, *_ in objects:
        out.append(frame("Obj_2_Quality", {"Obj_ID": oid, "Obj_ProbOfExist": prob, "Obj_MeasState": state}, sensor_id))
    return out


def feed(dec: Ars408Decoder, frames: list[can.Message]) -> list[RadarScan]:
    return [s for s in (dec.feed(m, 1.0) for m in frames) if s is not None]


def test_a_cycle_from_cantools_decodes_to_the_objects_in_the_cars_frame() -> None:
    dec = Ars408Decoder(Ars408Options(mount_x_m=3.7, mount_y_m=0.4, mount_yaw_deg=90.0))
    scans = feed(dec, cycle([(7, 30.0, 0.2, -1.0, 0.0), (9, 12.4, -3.0, -10.25, 0.5)], meas=4))
    assert len(scans) == 1
    s = scans[0]
    assert s.seq == 4 and s.ego_speed_mps == pytest.approx(10.0)
    a, b = s.objects
    # yaw 90°: the sensor looks left; its x is the car's y
    assert (a.id, a.x_m, a.y_m) == (7, pytest.approx(3.7 - 0.2), pytest.approx(0.4 + 30.0))
    assert (a.v_rel_x_mps, a.v_rel_y_mps) == (pytest.approx(0.0), pytest.approx(-1.0))
    assert (b.x_m, b.y_m) == (pytest.approx(3.7 + 3.0), pytest.approx(0.4 + 12.4))
    assert s.state[0] == (pytest.approx(a.r), pytest.approx(a.xi))


def test_hand_built_bytes_of_the_public_layout_decode_to_the_same_values() -> None:
    """Obj_1_General as the protocol description lays it out (Motorola): DistLong 13 bits from byte 1
    bit 7 (0.2 m, −500), DistLat 11 bits from byte 2 bit 2 (0.2 m, −204.6), VrelLong 10 bits from
    byte 4 (0.25, −128), VrelLat 9 bits from byte 5 bit 5 (0.25, −64), DynProp 3 bits, RCS byte 7."""
    x_raw, y_raw, vx_raw, vy_raw = round((25.0 + 500) / 0.2), round((-1.4 + 204.6) / 0.2), round((-3.0 + 128) / 0.25), round((0.75 + 64) / 0.25)
    data = bytearray(8)
    data[0] = 42
    data[1] = x_raw >> 5
    data[2] = ((x_raw & 0x1F) << 3) | (y_raw >> 8)
    data[3] = y_raw & 0xFF
    data[4] = vx_raw >> 2
    data[5] = ((vx_raw & 0x3) << 6) | (vy_raw >> 3)
    data[6] = (vy_raw & 0x7) << 5
    data[7] = 148
    q = bytearray(7)
    q[0] = 42
    q[6] = (6 << 5) | (2 << 2)  # ProbOfExist class 6 (≥ 99 %), MeasState measured
    dec = Ars408Decoder(OPTS)
    frames = [
        *cycle([])[:1],
        frame("Obj_0_Status", {"Obj_NofObjects": 1, "Obj_MeasCounter": 0}),
        can.Message(arbitration_id=0x60B, is_extended_id=False, data=data),
        can.Message(arbitration_id=0x60C, is_extended_id=False, data=q),
    ]
    (s,) = feed(dec, frames)
    (o,) = s.objects
    assert (o.id, o.x_m, o.y_m, o.v_rel_x_mps, o.v_rel_y_mps) == (
        42, pytest.approx(25.0), pytest.approx(-1.4), pytest.approx(-3.0), pytest.approx(0.75)
    )


def test_low_probability_and_invalid_measurement_states_are_dropped_and_counted() -> None:
    dec = Ars408Decoder(Ars408Options(mount_x_m=0.0, min_prob_of_exist=0.9, accept_predicted=False))
    objs = [(1, 20.0, 0.0, 0.0, 0.0)]
    assert feed(dec, cycle(objs, meas=0, prob=4))[0].objects == ()  # class 4: 75..90 %
    assert feed(dec, cycle(objs, meas=1, prob=5))[0].objects != ()  # class 5: ≥ 90 %
    for meas, state in ((2, 0), (3, 4), (4, 3)):  # deleted, deleted for merge, predicted
        assert feed(dec, cycle(objs, meas=meas, state=state))[0].objects == ()
    e = dec.errors.as_dict()
    assert e == {"low_probability": 1, "invalid_meas_state": 3}


def test_an_incomplete_list_is_not_used() -> None:
    dec = Ars408Decoder(OPTS)
    full = cycle([(1, 20.0, 0.0, 0.0, 0.0), (2, 30.0, 1.0, 0.0, 0.0)], meas=0)
    short = [f for i, f in enumerate(full) if i != 3]  # one Obj_1_General lost
    assert feed(dec, short) == []  # quality frames came before the general list was complete
    assert feed(dec, cycle([(1, 20.0, 0.0, 0.0, 0.0)], meas=1)) != []
    assert dec.errors.as_dict().get("incomplete_scan", 0) >= 1 and dec.cycles_dropped == 1
    # cut short by the next status
    dec2 = Ars408Decoder(Ars408Options(mount_x_m=0.0, send_quality=False, min_prob_of_exist=0.0))
    two = cycle([(1, 20.0, 0.0, 0.0, 0.0), (2, 30.0, 1.0, 0.0, 0.0)], meas=0)[:3]  # speed, status, 1 of 2
    assert feed(dec2, two + cycle([(3, 9.0, 0.0, 0.0, 0.0)], meas=1)[:3])[0].seq == 1
    assert dec2.errors.as_dict()["incomplete_scan"] == 1


def test_a_meas_counter_jump_invalidates_the_cycle_and_the_source_reads_stale() -> None:
    dec = Ars408Decoder(OPTS)
    assert feed(dec, cycle([(1, 20.0, 0.0, 0.0, 0.0)], meas=0))
    assert feed(dec, cycle([(1, 20.0, 0.0, 0.0, 0.0)], meas=5)) == []
    assert dec.invalid and dec.errors.as_dict()["counter_skip"] == 1
    assert feed(dec, cycle([(1, 20.0, 0.0, 0.0, 0.0)], meas=6)) and not dec.invalid


def test_sensor_ids_offset_every_message_and_other_sensors_are_ignored() -> None:
    dec = Ars408Decoder(Ars408Options(sensor_id=3, mount_x_m=0.0))
    assert feed(dec, cycle([(1, 20.0, 0.0, 0.0, 0.0)], sensor_id=0)) == []
    (s,) = feed(dec, cycle([(1, 20.0, 0.0, 0.0, 0.0)], sensor_id=3, meas=1))
    assert s.objects[0].x_m == pytest.approx(20.0)
    assert radar_cfg(Ars408Options(sensor_id=3)).arbitration_id == 0x230


def test_options_are_checked_with_their_key() -> None:
    with pytest.raises(ValueError, match="sensor_id"):
        Ars408Options.parse({"sensor_id": 9})
    with pytest.raises(ValueError, match="send_quality"):
        Ars408Options.parse({"send_quality": False})
    with pytest.raises(ValueError, match="unknown key"):
        Ars408Options.parse({"mount_z_m": 1.0})


@settings(max_examples=120, deadline=None)
@given(
    n=st.integers(0, 6),
    ops=st.lists(
        st.tuples(st.sampled_from(["drop", "dup", "swap", "flip", "cut"]), st.integers(0, 40), st.integers(0, 63)),
        max_size=4,
    ),
)
def test_mutated_cycles_never_crash_and_never_yield_a_cycle_that_lost_an_object(n: int, ops: list) -> None:
    objs = [(i + 1, 10.0 + 3 * i, 0.5 * i, -2.0, 0.0) for i in range(n)]
    frames = cycle(objs, meas=7)
    mutated = list(frames)
    for op, i, bit in ops:
        if not mutated:
            break
        i %= len(mutated)
        m = mutated[i]
        if op == "drop":
            del mutated[i]
        elif op == "dup":
            mutated.insert(i, m)
        elif op == "swap" and i + 1 < len(mutated):
            mutated[i], mutated[i + 1] = mutated[i + 1], mutated[i]
        elif op == "flip" and len(m.data):
            d = bytearray(m.data)
            d[(bit // 8) % len(d)] ^= 1 << (bit % 8)
            mutated[i] = can.Message(arbitration_id=m.arbitration_id, is_extended_id=False, data=d)
        elif op == "cut":
            mutated[i] = can.Message(arbitration_id=m.arbitration_id, is_extended_id=False, data=m.data[: bit % 8])
    dec = Ars408Decoder(OPTS)
    scans = feed(dec, mutated + cycle([], meas=8)[1:])
    for s in scans:
        if s.seq == 7:  # the mutated cycle was used: its general list was complete, no id twice
            ids = [o.id for o in s.objects]
            assert len(ids) == len(set(ids)) and len(ids) <= n
            general = {bytes(m.data)[0] for m in mutated if m.arbitration_id == 0x60B and len(m.data) == 8}
            assert len(general) >= n


def test_the_emulated_sensor_takes_radar_cfg_and_the_driver_reads_it_over_a_virtual_bus() -> None:
    channel = f"ars-{uuid.uuid4().hex}"
    seod_bus = open_bus(CanConfig(interface="virtual", channel=channel))
    sensor_bus = open_bus(CanConfig(interface="virtual", channel=channel))
    opts = Ars408Options(mount_x_m=3.7, send_ext_info=True)
    clock = VirtualClock(1.0)
    try:
        src = Ars408RadarSource(seod_bus, opts, clock, 0.1)  # sends RadarCfg
        emu = Ars408Emulator(Ars408Options(mount_x_m=3.7))
        emu.send_ext_info = False
        for m in iter(lambda: sensor_bus.recv(0.2), None):
            emu.on_frame(m)
        assert emu.configs == 1 and emu.send_ext_info and emu.send_quality
        truth = RadarScan(0.0, 0, (RadarObject(3, 25.0, -1.0, -8.0, 0.3), RadarObject(4, 250.0, 0.0, 0.0, 0.0)), 9.5)
        for f in emu.encode(truth, 1.0):
            sensor_bus.send(f)
        (s,) = src.read()
        assert not src.status().stale and src.status().errors == {}
        (o,) = s.objects  # the one beyond 196 m is not reported
        assert o.id == 3 and abs(o.x_m - 25.0) <= 0.1 and abs(o.y_m + 1.0) <= 0.1 and s.ego_speed_mps == pytest.approx(9.5, abs=0.02)
    finally:
        seod_bus.shutdown()
        sensor_bus.shutdown()


def test_the_closed_loop_runs_over_the_ars408_protocol(tmp_path) -> None:
    """config/ars408.yaml's drivers (ars408_radar + a secured can_actuator) against the plant emulating
    the sensor, on one virtual bus and a virtual clock."""
    from seod_drivers import secoc_keys
    from seod_drivers.can_codec import CanCodec
    from seod_sim.plant import secoc_node

    secoc_keys.provision(tmp_path)
    base = load_config("config/ars408.yaml")
    can_cfg = CanConfig(interface="virtual", channel=f"loop-{uuid.uuid4().hex}", secoc=True, secoc_keys=tmp_path / "secoc")
    config = dataclasses.replace(base, can=can_cfg)
    ctx = DriverContext(config, VirtualClock(5.0), pipeline=config.pipelines[0], options=config.pipelines[0].driver_options)
    radar = create_driver("ars408_radar", ctx)
    act = create_driver("can_actuator", DriverContext(config, ctx.clock, shared=ctx.shared))
    plant_bus = open_bus(config.can)
    emu = radar_protocol(config)
    codec = CanCodec()
    plant = Plant(Simulator(load_scenario("straight_2"), seed=1), plant_bus, None, ctx.clock, 0.02, codec,
                  until_command="brake", radar=emu, secoc=secoc_node(config, codec, ctx.clock, emu))  # fmt: skip
    try:
        n_scans, n_objects = 0, 0
        for _ in range(50):
            act.send(ActuatorCommand(0.0, 0.5, 0.0))  # type: ignore[union-attr]
            plant.tick()
            ctx.clock.advance(0.02)  # type: ignore[attr-defined]
            for s in radar.read():  # type: ignore[union-attr]
                n_scans += 1
                n_objects += len(s.objects)
        assert isinstance(emu, Ars408Emulator) and emu.configs == 1
        assert n_scans >= 45 and n_objects > 0 and plant.stats.commands >= 45
        assert plant.errors.as_dict() == {"unsynced": 1} or plant.errors.as_dict() == {}
        truth = plant.truth.obstacles
        assert truth and math.isfinite(truth[0].r)
    finally:
        radar.close()
        act.close()
        plant_bus.shutdown()


def test_a_recording_with_the_ars408_protocol_replays_the_same_scans(tmp_path) -> None:
    from seod_drivers.recording import RecordingReader
    from seod_sim.recorder import record_scenario

    scenario = load_scenario("straight_2")
    record_scenario(scenario, tmp_path / "plain", seed=3, max_time_s=2.0)
    record_scenario(scenario, tmp_path / "ars", seed=3, max_time_s=2.0, ars408=Ars408Options())
    log = (tmp_path / "ars" / "can.log").read_text()
    assert " 60B#" in log and " 300#" in log  # Obj_1_General, SpeedInformation (candump ids)
    plain = RecordingReader(tmp_path / "plain").radar().frames
    ars = RecordingReader(tmp_path / "ars").radar().frames
    assert len(ars) == len(plain) > 50
    for (_, a), (_, b) in zip(ars, plain, strict=True):
        near = [o for o in b.objects if 0 <= o.x_m - 3.7 <= 190]
        assert len(a.objects) == len(near)
        for oa, ob in zip(sorted(a.objects, key=lambda o: o.id), sorted(near, key=lambda o: o.id), strict=True):
            assert abs(oa.x_m - ob.x_m) <= 0.15 and abs(oa.y_m - ob.y_m) <= 0.15
        assert abs(a.ego_speed_mps - b.ego_speed_mps) <= 0.02
