"""Zenoh frame drivers over real loopback sessions, and the seo-plant process end to end."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from seod_drivers.can_bus import open_bus
from seod_drivers.can_codec import ActuatorCodec, CanCodec
from seod_drivers.can_hub import CanHub
from seod_drivers.can_radar import CanRadarSource
from seod_drivers.zenoh_frames import (
    PEER_CONFIG,
    PLANT_CONFIG,
    ZenohFramePublisher,
    ZenohFrameSource,
    sensor_key,
)
from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator

from seod.clock import MonotonicClock, VirtualClock
from seod.config import CanConfig, load_config
from seod.drivers import ActuatorCommand, CameraFrame, DriverContext, GroundTruth, LidarFrame, create_driver
from seod.offload.session import ZenohConfigError, load_zenoh_config, open_session
from seod.ports import free_port


@pytest.fixture
def sessions(test_pki: Any) -> Iterator[tuple[zenoh.Session, zenoh.Session, int]]:
    port = free_port()
    pub = open_session(PLANT_CONFIG, listen=[f"tls/127.0.0.1:{port}"], security=test_pki.plant())
    sub = open_session(PEER_CONFIG, connect=[f"tls/127.0.0.1:{port}"], security=test_pki.vehicle("ego1"))
    try:
        yield pub, sub, port
    finally:
        sub.close()
        pub.close()


def wait_for(source: ZenohFrameSource, n: int, timeout: float = 5.0) -> list:
    got: list = []
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        got += source.read()
        time.sleep(0.005)
    return got


def test_frames_cross_a_zenoh_session_unchanged(sessions: tuple[zenoh.Session, zenoh.Session, int]) -> None:
    pub_s, sub_s, _ = sessions
    clock = MonotonicClock()
    cam = ZenohFrameSource(sub_s, sensor_key("ego1", "camera"), clock, 0.2)
    lidar = ZenohFrameSource(sub_s, sensor_key("ego1", "lidar"), clock, 0.2)
    publisher = ZenohFramePublisher(pub_s, "ego1")
    sim = Simulator(load_scenario("straight_4"), seed=2)
    sent = []
    time.sleep(0.3)  # subscriptions propagate
    before = clock.now()
    for _ in range(4):
        out = sim.step(ActuatorCommand(), 0.02)
        for name in ("camera", "lidar"):
            frame = getattr(out, name)
            if frame is not None:
                publisher.publish(name, frame)
                sent.append(frame)
        time.sleep(0.02)  # at the sensors' pace, as the plant publishes: a burst may be dropped under load
    got = wait_for(cam, 4) + wait_for(lidar, 2)
    after = clock.now()
    # Content unchanged; the stamp is the arrival time on the receiver's clock (the sender's is sim time).
    assert all(before <= f.timestamp <= after for f in got)
    assert [dataclasses.replace(f, timestamp=0.0) for f in got] == [
        dataclasses.replace(f, timestamp=0.0) for f in sent if isinstance(f, CameraFrame)
    ] + [dataclasses.replace(f, timestamp=0.0) for f in sent if isinstance(f, LidarFrame)]
    assert not cam.status().stale
    publisher.close()


def test_bad_payloads_are_counted_and_dropped(
    sessions: tuple[zenoh.Session, zenoh.Session, int], caplog: pytest.LogCaptureFixture
) -> None:
    pub_s, sub_s, _ = sessions
    key = sensor_key("ego1", "camera")
    src = ZenohFrameSource(sub_s, key, MonotonicClock(), 0.2)
    time.sleep(0.3)
    pub_s.put(key, b"not a frame")
    pub_s.put(key, b"SEOF" + bytes(40))
    frame = Simulator(load_scenario("straight_0")).observe().camera
    assert frame is not None
    ZenohFramePublisher(pub_s, "ego1").publish("camera", frame)
    assert [dataclasses.replace(f, timestamp=0.0) for f in wait_for(src, 1)] == [
        dataclasses.replace(frame, timestamp=0.0)
    ]
    assert src.status().errors == {"bad_payload": 2}
    dropped = [r.getMessage() for r in caplog.records if "bad_payload" in r.getMessage()]
    assert len(dropped) == 2 and all(m.startswith("dropped Zenoh frame (bad_payload, #") for m in dropped)


def test_a_slow_reader_loses_the_oldest_frames_and_counts_them(
    sessions: tuple[zenoh.Session, zenoh.Session, int],
) -> None:
    pub_s, sub_s, _ = sessions
    src = ZenohFrameSource(sub_s, sensor_key("ego1", "lidar"), MonotonicClock(), 0.2, maxlen=8)
    time.sleep(0.3)
    sim = Simulator(load_scenario("straight_0"), sensors=("lidar",))
    publisher = ZenohFramePublisher(pub_s, "ego1")
    for _ in range(40):
        out = sim.step(ActuatorCommand(), 0.02)
        if out.lidar is not None:
            publisher.publish("lidar", out.lidar)  # 20 frames
    time.sleep(0.5)
    got = src.read()
    assert [f.seq for f in got] == list(range(12, 20))  # the newest 8
    assert src.status().errors == {"queue_overflow": 12}


def test_zenoh_drivers_from_the_registry(sessions: tuple[zenoh.Session, zenoh.Session, int]) -> None:
    pub_s, _, port = sessions
    ctx = DriverContext(load_config(), VirtualClock(), options={"connect": f"tls/127.0.0.1:{port}"})
    truth_src = create_driver("zenoh_truth", ctx)
    cam_src = create_driver("zenoh_camera", ctx)
    try:
        assert len({id(v) for k, v in ctx.shared.items() if k.startswith("zenoh_frames")}) == 1
        time.sleep(0.5)
        truth = Simulator(load_scenario("straight_2")).ground_truth()
        ZenohFramePublisher(pub_s, ctx.config.vehicle).publish("truth", truth)
        assert wait_for(truth_src, 1) == [truth]  # type: ignore[arg-type]
    finally:
        truth_src.close()
        cam_src.close()


def test_non_loopback_endpoints_are_refused() -> None:
    with pytest.raises(ZenohConfigError, match="wildcard"):
        load_zenoh_config(PLANT_CONFIG, listen=["tls/0.0.0.0:7450"])
    with pytest.raises(ZenohConfigError, match="not a loopback address"):
        load_zenoh_config(PEER_CONFIG, connect=["tls/192.168.1.2:7450"])


def start_plant(hub: CanHub, zport: int, *extra: str) -> subprocess.Popen[str]:
    plain = Path(tempfile.mkdtemp()) / "plain_can.yaml"  # these tests speak the plain (unauthenticated) protocol
    plain.write_text("extends: default.yaml\ncan: {secoc: false}\n")
    cmd = [
        sys.executable,
        "-m",
        "seod_tools.plant",
        "--config",
        str(plain),
        "--scenario",
        "straight_2",
        "--seed",
        "3",
        "--can-interface",
        "remote",
        "--zenoh-listen",
        f"tls/127.0.0.1:{zport}",
        *extra,
    ]
    env = {**os.environ, **hub.env("plant")}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()  # type: ignore[union-attr]
        assert line and json.loads(line)["event"] == "ready", proc.stderr.read()  # type: ignore[union-attr]
    except BaseException:
        stop(proc)
        raise
    return proc


def stop(proc: subprocess.Popen[str]) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return proc.returncode, out


def test_plant_process_over_remote_can_and_zenoh(hub: CanHub, test_pki: Any) -> None:
    zport = free_port()
    proc = start_plant(hub, zport, "--until-command", "coast", "--duration-s", "20")
    bus = session = None
    try:
        # The session first (a TLS handshake): the bus buffers frames from the moment it opens.
        session = open_session(PEER_CONFIG, connect=[f"tls/127.0.0.1:{zport}"], security=test_pki.vehicle("ego1"))
        bus = hub.bus("seod")
        clock = MonotonicClock()
        radar = CanRadarSource(bus, CanCodec(), clock, 0.1)
        cam = ZenohFrameSource(session, sensor_key("ego1", "camera"), clock, 0.2)
        truth = ZenohFrameSource(session, "seo/ego1/truth", clock, 0.2)
        # 1. It publishes: radar on CAN, camera and ground truth on Zenoh.
        scans, images, truths = [], [], []
        end = time.monotonic() + 5
        while (len(scans) < 10 or len(images) < 10) and time.monotonic() < end:
            scans += radar.read()
            images += cam.read()
            truths += truth.read()
            time.sleep(0.01)
        assert len(scans) >= 10 and len(images) >= 10, (len(scans), len(images))
        assert images[-1].image.shape == (64, 128, 3)
        assert radar.status().errors == {} and not radar.status().stale
        coasting = [t for t in truths if isinstance(t, GroundTruth)]
        assert coasting and all(abs(t.yaw_rad) < 1e-9 for t in coasting)  # coasting straight
        # 2. It reacts to actuator frames: steer left and brake.
        act = ActuatorCodec(CanCodec())
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            bus.send(act.encode(ActuatorCommand(steering_rad=0.2, throttle=0.0, brake=0.3)))
            truths += truth.read()
            radar.read()
            time.sleep(0.02)
        last = [t for t in truths if isinstance(t, GroundTruth)][-1]
        assert last.yaw_rad > 0.1 and last.speed_mps < coasting[0].speed_mps - 1.0
        speeds = [s.ego_speed_mps for s in radar.read()]
        assert not speeds or speeds[-1] < coasting[0].speed_mps - 1.0
    finally:
        code, out = stop(proc)
        if session is not None:
            session.close()
        if bus is not None:
            bus.shutdown()
    # 3. SIGTERM stops it cleanly, with a summary.
    assert code == 0
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["event"] == "stopped" and summary["commands"] >= 30 and summary["errors"] == {}


def test_plant_brakes_when_commands_stop(hub: CanHub) -> None:
    zport = free_port()
    proc = start_plant(
        hub,
        zport,
        "--until-command",
        "coast",
        "--duration-s",
        "3",
        "--no-zenoh",
        "--command-timeout-ms",
        "100",
        "--stop-brake",
        "1",
    )
    try:
        bus = hub.bus("seod")
        act = ActuatorCodec(CanCodec())
        for _ in range(10):
            bus.send(act.encode(ActuatorCommand(throttle=0.1)))
            time.sleep(0.02)
        bus.shutdown()
        code, out = stop_after(proc)
    finally:
        if proc.poll() is None:
            stop(proc)
    assert code == 0
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["command_timeouts"] == 1 and summary["truth"]["speed_mps"] == 0.0


def stop_after(proc: subprocess.Popen[str]) -> tuple[int, str]:
    out, _ = proc.communicate(timeout=20)
    return proc.returncode, out


def test_plant_in_process_with_a_virtual_bus() -> None:
    """The Plant class itself on a VirtualClock: deterministic, no real time."""
    from seod_sim.plant import Plant

    channel = f"plant-{os.getpid()}"
    config = dataclasses.replace(load_config(), can=CanConfig(interface="virtual", channel=channel))
    plant_bus = open_bus(config.can)
    ctx = DriverContext(config, VirtualClock())
    radar = create_driver("can_radar", ctx)
    act = create_driver("can_actuator", ctx)
    plant = Plant(
        Simulator(load_scenario("straight_0"), seed=1),
        plant_bus,
        None,
        ctx.clock,
        0.02,
        until_command="brake",
    )
    try:
        for _ in range(25):
            act.send(ActuatorCommand(steering_rad=-0.1, throttle=1.0))  # type: ignore[union-attr]
            plant.tick()
            ctx.clock.advance(0.02)  # type: ignore[attr-defined]
        scans = radar.read()  # type: ignore[union-attr]
        assert len(scans) == 25 and plant.stats.commands == 25
        assert plant.truth.yaw_rad < -0.05 and plant.truth.speed_mps > plant.sim.target_speed_mps
    finally:
        radar.close()
        act.close()
        plant_bus.shutdown()
