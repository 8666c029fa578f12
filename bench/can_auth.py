"""What authenticating the CAN frames costs (issue 21): SecOC-style MAC per frame, seod's tick work,
bus load, and the bench's own attacks.

1. MAC generation (`SecOcSender.protect`) and verification (`SecOcReceiver.verify`) per 24-byte
   frame, µs p50/p99 over 20 000 frames.
2. The main job's tick work in one process on a virtual clock: seod (`Seod.step`: radar over CAN,
   the detectors, Ψ, the table, the actuator command over CAN) against a plant on a python-can
   virtual bus, authenticated and unauthenticated **in the same run, tick by tick interleaved**
   (two daemons, two plants, the same scenario and seed), so both see the same machine load.
   `tick_work_ratio` = p50 authenticated ÷ p50 unauthenticated step time.
3. Bus load at τ = 20 ms from the frames the authenticated drive put on the bus (counted by a
   listener), worst-case bit stuffing: `bus_load_classic_pct` — every bit at 500 kbit/s (an FD bus
   without bit-rate switch, the nominal rate of a classic bus); `bus_load_fd_pct` — arbitration at
   500 kbit/s, data phase at 2 Mbit/s (BRS). Beside them: the unauthenticated protocol on a classic
   500 kbit/s bus.
4. Attacks: 1000 forged and 1000 replayed actuator frames against the vehicle's receiver;
   `rejected_forged`, `rejected_replayed` count what it refused.

    python bench/can_auth.py [--ticks 450] [--out bench/results/can_auth.json]
    python bench/can_auth.py --readme README.md --from bench/results/can_auth.json   # the README's figures

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import tempfile
import time
import uuid
from collections import Counter
from pathlib import Path
from typing import Any

import can
import numpy as np
from seod_drivers import secoc_keys
from seod_drivers.can_codec import ActuatorCodec, CanCodec, ErrorCounts
from seod_drivers.can_secoc import SecOcNode, pairs_of
from seod_drivers.secoc import SecOcReceiver, SecOcSender
from seod_sim.plant import Plant, secoc_node
from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator

from seod import resources
from seod.clock import VirtualClock
from seod.config import CanConfig, DriverRef, load_config
from seod.daemon import Seod
from seod.drivers import ActuatorCommand
from seod.runtime import build_drivers, build_loop

TAU_S = 0.02
NOMINAL_BPS, DATA_BPS = 500_000, 2_000_000


def mac_timing(n: int = 20_000) -> dict[str, float]:
    clock = VirtualClock(1.0)
    key = os.urandom(16)
    tx, rx = SecOcSender(key, clock.now), SecOcReceiver(key, clock.now)
    nonce = rx.request()
    assert nonce is not None
    rx.on_sync(0x148, tx.answer(0x148, nonce))
    pdu = bytes(8)
    gen, ver = np.empty(n), np.empty(n)
    ns = time.perf_counter_ns
    for i in range(n):
        t0 = ns()
        frame = tx.protect(0x110, pdu)
        t1 = ns()
        rx.verify(0x110, frame)
        t2 = ns()
        gen[i], ver[i] = t1 - t0, t2 - t1
        clock.advance(0.0001)
    q = lambda a, p: round(float(np.percentile(a, p)) / 1000.0, 2)  # noqa: E731
    return {"mac_p50_us": q(gen, 50), "mac_p99_us": q(gen, 99), "verify_p50_us": q(ver, 50), "verify_p99_us": q(ver, 99)}


class Drive:
    """seod (in-process drivers; radar and actuator over CAN) and a plant on one virtual channel."""

    def __init__(self, secoc: bool, key_dir: Path, clock: VirtualClock) -> None:
        base = load_config(resources.shipped_config("inprocess.yaml"))
        channel = f"bench-{uuid.uuid4().hex}"
        can_cfg = CanConfig("virtual", channel, secoc=secoc, secoc_keys=key_dir)
        pipelines = [dataclasses.replace(p, driver="can_radar") if p.subset == "critical" else p for p in base.pipelines]
        self.config = base.replace(pipelines=pipelines, can=can_cfg, actuator=DriverRef("can_actuator"), ground_truth=None)
        self.clock = clock
        codec = CanCodec()
        self.plant_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.listener = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        sim = Simulator(load_scenario(self.config.scenario or "straight_2"), seed=1)
        node = secoc_node(self.config, codec, clock, None)
        self.plant = Plant(sim, self.plant_bus, None, clock, TAU_S, codec, 0.2, "autopilot", None, node)
        drivers = build_drivers(self.config, clock)
        self.daemon = Seod(build_loop(self.config, clock), radar=drivers.radar, sources=drivers.sources,
                           actuator=drivers.actuator, clock=clock)  # fmt: skip
        self.samples: list[float] = []
        self.io: list[float] = []  # of which in the CAN drivers (radar read, actuator send)
        self.frames: Counter[tuple[int, int, bool]] = Counter()
        self._io = 0.0
        for obj, name in ((drivers.radar, "read"), (drivers.actuator, "send")):
            setattr(obj, name, self._timed(getattr(obj, name)))

    def _timed(self, fn: Any) -> Any:
        def wrapper(*a: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a)
            finally:
                self._io += time.perf_counter() - t0

        return wrapper

    def step(self) -> None:
        self.plant.tick()
        self._io = 0.0
        t0 = time.perf_counter()
        self.daemon.step()
        self.samples.append(time.perf_counter() - t0)
        self.io.append(self._io)
        while (m := self.listener.recv(0.0)) is not None:
            self.frames[(m.arbitration_id, len(m.data), m.is_fd)] += 1

    def close(self) -> None:
        self.daemon.close()
        self.plant_bus.shutdown()
        self.listener.shutdown()


def classic_bits(n: int) -> int:
    """A classic data frame, 11-bit ID, n bytes, worst-case stuffing (incl. 3 bits interframe space)."""
    return 47 + 8 * n + (34 + 8 * n - 1) // 4


def fd_bits(n: int) -> tuple[int, int]:
    """A CAN FD frame, 11-bit ID, n bytes: (bits at the nominal rate, bits in the data phase)."""
    crc = 17 if n <= 16 else 21
    nominal = 17 + 16 // 4 + 12  # SOF..BRS with stuffing; CRC delimiter to IFS
    data = 1 + 4 + 8 * n + (4 + 8 * n) // 4 + 4 + crc + math.ceil((4 + crc) / 4)  # ESI, DLC, data, stuff count, CRC
    return nominal, data


def bus_load(frames: Counter[tuple[int, int, bool]], seconds: float) -> dict[str, float]:
    classic_s = fd_s = 0.0
    for (_, n, fd), count in frames.items():
        if fd:
            nominal, data = fd_bits(n)
            classic_s += count * (nominal + data) / NOMINAL_BPS
            fd_s += count * (nominal / NOMINAL_BPS + data / DATA_BPS)
        else:
            bits = classic_bits(n) / NOMINAL_BPS
            classic_s += count * bits
            fd_s += count * bits
    return {"classic": 100.0 * classic_s / seconds, "fd": 100.0 * fd_s / seconds}


def attacks(key_dir: Path) -> dict[str, int]:
    codec = CanCodec()
    clock = VirtualClock(1.0)
    keys = secoc_keys.load(key_dir, pairs_of(codec))
    seod = SecOcNode(codec, ("SEOD",), keys, clock.now, receive=False)
    vehicle = SecOcNode(codec, ("VEHICLE", "RADAR"), keys, clock.now, send=False)
    errors = ErrorCounts(logging.getLogger("bench.attack"))
    act = ActuatorCodec(codec, errors, vehicle.receive)
    for _ in range(2):
        for m in vehicle.outgoing():
            seod.receive(m)
        for m in seod.outgoing():
            vehicle.receive(m)
    plain = ActuatorCodec(codec)
    recorded, accepted = [], 0
    for _ in range(1000):
        clock.advance(TAU_S)
        frame = seod.protect(plain.encode(ActuatorCommand(0.0, 0.2, 0.0)))
        recorded.append(frame)
        accepted += act.decode(frame) is not None
        forged = can.Message(arbitration_id=frame.arbitration_id, is_extended_id=False, is_fd=True,
                             data=plain.encode(ActuatorCommand(0.78, 1.0, 0.0)).data + os.urandom(16))  # fmt: skip
        act.decode(forged)
    for frame in recorded:
        clock.advance(0.001)
        act.decode(frame)
    counts = errors.as_dict()
    return {"accepted": accepted, "rejected_forged": counts.get("forged", 0), "rejected_replayed": counts.get("replayed", 0)}


MARK_BEGIN, MARK_END = "<!-- can_auth -->", "<!-- /can_auth -->"


def readme_block(r: dict[str, object], source: str) -> str:
    return (
        f"Measured (`python bench/can_auth.py --out {source}`, figures from that file): a MAC costs "
        f"{r['mac_p50_us']} µs to generate and {r['verify_p50_us']} µs to verify per frame at p50 "
        f"(p99 {r['mac_p99_us']} / {r['verify_p99_us']} µs); seod's tick work authenticated ÷ unauthenticated, "
        f"interleaved in one run: **{r['tick_work_ratio']}** (goal ≤ 1.1; p50 {r['tick_p50_ms']} vs "
        f"{r['tick_plain_p50_ms']} ms, of which the CAN drivers {r['can_drivers_p50_ms']} vs "
        f"{r['can_drivers_plain_p50_ms']} ms); bus load at τ = 20 ms ({r['frames_per_tick']} frames per tick): "
        f"**{r['bus_load_fd_pct']} %** of an FD bus with a 2 Mbit/s data phase (500 kbit/s arbitration), "
        f"{r['bus_load_classic_pct']} % if every bit went at 500 kbit/s, against "
        f"{r['bus_load_plain_classic_pct']} % for the unauthenticated classic frames; the bench's own "
        f"attacks: {r['rejected_forged']}/{r['attack_frames']} forged and {r['rejected_replayed']}/"
        f"{r['attack_frames']} replayed frames refused, {r['accepted_authentic']}/{r['attack_frames']} "
        f"authentic ones accepted. ({r.get('note', '')})"
    )


def write_readme(readme: Path, source: Path) -> None:
    r = json.loads(source.read_text())
    text = readme.read_text()
    head, rest = text.split(MARK_BEGIN, 1)
    _, tail = rest.split(MARK_END, 1)
    readme.write_text(f"{head}{MARK_BEGIN}\n{readme_block(r, str(source))}\n{MARK_END}{tail}")


def main(argv: list[str] | None = None) -> dict[str, object]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=450, help="ticks of the interleaved drives (default 450)")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON result here")
    parser.add_argument("--note", default="", help="a note stored with the result (machine, load)")
    parser.add_argument("--readme", type=Path, default=None, help="write the figures of --from into this README")
    parser.add_argument("--from", dest="source", type=Path, default=None, help="a committed result file")
    args = parser.parse_args(argv)
    if args.readme is not None:
        if args.source is None:
            parser.error("--readme needs --from RESULT.json")
        write_readme(args.readme, args.source)
        return {}
    logging.basicConfig(level=logging.ERROR)
    mac = mac_timing()
    with tempfile.TemporaryDirectory() as tmp:
        key_dir = Path(tmp) / "secoc"
        secoc_keys.ensure(key_dir, pairs_of(CanCodec()))
        clock = VirtualClock(10.0)
        drives = {"plain": Drive(False, key_dir, clock), "secoc": Drive(True, key_dir, clock)}
        try:
            for _ in range(args.ticks):
                for d in drives.values():  # interleaved: the same machine load for both
                    d.step()
                clock.advance(TAU_S)
        finally:
            for d in drives.values():
                d.close()
        attack = attacks(key_dir)
    p50 = {k: float(np.percentile(d.samples[10:], 50)) * 1e3 for k, d in drives.items()}
    p99 = {k: float(np.percentile(d.samples[10:], 99)) * 1e3 for k, d in drives.items()}
    io50 = {k: float(np.percentile(d.io[10:], 50)) * 1e3 for k, d in drives.items()}
    seconds = args.ticks * TAU_S
    auth_load = bus_load(drives["secoc"].frames, seconds)
    plain_load = bus_load(drives["plain"].frames, seconds)
    scans = {k: d.plant.stats.radar_scans for k, d in drives.items()}
    commands = {k: d.plant.stats.commands for k, d in drives.items()}
    frames_per_tick = sum(drives["secoc"].frames.values()) / args.ticks
    result: dict[str, object] = {
        **mac,
        "tick_p50_ms": round(p50["secoc"], 3),
        "tick_p99_ms": round(p99["secoc"], 3),
        "tick_plain_p50_ms": round(p50["plain"], 3),
        "tick_plain_p99_ms": round(p99["plain"], 3),
        "tick_work_ratio": round(p50["secoc"] / p50["plain"], 3),
        "can_drivers_p50_ms": round(io50["secoc"], 3),
        "can_drivers_plain_p50_ms": round(io50["plain"], 3),
        "frames_per_tick": round(frames_per_tick, 2),
        "bus_load_plain_classic_pct": round(plain_load["classic"], 2),
        "bus_load_classic_pct": round(auth_load["classic"], 2),
        "bus_load_fd_pct": round(auth_load["fd"], 2),
        "commands": commands,
        "radar_scans": scans,
        "attack_frames": 1000,
        "accepted_authentic": attack["accepted"],
        "rejected_forged": attack["rejected_forged"],
        "rejected_replayed": attack["rejected_replayed"],
        "note": args.note,
    }
    print(f"MAC per 24-byte frame: generate p50 {mac['mac_p50_us']} µs / p99 {mac['mac_p99_us']} µs, "
          f"verify p50 {mac['verify_p50_us']} µs / p99 {mac['verify_p99_us']} µs")  # fmt: skip
    print(f"seod tick work, {args.ticks} interleaved ticks: authenticated p50 {p50['secoc']:.3f} ms (p99 {p99['secoc']:.3f}), "
          f"unauthenticated p50 {p50['plain']:.3f} ms (p99 {p99['plain']:.3f}) → ratio {result['tick_work_ratio']} (goal ≤ 1.1)")  # fmt: skip
    print(f"of which in the CAN drivers (radar read + actuator send): p50 {io50['secoc']:.3f} ms authenticated, "
          f"{io50['plain']:.3f} ms unauthenticated")  # fmt: skip
    print(f"commands accepted by the plant {commands}, radar scans sent {scans}")
    print(f"bus load at τ = 20 ms ({frames_per_tick:.2f} frames/tick): authenticated {auth_load['classic']:.2f} % at "
          f"500 kbit/s, {auth_load['fd']:.2f} % with a 2 Mbit/s data phase; unauthenticated on classic 500 kbit/s "
          f"{plain_load['classic']:.2f} %")  # fmt: skip
    print(f"attacks: {attack['rejected_forged']}/1000 forged and {attack['rejected_replayed']}/1000 replayed frames refused, "
          f"{attack['accepted']}/1000 authentic accepted")  # fmt: skip
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
