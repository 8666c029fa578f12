"""Authenticated CAN (SecOC, CAN FD) on real python-can buses: seod's drivers and the plant on two
virtual channels joined by a gateway that forwards every frame — and, in the attacks, forges,
replays, flips bits, delays or reorders them. Every refused frame is counted by kind; the actuator
side makes a controlled stop without authentic commands; either side's restart resynchronises; seod
treats a radar stream that fails authentication as stale. Across processes: the CAN hub with a
seo-plant process and an attacker process."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest
from seod_drivers import secoc_keys
from seod_drivers.can_bus import drain, open_bus
from seod_drivers.can_codec import ACTUATOR, CanCodec
from seod_drivers.can_secoc import pairs_of
from seod_sim.plant import Plant, secoc_node
from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator

from seod.clock import VirtualClock
from seod.config import CanConfig, Config, load_config
from seod.drivers import ActuatorCommand, DriverContext, create_driver

TAU = 0.02
CODEC = CanCodec()
SECURED_ACT = CODEC.frame_id("SecuredActuatorCommand")
SECURED_STATUS = CODEC.frame_id("SecuredRadarStatus")
ATTACK = ActuatorCommand(0.78, 1.0, 0.0)  # steer hard left, full throttle
Mutate = Callable[[can.Message], "can.Message | None"]


def keys(tmp: Path) -> Path:
    d = tmp / "secoc"
    secoc_keys.ensure(d, pairs_of(CODEC))
    return d


def secured_config(channel: str, key_dir: Path) -> Config:
    can_cfg = CanConfig(interface="virtual", channel=channel, secoc=True, secoc_keys=key_dir)
    return dataclasses.replace(load_config(), can=can_cfg)


class Gateway:
    """Joins seod's channel (a) and the plant's (b). Forwards everything; `mutate` may alter or drop
    (return None) a frame from seod, `delay_s` holds seod's frames back, `inject_*` adds frames."""

    def __init__(self, a: str, b: str, clock: VirtualClock) -> None:
        self.a = open_bus(CanConfig(interface="virtual", channel=a))
        self.b = open_bus(CanConfig(interface="virtual", channel=b))
        self.clock = clock
        self.mutate: Mutate | None = None
        self.delay_s = 0.0
        self.captured: list[can.Message] = []
        self.seen_fd = 0
        self._held: list[tuple[float, can.Message]] = []

    def pump(self) -> None:
        now = self.clock.now()
        for m in drain(self.a):
            self.seen_fd += m.is_fd
            if m.arbitration_id == SECURED_ACT:
                self.captured.append(m)
            out = self.mutate(m) if self.mutate is not None else m
            if out is not None:
                self._held.append((now + self.delay_s, out))
        due = [m for t, m in self._held if t <= now + 1e-9]
        self._held = [(t, m) for t, m in self._held if t > now + 1e-9]
        for m in due:
            self.b.send(m)
        for m in drain(self.b):
            self.seen_fd += m.is_fd
            self.a.send(m)

    def inject_to_plant(self, msg: can.Message) -> None:
        self.b.send(msg)

    def inject_to_seod(self, msg: can.Message) -> None:
        self.a.send(msg)

    def close(self) -> None:
        self.a.shutdown()
        self.b.shutdown()


class Rig:
    """seod's radar and actuator drivers | gateway | the plant, on one virtual clock."""

    def __init__(self, tmp: Path) -> None:
        self.key_dir = keys(tmp)
        self.clock = VirtualClock(10.0)
        self.a, self.b = f"seod-{uuid.uuid4().hex}", f"plant-{uuid.uuid4().hex}"
        self.seod_config = secured_config(self.a, self.key_dir)
        self.plant_config = secured_config(self.b, self.key_dir)
        self.gw = Gateway(self.a, self.b, self.clock)
        self.plant_bus = open_bus(self.plant_config.can)
        self.start_seod()
        self.start_plant()
        self.command = ActuatorCommand(0.0, 0.3, 0.0)
        self.scans = 0

    def start_seod(self) -> None:
        ctx = DriverContext(self.seod_config, self.clock)
        self.radar = create_driver("can_radar", ctx)
        self.act = create_driver("can_actuator", ctx)

    def stop_seod(self) -> None:
        self.radar.close()
        self.act.close()

    def start_plant(self) -> None:
        node = secoc_node(self.plant_config, CODEC, self.clock, None)
        sim = Simulator(load_scenario("straight_0"), seed=1)
        self.plant = Plant(sim, self.plant_bus, None, self.clock, TAU, CODEC, 0.2, "coast", None, node, 0.5)

    def step(self, n: int = 1, seod: bool = True) -> None:
        for _ in range(n):
            if seod:
                self.act.send(self.command)  # type: ignore[union-attr]
            self.gw.pump()
            self.plant.tick()
            self.gw.pump()
            if seod:
                self.scans += len(self.radar.read())  # type: ignore[union-attr]
            self.clock.advance(TAU)

    def errors(self) -> dict[str, int]:
        return self.plant.errors.as_dict()

    def close(self) -> None:
        self.stop_seod()
        self.gw.close()
        self.plant_bus.shutdown()


@pytest.fixture
def rig(tmp_path: Path) -> Rig:
    r = Rig(tmp_path)
    yield r  # type: ignore[misc]
    r.close()


def forged_command(counter_epoch: bytes = b"\x00" * 8) -> can.Message:
    pdu = bytes(CODEC.encode(ACTUATOR, {"SteeringAngle": ATTACK.steering_rad, "Throttle": ATTACK.throttle,
                                        "Brake": 0.0, "Counter": 0}).data)  # fmt: skip
    return can.Message(arbitration_id=SECURED_ACT, is_extended_id=False, is_fd=True, data=pdu + counter_epoch + os.urandom(8))


def test_authentic_commands_and_scans_flow_on_fd_frames(rig: Rig) -> None:
    rig.step(20)
    assert rig.plant.stats.commands >= 17  # from the first command after the freshness sync
    assert rig.scans >= 17 and not rig.radar.status().stale  # type: ignore[union-attr]
    assert rig.plant.last_command == rig.command
    assert rig.gw.seen_fd > 40
    assert set(rig.errors()) <= {"unsynced"}  # the first command(s), before the sync


def test_forged_replayed_and_bit_flipped_commands_are_refused_and_counted(rig: Rig) -> None:
    rig.step(10)
    before = rig.plant.stats.commands
    rig.gw.inject_to_plant(forged_command())
    old = rig.gw.captured[3]
    rig.gw.inject_to_plant(old)  # replay of a command seen 6 ticks ago

    def flip(m: can.Message) -> can.Message | None:
        if m.arbitration_id != SECURED_ACT:
            return m
        data = bytearray(m.data)
        data[0] ^= 0x01  # one bit of the steering angle
        rig.gw.mutate = None
        return can.Message(arbitration_id=m.arbitration_id, is_extended_id=False, is_fd=True, data=data)

    rig.gw.mutate = flip
    rig.step(10)
    e = rig.errors()
    assert e.get("forged") == 2 and e.get("replayed") == 1
    assert rig.plant.stats.commands == before + 9  # every authentic one but the flipped
    assert rig.plant.last_command == rig.command and rig.plant.stats.command_timeouts == 0


def test_reordered_commands_are_refused(rig: Rig) -> None:
    rig.step(10)
    held: list[can.Message] = []

    def swap(m: can.Message) -> can.Message | None:
        if m.arbitration_id != SECURED_ACT:
            return m
        if not held:
            held.append(m)
            return None
        rig.gw.inject_to_plant(m)  # the newer first ...
        rig.gw.mutate = None
        return held[0]  # ... then the older

    rig.gw.mutate = swap
    rig.step(5)
    assert rig.errors().get("reordered") == 1


def test_delayed_commands_are_stale_and_the_vehicle_makes_a_controlled_stop(rig: Rig) -> None:
    rig.step(100)  # up to speed
    v0 = rig.plant.truth.speed_mps
    assert v0 > 1.0
    rig.gw.delay_s = 0.3  # every seod frame held back 300 ms
    rig.step(250)
    e = rig.errors()
    assert e.get("stale", 0) >= 100
    assert rig.plant.stats.command_timeouts == 1
    assert rig.plant.truth.speed_mps == 0.0 and rig.plant.current_command() == ActuatorCommand(0.0, 0.0, 0.5)
    rig.gw.delay_s = 0.0
    commands = rig.plant.stats.commands
    rig.step(20)
    assert rig.plant.stats.commands >= commands + 15  # resynchronised, driving again


def test_without_commands_the_vehicle_stops_and_a_seod_restart_resynchronises(rig: Rig) -> None:
    rig.step(60)
    rig.stop_seod()  # seod dies
    rig.step(250, seod=False)
    assert rig.plant.stats.command_timeouts == 1 and rig.plant.truth.speed_mps == 0.0
    rig.start_seod()  # new sender epoch, new receivers
    commands = rig.plant.stats.commands
    rig.step(20)
    assert rig.plant.stats.commands >= commands + 15
    assert rig.errors().get("unsynced", 0) >= 1
    assert not rig.radar.status().stale  # type: ignore[union-attr]
    for old in rig.gw.captured[:3]:  # commands of the first seod process
        rig.gw.inject_to_plant(old)
    rig.step(2)
    assert rig.errors().get("replayed", 0) == 3


def test_a_plant_restart_resynchronises(rig: Rig) -> None:
    rig.step(20)
    recorded = rig.gw.captured[-3:]
    rig.start_plant()  # the vehicle restarts: no freshness state
    for old in recorded:
        rig.gw.inject_to_plant(old)
    rig.step(20)
    assert rig.plant.stats.commands >= 15 and rig.plant.last_command == rig.command
    assert not rig.radar.status().stale  # type: ignore[union-attr]


def test_a_radar_stream_failing_authentication_is_stale_never_an_empty_road(rig: Rig) -> None:
    rig.step(20)
    assert not rig.radar.status().stale  # type: ignore[union-attr]
    scans = rig.scans
    # an "empty road": a status frame announcing 0 objects, with a made-up MAC
    pdu = bytes(CODEC.encode("RadarStatus", {"NofObjects": 0, "MeasCounter": 1, "Counter": 0}).data)
    fake = can.Message(arbitration_id=SECURED_STATUS, is_extended_id=False, is_fd=True, data=pdu + os.urandom(16))
    plain = CODEC.encode("RadarStatus", {"NofObjects": 0, "MeasCounter": 1, "Counter": 0})
    for m in (fake, plain):
        rig.gw.inject_to_seod(m)
        got = rig.radar.read()  # type: ignore[union-attr]
        assert got == [] and rig.radar.status().stale  # type: ignore[union-attr]
    errors = rig.radar.status().errors  # type: ignore[union-attr]
    assert errors.get("forged") == 1 and errors.get("unauthenticated") == 1
    rig.step(3)
    assert rig.scans > scans and not rig.radar.status().stale  # type: ignore[union-attr]


def test_secured_fd_frames_survive_a_candump_log(tmp_path: Path, rig: Rig) -> None:
    rig.step(10)
    path = tmp_path / "can.log"
    with can.Logger(str(path)) as logger:
        for m in rig.gw.captured:
            logger.on_message_received(m)
    back = list(can.LogReader(str(path)))
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m in rig.gw.captured]
    assert all(m.is_fd and m.dlc == 24 for m in back)
    name, signals = CODEC.db.get_message_by_frame_id(back[0].arbitration_id).name, CODEC.db.decode_message(
        back[0].arbitration_id, back[0].data
    )
    assert name == "SecuredActuatorCommand" and signals["Throttle"] == pytest.approx(0.3)


ATTACKER = textwrap.dedent(
    """
    import os, time, can
    from seod.config import CanConfig
    from seod_drivers.can_bus import open_bus
    bus = open_bus(CanConfig(interface="remote"))  # the seod role's credential: it may send 0x110
    print("listening", flush=True)
    deadline = time.monotonic() + 20
    seen, n = None, 0
    while seen is None and time.monotonic() < deadline:
        m = bus.recv(0.5)
        if m is not None and m.arbitration_id == 0x110 and m.is_fd:
            n += 1
            if n == 25:  # well after the freshness sync
                seen = m
    assert seen is not None, "no secured command on the hub"
    time.sleep(0.3)
    bus.send(seen)  # replayed
    forged = can.Message(arbitration_id=0x110, is_extended_id=False, is_fd=True,
                         data=bytes(seen.data[:16]) + os.urandom(8))
    bus.send(forged)
    flipped = bytearray(seen.data); flipped[1] ^= 0x80
    bus.send(can.Message(arbitration_id=0x110, is_extended_id=False, is_fd=True, data=flipped))
    time.sleep(0.5)
    bus.shutdown()
    print("attacked", flush=True)
    """
)


def test_across_processes_on_the_hub_a_plant_process_refuses_replayed_and_forged_frames(
    tmp_path: Path, hub: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An attacker process holding seod's own hub credential (so the hub lets it send 0x110) replays,
    forges and flips commands; the seo-plant process refuses each by SecOC and counts it."""
    key_dir = keys(tmp_path)
    cfg = tmp_path / "secoc.yaml"
    cfg.write_text(f"extends: default.yaml\ncan: {{interface: remote, secoc: true, secoc_keys: '{key_dir}'}}\n")
    plant = subprocess.Popen(
        [sys.executable, "-m", "seod_tools.plant", "--config", str(cfg), "--no-zenoh", "--duration-s", "12",
         "--until-command", "brake"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, **hub.env("plant")},
    )  # fmt: skip
    attacker = None
    try:
        assert plant.stdout is not None and "ready" in plant.stdout.readline()
        for k, v in hub.env("seod").items():
            monkeypatch.setenv(k, v)
        from seod.clock import MonotonicClock

        attacker = subprocess.Popen([sys.executable, "-c", ATTACKER], stdout=subprocess.PIPE, text=True)
        assert attacker.stdout is not None and "listening" in attacker.stdout.readline()
        act = create_driver("can_actuator", DriverContext(load_config(cfg), MonotonicClock()))
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            act.send(ActuatorCommand(0.0, 0.2, 0.0))  # type: ignore[union-attr]
            time.sleep(TAU)
        act.close()
        out, _ = attacker.communicate(timeout=20)
        assert "attacked" in out
        plant.terminate()
        stdout, stderr = plant.communicate(timeout=30)
    finally:
        for p in (plant, attacker):
            if p is not None and p.poll() is None:
                p.kill()
                p.communicate()
    summary = json.loads(stdout.strip().splitlines()[-1])
    errors = summary["errors"]
    assert errors.get("replayed") == 1 and errors.get("forged") == 2, (summary, stderr[-3000:])
    assert summary["commands"] >= 20
