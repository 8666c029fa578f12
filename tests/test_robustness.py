"""Issue 13: every input that used to kill seod (or blind its fail-safe) has a regression test here, run
against real parts — a python-can virtual bus, a Zenoh session, real ONNX detectors, real files."""

from __future__ import annotations

import json
import math
import shutil
import struct
import threading
import time
import tracemalloc
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from seod_drivers.can_codec import RADAR_STATUS, CanCodec
from seod_drivers.can_radar import CanRadarSource
from seod_drivers.frame_codec import HEADER, MAGIC, FrameFormatError, decode_frame, encode_frame
from seod_drivers.recording import RecordingReader
from seod_drivers.zenoh_frames import ZenohFrameSource

from seod.clock import VirtualClock
from seod.config import CanConfig, load_config
from seod.drivers import CameraFrame, LidarFrame, RadarObject, RadarScan
from seod.loop import SeoLoop
from seod.offload import codec
from seod.offload.process import free_port
from seod.runtime import build_detectors, build_loop

DATA = Path(__file__).parent / "data" / "drive"
CONFIG = load_config()
TAU = CONFIG.runtime.tau_s
STALE_S = CONFIG.runtime.stale_after_ms / 1000.0
CODEC = CanCodec()


@pytest.fixture(scope="module")
def detectors() -> dict[str, Any]:
    return build_detectors(CONFIG)


def make_loop(detectors: dict[str, Any], clock: VirtualClock) -> SeoLoop:
    return build_loop(CONFIG, clock, detectors=detectors)


def scan(t: float, seq: int = 0, speed: float = 10.0, x: float = 30.0, y: float = 0.5) -> RadarScan:
    return RadarScan(t, seq, (RadarObject(1, x, y, -speed, 0.0),), speed)


def tick(loop: SeoLoop, clock: VirtualClock, radar: RadarScan | None, frames: dict[str, Any]) -> Any:
    loop.state_update(radar, frames)
    loop.controls_update()
    plan, _ = loop.optimize_update()
    clock.advance(TAU)
    return plan


# --- Zenoh camera frames ------------------------------------------------------------------------------


def _frame_bytes(kind: int, code: int, shape: tuple[int, ...], meta: bytes, array: bytes = b"") -> bytes:
    head = HEADER.pack(MAGIC, 1, kind, code, len(shape), 0, 0.0, len(meta))
    return head + struct.pack(f"<{len(shape)}I", *shape) + meta + array


CRASHERS = {
    # int64 product of (65536,)*4 wraps to 0: the empty array "matched" and reshape raised ValueError
    "wrapping_shape": _frame_bytes(1, 1, (65536,) * 4, b"{}"),
    "huge_integer": _frame_bytes(4, 0, (), b'{"x_m": ' + b"9" * 5000 + b"}"),
    "deep_nesting": _frame_bytes(4, 0, (), b"[" * 100_000 + b"]" * 100_000),
}


@pytest.mark.parametrize("name", sorted(CRASHERS))
def test_crafted_frames_are_format_errors(name: str) -> None:
    with pytest.raises(FrameFormatError):
        decode_frame(CRASHERS[name])


def test_crafted_frames_over_zenoh_are_counted_and_dropped(test_pki: Any) -> None:
    from seod_drivers.zenoh_frames import PEER_CONFIG, PLANT_CONFIG

    from seod.offload.session import open_session

    endpoint = f"tls/127.0.0.1:{free_port()}"
    clock = VirtualClock()
    pub_session = open_session(PLANT_CONFIG, listen=[endpoint], security=test_pki.plant())
    sub_session = open_session(PEER_CONFIG, connect=[endpoint], security=test_pki.vehicle("ego1"))
    try:
        key = "seo/ego1/sensor/camera"
        source = ZenohFrameSource(sub_session, key, clock, 1.0)
        good = encode_frame(CameraFrame(0.0, 1, np.zeros((64, 128, 3), np.uint8)))
        publisher = pub_session.declare_publisher(key)
        deadline = time.monotonic() + 10
        frames: list[Any] = []
        while not frames:  # the link is up once a good frame gets through
            assert time.monotonic() < deadline, "no Zenoh link"
            publisher.put(good)
            time.sleep(0.05)
            frames = source.read()
        for payload in CRASHERS.values():
            publisher.put(payload)
        publisher.put(good)
        while source.received < len(frames) + 1 and time.monotonic() < deadline:
            time.sleep(0.02)
            frames += source.read()
        source.close()
    finally:
        sub_session.close()
        pub_session.close()
    assert source.errors.counts["bad_payload"] == len(CRASHERS)
    assert isinstance(frames[-1], CameraFrame)


# --- a camera frame the detector cannot take ------------------------------------------------------------


def test_a_small_camera_frame_is_counted_and_the_loop_goes_on(detectors: dict[str, Any]) -> None:
    clock = VirtualClock()
    loop = make_loop(detectors, clock)
    small = CameraFrame(0.0, 0, np.zeros((10, 10, 3), np.uint8))  # well formed, but not 64×128
    lidar = LidarFrame(0.0, 0, np.full(180, 30.0, np.float32), -math.pi / 2, math.pi / 179, 50.0)
    for k in range(100):
        tick(loop, clock, scan(clock.now(), k), {"camera": small, "lidar": lidar})
    assert loop.scheduler.tick == 100
    assert loop.counters.bad_inputs["camera"] >= 1
    assert "lidar" not in loop.counters.bad_inputs
    assert loop.summary()["bad_inputs"]["camera"] == loop.counters.bad_inputs["camera"]


# --- radar: RadarStatus before any EgoSpeed, NaN stamps --------------------------------------------------



def test_a_scan_before_any_ego_speed_is_a_critical_fault_not_a_crash(
    buses: tuple[can.BusABC, can.BusABC], detectors: dict[str, Any]
) -> None:
    tx, rx = buses
    clock = VirtualClock()
    radar = CanRadarSource(rx, CODEC, clock, STALE_S)
    tx.send(CODEC.encode(RADAR_STATUS, {"NofObjects": 0, "MeasCounter": 0, "Counter": 0}))
    time.sleep(0.05)
    assert radar.read() == []  # no scan without v
    assert radar.decoder.scans_before_ego_speed == 1 and radar.status().stale
    # The loop itself, handed such a scan (another driver, a replay): faulted, never fresh, no raise.
    loop = make_loop(detectors, clock)
    plan = tick(loop, clock, RadarScan(clock.now(), 0, (), math.nan), {})
    assert plan.stale and plan.delta_max == 0 and loop.counters.critical_faults["bad_speed"] == 1


def test_a_nan_stamped_can_log_line_is_damage_with_its_offset(tmp_path: Path) -> None:
    damaged = tmp_path / "nan"
    shutil.copytree(DATA, damaged)
    lines = (DATA / "can.log").read_bytes().splitlines(keepends=True)
    _, rest = lines[200].split(b")", 1)
    lines[200] = b"(nan)" + rest
    (damaged / "can.log").write_bytes(b"".join(lines))
    msgs, damage = RecordingReader(damaged).can_messages()
    assert len(msgs) == 200
    assert damage is not None and damage.offset == sum(len(x) for x in lines[:200])
    assert "non-finite timestamp" in damage.reason


def test_a_nan_stamped_scan_trips_the_fail_safe_within_stale_after(detectors: dict[str, Any]) -> None:
    clock = VirtualClock()
    loop = make_loop(detectors, clock)
    for k in range(20):
        tick(loop, clock, scan(clock.now(), k), {})
    assert not loop.critical_stale
    stale_ticks = []
    for k in range(20, 20 + 100):  # 2 s of NaN-stamped scans: never fresh again
        plan = tick(loop, clock, scan(math.nan, k), {})
        stale_ticks.append(plan.stale)
    assert all(stale_ticks)
    assert loop.counters.critical_faults["bad_stamp"] == 100


# --- the fail-safe as an invariant ----------------------------------------------------------------------

reals = st.floats(allow_nan=True, allow_infinity=True, width=64)
offsets = st.one_of(st.floats(-0.5, 0.1), st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300]))
scans = st.lists(
    st.one_of(
        st.none(),
        st.tuples(
            offsets,  # stamp relative to the clock
            st.one_of(st.floats(0, 30), reals),  # ego speed
            st.lists(st.tuples(st.one_of(st.floats(-80, 80), reals), st.floats(-20, 20)), max_size=3),
        ),
    ),
    min_size=1,
    max_size=40,
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(sequence=scans)
def test_property_any_bad_stamp_or_speed_is_a_counted_fault_never_fresh(
    detectors: dict[str, Any], sequence: list[Any]
) -> None:
    clock = VirtualClock(100.0)
    loop = make_loop(detectors, clock)
    accepted: float | None = None  # the stamp of the critical state the loop may hold
    for seq, item in enumerate(sequence):
        faults_before = sum(loop.counters.critical_faults.values())
        radar = None
        bad = False
        if item is not None:
            offset, speed, objects = item
            stamp = clock.now() + offset
            radar = RadarScan(
                stamp, seq, tuple(RadarObject(i, x, y, 0.0, 0.0) for i, (x, y) in enumerate(objects)), speed
            )
            finite_objects = all(
                o.r >= 0.01 and math.isfinite(o.r) and math.isfinite(o.xi) for o in radar.objects
            )
            bad = (
                not math.isfinite(stamp)
                or not math.isfinite(speed)
                or not 0 <= speed <= CONFIG.safety.v_max_mps
                or (accepted is not None and stamp < accepted)
                or stamp > clock.now() + TAU
                or not finite_objects
            )
        now = clock.now()
        plan = tick(loop, clock, radar, {})  # never raises
        faults = sum(loop.counters.critical_faults.values()) - faults_before
        if bad:
            assert plan.stale and plan.delta_max == 0 and faults == 1
        else:
            assert faults == 0
            if radar is not None:
                accepted = radar.timestamp
        fresh = accepted is not None and not bad and now - accepted <= STALE_S
        assert plan.stale == (not fresh)


# --- offload: a 5 KB integer in the header -----------------------------------------------------------


def _huge_int_header() -> bytes:
    header = json.loads(
        codec.encode("request", {}, vehicle="ego1", model="camera", window=1, seq=1).attachment
    )
    text = json.dumps(header)
    return text.replace('"window": 1', '"window": ' + "7" * 5000).encode()


def test_a_huge_integer_header_is_a_bad_header() -> None:
    with pytest.raises(codec.CodecError) as info:
        codec.parse_header(_huge_int_header())
    assert info.value.code == "bad_header"


def test_the_edge_answers_a_huge_integer_header_with_bad_header(
    caplog: pytest.LogCaptureFixture, tmp_path: Path, test_pki: Any
) -> None:
    from test_inference_models import detector_model

    from seod.inference import OnnxRunner
    from seod.offload.server import EdgeServer, offload_key
    from seod.offload.session import EDGE_ZENOH, VEHICLE_ZENOH, open_session

    runner = OnnxRunner(detector_model(tmp_path / "camera.onnx", side=8, seed=0), name="camera")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    edge_session = open_session(EDGE_ZENOH, listen=[endpoint], security=test_pki.edge())
    server = EdgeServer(edge_session, {"camera": runner})
    server.start()
    vehicle = open_session(VEHICLE_ZENOH, connect=[endpoint], security=test_pki.vehicle("ego1"))
    try:
        deadline = time.monotonic() + 10
        while not list(vehicle.get("seo/edge/edge0/health", timeout=0.5)):
            assert time.monotonic() < deadline, "edge not reachable"
        codes = []
        for _ in range(20):
            for reply in vehicle.get(
                offload_key("seo", "ego1", "camera"), payload=b"", attachment=_huge_int_header(), timeout=2.0
            ):
                assert reply.err is not None
                codes.append(json.loads(reply.err.payload.to_bytes())["error"])
        counters = server.counters()
    finally:
        server.stop()
        vehicle.close()
        edge_session.close()
    assert codes == ["bad_header"] * 20
    assert counters["errors_by_code"] == {"bad_header": 20}
    logged = [r for r in caplog.records if "bad_header" in r.getMessage()]
    assert len(logged) <= 5 and not any(r.exc_info for r in logged)  # rate-limited, no traceback


def test_the_vehicle_drops_a_reply_with_a_huge_integer_header(tmp_path: Path, test_pki: Any) -> None:
    from test_inference_models import detector_model

    from seod.clock import MonotonicClock
    from seod.config import OffloadConfig, RadioConfig
    from seod.energy import WifiRadio
    from seod.inference import OnnxRunner
    from seod.offload.client import OffloadClient
    from seod.offload.server import offload_key
    from seod.offload.session import EDGE_ZENOH, VEHICLE_ZENOH, open_session

    runner = OnnxRunner(detector_model(tmp_path / "camera.onnx", side=8, seed=0), name="camera")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    edge = open_session(EDGE_ZENOH, listen=[endpoint], security=test_pki.edge())
    answered = threading.Event()

    def reply_badly(query: Any) -> None:
        with query:
            query.reply(query.key_expr, b"", attachment=_huge_int_header().replace(b"request", b"reply"))
        answered.set()

    queryable = edge.declare_queryable(offload_key("seo", "ego1", "camera"), reply_badly)
    vehicle = open_session(VEHICLE_ZENOH, connect=[endpoint], security=test_pki.vehicle("ego1"))
    clock = MonotonicClock()
    client = OffloadClient(
        vehicle,
        vehicle="ego1",
        tau_s=TAU,
        clock=clock,
        models={"camera": runner},
        config=OffloadConfig(retry_after_ms=0.0),
        radio=WifiRadio.from_config(RadioConfig()),
    )
    try:
        time.sleep(0.5)  # let the peers connect
        feeds = {runner.inputs[0].name: np.zeros((1, 3, 8, 8), np.float32)}
        client.start("camera", 0, feeds, clock.now() + 1.0)
        assert answered.wait(5.0)
        client.wait_ready("camera", 1.0)
        reason = client.fallback("camera")
        counters = client.counters()
    finally:
        client.close()
        queryable.undeclare()
        vehicle.close()
        edge.close()
    assert reason == "malformed"
    assert counters["malformed_replies"] == 1


# --- sensors.mcap: an lz4 chunk that inflates far beyond its declared size ---------------------------------


def _lz4_bomb(path: Path, inflated: int) -> int:
    """An MCAP with one lz4 chunk declaring 64 bytes that inflates to `inflated`; returns its offset."""
    import lz4.frame
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk, Header

    builder = RecordBuilder()
    builder.write(b"\x89MCAP0\r\n")
    Header(profile="", library="fuzz").write(builder)
    offset = builder.count
    Chunk(
        compression="lz4",
        data=lz4.frame.compress(bytes(inflated)),
        message_end_time=0,
        message_start_time=0,
        uncompressed_crc=0,
        uncompressed_size=64,
    ).write(builder)
    path.write_bytes(builder.end())
    return offset


def test_an_lz4_chunk_bomb_is_damage_in_bounded_memory(tmp_path: Path) -> None:
    directory = tmp_path / "bomb"
    shutil.copytree(DATA, directory)
    offset = _lz4_bomb(directory / "sensors.mcap", 512 * 1024 * 1024)
    tracemalloc.start()
    try:
        result = RecordingReader(directory).sensors("camera")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert result.frames == []
    assert result.damage is not None and result.damage.offset == offset
    assert "declared 64" in result.damage.reason
    assert peak < 32 * 1024 * 1024  # the chunk was never inflated beyond its declared size


@pytest.mark.parametrize("field", ["budget_ms", "server_ms"])
def test_a_huge_integer_duration_is_a_bad_header(field: str) -> None:
    # 10**400 parses as JSON, but math.isfinite() of it raised OverflowError (found by make fuzz)
    header = json.loads(
        codec.encode("request", {}, vehicle="ego1", model="camera", window=1, seq=1).attachment
    )
    with pytest.raises(codec.CodecError) as info:
        codec.parse_header(json.dumps(header | {field: 10**400}).encode())
    assert info.value.code == "bad_header"


def test_the_radar_driver_s_stale_after_ms_trips_the_fail_safe(tmp_path: Path) -> None:
    """The can_radar option stale_after_ms (40 ms) makes the fail-safe stricter than runtime's 100 ms."""
    import dataclasses

    from seod_drivers.can_codec import RadarScanEncoder

    from seod.config import DriverRef
    from seod.daemon import Seod
    from seod.runtime import build_drivers

    base = load_config(Path(__file__).parents[1] / "config" / "inprocess.yaml")
    channel = f"robust-stale-{tmp_path.name}"
    pipelines = [
        dataclasses.replace(p, driver="can_radar", driver_options={"stale_after_ms": 40})
        if p.subset == "critical"
        else p
        for p in base.pipelines
    ]
    config = base.replace(
        pipelines=pipelines,
        can=CanConfig("virtual", channel),
        actuator=DriverRef("sim_actuator"),
        ground_truth=None,
    )
    assert config.runtime.stale_after_ms == 100
    clock = VirtualClock()
    loop = build_loop(config, clock)
    drivers = build_drivers(config, clock)
    daemon = Seod(loop, radar=drivers.radar, sources=drivers.sources, actuator=drivers.actuator, clock=clock)
    sender = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    encoder = RadarScanEncoder(CODEC)
    stale = []
    try:
        for k in range(60):
            if k < 40:
                for msg in encoder.encode(scan(clock.now(), k, x=60.0, y=3.0), clock.now()):
                    sender.send(msg)
                time.sleep(0.002)  # the virtual bus delivers on its own thread
            daemon.step()
            stale.append(loop.critical_stale)
            clock.advance(TAU)
    finally:
        sender.shutdown()
        daemon.close()
    assert not any(stale[10:40])
    assert all(stale[40 + 3 :])  # 40 ms without a scan: stale from the third silent tick (not the sixth)


@pytest.mark.parametrize("value", ["1" + "0" * 400, "9" * 5000])
def test_a_huge_integer_in_a_config_file_is_a_config_error(tmp_path: Path, value: str) -> None:
    from seod.config import ConfigError

    shutil.copytree(Path(__file__).parents[1] / "config", tmp_path / "config")
    path = tmp_path / "config" / "site.yaml"
    path.write_text(f"extends: default.yaml\nruntime: {{stale_after_ms: {value}}}\n")
    with pytest.raises(ConfigError, match=r"site\.yaml"):
        load_config(path)


@pytest.mark.parametrize(
    "override",
    [
        "runtime: {max_window: 1" + "0" * 400 + "}",
        "pipelines: [{name: camera, driver_options: {connect: 7}}]",
    ],
)
def test_config_values_the_fuzzer_found_are_config_errors(tmp_path: Path, override: str) -> None:
    from seod.config import ConfigError

    shutil.copytree(Path(__file__).parents[1] / "config", tmp_path / "config")
    path = tmp_path / "config" / "site.yaml"
    path.write_text(f"extends: default.yaml\n{override}\n")
    with pytest.raises(ConfigError):
        load_config(path)


@pytest.mark.parametrize("depth", [65, 3000])
def test_brackets_nested_past_the_limit_are_refused_before_pyyaml_parses_them(tmp_path: Path, depth: int) -> None:
    """make fuzz's config boundary: 3000 nested brackets cost PyYAML's scanner 2.5 s (a "hang" at the
    fuzzer's limit, beside other work); now a ConfigError naming the file, at once."""
    import time

    from seod.config import ConfigError

    shutil.copytree(Path(__file__).parents[1] / "config", tmp_path / "config")
    path = tmp_path / "config" / "site.yaml"
    path.write_text(f"extends: default.yaml\nx: {'[' * depth}{']' * depth}\n")
    started = time.process_time()
    with pytest.raises(ConfigError, match=rf"site\.yaml.*nested {depth} deep"):
        load_config(path)
    assert time.process_time() - started < 0.5


def test_brackets_within_the_limit_and_in_strings_still_load(tmp_path: Path) -> None:
    from seod.config.loader import MAX_FLOW_DEPTH, flow_depth

    text = "b: 'unclosed [ in a string'\na: " + "[" * MAX_FLOW_DEPTH + "]" * MAX_FLOW_DEPTH + "\n"
    assert flow_depth(text) == MAX_FLOW_DEPTH + 1  # the string's bracket counts: an upper bound
    path = tmp_path / "ok.yaml"
    path.write_text("a: " + "[" * MAX_FLOW_DEPTH + "]" * MAX_FLOW_DEPTH + "\nb: 'a [ b ] c {d}'\n")
    from seod.config import load_yaml

    assert load_yaml(path)["b"] == "a [ b ] c {d}"
