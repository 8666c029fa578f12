"""seo-record → recording directory → replay: bit-identical frames, readable by python-can, cantools
and mcap, damage reported with its offset."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
import yaml
from mcap.reader import make_reader
from seod_drivers.can_codec import CanCodec, RadarScanDecoder, RadarScanEncoder
from seod_drivers.recording import RecordingReader
from seod_drivers.replay import ReplaySource
from seod_sim.autopilot import GroundTruthPolicy
from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator
from seod_tools.record import main as record_main

from seod.clock import VirtualClock
from seod.config import load_config
from seod.drivers import CameraFrame, DriverContext, GroundTruth, LidarFrame, RadarScan, create_driver

SEED = 5
DATA = Path(__file__).parent / "data" / "drive"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rec") / "run"
    assert record_main(["--scenario", "straight_2", "--out", str(out), "--seed", str(SEED)]) == 0
    return out


def live_run() -> tuple[dict[str, list], list[RadarScan]]:
    """The same run, in memory: what the recording must give back."""
    sim = Simulator(load_scenario("straight_2"), seed=SEED)
    policy = GroundTruthPolicy.for_simulator(sim)
    truth = sim.ground_truth()
    frames: dict[str, list] = {"camera": [], "lidar": [], "truth": [truth]}
    radar: list[RadarScan] = []
    codec = CanCodec()
    enc, dec = RadarScanEncoder(codec), RadarScanDecoder(codec)
    while not truth.done:
        out = sim.step(policy.act(truth), 0.02)
        truth = out.truth
        frames["truth"].append(truth)
        for name in ("camera", "lidar"):
            if getattr(out, name) is not None:
                frames[name].append(getattr(out, name))
        if out.radar is not None:
            for f in enc.encode(out.radar):
                scan = dec.feed(f, out.radar.timestamp)
            assert scan is not None
            radar.append(scan)
    return frames, radar


def test_record_then_replay_is_bit_identical(recording: Path) -> None:
    frames, radar = live_run()
    reader = RecordingReader(recording)
    for stream in ("camera", "lidar", "truth"):
        got = reader.sensors(stream)
        assert got.damage is None
        assert [f for _, f in got.frames] == frames[stream], stream
    assert len(frames["camera"]) > 300 and len(frames["lidar"]) > 150
    got_radar = reader.radar()
    assert got_radar.damage is None and reader.radar_errors == {}
    # The same bytes decode to the same scans; timestamps went through candump's µs text.
    assert [s.objects for _, s in got_radar.frames] == [s.objects for s in radar]
    assert [s.ego_speed_mps for _, s in got_radar.frames] == [s.ego_speed_mps for s in radar]
    assert [round(t, 6) for t, _ in got_radar.frames] == [round(s.timestamp, 6) for s in radar]


def test_can_log_reads_with_python_can_and_every_frame_decodes(recording: Path) -> None:
    codec = CanCodec()
    names: dict[str, int] = {}
    for msg in can.LogReader(str(recording / "can.log")):
        name, _ = codec.decode(msg)  # raises on any bad frame
        names[name] = names.get(name, 0) + 1
    meta = yaml.safe_load((recording / "meta.yaml").read_text())
    ticks = meta["result"]["ticks"]
    assert names["ActuatorCommand"] == ticks and names["EgoSpeed"] == ticks == names["RadarStatus"]
    assert names["RadarObject"] > 0
    assert sum(names.values()) == meta["counts"]["can_frames"]


def test_can_log_plays_with_can_player(recording: Path, tmp_path: Path) -> None:
    lines = (recording / "can.log").read_text().splitlines(keepends=True)[:60]
    short = tmp_path / "short.log"
    short.write_text("".join(lines))
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "can.player",
            "-i",
            "virtual",
            "-c",
            "player-test",
            "--ignore-timestamps",
            str(short),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr


def test_mcap_holds_the_canonical_foxglove_schemas_with_real_timestamps(recording: Path) -> None:
    """Camera and LiDAR in foxglove-sdk's own schemas (byte for byte), stamped from the drive's start."""
    from foxglove.messages import LaserScan, RawImage
    from seod_drivers.recording_format import message_class

    meta = yaml.safe_load((recording / "meta.yaml").read_text())
    start = meta["start_unix_ns"]
    assert meta["format"] == "seod-recording/2" and abs(start / 1e9 - time.time()) < 600  # this test's drive
    with open(recording / "sensors.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {"/camera", "/lidar", "/ground_truth", "/seod/frames"}
        for topic, canonical in (("/camera", RawImage), ("/lidar", LaserScan)):
            schema = summary.schemas[topics[topic].schema_id]
            expected = canonical.get_schema()
            assert (schema.name, schema.encoding, schema.data) == (expected.name, "protobuf", expected.data)
            assert topics[topic].message_encoding == "protobuf"
        counts = summary.statistics.channel_message_counts  # type: ignore[union-attr]
        assert counts[topics["/camera"].id] == meta["counts"]["camera"]
        assert counts[topics["/seod/frames"].id] == meta["counts"]["camera"] + meta["counts"]["lidar"]
        assert summary.statistics.message_start_time == start  # type: ignore[union-attr]  # t = 0: ground truth
        assert {m.name: m.metadata for m in reader.iter_metadata()} == {
            "seod.recording": {"format": "seod-recording/2", "start_unix_ns": str(start)}
        }
        schema, _, message = next(reader.iter_messages(topics=["/camera"]))
        image = message_class(schema.name, schema.encoding, schema.data).FromString(message.data)
        stamp = image.timestamp.seconds * 10**9 + image.timestamp.nanos
        assert stamp == message.log_time == message.publish_time == start + 20_000_000  # t = 0.02 s
        assert (image.encoding, image.frame_id, image.step) == ("rgb8", "camera", 3 * image.width)
        # the replay data is in a channel of its own, not in the Foxglove messages
        _, _, info = next(reader.iter_messages(topics=["/seod/frames"]))
        assert info.log_time == message.log_time
        assert json.loads(info.data) == {"topic": "/camera", "seq": 0, "t_s": 0.02}


def test_a_recording_of_the_old_layout_is_refused_by_name(tmp_path: Path) -> None:
    """seod-recording/1: JSON copies of foxglove.RawImage/LaserScan with extra fields (mcap's writer)."""
    from mcap.writer import Writer
    from seod_drivers.recording_format import OldLayoutError

    old = tmp_path / "old"
    shutil.copytree(DATA, old)
    with open(old / "sensors.mcap", "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="seod")
        for topic, name in (("/camera", "foxglove.RawImage"), ("/lidar", "foxglove.LaserScan")):
            sid = writer.register_schema(name, "jsonschema", b'{"type": "object"}')
            channel = writer.register_channel(topic, "json", sid)
            data = b'{"seq": 0, "t": 0.02}'
            writer.add_message(channel, log_time=20_000_000, data=data, publish_time=20_000_000)
        writer.finish()
    for stream in ("camera", "lidar", "truth"):
        with pytest.raises(OldLayoutError, match=r"old layout seod-recording/1.*record the drive again"):
            RecordingReader(old).sensors(stream)
    done = subprocess.run(
        [sys.executable, "-m", "seod_tools.replay", str(old), "--out", str(tmp_path / "d.jsonl")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 3, done.stderr
    assert "old layout seod-recording/1" in done.stderr and not (tmp_path / "d.jsonl").exists()


def test_meta_names_scenario_seed_and_versions(recording: Path) -> None:
    meta = yaml.safe_load((recording / "meta.yaml").read_text())
    assert meta["scenario"]["name"] == "straight_2" and meta["seed"] == SEED
    assert meta["result"]["finished"] and not meta["result"]["collided"]
    assert {"seod", "python", "python-can", "cantools", "mcap", "foxglove-sdk"} <= set(meta["versions"])
    assert len(meta["obstacles"]) == 2


def test_truncated_can_log_replays_up_to_the_damage(recording: Path, tmp_path: Path) -> None:
    damaged = tmp_path / "cut"
    shutil.copytree(recording, damaged)
    data = (recording / "can.log").read_bytes()
    cut = len(data) // 2 + 7  # mid-line
    (damaged / "can.log").write_bytes(data[:cut])
    line_start = data.rfind(b"\n", 0, cut) + 1
    full = RecordingReader(recording).radar()
    part_reader = RecordingReader(damaged)
    part = part_reader.radar()
    assert part.damage is not None and part.damage.offset == line_start and part.damage.file == "can.log"
    assert 0 < len(part.frames) < len(full.frames)
    assert [s.objects for _, s in part.frames] == [s.objects for _, s in full.frames[: len(part.frames)]]
    assert str(line_start) in str(part.damage)


def test_corrupt_can_log_line_stops_there(recording: Path, tmp_path: Path) -> None:
    damaged = tmp_path / "bad"
    shutil.copytree(recording, damaged)
    lines = (recording / "can.log").read_bytes().splitlines(keepends=True)
    lines[100] = b"(0.5) sim 60B#zz!!\n"
    (damaged / "can.log").write_bytes(b"".join(lines))
    msgs, damage = RecordingReader(damaged).can_messages()
    assert len(msgs) == 100
    assert damage is not None and damage.offset == sum(len(x) for x in lines[:100])


def test_truncated_mcap_replays_up_to_the_damage(recording: Path, tmp_path: Path) -> None:
    damaged = tmp_path / "cut"
    shutil.copytree(recording, damaged)
    data = (recording / "sensors.mcap").read_bytes()
    (damaged / "sensors.mcap").write_bytes(data[: len(data) // 2])
    full = RecordingReader(recording).sensors("camera")
    part = RecordingReader(damaged).sensors("camera")
    assert part.damage is not None and 0 < part.damage.offset <= len(data) // 2
    assert 0 < len(part.frames) < len(full.frames)
    assert [f for _, f in part.frames] == [f for _, f in full.frames[: len(part.frames)]]
    # corrupt bytes inside a chunk: the CRC check finds it
    bad = bytearray(data)
    bad[len(data) // 3] ^= 0xFF
    (damaged / "sensors.mcap").write_bytes(bytes(bad))
    corrupt = RecordingReader(damaged).sensors("camera")
    assert corrupt.damage is not None and len(corrupt.frames) < len(full.frames)


def test_replay_driver_paces_by_the_clock(recording: Path) -> None:
    clock = VirtualClock(100.0)
    ctx = DriverContext(load_config(), clock, options={"recording": str(recording)})
    camera = create_driver("replay_camera", ctx)
    lidar = create_driver("replay_lidar", ctx)
    radar = create_driver("replay_radar", ctx)
    assert isinstance(camera, ReplaySource)
    assert camera.read() == [] and lidar.read() == []
    clock.advance(0.02)
    (c,) = camera.read()
    assert isinstance(c, CameraFrame) and c.timestamp == pytest.approx(100.02) and c.seq == 0
    assert lidar.read() == []  # LiDAR period 40 ms
    (r,) = radar.read()
    assert isinstance(r, RadarScan)
    clock.advance(0.02)
    assert len(camera.read()) == 1 and isinstance(lidar.read()[0], LidarFrame)
    clock.advance(1.0)
    assert len(camera.read()) == 50  # caught up: every frame, none skipped
    assert not camera.status().stale and camera.status().errors == {}


def test_replay_asap_and_recorded_timestamps(recording: Path) -> None:
    clock = VirtualClock()
    truth = ReplaySource(recording, "truth", clock, pace="asap", timestamps="recorded")
    frames = []
    while not truth.finished:
        got = truth.read()
        assert len(got) == 1
        frames.extend(got)
    assert all(isinstance(f, GroundTruth) for f in frames)
    assert frames[-1].finished and [f.seq for f in frames] == list(range(len(frames)))  # type: ignore[union-attr]
    assert truth.status().detail == "end of recording"


def test_damaged_recording_is_reported_by_the_driver(recording: Path, tmp_path: Path) -> None:
    damaged = tmp_path / "cut"
    shutil.copytree(recording, damaged)
    data = (recording / "can.log").read_bytes()
    cut = data.find(b"\n", len(data) // 3) + 5  # inside a line
    (damaged / "can.log").write_bytes(data[:cut])
    radar = ReplaySource(damaged, "radar", VirtualClock(), pace="asap")
    status = radar.status()
    assert status.errors == {"damaged_log": 1} and "can.log: damaged at byte" in status.detail


def test_replay_needs_a_recording_option() -> None:
    from seod.drivers import DriverError

    with pytest.raises(DriverError, match="recording"):
        create_driver("replay_camera", DriverContext(load_config(), VirtualClock()))
