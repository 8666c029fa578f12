"""Issue 23 item 5 on the plain protocol (can.secoc off): a rolling-counter jump or any radar frame that
fails its checks invalidates that scan — it is dropped with a log line naming it, and the stream reads
as invalid (stale) until an intact scan arrives — instead of being counted and used."""

from __future__ import annotations

import logging

import pytest
from seod_drivers.can_codec import CanCodec, RadarScanDecoder, RadarScanEncoder

from seod.drivers import RadarObject, RadarScan

CODEC = CanCodec()


def scan(seq: int, x: float = 30.0) -> RadarScan:
    return RadarScan(0.0, seq, (RadarObject(1, x, 0.5, -5.0, 0.0), RadarObject(2, x + 10, -2.0, -5.0, 0.0)), 10.0)


def feed(dec: RadarScanDecoder, frames: list) -> list[RadarScan]:
    return [s for s in (dec.feed(m, 1.0) for m in frames) if s is not None]


def test_a_counter_jump_invalidates_the_scan_and_the_log_names_it(caplog: pytest.LogCaptureFixture) -> None:
    enc, dec = RadarScanEncoder(CODEC), RadarScanDecoder(CODEC)
    assert len(feed(dec, enc.encode(scan(0)))) == 1
    enc.encode(scan(1))  # a whole scan lost (or: frames injected in between, the 23/5 attack)
    with caplog.at_level(logging.WARNING):
        assert feed(dec, enc.encode(scan(2))) == []
    assert dec.invalid and dec.errors.as_dict()["counter_skip"] == 2  # EgoSpeed and RadarStatus
    assert any("radar scan 2 dropped" in r.getMessage() and "counter_skip" in r.getMessage() for r in caplog.records)
    assert len(feed(dec, enc.encode(scan(3)))) == 1 and not dec.invalid


def test_a_bad_object_frame_invalidates_its_scan_not_the_next() -> None:
    enc, dec = RadarScanEncoder(CODEC), RadarScanDecoder(CODEC)
    frames = enc.encode(scan(0))
    bad = frames[3]
    data = bytearray(bad.data)
    data[1] ^= 0x40  # the checksum no longer matches
    frames[3] = type(bad)(arbitration_id=bad.arbitration_id, is_extended_id=False, data=data)
    assert feed(dec, frames) == [] and dec.invalid  # stale at once, before the scan is known short
    assert dec.errors.as_dict()["bad_checksum"] == 1
    assert len(feed(dec, enc.encode(scan(1)))) == 1  # the next one is used ...
    assert dec.scans_dropped == 1 and not dec.invalid  # ... the damaged one was dropped


def test_a_bad_ego_speed_frame_invalidates_the_scan_after_it() -> None:
    enc, dec = RadarScanEncoder(CODEC), RadarScanDecoder(CODEC)
    frames = enc.encode(scan(0))
    ego = frames[0]
    frames[0] = type(ego)(arbitration_id=ego.arbitration_id, is_extended_id=False, data=bytes(ego.data[:5]))  # bad DLC
    assert feed(dec, frames) == []
    assert dec.errors.as_dict()["bad_dlc"] == 1
    assert len(feed(dec, enc.encode(scan(1)))) == 1


def test_frames_of_other_nodes_do_not_invalidate_a_scan() -> None:
    from seod_drivers.can_codec import ActuatorCodec

    from seod.drivers import ActuatorCommand

    enc, dec = RadarScanEncoder(CODEC), RadarScanDecoder(CODEC)
    frames = enc.encode(scan(0))
    frames.insert(3, ActuatorCodec(CODEC).encode(ActuatorCommand(0.1, 0.2, 0.0)))  # seod's own command
    import can

    frames.insert(2, can.Message(arbitration_id=0x7DF, is_extended_id=False, data=bytes(8)))  # some other ECU
    assert len(feed(dec, frames)) == 1 and not dec.invalid
