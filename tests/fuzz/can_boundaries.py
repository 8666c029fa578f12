"""Fuzz boundaries of issue 21: authenticated (SecOC) actuator and radar frames, freshness syncs, and
the Continental ARS 408 object protocol. Registered in tests.fuzz.boundaries.BOUNDARIES.

Each checks an invariant per input, not only "no crash": a command or scan is accepted only if it
is exactly an authentic one never accepted before; a forged sync never synchronises a receiver; an
ARS 408 scan never holds more objects than its cycle announced, nor a non-finite value.
"""

from __future__ import annotations

import math
import random
from collections import Counter
from pathlib import Path
from typing import Any

import can

from .boundaries import Boundary, _quiet, mutate_bytes

KEY_SEED = 21


def _keys(codec: Any) -> dict[tuple[str, str], bytes]:
    from seod_drivers.can_secoc import pairs_of

    rng = random.Random(KEY_SEED)
    return {p: rng.randbytes(16) for p in sorted(pairs_of(codec))}


def _exchange(a: Any, b: Any, rounds: int = 3) -> None:
    """Freshness requests and answers between two SecOC nodes until both are synchronised."""
    for _ in range(rounds):
        for msg in a.outgoing():
            b.receive(msg)
        for msg in b.outgoing():
            a.receive(msg)


def mutate_secured(rng: random.Random, msg: can.Message, ids: list[int]) -> can.Message:
    data = bytes(msg.data)
    arb = msg.arbitration_id
    r = rng.random()
    if r < 0.5:
        data = mutate_bytes(rng, data, 1)[:64]
    elif r < 0.65:
        d = bytearray(data)
        if d:
            i = rng.randrange(len(d))
            d[i] ^= 1 << rng.randrange(8)  # one bit
        data = bytes(d)
    elif r < 0.8:
        arb = rng.choice(ids)
    elif r < 0.9:
        data = rng.randbytes(rng.choice([8, 12, 16, 20, 24, 32]))
    else:
        data = data[: rng.randrange(len(data) + 1)]
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=len(data) > 8, dlc=len(data), check=False)


class SecOcActuator(Boundary):
    """Secured actuator commands (fresh, replayed, mutated, plain) into the vehicle's SecOC node and
    ActuatorCodec; the sender restarts now and then. Accepted ⇒ byte-identical to an authentic
    frame never accepted before."""

    name = "secoc_actuator"

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        from seod_drivers.can_codec import ActuatorCodec, CanCodec, ErrorCounts
        from seod_drivers.can_secoc import SecOcNode

        from seod.clock import VirtualClock

        self.codec = CanCodec()
        self.clock = VirtualClock(1.0)
        self.keys = _keys(self.codec)
        self.vehicle = SecOcNode(self.codec, ("VEHICLE", "RADAR"), self.keys, self.clock.now)
        self.act = ActuatorCodec(self.codec, ErrorCounts(_quiet("secoc")), self.vehicle.receive)
        self.plain = ActuatorCodec(self.codec, ErrorCounts(_quiet("secoc")))
        self._new_sender()
        self.ids = sorted(self.codec._by_id)
        self.history: list[can.Message] = []
        self.accepted: set[bytes] = set()
        self.authentic: set[bytes] = set()
        self.n_accepted = 0
        self.i = 0

    def _new_sender(self) -> None:
        from seod_drivers.can_secoc import SecOcNode

        self.seod = SecOcNode(self.codec, ("SEOD",), self.keys, self.clock.now, receive=False)
        _exchange(self.vehicle, self.seod)

    def generate(self, rng: random.Random) -> tuple[str, can.Message]:
        from seod.drivers import ActuatorCommand

        self.i += 1
        self.clock.advance(rng.choice([0.0, 0.001, 0.02, 0.02, 0.05, 0.3]))
        if self.i % 5000 == 0:
            self._new_sender()  # a seod restart
        elif self.i % 50 == 0:
            _exchange(self.vehicle, self.seod)
        r = rng.random()
        command = ActuatorCommand(rng.uniform(-0.8, 0.8), rng.random(), rng.random())
        if r < 0.35 or not self.history:
            msg = self.seod.protect(self.plain.encode(command))
            self.history = [*self.history[-200:], msg]
            self.authentic.add(bytes(msg.data))
            return "fresh", msg
        if r < 0.55:
            return "replay", rng.choice(self.history)
        if r < 0.9:
            return "mutated", mutate_secured(rng, rng.choice(self.history), self.ids)
        return "plain", self.plain.encode(command)

    def feed(self, x: tuple[str, can.Message]) -> str:
        origin, msg = x
        before = Counter(self.act.errors.counts)
        command = self.act.decode(msg)
        errors = Counter(self.act.errors.counts) - before
        if command is None:
            return f"{origin}:" + next(iter(errors), "ignored")
        data = bytes(msg.data)
        if data not in self.authentic or data in self.accepted or msg.arbitration_id != 0x110:
            raise AssertionError(f"accepted a frame that is not a fresh authentic command: {origin} {data.hex()}")
        self.accepted.add(data)
        self.n_accepted += 1
        return f"{origin}:command"

    def check(self) -> str | None:
        return None if self.n_accepted > 0 else "no authentic command was ever accepted"


class SecOcSync(Boundary):
    """Freshness answers (authentic, replayed, mutated, forged) to a receiver. A receiver ends up
    synchronised only to the real sender's epoch, and only by an answer to its own request."""

    name = "secoc_sync"

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        from seod_drivers.secoc import SecOcReceiver, SecOcSender

        from seod.clock import VirtualClock

        self.clock = VirtualClock(1.0)
        self.key = random.Random(KEY_SEED).randbytes(16)
        self.tx = SecOcSender(self.key, self.clock.now)
        self.rx = SecOcReceiver(self.key, self.clock.now)
        self.old: list[bytes] = []
        self.syncs = 0

    def generate(self, rng: random.Random) -> bytes:
        from seod_drivers.secoc import SecOcReceiver

        self.clock.advance(rng.choice([0.0, 0.01, 0.06, 0.6]))
        if self.rx.synced:  # a receiver restart: it asks again
            self.rx = SecOcReceiver(self.key, self.clock.now)
        nonce = self.rx.request()
        if nonce is not None and rng.random() < 0.5:
            answer = self.tx.answer(0x148, nonce)
            self.old = [*self.old[-50:], answer]
            return answer
        r = rng.random()
        if r < 0.4 and self.old:
            return rng.choice(self.old)
        if r < 0.8 and self.old:
            return mutate_bytes(rng, rng.choice(self.old), 1)
        return rng.randbytes(rng.choice([8, 24, 24, 32]))

    def feed(self, data: bytes) -> str:
        from seod_drivers.secoc import SecOcReject

        syncs = self.rx.syncs
        try:
            self.rx.on_sync(0x148, data)
        except SecOcReject as exc:
            return exc.kind
        if self.rx.syncs != syncs + 1 or self.rx.epoch != self.tx.epoch:
            raise AssertionError(f"synchronised to epoch {self.rx.epoch} by {data.hex()}")
        self.syncs += 1
        return "synced"

    def check(self) -> str | None:
        return None if self.syncs > 0 else "never synchronised"


class SecOcRadar(Boundary):
    """Secured radar and ego-speed frames (in order, replayed, mutated, plain) into seod's radar
    decoder behind its SecOC node. An emitted scan is exactly one of the authentic scans sent."""

    name = "secoc_radar"

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        from seod_drivers.can_codec import CanCodec, ErrorCounts, RadarScanDecoder, RadarScanEncoder
        from seod_drivers.can_secoc import SecOcNode

        from seod.clock import VirtualClock

        self.codec = CanCodec()
        self.clock = VirtualClock(1.0)
        keys = _keys(self.codec)
        self.plant = SecOcNode(self.codec, ("VEHICLE", "RADAR"), keys, self.clock.now, receive=False)
        self.seod = SecOcNode(self.codec, ("SEOD",), keys, self.clock.now, send=False)
        _exchange(self.seod, self.plant)
        self.encoder = RadarScanEncoder(self.codec)
        self.decoder = RadarScanDecoder(self.codec, ErrorCounts(_quiet("secoc")), self.seod.receive)
        self.ids = sorted(self.codec._by_id)
        self.queue: list[can.Message] = []
        self.history: list[can.Message] = []
        self.sent: dict[int, tuple[int, ...]] = {}
        self.k = 0
        self.scans = 0

    def _next_scan(self, rng: random.Random) -> None:
        from seod.drivers import RadarObject, RadarScan

        n = rng.randrange(4)
        objects = tuple(RadarObject(rng.randrange(256), rng.uniform(1, 90), rng.uniform(-9, 9), -3.0, 0.0) for _ in range(n))
        meas = self.k % 65536
        self.k += 1
        self.sent[meas] = tuple(o.id for o in objects)
        self.queue = [self.plant.protect(f) for f in self.encoder.encode(RadarScan(0.0, meas, objects, 9.0))]

    def generate(self, rng: random.Random) -> can.Message:
        self.clock.advance(rng.choice([0.0, 0.0, 0.001, 0.02]))
        r = rng.random()
        if r < 0.6 or not self.history:
            if not self.queue:
                self._next_scan(rng)
            msg = self.queue.pop(0)
            self.history = [*self.history[-300:], msg]
            return msg
        if r < 0.75:
            return rng.choice(self.history)
        if r < 0.95:
            return mutate_secured(rng, rng.choice(self.history), self.ids)
        from seod.drivers import RadarScan

        return rng.choice(plain_encoder(self.codec).encode(RadarScan(0.0, 0, (), 3.0)))

    def feed(self, msg: can.Message) -> str:
        before = Counter(self.decoder.errors.counts)
        scan = self.decoder.feed(msg, self.clock.now())
        for request in self.seod.outgoing():  # a resync request: answered, as a live plant would
            self.plant.receive(request)
        for answer in self.plant.outgoing():
            self.seod.receive(answer)
        errors = Counter(self.decoder.errors.counts) - before
        if scan is None:
            return next(iter(errors), "no_scan")
        if self.sent.get(scan.seq) != tuple(o.id for o in scan.objects):
            raise AssertionError(f"scan {scan.seq} is not the authentic one: {scan}")
        if self.decoder.invalid:
            raise AssertionError("an intact scan left the decoder invalid")
        self.scans += 1
        return "scan"

    def check(self) -> str | None:
        return None if self.scans > 0 else "no authentic scan was ever delivered"


def plain_encoder(codec: Any) -> Any:
    from seod_drivers.can_codec import RadarScanEncoder

    return RadarScanEncoder(codec)


class Ars408Frames(Boundary):
    """Continental ARS 408 cycles, mutated frame by frame, into Ars408Decoder."""

    name = "ars408"

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        from seod_drivers.ars408_codec import Ars408Decoder, Ars408Options
        from seod_drivers.ars408_emulator import Ars408Emulator
        from seod_drivers.can_codec import ErrorCounts

        from seod.drivers import RadarObject, RadarScan

        self.decoder = Ars408Decoder(Ars408Options(mount_yaw_deg=10.0), ErrorCounts(_quiet("ars408")))
        emu = Ars408Emulator(Ars408Options(mount_yaw_deg=10.0))
        self.seeds: list[can.Message] = []
        for k in range(6):
            objs = tuple(RadarObject(j, 8.0 + 9 * j + k, -4.0 + 2 * j, -6.0, 0.5) for j in range(k % 4))
            self.seeds += emu.encode(RadarScan(0.0, k, objs, 7.0 + k), float(k))
        self.ids = sorted({m.arbitration_id for m in self.seeds} | {0x211, 0x61A, 0x7FF})
        self.announced: int | None = None
        self.i = 0
        self.scans = 0

    def generate(self, rng: random.Random) -> can.Message:
        seed = self.seeds[self.i % len(self.seeds)]
        self.i += 1
        if rng.random() < 0.6:
            return seed
        return mutate_secured(rng, seed, self.ids)

    def feed(self, msg: can.Message) -> str:
        before = Counter(self.decoder.errors.counts)
        announced = msg.data[0] if msg.arbitration_id == 0x60A and len(msg.data) == 4 else None
        scan = self.decoder.feed(msg, 0.0)
        if announced is not None:
            self.announced = announced
        errors = Counter(self.decoder.errors.counts) - before
        if scan is None:
            return next(iter(errors), "no_scan")
        values = [v for o in scan.objects for v in (o.x_m, o.y_m, o.v_rel_x_mps, o.v_rel_y_mps)]
        if not all(math.isfinite(v) for v in values) or not math.isfinite(scan.ego_speed_mps):
            raise AssertionError(f"non-finite scan {scan}")
        if self.announced is None or len(scan.objects) > self.announced:
            raise AssertionError(f"{len(scan.objects)} objects in a cycle that announced {self.announced}")
        self.scans += 1
        return "scan" + (":" + next(iter(errors)) if errors else "")

    def check(self) -> str | None:
        return None if self.scans > 0 else "no cycle ever decoded"


CAN_BOUNDARIES: tuple[type[Boundary], ...] = (SecOcActuator, SecOcSync, SecOcRadar, Ars408Frames)
