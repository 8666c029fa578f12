"""Driver registry (explicit registrations and the `seod.drivers` entry-point group), the in-process
simulator drivers, and the frame codec used on Zenoh."""

from __future__ import annotations

import dataclasses
import math
import struct
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from seod_drivers.frame_codec import HEADER, FrameFormatError, decode_frame, encode_frame
from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator

from seod import drivers, resources
from seod.clock import VirtualClock
from seod.config import ConfigError, load_config
from seod.drivers import (
    ActuatorCommand,
    ActuatorSink,
    CameraFrame,
    DriverContext,
    DriverError,
    DriverKind,
    DriverStatus,
    GroundTruth,
    LidarFrame,
    RadarObject,
    RadarScan,
    SensorSource,
    create_driver,
)

OURS = {
    "sim_radar",
    "sim_camera",
    "sim_lidar",
    "sim_truth",
    "sim_actuator",
    "can_radar",
    "can_actuator",
    "zenoh_camera",
    "zenoh_lidar",
    "zenoh_truth",
    "replay_radar",
    "replay_camera",
    "replay_lidar",
    "replay_truth",
}


def context(**options: object) -> DriverContext:
    return DriverContext(load_config(), VirtualClock(), options=dict(options))


def test_our_drivers_are_registered_through_entry_points() -> None:
    assert set(drivers.available()) >= OURS
    for name in OURS:
        assert callable(drivers.lookup(name))


def test_each_driver_declares_its_kind() -> None:
    kinds = {name: drivers.driver_kind(name) for name in OURS}
    expected = {"sim": DriverKind.SIMULATOR, "can": DriverKind.CAN, "zenoh": DriverKind.ZENOH}
    expected["replay"] = DriverKind.RECORDING
    assert kinds == {name: expected[name.split("_")[0]] for name in OURS}
    drivers.register("test_plain", lambda ctx: EchoSource())  # a plain factory declares nothing
    try:
        assert drivers.driver_kind("test_plain") is DriverKind.OTHER
    finally:
        drivers._REGISTRY.pop("test_plain")


@pytest.mark.parametrize(
    ("driver", "option"), [("sim_radar", "sede"), ("replay_camera", "recordng"), ("zenoh_camera", "conect")]
)
def test_an_unknown_driver_option_is_a_config_error_naming_file_and_key(
    tmp_path: Path, driver: str, option: str
) -> None:
    from seod.runtime import build_drivers

    base = load_config(resources.shipped_config("inprocess.yaml"))
    index = next(i for i, p in enumerate(base.pipelines) if p.subset == "optimizable")
    pipelines = list(base.pipelines)
    pipelines[index] = dataclasses.replace(pipelines[index], driver=driver, driver_options={option: 1})
    with pytest.raises(ConfigError) as info:
        build_drivers(base.replace(pipelines=pipelines), VirtualClock())
    message = str(info.value)
    assert message.startswith(f"{base.source}: pipelines[{index}].driver_options.{option}: expected one of the keys")
    assert message.endswith("got 'an unknown key'")


def test_a_mistyped_driver_option_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"driver_options\.seed: expected an integer, got 'five'"):
        create_driver("sim_radar", context(seed="five"))
    with pytest.raises(ConfigError, match=r"actuator\.driver_options\.autopilot: expected true or false"):
        config = load_config()
        ctx = DriverContext(config, VirtualClock(), options={"autopilot": "yes"}, options_key="actuator.driver_options")
        create_driver("sim_actuator", ctx)


def test_unknown_driver_names_the_alternatives() -> None:
    with pytest.raises(DriverError, match=r"unknown driver 'nope'.*sim_radar"):
        create_driver("nope", context())


class EchoSource:
    def __init__(self) -> None:
        self.frames: list[RadarScan] = [RadarScan(0.0, 0, (), 1.0)]

    def read(self) -> list[RadarScan]:
        out, self.frames = self.frames, []
        return out

    def status(self) -> DriverStatus:
        return DriverStatus(0.0, False)

    def close(self) -> None:
        pass


def test_explicit_registration_overrides_and_satisfies_the_protocol() -> None:
    drivers.register("test_echo", lambda ctx: EchoSource())
    try:
        src = create_driver("test_echo", context())
        assert isinstance(src, SensorSource)
        assert src.read()[0].ego_speed_mps == 1.0
    finally:
        drivers._REGISTRY.pop("test_echo")


def test_a_third_party_package_adds_a_driver_without_touching_seod(tmp_path: Path) -> None:
    """A real installed-distribution layout on sys.path: dist-info with an entry_points.txt."""
    pkg = tmp_path / "acme_radar"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        textwrap.dedent(
            """
            from seod.drivers import DriverStatus, RadarObject, RadarScan

            class Acme:
                def __init__(self, ctx):
                    self.n = int(ctx.options.get("objects", 1))
                def read(self):
                    return [RadarScan(0.0, 0, tuple(RadarObject(i, 5.0, 0.0, 0.0, 0.0) for i in range(self.n)), 3.0)]
                def status(self):
                    return DriverStatus(0.0, False)
                def close(self):
                    pass

            def create(ctx):
                return Acme(ctx)
            """
        )
    )
    (pkg / "broken.py").write_text("raise ImportError('missing vendor SDK')\n")
    info = tmp_path / "acme_radar-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: acme-radar\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        "[seod.drivers]\nacme_radar = acme_radar:create\nacme_broken = acme_radar.broken:create\n"
    )
    sys.path.insert(0, str(tmp_path))
    try:
        assert "acme_radar" in drivers.available()
        src = create_driver("acme_radar", context(objects=3))
        assert isinstance(src, SensorSource)
        assert len(src.read()[0].objects) == 3
        with pytest.raises(DriverError, match=r"acme_broken.*missing vendor SDK"):
            create_driver("acme_broken", context())
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("acme_radar", None)
        sys.modules.pop("acme_radar.broken", None)


def test_sim_drivers_share_one_world_and_follow_the_clock() -> None:
    ctx = context(scenario="straight_2", seed=4)
    radar = create_driver("sim_radar", ctx)
    # The camera pipeline of the default config (its own options are the Zenoh driver's: not passed).
    camera = create_driver("sim_camera", DriverContext(ctx.config, ctx.clock, ctx.config.pipeline("camera"), {}, ctx.shared))
    lidar = create_driver("sim_lidar", ctx)
    truth = create_driver("sim_truth", ctx)
    assert isinstance(radar, SensorSource) and isinstance(camera, SensorSource)
    first = radar.read()
    assert len(first) == 1 and first[0].timestamp == 0.0  # the frame at t = 0
    camera.read(), lidar.read(), truth.read()
    clock = ctx.clock
    assert isinstance(clock, VirtualClock)
    clock.advance(0.2)
    assert len(radar.read()) == 10 and len(camera.read()) == 10 and len(lidar.read()) == 5
    t = truth.read()
    assert len(t) == 10 and isinstance(t[-1], GroundTruth) and t[-1].timestamp == pytest.approx(0.2)
    assert not radar.status().stale
    clock.advance(1.0)
    assert radar.status().stale  # nobody read for a second: the latest frame is old
    ctx.shared.clear()


def test_the_sim_world_s_drive_begins_at_its_first_read_not_at_construction() -> None:
    """A daemon's start-up (mlockall, a start gate) between building the drivers and its first tick
    must not be driven by the autopilot unseen: the first read is t = 0 of the drive."""
    ctx = context(scenario="straight_0", seed=1)
    truth = create_driver("sim_truth", ctx)
    clock = ctx.clock
    assert isinstance(clock, VirtualClock)
    clock.advance(5.0)  # a long start-up
    first = truth.read()
    assert len(first) == 1 and first[0].timestamp == pytest.approx(5.0)
    assert first[0].x_m == 0.0  # type: ignore[union-attr]  # where the scenario starts: nothing was driven
    clock.advance(0.2)
    assert len(truth.read()) == 10
    ctx.shared.clear()


def test_sim_actuator_drives_the_world() -> None:
    ctx = context(scenario="straight_0", seed=1)
    truth = create_driver("sim_truth", ctx)
    act = create_driver("sim_actuator", ctx)
    assert isinstance(act, ActuatorSink)
    v0 = truth.read()[-1].speed_mps  # type: ignore[union-attr]
    act.send(ActuatorCommand(brake=1.0))
    ctx.clock.advance(0.5)  # type: ignore[attr-defined]
    last = truth.read()[-1]
    assert isinstance(last, GroundTruth)
    assert last.speed_mps == pytest.approx(max(0.0, v0 - 8.0 * 0.5), abs=1e-9)
    act.send(ActuatorCommand(steering_rad=0.3, throttle=0.5))
    ctx.clock.advance(0.5)  # type: ignore[attr-defined]
    assert truth.read()[-1].yaw_rad > 0.05  # type: ignore[union-attr]


def frames_of_every_kind() -> list:
    sim = Simulator(load_scenario("straight_4"), seed=3)
    sim.vehicle.x_m = 60.0
    out = sim.observe()
    return [out.camera, out.lidar, out.radar, out.truth]


def test_frame_codec_round_trips_every_kind() -> None:
    for frame in frames_of_every_kind():
        assert decode_frame(encode_frame(frame)) == frame


def test_frame_header_layout_is_as_documented() -> None:
    cam = frames_of_every_kind()[0]
    payload = encode_frame(cam)
    magic, version, kind, dtype, ndim, seq, ts, meta_len = HEADER.unpack_from(payload)
    assert (magic, version, kind, dtype, ndim, seq, ts) == (b"SEOF", 1, 1, 1, 3, cam.seq, cam.timestamp)
    assert struct.unpack_from("<3I", payload, HEADER.size) == (64, 128, 3)
    assert payload[-64 * 128 * 3 :] == cam.image.tobytes()
    assert len(payload) == HEADER.size + 12 + meta_len + 64 * 128 * 3


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 3), st.data())
def test_any_damaged_payload_raises_frame_format_error(index: int, data: st.DataObject) -> None:
    payload = bytearray(encode_frame(frames_of_every_kind()[index]))
    how = data.draw(st.sampled_from(["truncate", "flip", "extend"]))
    if how == "truncate":
        payload = payload[: data.draw(st.integers(0, len(payload) - 1))]
    elif how == "flip":
        pos = data.draw(st.integers(0, HEADER.size + 40))
        payload[pos] ^= data.draw(st.integers(1, 255))
    else:
        payload += b"\x00"
    try:
        frame = decode_frame(bytes(payload))
    except FrameFormatError:
        return
    # A flip inside seq / timestamp / metadata values may still decode: then it must be a valid frame.
    assert isinstance(frame, CameraFrame | LidarFrame | RadarScan | GroundTruth)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0, 1e4, allow_nan=False, width=32), min_size=1, max_size=400),
    st.floats(-math.pi, math.pi),
    st.integers(0, 2**63),
)
def test_lidar_payloads_round_trip(ranges: list[float], angle: float, seq: int) -> None:
    f = LidarFrame(1.5, seq, np.array(ranges, dtype=np.float32), angle, 0.01, 50.0)
    assert decode_frame(encode_frame(f)) == f


def test_radar_payload_keeps_objects() -> None:
    scan = RadarScan(2.0, 7, (RadarObject(3, 10.0, -1.0, -11.0, 0.5),), 11.0)
    assert decode_frame(encode_frame(scan)) == scan


def test_a_daemon_style_loop_through_the_sim_drivers_reaches_the_end() -> None:
    """Algorithm-1-shaped loop on a VirtualClock: read frames, decide, send, advance τ."""
    from seod_sim.autopilot import GroundTruthPolicy
    from seod_sim.drivers import SimWorld

    ctx = context(scenario="straight_4", seed=8, autopilot=False)
    radar = create_driver("sim_radar", ctx)
    camera = create_driver("sim_camera", ctx)
    truth_src = create_driver("sim_truth", ctx)
    act = create_driver("sim_actuator", ctx)
    world = next(v for v in ctx.shared.values() if isinstance(v, SimWorld))
    policy = GroundTruthPolicy.for_simulator(world.sim)
    clock = ctx.clock
    assert isinstance(clock, VirtualClock)
    counts = {"radar": 0, "camera": 0}
    truth = None
    for _ in range(1500):
        counts["radar"] += len(radar.read())
        counts["camera"] += len(camera.read())
        frames = truth_src.read()
        truth = frames[-1] if frames else truth
        assert isinstance(truth, GroundTruth)
        if truth.done:
            break
        act.send(policy.act(truth))
        clock.advance(0.02)
    assert truth is not None and truth.finished and not truth.collided
    ticks = round(truth.timestamp / 0.02)
    assert counts["radar"] == ticks + 1 and counts["camera"] == ticks + 1  # one per tick, plus t = 0
