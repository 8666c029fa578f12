"""The input boundaries of seod and a mutation fuzzer over each.

A boundary turns one input into an *outcome* (a short string: "scan", "bad_checksum", "damage:…",
an edge error code …) through the real code the daemon, the edge or the replay tools run. The
contract under test: whatever the bytes, the outcome is a counted, dropped input — never an
exception (a "CRASH:<type>"), never a hang ("HANG"), and memory stays bounded. Each boundary starts
from valid seeds (what the real encoders produce) and mutates them: bit flips, byte overwrites with
boundary values, insertions, deletions, truncation, splices, and structure-aware mutations (header
fields set to junk, a 5000-digit integer, 100 000-deep nesting, chunk bombs …).

Boundaries: can_radar, can_ego, can_actuator (CAN frames through the decoders and, for scans, the
loop's fail-safe), zenoh_frames (sensor payloads through a real Zenoh session into the driver, then
the detector's input check), offload_edge (requests to a real seo-edge process), offload_reply
(replies through the vehicle's reply callback), can_log, sensors_mcap, meta_yaml (recording files
through RecordingReader), config (vehicle/platform/sensor YAML through load_config).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import io
import json
import math
import os
import random
import shutil
import signal
import struct
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DRIVE = ROOT / "tests" / "data" / "drive"
HANG_S = 5.0

INTERESTING = [
    b"\x00",
    b"\xff",
    b"\x7f",
    b"\x80",
    b"\xff\xff\xff\xff",
    b"\x00\x00\x01\x00",
    b"\x00\x00\x00\x80",
    struct.pack("<d", math.nan),
    struct.pack("<d", math.inf),
    struct.pack("<d", -1e308),
    struct.pack("<Q", 2**63),
    b"nan",
    b"inf",
    b"-1",
    b"9" * 40,
    b"\n",
    b"#",
    b")",
    b"\xc3\x28",
]
JUNK: list[Any] = [
    10**400,
    -(10**400),
    None,
    True,
    False,
    -1,
    0,
    2**64,
    10**30,
    1.5,
    -0.0,
    "",
    "x" * 300,
    [],
    {},
    [[1]],
    {"a": 1},
    "nan",
    "|O",
    [1] * 9,
]
HUGE_INT = "7" * 5000
DEEP = "[" * 100_000 + "]" * 100_000


class Hang(Exception):
    pass


def _waited_s() -> float:
    """Seconds this thread has spent runnable but not running (Linux schedstat); 0 where unknown."""
    try:
        with open("/proc/thread-self/schedstat") as f:
            return int(f.read().split()[1]) / 1e9
    except (OSError, ValueError, IndexError):
        return 0.0


class _HangTimer:
    """HANG_S of an input's own time: wall time minus the time the scheduler kept this thread waiting
    for a CPU. `make fuzz` runs at low priority beside other work (nice 19 on 2 shared cores), where an
    input may get no CPU for seconds: starvation is not a hang. Past STARVED_MAX_S of wall time it is a
    hang whatever the scheduler did."""

    STARVED_MAX_S = 12 * HANG_S

    def start(self) -> None:
        self.t0, self.w0 = time.monotonic(), _waited_s()
        signal.setitimer(signal.ITIMER_REAL, HANG_S)

    def on_alarm(self, _signum: int, _frame: Any) -> None:
        wall = time.monotonic() - self.t0
        own = wall - (_waited_s() - self.w0)
        if own >= HANG_S * 0.98 or wall >= self.STARVED_MAX_S:
            raise Hang(f"{own:.1f} s own time, {wall:.1f} s wall")
        signal.setitimer(signal.ITIMER_REAL, max(0.05, HANG_S - own))


class Starvation:
    """How long the threads of process `pid` waited for a CPU (runnable, not running), sampled every
    `period_s` from /proc/PID/task/*/schedstat by a daemon thread: for another process's part in a
    reply's latency (the edge's, at nice 19 beside other work), which _HangTimer cannot see."""

    def __init__(self, pid: int, period_s: float = 0.25) -> None:
        self.pid, self.period_s = pid, period_s
        self.samples: list[tuple[float, dict[str, float]]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.sample()
        self._thread = threading.Thread(target=self._run, name=f"starvation-{pid}", daemon=True)
        self._thread.start()

    def _waits(self) -> dict[str, float]:
        waits = {}
        for task in Path(f"/proc/{self.pid}/task").glob("*"):
            with contextlib.suppress(OSError, ValueError, IndexError):  # the thread ended: it waits no more
                waits[task.name] = int((task / "schedstat").read_text().split()[1]) / 1e9
        return waits

    def sample(self) -> None:
        entry = (time.monotonic(), self._waits())
        with self._lock:
            self.samples.append(entry)
            del self.samples[: -int(4 * _HangTimer.STARVED_MAX_S / self.period_s)]  # enough for any reply

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()

    def during(self, t0: float) -> float:
        """The longest wait of one thread since the last sample at or before t0, up to the newest (so the
        wait counted may start up to period_s before t0 and end up to period_s before now)."""
        with self._lock:
            before = [w for t, w in self.samples if t <= t0] or [self.samples[0][1]]
            first, last = before[-1], self.samples[-1][1]
        return max((last[k] - first.get(k, 0.0) for k in last), default=0.0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2 * self.period_s)


def mutate_bytes(rng: random.Random, data: bytes, rounds: int | None = None) -> bytes:
    buf = bytearray(data)
    for _ in range(rounds or rng.randint(1, 4)):
        op = rng.randrange(8)
        n = len(buf)
        if op == 0 and n:  # flip bits
            for _ in range(rng.randint(1, 8)):
                buf[rng.randrange(n)] ^= 1 << rng.randrange(8)
        elif op == 1 and n:  # overwrite with a boundary value
            value = rng.choice(INTERESTING)
            at = rng.randrange(n)
            buf[at : at + len(value)] = value
        elif op == 2:  # insert random bytes
            at = rng.randint(0, n)
            buf[at:at] = rng.randbytes(rng.randint(1, 16))
        elif op == 3 and n:  # delete a range
            at = rng.randrange(n)
            del buf[at : at + rng.randint(1, 32)]
        elif op == 4 and n:  # truncate
            del buf[rng.randrange(n) :]
        elif op == 5 and n:  # duplicate a range
            at = rng.randrange(n)
            buf[at:at] = buf[at : at + rng.randint(1, 64)]
        elif op == 6 and n:  # random bytes over a range
            at = rng.randrange(n)
            k = rng.randint(1, 16)
            buf[at : at + k] = rng.randbytes(k)
        else:  # append junk
            buf += rng.choice(INTERESTING) * rng.randint(1, 4)
    return bytes(buf)


def mutate_json(rng: random.Random, value: Any, depth: int = 0) -> Any:
    """A structure-aware mutation of parsed JSON/YAML: a field replaced, removed or added."""
    if isinstance(value, dict) and value and depth < 6 and rng.random() < 0.7:
        key = rng.choice(list(value))
        out = dict(value)
        r = rng.random()
        if r < 0.15:
            del out[key]
        elif r < 0.25:
            out[rng.choice(["x", key + "_", "", "extends"])] = rng.choice(JUNK)
        elif r < 0.6:
            out[key] = mutate_json(rng, value[key], depth + 1)
        else:
            out[key] = rng.choice(JUNK)
        return out
    if isinstance(value, list) and value and depth < 6 and rng.random() < 0.7:
        out_list = list(value)
        i = rng.randrange(len(out_list))
        r = rng.random()
        if r < 0.2:
            del out_list[i]
        elif r < 0.3:
            out_list.append(copy.deepcopy(out_list[i]))
        else:
            out_list[i] = mutate_json(rng, out_list[i], depth + 1)
        return out_list
    if isinstance(value, bool):
        return rng.choice(JUNK)
    if isinstance(value, (int, float)):
        return rng.choice(
            [value * -1, value * 1e6, math.nan, math.inf, -math.inf, 0, 2**70, "1", None, value + 1]
        )
    return rng.choice(JUNK)


def json_text_mutation(rng: random.Random, body: Any) -> bytes:
    r = rng.random()
    if r < 0.6:
        return json.dumps(mutate_json(rng, body)).encode()
    text = json.dumps(body)
    if r < 0.7 and isinstance(body, dict) and body:  # a number far too long for int()
        key = rng.choice(list(body))
        return json.dumps(body | {key: 0}).replace(f'"{key}": 0', f'"{key}": {HUGE_INT}').encode()
    if r < 0.75:
        return DEEP.encode()
    return mutate_bytes(rng, text.encode())


# --- authenticated sessions ---------------------------------------------------------------------------------

FUZZ_FLEET = {"key_prefix": "seo", "vehicles": ["ego1", "fz"], "edges": ["edge0"], "plants": ["plant"]}


def security(workdir: Path, role: str, name: str) -> Any:
    """The Security (certificate + ACL) of node `name`: from $SEOD_PKI/$SEOD_ROSTER when set (pytest's
    session PKI), else a fuzzing PKI created once under `workdir` (and exported for child processes)."""
    import os

    import yaml

    from seod import pki
    from seod.offload.session import PKI_ENV, ROSTER_ENV, Security
    from seod.roster import edge_acl, load_roster, plant_acl, vehicle_acl

    if not (os.environ.get(PKI_ENV) and os.environ.get(ROSTER_ENV)):
        directory, roster_path = workdir / "pki", workdir / "fleet.yaml"
        roster_path.write_text(yaml.safe_dump(FUZZ_FLEET))
        pki.ensure(directory, load_roster(roster_path).nodes())  # type: ignore[arg-type]
        os.environ[PKI_ENV], os.environ[ROSTER_ENV] = str(directory), str(roster_path)
    roster = load_roster(Path(os.environ[ROSTER_ENV]))
    acl = {"vehicle": vehicle_acl, "edge": edge_acl, "plant": plant_acl}[role](roster, name)
    return Security(pki.Identity.of(Path(os.environ[PKI_ENV]), name), acl)


# --- the runner -------------------------------------------------------------------------------------------


class Boundary:
    """One input boundary. `inputs(rng)` yields inputs; `feed(x)` returns the outcome."""

    name = "?"

    def setup(self, workdir: Path) -> None:
        self.workdir = workdir

    def generate(self, rng: random.Random) -> Any:
        raise NotImplementedError

    def feed(self, x: Any) -> str:
        raise NotImplementedError

    def check(self) -> str | None:
        """After the run: a broken invariant (e.g. the edge stopped serving), or None."""
        return None

    def close(self) -> None:
        pass

    def run(
        self, n: int, rng: random.Random, progress: Callable[[int], None] | None = None
    ) -> tuple[Counter[str], dict[str, str]]:
        """Feed n inputs; outcome counts and one example (repr) of each crash kind."""
        counts: Counter[str] = Counter()
        examples: dict[str, str] = {}
        timer = _HangTimer()
        previous = signal.signal(signal.SIGALRM, timer.on_alarm)
        try:
            for i in range(n):
                x = self.generate(rng)
                timer.start()
                try:
                    outcome = self.feed(x)
                except Hang as hang:  # which input, and whether it computed or was starved
                    outcome = "HANG"
                    examples.setdefault(outcome, f"{hang}"[:200] + f" on {x!r}"[:500])
                except Exception as exc:  # the contract broken: keep the first example
                    outcome = f"CRASH:{type(exc).__name__}"
                    examples.setdefault(outcome, f"{exc!r}"[:300] + f" on {x!r}"[:500])
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                counts[outcome] += 1
                if progress is not None and i % 1000 == 0:
                    progress(i)
        finally:
            signal.signal(signal.SIGALRM, previous)
        return counts, examples


# --- CAN ----------------------------------------------------------------------------------------------------


def _can_seeds() -> tuple[Any, list[can.Message], list[can.Message], list[can.Message]]:
    from seod_drivers.can_codec import ActuatorCodec, CanCodec, RadarScanEncoder

    from seod.drivers import ActuatorCommand, RadarObject, RadarScan

    codec = CanCodec()
    encoder = RadarScanEncoder(codec)
    radar: list[can.Message] = []
    for k in range(8):
        objects = tuple(RadarObject(j, 10.0 + 7 * j + k, -3.0 + j, -5.0, 0.2) for j in range(k % 4))
        radar += encoder.encode(RadarScan(0.0, k, objects, 8.0 + k))
    ego = [m for m in radar if m.arbitration_id == codec.frame_id("EgoSpeed")]
    act = ActuatorCodec(codec)
    actuator = [act.encode(ActuatorCommand(0.1 * k - 0.3, 0.1 * k, 0.0)) for k in range(8)]
    return codec, radar, ego, actuator


def mutate_frame(rng: random.Random, codec: Any, seed: can.Message) -> can.Message:
    from seod_drivers.can_codec import checksum

    data = bytearray(seed.data)
    arbitration_id = seed.arbitration_id
    extended, remote, error = False, False, False
    r = rng.random()
    if r < 0.5:
        data = bytearray(mutate_bytes(rng, bytes(data), 1))[:64]
    elif r < 0.7:
        data = bytearray(rng.randbytes(8))
    elif r < 0.8:
        arbitration_id = rng.choice([rng.randrange(0x800), rng.randrange(0x20000000), *codec._by_id])
        extended = arbitration_id > 0x7FF or rng.random() < 0.1
    elif r < 0.85:
        remote, error = rng.random() < 0.5, rng.random() < 0.5
    else:
        data = bytearray(rng.randbytes(len(data)))
    if len(data) == 8 and rng.random() < 0.6:  # valid checksum: reach the range and sequence checks
        data[7] = checksum(arbitration_id, data)
    return can.Message(
        arbitration_id=arbitration_id,
        data=bytes(data),
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=error,
        is_fd=len(data) > 8,
        dlc=len(data),
        check=False,
    )


class CanRadar(Boundary):
    """Radar and ego-speed frames through RadarScanDecoder, complete scans into the loop's fail-safe."""

    name = "can_radar"
    only_ego = False

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        from seod_drivers.can_codec import ErrorCounts, RadarScanDecoder

        from seod.clock import VirtualClock
        from seod.config import load_config
        from seod.runtime import build_loop

        self.codec, radar, ego, _ = _can_seeds()
        self.seeds = ego if self.only_ego else radar
        self.decoder = RadarScanDecoder(self.codec, ErrorCounts(_quiet("can")))
        self.clock = VirtualClock()
        self.loop = build_loop(load_config(), self.clock)

    def generate(self, rng: random.Random) -> can.Message:
        seed = rng.choice(self.seeds)
        return seed if rng.random() < 0.3 else mutate_frame(rng, self.codec, seed)

    def feed(self, msg: can.Message) -> str:
        before = Counter(self.decoder.errors.counts)
        waiting = self.decoder.scans_before_ego_speed
        self.clock.advance(0.001)
        scan = self.decoder.feed(msg, self.clock.now())
        errors = Counter(self.decoder.errors.counts) - before
        if self.decoder.scans_before_ego_speed > waiting:
            return "scan_before_ego_speed"
        if scan is None:
            return next(iter(errors), "no_scan") if errors else "no_scan"
        faults = sum(self.loop.counters.critical_faults.values())
        self.loop.state_update(scan, {})
        if sum(self.loop.counters.critical_faults.values()) > faults:
            if not self.loop.critical_stale:
                raise AssertionError("a faulted scan left the critical state fresh")
            return "scan:critical_fault"
        return "scan"


class CanEgo(CanRadar):
    name = "can_ego"
    only_ego = True


class CanActuator(Boundary):
    """ActuatorCommand frames through ActuatorCodec.decode, and any command through encode."""

    name = "can_actuator"

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        from seod_drivers.can_codec import ActuatorCodec, ErrorCounts

        self.codec, _, _, self.seeds = _can_seeds()
        self.actuator = ActuatorCodec(self.codec, ErrorCounts(_quiet("can")))

    def generate(self, rng: random.Random) -> Any:
        if rng.random() < 0.2:
            values = [rng.choice([math.nan, math.inf, -math.inf, 1e300, -5.0, 0.5, 0.0]) for _ in range(3)]
            return tuple(values)
        seed = rng.choice(self.seeds)
        return mutate_frame(rng, self.codec, seed)

    def feed(self, x: Any) -> str:
        from seod_drivers.can_codec import ACTUATOR

        from seod.drivers import ActuatorCommand

        before = Counter(self.actuator.errors.counts)
        if isinstance(x, tuple):
            msg = self.actuator.encode(ActuatorCommand(*x))
            name, signals = self.codec.decode(msg)  # what goes on the bus is always a valid frame
            if name != ACTUATOR or not all(math.isfinite(v) for v in signals.values()):
                raise AssertionError(f"sent an invalid frame for {x}")
            errors = Counter(self.actuator.errors.counts) - before
            return "encode:" + next(iter(errors), "ok")
        command = self.actuator.decode(x)
        errors = Counter(self.actuator.errors.counts) - before
        if command is not None:
            if not all(math.isfinite(v) for v in (command.steering_rad, command.throttle, command.brake)):
                raise AssertionError(f"decoded a non-finite command {command}")
            return "command" + (":" + next(iter(errors)) if errors else "")
        return next(iter(errors), "not_a_command")


def _quiet(name: str) -> Any:
    import logging

    logger = logging.getLogger(f"fuzz.{name}")
    logger.propagate = False
    logger.addHandler(logging.NullHandler())
    return logger


# --- Zenoh sensor frames ----------------------------------------------------------------------------------


class ZenohFrames(Boundary):
    """Sensor payloads published on a real Zenoh session, drained by the daemon's ZenohFrameSource,
    and the decoded camera/LiDAR frames through the detector's input check (as the loop does)."""

    name = "zenoh_frames"
    batch = 32

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        import zenoh
        from seod_drivers.frame_codec import encode_frame
        from seod_drivers.zenoh_frames import PEER_CONFIG, PLANT_CONFIG, ZenohFrameSource

        from seod.clock import MonotonicClock
        from seod.config import load_config
        from seod.drivers import CameraFrame, GroundTruth, LidarFrame, ObstacleTruth, RadarObject, RadarScan
        from seod.offload.process import free_port
        from seod.offload.session import open_session
        from seod.runtime import build_detectors

        endpoint = f"tls/127.0.0.1:{free_port()}"  # as on the vehicle: mutual TLS, the roster's ACL
        self.pub_session = open_session(
            PLANT_CONFIG, listen=[endpoint], security=security(workdir, "plant", "plant")
        )
        self.sub = open_session(
            PEER_CONFIG, connect=[endpoint], security=security(workdir, "vehicle", "ego1")
        )
        key = "seo/ego1/sensor/camera"
        self.source = ZenohFrameSource(self.sub, key, MonotonicClock(), 1.0, maxlen=4096)
        self.source.errors.logger = _quiet("zenoh")
        # BLOCK, not Zenoh's default DROP: every payload must reach the driver, so a loss means a stall.
        self.publisher = self.pub_session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.detectors = build_detectors(load_config())
        rng = np.random.default_rng(1)
        truth = GroundTruth(
            0.0,
            3,
            1.0,
            0.2,
            0.01,
            11.0,
            0.02,
            (ObstacleTruth(1, 80.0, 1.0, 0.5, 79.0, 3.1),),
            False,
            False,
            False,
        )
        self.seeds = [
            encode_frame(CameraFrame(0.0, 1, rng.integers(0, 255, (64, 128, 3), dtype=np.uint8))),
            encode_frame(CameraFrame(0.0, 1, rng.integers(0, 255, (10, 10, 3), dtype=np.uint8))),
            encode_frame(
                LidarFrame(0.0, 2, rng.random(180, dtype=np.float32) * 50, -math.pi / 2, math.pi / 179, 50.0)
            ),
            encode_frame(RadarScan(0.0, 4, (RadarObject(1, 30.0, 0.5, -8.0, 0.0),), 10.0)),
            encode_frame(truth),
        ]
        self._pending: list[bytes] = []
        deadline = time.monotonic() + 10
        while not self.source.read():  # the link is up once a frame gets through
            if time.monotonic() > deadline:
                raise RuntimeError("no Zenoh link for the fuzzer")
            self.publisher.put(self.seeds[3])
            time.sleep(0.05)

    def generate(self, rng: random.Random) -> bytes:
        from seod_drivers.frame_codec import HEADER

        seed = rng.choice(self.seeds)
        r = rng.random()
        if r < 0.15:
            return seed
        if r < 0.45:  # header fields: kind, dtype, ndim, meta_len, shape
            head = bytearray(seed)
            field_at = rng.choice([4, 5, 6, 7, 24, 28, 32, 36])
            width = 1 if field_at < 8 else 4
            head[field_at : field_at + width] = rng.choice(
                [0, 1, 2, 3, 5, 255, 65536, 2**31, 2**32 - 1]
            ).to_bytes(8, "little")[:width]
            return bytes(head)
        if r < 0.65:  # the metadata block
            magic, version, kind, code, ndim, seq, ts, meta_len = HEADER.unpack_from(seed)
            start = HEADER.size + 4 * ndim
            meta = json.loads(seed[start : start + meta_len])
            new_meta = json_text_mutation(rng, meta)
            head = HEADER.pack(magic, version, kind, code, ndim, seq, ts, len(new_meta))
            return head + seed[HEADER.size : start] + new_meta + seed[start + meta_len :]
        return mutate_bytes(rng, seed)

    def run(
        self, n: int, rng: random.Random, progress: Callable[[int], None] | None = None
    ) -> tuple[Counter[str], dict[str, str]]:
        counts: Counter[str] = Counter()
        examples: dict[str, str] = {}
        done = 0
        starved = Starvation(os.getpid())  # Zenoh's threads deliver: at nice 19 they may wait for a CPU
        while done < n:
            batch = [self.generate(rng) for _ in range(min(self.batch, n - done))]
            received, bad = self.source.received, self.source.errors.counts["bad_payload"]
            for payload in batch:
                self.publisher.put(payload)
            sent = time.monotonic()
            frames: list[Any] = []
            while True:
                frames += self.source.read()
                arrived = (self.source.received - received) + (self.source.errors.counts["bad_payload"] - bad)
                waited = time.monotonic() - sent
                if arrived >= len(batch) or waited > _HangTimer.STARVED_MAX_S:
                    break
                if waited > HANG_S and waited - starved.during(sent) > HANG_S:  # HANG_S of its own time
                    break
                time.sleep(0.0005)
            counts["rejected"] += self.source.errors.counts["bad_payload"] - bad
            lost = len(batch) - arrived
            if lost:
                counts["HANG"] += lost  # never arrived: Zenoh or the driver stalled
            for frame in frames:
                counts[self._detector_check(frame, examples)] += 1
            done += len(batch)
            if progress is not None and done % 1024 < self.batch:
                progress(done)
        starved.close()
        return counts, examples

    def _detector_check(self, frame: Any, examples: dict[str, str]) -> str:
        from seod.drivers import CameraFrame, LidarFrame
        from seod.inference import InferenceError

        kind = type(frame).__name__
        name = (
            "camera" if isinstance(frame, CameraFrame) else "lidar" if isinstance(frame, LidarFrame) else None
        )
        if name is None:
            return f"ok:{kind}"
        try:
            self.detectors[name].prepare(frame)
        except (InferenceError, ValueError, TypeError):  # what SeoLoop._execute catches and counts
            return f"ok:{kind}:bad_input"
        except Exception as exc:
            examples.setdefault("CRASH:detector", repr(exc)[:300])
            return f"CRASH:{type(exc).__name__}"
        return f"ok:{kind}"

    def close(self) -> None:
        self.source.close()
        self.publisher.undeclare()
        self.pub_session.close()
        self.sub.close()


# --- offload ---------------------------------------------------------------------------------------------


def _offload_seeds() -> tuple[dict[str, Path], dict[str, dict[str, np.ndarray]], dict[str, Any]]:
    from seod.config import load_config
    from seod.runtime import build_detectors

    config = load_config()
    detectors = build_detectors(config)
    rng = np.random.default_rng(3)
    feeds = {
        "camera": {"image": rng.integers(0, 255, (1, 64, 128, 3), dtype=np.uint8)},
        "lidar": {"ranges": (rng.random((1, 180)) * 50).astype(np.float32)},
    }
    paths = {p.name: Path(p.model) for p in config.optimizable if p.model is not None}
    return paths, feeds, detectors


def mutate_message(rng: random.Random, attachment: bytes, payload: bytes) -> tuple[bytes | None, bytes]:
    import zlib

    header = json.loads(attachment)
    r = rng.random()
    if r < 0.1:
        return attachment, payload
    if r < 0.5:
        return json_text_mutation(rng, header), payload
    if r < 0.6:  # the tensors list, field by field
        tensors = copy.deepcopy(header["tensors"])
        t = rng.choice(tensors)
        t[rng.choice(["name", "dtype", "shape"])] = rng.choice(
            [*JUNK, [1, 2**40], [65536] * 4, "<f8", "|u1", [1, -1]]
        )
        return json.dumps(header | {"tensors": tensors}).encode(), payload
    if r < 0.7:
        return attachment, mutate_bytes(rng, payload)
    if r < 0.8:  # zlib: damaged, a bomb, or the wrong size
        choice = rng.random()
        data = zlib.compress(bytes(len(payload) * 64)) if choice < 0.3 else zlib.compress(payload)
        if choice > 0.6:
            data = mutate_bytes(rng, data)
        return json.dumps(header | {"encoding": "zlib"}).encode(), data
    if r < 0.85:
        return None, payload
    return mutate_bytes(rng, attachment), payload


class OffloadEdge(Boundary):
    """Requests to a real seo-edge process (the project's ONNX models) over Zenoh, 32 in flight; a
    valid request every 500 must still be served right."""

    name = "offload_edge"
    in_flight = 32

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        from seod.offload import codec
        from seod.offload.process import EdgeProcess
        from seod.offload.session import VEHICLE_ZENOH, open_session

        paths, self.feeds, _ = _offload_seeds()
        vehicle = security(workdir, "vehicle", "fz")  # (also creates the PKI the edge process uses)
        self.edge = EdgeProcess(
            paths, extra_args=["-qq", "--vehicle-quota", "64"], startup_timeout_s=180.0
        ).start()  # at nice 19 on a busy machine the start-up (onnxruntime, TLS) can take a minute
        self.session = open_session(VEHICLE_ZENOH, connect=[self.edge.endpoint], security=vehicle)
        self.edge.wait_reachable(self.session)
        self.seeds = [
            (name, codec.encode("request", feeds, vehicle="fz", model=name, window=1, seq=1, encoding=enc))
            for name, feeds in self.feeds.items()
            for enc in ("raw", "zlib")
        ]
        self.valid_ok = 0
        self.valid_sent = 0
        self.valid_errors: list[str] = []

    def generate(self, rng: random.Random) -> tuple[str, bytes | None, bytes]:
        model, seed = rng.choice(self.seeds)
        attachment, payload = mutate_message(rng, seed.attachment, seed.payload)
        return model, attachment, payload

    def run(
        self, n: int, rng: random.Random, progress: Callable[[int], None] | None = None
    ) -> tuple[Counter[str], dict[str, str]]:
        import zenoh

        from seod.offload import codec
        from seod.offload.server import offload_key

        counts: Counter[str] = Counter()
        lock = threading.Lock()
        slots = threading.BoundedSemaphore(self.in_flight)
        wall_max = _HangTimer.STARVED_MAX_S  # Zenoh's timeout: past it, a hang whatever the scheduler did
        queriers = {
            m: self.session.declare_querier(offload_key("seo", "fz", m), timeout=wall_max) for m in self.feeds
        }
        starved = [Starvation(self.edge.pid or 0), Starvation(os.getpid())]

        def on_reply(sent: float, reply: Any) -> None:
            if reply.ok is not None:
                outcome = "ok"
            else:
                try:
                    outcome = "error:" + str(json.loads(reply.err.payload.to_bytes())["error"])
                except (ValueError, KeyError, TypeError):
                    outcome = "HANG"  # Zenoh's own timeout: the edge never answered
            if outcome != "HANG" and (latency := time.monotonic() - sent) >= HANG_S:
                # 32 in flight at nice 19: a reply may wait seconds while the edge (or this process) waits
                # for a CPU. A hang is HANG_S of latency beyond the longest such wait.
                outcome = (
                    "HANG"
                    if latency - max(s.during(sent) for s in starved) >= HANG_S
                    else outcome + ":starved"
                )
            with lock:
                counts[outcome] += 1

        try:
            for i in range(n):
                if i % 500 == 0:  # with nothing in flight (the edge's EDF queue may refuse a full queue)
                    held = sum(slots.acquire(timeout=2 * wall_max) for _ in range(self.in_flight))
                    self._valid(codec, offload_key)
                    for _ in range(held):
                        slots.release()
                model, attachment, payload = self.generate(rng)
                if not slots.acquire(timeout=2 * wall_max):  # every slot's reply (or timeout) never came
                    counts["HANG"] += 1
                    continue
                kwargs: dict[str, Any] = {"payload": payload}
                if attachment is not None:
                    kwargs["attachment"] = attachment
                querier = queriers[model]  # with source info: the edge matches the sender to its certificate
                querier.get(
                    zenoh.handlers.Callback(functools.partial(on_reply, time.monotonic()), slots.release),
                    source_info=zenoh.SourceInfo(querier.id, i),
                    **kwargs,
                )
                if progress is not None and i % 1000 == 0:
                    progress(i)
            for _ in range(self.in_flight):
                slots.acquire(timeout=2 * wall_max)
            self._valid(codec, offload_key)
        finally:
            for s in starved:
                s.close()
            for querier in queriers.values():
                querier.undeclare()
        return counts, {}

    def _valid(self, codec: Any, offload_key: Any) -> None:
        message = self.seeds[0][1]
        from seod.offload.session import get_as_self

        key = offload_key("seo", "fz", "camera")
        replies = get_as_self(
            self.session, key, payload=message.payload, attachment=message.attachment,
            timeout=_HangTimer.STARVED_MAX_S,
        )  # fmt: skip
        self.valid_sent += 1
        if replies and replies[0].ok is not None:
            self.valid_ok += 1
        elif replies:
            self.valid_errors.append(replies[0].err.payload.to_bytes()[:200].decode(errors="replace"))

    def check(self) -> str | None:
        if not self.edge.alive():
            return "seo-edge died"
        if self.valid_ok != self.valid_sent:
            return f"valid requests served {self.valid_ok}/{self.valid_sent}: {self.valid_errors[:3]}"
        return None

    def close(self) -> None:
        self.session.close()
        self.edge.stop()


class _Bytes:
    """What Zenoh hands the reply callback (ZBytes): only `to_bytes()` is used."""

    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    def __init__(self, payload: bytes, attachment: bytes | None) -> None:
        self.payload = _Bytes(payload)
        self.attachment = _Bytes(attachment) if attachment is not None else None


class _Reply:
    def __init__(self, ok: _Sample | None, err: _Sample | None) -> None:
        self.ok = ok
        self.err = err


class OffloadReply(Boundary):
    """Replies through the vehicle's real reply callback (OffloadClient._on_reply / _on_error_reply).

    Zenoh's Reply objects cannot be built outside a session, so the callback gets the two attributes
    it reads (payload/attachment bytes); everything after that is the client's own code."""

    name = "offload_reply"

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        from seod.clock import MonotonicClock
        from seod.config import OffloadConfig, RadioConfig
        from seod.energy import WifiRadio
        from seod.offload import codec
        from seod.offload.client import OffloadClient
        from seod.offload.session import VEHICLE_ZENOH, open_session

        _, self.feeds, detectors = _offload_seeds()
        self.session = open_session(VEHICLE_ZENOH, connect=[], security=security(workdir, "vehicle", "fz"))
        self.client = OffloadClient(
            self.session,
            vehicle="fz",
            tau_s=0.02,
            clock=MonotonicClock(),
            models={n: d.runner for n, d in detectors.items()},
            config=OffloadConfig(),
            radio=WifiRadio.from_config(RadioConfig()),
        )
        import logging

        logging.getLogger("seod.offload.client").setLevel(logging.ERROR)
        self.seeds = {}
        for name, feeds in self.feeds.items():
            outputs = detectors[name].infer(feeds)
            self.seeds[name] = (
                codec.encode("request", feeds, vehicle="fz", model=name, window=7, seq=7),
                codec.encode("reply", outputs, vehicle="fz", model=name, window=7, seq=7, server_ms=1.0),
            )

    def generate(self, rng: random.Random) -> tuple[str, bool, bytes | None, bytes]:
        name = rng.choice(list(self.seeds))
        _, reply = self.seeds[name]
        if rng.random() < 0.1:  # an error reply body
            body = {"error": "bad_header", "detail": "x", "window": 7, "seq": 7}
            return name, True, None, json_text_mutation(rng, body)
        attachment, payload = mutate_message(rng, reply.attachment, reply.payload)
        return name, False, attachment, payload

    def feed(self, x: tuple[str, bool, bytes | None, bytes]) -> str:
        from seod.offload.policy import Request, RequestState

        name, is_error, attachment, payload = x
        now = self.client.clock.now()
        request = Request(name, 7, 7, now + 10.0, now, state=RequestState.SENT, sent_at=now, rate_bps=20e6)
        sample = _Sample(payload, attachment)
        self.client._transport._on_reply(request, _Reply(None, sample) if is_error else _Reply(sample, None))
        if request.state is RequestState.ACCEPTED:
            return "accepted"
        return str(request.problem or "ignored")

    def close(self) -> None:
        self.client.close()
        self.session.close()


# --- recordings -------------------------------------------------------------------------------------------


class _FileBoundary(Boundary):
    """Mutated copies of one recording file, read back through RecordingReader."""

    file = "?"

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        self.dir = workdir / self.name
        shutil.copytree(DRIVE, self.dir, dirs_exist_ok=True)
        self.seed = self.seed_bytes()

    def seed_bytes(self) -> bytes:
        return (DRIVE / self.file).read_bytes()

    def write(self, data: bytes) -> None:
        (self.dir / self.file).write_bytes(data)


class CanLog(_FileBoundary):
    name = "can_log"
    file = "can.log"

    def seed_bytes(self) -> bytes:
        return b"".join((DRIVE / self.file).read_bytes().splitlines(keepends=True)[:60])

    def generate(self, rng: random.Random) -> bytes:
        r = rng.random()
        lines = self.seed.splitlines(keepends=True)
        if r < 0.4:  # one line's timestamp, channel, id or data
            i = rng.randrange(len(lines))
            stamp, rest = lines[i].split(b")", 1)
            choice = rng.random()
            if choice < 0.4:
                stamp = b"(" + rng.choice(
                    [b"nan", b"inf", b"-inf", b"-1", b"1e308", b"9" * 400, b"", b"0x10", b"1e-400"]
                )
            else:
                rest = mutate_bytes(rng, rest, 1)
            lines[i] = stamp + b")" + rest
            return b"".join(lines)
        if r < 0.5:
            return self.seed + b"(1.0) sim 1#" + b"00" * rng.randint(0, 5000) + b"\n"
        return mutate_bytes(rng, self.seed)

    def feed(self, data: bytes) -> str:
        from seod_drivers.recording import RecordingReader

        self.write(data)
        reader = RecordingReader(self.dir)
        result = reader.radar()
        reader.commands()
        for t, scan in result.frames:
            if not (math.isfinite(t) and math.isfinite(scan.timestamp)):
                raise AssertionError(f"non-finite stamp {t} passed the reader")
        if result.damage is None:
            return "clean"
        return "damage:" + result.damage.reason.split(":")[0].split(" ")[0]


def _small_mcap(path: Path) -> bytes:
    """A small valid sensors.mcap (tiny camera frames) with several chunks: the seed, also written to `path`."""
    from seod_drivers.recording import RecordingWriter

    from seod.drivers import CameraFrame, GroundTruth, LidarFrame

    with tempfile.TemporaryDirectory() as tmp:
        with RecordingWriter(tmp, chunk_size=700) as writer:
            for k in range(4):
                writer.write_frame(CameraFrame(0.02 * k, k, np.full((4, 6, 3), k, np.uint8)))
                if k % 2 == 0:
                    writer.write_frame(
                        LidarFrame(0.02 * k, k, np.full(8, 10.0, np.float32), -1.0, 0.25, 50.0)
                    )
                writer.write_frame(
                    GroundTruth(0.02 * k, k, 0.2 * k, 0.0, 0.0, 10.0, 0.0, (), False, False, False)
                )
        data = (Path(tmp) / "sensors.mcap").read_bytes()
    path.write_bytes(data)
    return data


def _first_chunk(mcap: bytes) -> int:
    """Offset of the first chunk record (opcode 0x06), walking the records (opcode, u64 length) after
    the magic: the Foxglove SDK writes a metadata record before it."""
    at = 8
    while mcap[at] != 0x06:
        (length,) = struct.unpack_from("<Q", mcap, at + 1)
        at += 9 + length
    return at


class SensorsMcap(_FileBoundary):
    name = "sensors_mcap"
    file = "sensors.mcap"

    def seed_bytes(self) -> bytes:
        return _small_mcap(self.dir / self.file)

    def generate(self, rng: random.Random) -> bytes:
        r = rng.random()
        if r < 0.15:
            return self._chunk_mutation(rng)
        return mutate_bytes(rng, self.seed)

    def _chunk_mutation(self, rng: random.Random) -> bytes:
        """Rewrite the first chunk: another compression, a bomb, a wrong declared size."""
        import lz4.frame
        import zstandard
        from mcap.data_stream import ReadDataStream, RecordBuilder
        from mcap.records import Chunk

        at = _first_chunk(self.seed)
        stream = ReadDataStream(io.BytesIO(self.seed[at + 9 :]))
        chunk = Chunk.read(stream)
        end = at + 9 + stream.count
        raw = (
            zstandard.decompress(chunk.data, chunk.uncompressed_size)
            if chunk.compression == "zstd"
            else chunk.data
        )
        choice = rng.randrange(4)
        size = chunk.uncompressed_size
        if not hasattr(self, "_bombs"):  # 100 MB of zeros each, compressed once
            self._bombs = (lz4.frame.compress(bytes(10**8)), zstandard.compress(bytes(10**8)))
        if choice == 0:
            data, compression = self._bombs[0], "lz4"
        elif choice == 1:
            data, compression = self._bombs[1], "zstd"
            size = rng.choice([size, 2**40, 10**8])
        elif choice == 2:
            data, compression = lz4.frame.compress(raw), "lz4"
            size = rng.choice([size, size - 1, size + 1])
        else:
            data, compression = raw, rng.choice(["", "brotli", "lz4"])
        builder = RecordBuilder()
        Chunk(
            compression=compression,
            data=data,
            message_end_time=chunk.message_end_time,
            message_start_time=chunk.message_start_time,
            uncompressed_crc=chunk.uncompressed_crc if choice == 2 else 0,
            uncompressed_size=size,
        ).write(builder)
        return self.seed[:at] + builder.end() + self.seed[end:]

    def feed(self, data: bytes) -> str:
        from seod_drivers.recording import RecordingReader
        from seod_drivers.recording_format import OldLayoutError

        self.write(data)
        reader = RecordingReader(self.dir)
        outcomes = set()
        try:  # seo-replay's check before a replay; the old layout is refused by name, not damage
            reader.check_layout()
            results = [reader.sensors(stream) for stream in ("camera", "lidar", "truth")]
        except OldLayoutError:
            return "refused:old_layout"
        for result in results:
            outcomes.add(
                "clean" if result.damage is None else "damage:" + result.damage.reason.split(":")[0][:40]
            )
        return sorted(outcomes)[-1]


class MetaYaml(_FileBoundary):
    name = "meta_yaml"
    file = "meta.yaml"

    def generate(self, rng: random.Random) -> bytes:
        import yaml

        r = rng.random()
        if r < 0.3:
            return yaml.safe_dump(mutate_json(rng, yaml.safe_load(self.seed))).encode()
        if r < 0.35:
            return b"a: &a [" + b"*a," * 50 + b"]\n" + b"b: &b [*a, *a, *a]\n" * 3
        if r < 0.4:
            return b"x: " + b"[" * 5000 + b"]" * 5000
        return mutate_bytes(rng, self.seed)

    def feed(self, data: bytes) -> str:
        from seod_drivers.recording import RecordingError, RecordingReader

        self.write(data)
        try:
            RecordingReader(self.dir).meta()
        except RecordingError:
            return "rejected"
        return "ok"


# --- config files -------------------------------------------------------------------------------------------


class ConfigFiles(Boundary):
    """The vehicle config, the platform profile and the sensor sheets through load_config.

    Most inputs are mutations of the parsed YAML (PyYAML's own parser is not this project's code, and
    at ~10 ms per file it would take hours); one in ten is a byte-level mutation of the text, parsed
    for real. Either way the file goes through load_config, and the only acceptable failure is a
    ConfigError naming the file."""

    name = "config"

    def setup(self, workdir: Path) -> None:
        super().setup(workdir)
        import seod.config as config_module
        import seod.config.merging as merging

        self.module = config_module
        # Every module that bound load_yaml by name gets the injecting one (seod.config.merging reads
        # the vehicle file: patched only in seod.config, the vehicle's structural mutations never arrived).
        self.patched = [config_module, merging]
        self.dir = workdir / "config"
        shutil.copytree(ROOT / "config", self.dir, dirs_exist_ok=True)
        self.files = {
            "vehicle": self.dir / "default.yaml",
            "platform": self.dir / "platforms" / "px2.yaml",
            "sensors": self.dir / "sensors.yaml",
        }
        self.texts = {k: p.read_bytes() for k, p in self.files.items()}
        self.parsed = {k: config_module.load_yaml(p) for k, p in self.files.items()}
        self.real_load_yaml = config_module.load_yaml
        self.injected: dict[Path, Any] = {}
        # Unchanged files are parsed once; a structurally mutated file is handed over as parsed.
        cache = {p: self.parsed[k] for k, p in self.files.items()}

        def load_yaml(path: Path) -> Any:
            path = Path(path).resolve()
            if path in self.injected:
                self.delivered += 1
                return copy.deepcopy(self.injected[path])
            if path in cache and path not in self.text_mutated:
                return copy.deepcopy(cache[path])
            return self.real_load_yaml(path)

        self.text_mutated: set[Path] = set()
        self.delivered = self.missed = 0
        for module in self.patched:
            module.load_yaml = load_yaml  # type: ignore[attr-defined]
        for k in self.files:
            self.files[k] = self.files[k].resolve()
        cache.clear()
        cache.update({self.files[k]: self.parsed[k] for k in self.files})

    def generate(self, rng: random.Random) -> tuple[str, bool, Any]:
        kind = rng.choice(["vehicle", "vehicle", "platform", "sensors"])
        r = rng.random()
        if r < 0.002:
            return kind, True, self.texts[kind] + b"\nx: " + b"[" * 3000 + b"]" * 3000 + b"\n"
        if r < 0.1:
            return kind, True, mutate_bytes(rng, self.texts[kind])
        return kind, False, mutate_json(rng, self.parsed[kind])

    def feed(self, x: tuple[str, bool, Any]) -> str:
        kind, as_text, value = x
        path = self.files[kind]
        self.injected.clear()
        self.text_mutated.clear()
        if as_text:
            path.write_bytes(value)
            self.text_mutated.add(path)
        else:
            self.injected[path] = value
        delivered = self.delivered
        try:
            self.module.load_config(self.files["vehicle"])
            if not as_text and self.delivered == delivered:  # a load that succeeded read every file
                self.missed += 1
        except self.module.ConfigError as exc:
            if str(self.dir) not in str(
                exc
            ):  # an error names the file (the one at fault, or the missing one)
                return "ConfigError:names_no_file"
            return "ConfigError"
        finally:
            if as_text:
                path.write_bytes(self.texts[kind])
        return "ok"

    def check(self) -> str | None:
        if self.missed:
            return f"{self.missed} mutated file(s) never reached load_config: the injection is bypassed"
        return None

    def close(self) -> None:
        for module in self.patched:
            module.load_yaml = self.real_load_yaml  # type: ignore[attr-defined]


from .can_boundaries import CAN_BOUNDARIES  # noqa: E402 - they subclass Boundary, defined above

BOUNDARIES: dict[str, type[Boundary]] = {
    b.name: b
    for b in (
        *CAN_BOUNDARIES,
        CanRadar,
        CanEgo,
        CanActuator,
        ZenohFrames,
        OffloadEdge,
        OffloadReply,
        CanLog,
        SensorsMcap,
        MetaYaml,
        ConfigFiles,
    )
}


def iter_boundaries(names: list[str] | None) -> Iterator[type[Boundary]]:
    for name in names or list(BOUNDARIES):
        yield BOUNDARIES[name]


__all__ = ["BOUNDARIES", "Boundary", "iter_boundaries"]
