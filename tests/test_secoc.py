"""The SecOC protocol (seod_drivers.secoc) without a bus: MAC, freshness, sync, every kind of refusal,
restarts of either side; the keys' files (seod_drivers.secoc_keys); its DBC (config/seod.dbc)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC
from hypothesis import given, settings
from hypothesis import strategies as st
from seod_drivers import secoc_keys
from seod_drivers.can_codec import CanCodec
from seod_drivers.can_secoc import SecOcNode, pairs_of, secured_pairs
from seod_drivers.secoc import (
    SECURED_BYTES,
    SecOcOptions,
    SecOcReceiver,
    SecOcReject,
    SecOcSender,
)

from seod.clock import VirtualClock

KEY = bytes(range(16))
DATA_ID, SYNC_ID = 0x110, 0x148
PDU = bytes([1, 2, 3, 4, 5, 6, 7, 8])


def linked(clock: VirtualClock, key: bytes = KEY) -> tuple[SecOcSender, SecOcReceiver]:
    tx, rx = SecOcSender(key, clock.now), SecOcReceiver(key, clock.now)
    sync(tx, rx)
    return tx, rx


def sync(tx: SecOcSender, rx: SecOcReceiver) -> None:
    nonce = rx.request()
    assert nonce is not None
    rx.on_sync(SYNC_ID, tx.answer(SYNC_ID, nonce))
    assert rx.synced


def kind(rx: SecOcReceiver, data: bytes, can_id: int = DATA_ID) -> str:
    with pytest.raises(SecOcReject) as err:
        rx.verify(can_id, data)
    return err.value.kind


def test_the_mac_is_aes_cmac_over_id_pdu_and_freshness_truncated_to_64_bits() -> None:
    clock = VirtualClock(1.0)
    tx = SecOcSender(KEY, clock.now, epoch=0x01020304)
    frame = tx.protect(DATA_ID, PDU)
    assert len(frame) == SECURED_BYTES == 24
    c = CMAC(algorithms.AES(KEY))
    c.update(DATA_ID.to_bytes(4, "big") + frame[:16])  # independent computation
    assert frame[16:] == c.finalize()[:8]
    assert frame[:8] == PDU and frame[8:12] == bytes([1, 2, 3, 4])


def test_authentic_frames_pass_and_counters_increase_even_within_one_time_unit() -> None:
    clock = VirtualClock(1.0)
    tx, rx = linked(clock)
    frames = [tx.protect(DATA_ID, PDU) for _ in range(70)]  # one radar burst, same instant
    counters = [int.from_bytes(f[12:16], "big") for f in frames]
    assert counters == sorted(set(counters))
    assert all(rx.verify(DATA_ID, f) == PDU for f in frames)


def test_forged_altered_replayed_reordered_stale_are_refused_by_kind() -> None:
    clock = VirtualClock(1.0)
    tx, rx = linked(clock)
    a, b = tx.protect(DATA_ID, PDU), tx.protect(DATA_ID, PDU)
    forged = PDU + bytes(16)
    assert kind(rx, forged) == "forged"
    flipped = bytearray(a)
    flipped[2] ^= 0x10
    assert kind(rx, bytes(flipped)) == "forged"  # one bit of the PDU
    assert kind(rx, a[:20]) == "malformed"
    assert kind(rx, a, can_id=0x111) == "forged"  # the ID is under the MAC
    assert rx.verify(DATA_ID, b) == PDU
    assert kind(rx, a) == "reordered"  # older than b, never seen
    assert kind(rx, b) == "replayed"
    clock.advance(0.010)
    late = tx.protect(DATA_ID, PDU)
    clock.advance(0.150)  # held back 150 ms > max_delay 100 ms
    assert kind(rx, late) == "stale"
    clock.advance(0.001)
    assert rx.verify(DATA_ID, tx.protect(DATA_ID, PDU)) == PDU  # the link goes on


def test_a_delay_within_the_window_is_accepted() -> None:
    clock = VirtualClock(1.0)
    tx, rx = linked(clock)
    frame = tx.protect(DATA_ID, PDU)
    clock.advance(0.090)
    assert rx.verify(DATA_ID, frame) == PDU


def test_nothing_is_accepted_before_a_sync_and_a_sync_is_only_believed_for_our_nonce() -> None:
    clock = VirtualClock(1.0)
    tx, rx = SecOcSender(KEY, clock.now), SecOcReceiver(KEY, clock.now)
    assert kind(rx, tx.protect(DATA_ID, PDU)) == "unsynced"
    with pytest.raises(SecOcReject) as err:  # an answer to someone else's (or an old) request
        rx.on_sync(SYNC_ID, tx.answer(SYNC_ID, b"\x00" * 8))
    assert err.value.kind == "replayed" and not rx.synced
    nonce = rx.request()
    assert nonce is not None and rx.request() is None  # rate-limited
    answer = bytearray(tx.answer(SYNC_ID, nonce))
    answer[9] ^= 1
    with pytest.raises(SecOcReject) as err:
        rx.on_sync(SYNC_ID, bytes(answer))
    assert err.value.kind == "forged"
    clock.advance(0.6)  # the real answer arrives too late
    late = tx.answer(SYNC_ID, nonce)
    with pytest.raises(SecOcReject) as err:
        rx.on_sync(SYNC_ID, late)
    assert err.value.kind == "stale"
    sync(tx, rx)
    assert rx.verify(DATA_ID, tx.protect(DATA_ID, PDU)) == PDU


def test_a_sender_restart_resynchronises_and_its_old_frames_become_replays() -> None:
    clock = VirtualClock(1.0)
    tx, rx = linked(clock)
    old = [tx.protect(DATA_ID, PDU) for _ in range(3)]
    assert rx.verify(DATA_ID, old[0]) == PDU
    tx2 = SecOcSender(KEY, clock.now)  # restarted: a new epoch, its counter from 0
    clock.advance(0.001)
    first = tx2.protect(DATA_ID, PDU)
    assert kind(rx, first) == "unsynced"
    sync(tx2, rx)
    assert rx.verify(DATA_ID, tx2.protect(DATA_ID, PDU)) == PDU
    assert kind(rx, old[2]) == "replayed"  # the previous session's frames
    assert kind(rx, first) == "replayed"  # sent before the sync


def test_a_receiver_restart_accepts_no_old_frame_and_locks_out_no_new_one() -> None:
    clock = VirtualClock(1.0)
    tx, rx = linked(clock)
    recorded = [tx.protect(DATA_ID, PDU) for _ in range(3)]
    assert all(rx.verify(DATA_ID, f) == PDU for f in recorded)
    rx2 = SecOcReceiver(KEY, clock.now)  # restarted: knows nothing
    assert kind(rx2, recorded[1]) == "unsynced"
    sync(tx, rx2)
    assert all(kind(rx2, f) == "replayed" for f in recorded)
    assert rx2.verify(DATA_ID, tx.protect(DATA_ID, PDU)) == PDU


def test_clock_drift_beyond_the_window_asks_for_a_new_sync() -> None:
    clock = VirtualClock(1.0)
    tx, rx = linked(clock)
    clock.advance(0.3)
    tx._t0 += 0.3  # the sender's clock fell 300 ms behind ours (drift accumulated)
    for _ in range(SecOcOptions().stale_resync):
        assert kind(rx, tx.protect(DATA_ID, PDU)) == "stale"
    clock.advance(0.1)
    sync(tx, rx)
    assert rx.verify(DATA_ID, tx.protect(DATA_ID, PDU)) == PDU


@settings(max_examples=300, deadline=None)
@given(frame=st.binary(min_size=0, max_size=64))
def test_no_random_frame_is_ever_accepted(frame: bytes) -> None:
    clock = VirtualClock(1.0)
    _, rx = linked(clock)
    with pytest.raises(SecOcReject):
        rx.verify(DATA_ID, frame)


@settings(max_examples=200, deadline=None)
@given(byte=st.integers(0, SECURED_BYTES - 1), bit=st.integers(0, 7))
def test_every_single_bit_flip_is_refused(byte: int, bit: int) -> None:
    clock = VirtualClock(1.0)
    tx, rx = linked(clock)
    frame = bytearray(tx.protect(DATA_ID, PDU))
    frame[byte] ^= 1 << bit
    assert kind(rx, bytes(frame)) == "forged"


def test_options_are_checked() -> None:
    with pytest.raises(ValueError, match="max_delay_ms"):
        SecOcOptions(max_delay_ms=-1)
    with pytest.raises(ValueError, match="16 bytes"):
        SecOcSender(b"short", VirtualClock().now)


def test_the_dbc_marks_the_secured_frames_fd_and_names_one_pair_each() -> None:
    codec = CanCodec()
    fd = {m.name for m in codec.db.messages if m.is_fd}
    assert {"SecuredActuatorCommand", "SecuredRadarStatus", "SecuredRadarObject", "SecuredEgoSpeed"} <= fd
    assert all(codec.db.get_message_by_name(n).length == 24 for n in fd)
    assert not any(m.is_fd for m in codec.db.messages if m.name in ("ActuatorCommand", "RadarStatus", "RadarObject"))
    assert secured_pairs(codec) == {
        "ActuatorCommand": ("SEOD", "VEHICLE"),
        "EgoSpeed": ("VEHICLE", "SEOD"),
        "RadarStatus": ("RADAR", "SEOD"),
        "RadarObject": ("RADAR", "SEOD"),
    }


def test_keys_are_per_pair_0600_never_overwritten_and_checked_on_load(tmp_path: Path) -> None:
    codec = CanCodec()
    pairs = pairs_of(codec)
    d = tmp_path / "secoc"
    created = secoc_keys.ensure(d, pairs)
    assert sorted(created) == ["radar-seod.key", "seod-vehicle.key", "vehicle-seod.key"]
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    assert all(stat.S_IMODE((d / n).stat().st_mode) == 0o600 for n in created)
    keys = secoc_keys.load(d, pairs)
    assert len(set(keys.values())) == 3  # one key per pair
    assert secoc_keys.ensure(d, pairs) == [] and secoc_keys.load(d, pairs) == keys
    os.chmod(d / "seod-vehicle.key", 0o644)
    with pytest.raises(secoc_keys.SecOcKeyError, match="0644"):
        secoc_keys.load(d, pairs)
    (d / "seod-vehicle.key").unlink()
    with pytest.raises(secoc_keys.SecOcKeyError, match=r"seod-vehicle\.key"):
        secoc_keys.load(d, pairs)


def test_a_node_protects_what_it_sends_and_refuses_plain_frames_of_secured_messages() -> None:
    import can
    from seod_drivers.can_codec import ACTUATOR, FrameError

    codec = CanCodec()
    clock = VirtualClock(1.0)
    keys = {p: bytes([i]) * 16 for i, p in enumerate(sorted(pairs_of(codec)))}
    seod = SecOcNode(codec, ("SEOD",), keys, clock.now)
    vehicle = SecOcNode(codec, ("VEHICLE", "RADAR"), keys, clock.now)
    plain = codec.encode(ACTUATOR, {"SteeringAngle": 0.1, "Throttle": 0.2, "Brake": 0.0, "Counter": 1})
    with pytest.raises(FrameError) as err:
        vehicle.receive(plain)
    assert err.value.kind == "unauthenticated"
    for _ in range(2):  # requests and answers each way
        for msg in vehicle.outgoing():
            seod.receive(msg)
        for msg in seod.outgoing():
            vehicle.receive(msg)
    assert vehicle.synced and seod.synced
    secured = seod.protect(plain)
    assert secured.is_fd and secured.arbitration_id == codec.frame_id("SecuredActuatorCommand")
    got = vehicle.receive(secured)
    assert isinstance(got, can.Message) and bytes(got.data) == bytes(plain.data)
    assert codec.decode(got)[0] == ACTUATOR


def test_a_held_back_sync_answer_makes_frames_look_older_never_younger() -> None:
    clock = VirtualClock(1.0)
    tx, rx = SecOcSender(KEY, clock.now), SecOcReceiver(KEY, clock.now)
    nonce = rx.request()
    assert nonce is not None
    answer = tx.answer(SYNC_ID, nonce)  # answered at once ...
    frame = tx.protect(DATA_ID, PDU)
    clock.advance(0.3)  # ... but the answer and the frames after it are delivered 300 ms late
    rx.on_sync(SYNC_ID, answer)
    assert kind(rx, frame) == "stale"
    assert rx.verify(DATA_ID, tx.protect(DATA_ID, PDU)) == PDU  # a timely frame still passes
