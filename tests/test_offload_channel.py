"""The channel model, the response estimate δ̂, the offload rule's inputs and the config/session rules."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st
from test_inference_models import detector_model, smooth_image

from seod.clock import MonotonicClock
from seod.config import ConfigError, OffloadConfig, RadioConfig, build, load_config
from seod.energy import EnergyLedger, ModelEnergy, WifiRadio
from seod.inference import OnnxRunner
from seod.offload.channel import EmulatedChannel, MovingAverage
from seod.offload.client import OffloadClient
from seod.offload.edges import EdgeBook
from seod.offload.process import EdgeProcess
from seod.offload.session import (
    EDGE_ZENOH,
    VEHICLE_ZENOH,
    ZenohConfigError,
    direct_callback,
    load_zenoh_config,
    open_session,
)
from seod.ports import free_port


def test_rayleigh_rates_are_seeded_and_have_the_rayleigh_mean() -> None:
    a = EmulatedChannel(20e6, seed=3)
    b = EmulatedChannel(20e6, seed=3)
    draws = np.array([a.draw_rate_bps() for _ in range(20_000)])
    assert draws.tolist()[:50] == [b.draw_rate_bps() for _ in range(50)]
    assert draws.mean() == pytest.approx(20e6 * math.sqrt(math.pi / 2), rel=0.02)
    # Rayleigh CDF: P(φ ≤ x) = 1 − exp(−x²/2σ²); check at the scale itself
    assert (draws <= 20e6).mean() == pytest.approx(1 - math.exp(-0.5), abs=0.01)
    assert EmulatedChannel(20e6, seed=4).draw_rate_bps() != EmulatedChannel(20e6, seed=3).draw_rate_bps()


@given(samples=st.lists(st.floats(0, 1e9, allow_nan=False), max_size=40), size=st.integers(1, 10))
def test_property_moving_average_is_the_mean_of_the_last_samples(samples: list[float], size: int) -> None:
    average = MovingAverage(size, prior=-1.0)
    for x in samples:
        average.add(x)
    tail = samples[-size:]
    assert average.value == (pytest.approx(sum(tail) / len(tail), rel=1e-9, abs=1e-6) if tail else -1.0)


def test_estimator_emulated_adds_transmit_time_measured_folds_it_into_the_round_trip() -> None:
    """δ̂'s one estimator (EdgeBook, the policy's): bits/φ̂ + ŝ + r̂, the transmission inside r̂ on a real link."""
    reply = {"server_s": 0.003, "queue_s": 0.0, "backlog_s": None, "now": 0.0, "accepted": True}
    emulated = EdgeBook(prior_rate_bps=10e6)
    emulated.observe_reply(None, "m", bits=1e5, round_trip_s=0.004, **reply)
    e = emulated.estimate(None, "m", 1e6, 0.0)
    assert (e.transmit_s, e.server_s, e.network_s) == pytest.approx((0.1, 0.003, 0.001))
    measured = EdgeBook(prior_rate_bps=10e6, transmit_in_round_trip=True)
    measured.observe_reply(None, "m", bits=1e6, round_trip_s=0.053, **reply)
    m = measured.estimate(None, "m", 1e6, 0.0)
    assert m.transmit_s == 0 and m.eta_s == pytest.approx(0.053)
    assert measured.rate("m").value == pytest.approx(1e6 / 0.05)  # the effective rate, for the energy model


def test_offload_config_section_loads_and_checks_its_values(tmp_path: Path) -> None:
    config = load_config()
    assert config.offload.encoding == "zlib" and config.offload.zenoh == VEHICLE_ZENOH
    with pytest.raises(ConfigError, match=r"offload.encoding: expected one of 'raw', 'zlib'"):
        build(OffloadConfig, {"encoding": "lz4"}, file=tmp_path / "x.yaml", key="offload")
    with pytest.raises(ConfigError, match=r"offload.zlib_level: expected a number in \[0, 9\]"):
        build(OffloadConfig, {"zlib_level": 12}, file=tmp_path / "x.yaml", key="offload")


def test_session_config_forces_scouting_off_and_refuses_wildcards(tmp_path: Path, test_pki: Any) -> None:
    loose = tmp_path / "loose.json5"
    loose.write_text(
        '{mode: "peer", scouting: {multicast: {enabled: true}, gossip: {enabled: true}},'
        " transport: {link: {rx: {max_message_size: 65536}}}}"
    )
    config = load_zenoh_config(loose, listen=["tcp/127.0.0.1:0"], allow_plaintext=True)
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("scouting/gossip/enabled") == "false"
    for wildcard in ("tls/0.0.0.0:7447", "tls/[::]:7447", "tls/0:7999", "tls/[::0]:7998"):
        with pytest.raises(ZenohConfigError, match="wildcard address"):
            load_zenoh_config(EDGE_ZENOH, listen=[wildcard])
    with pytest.raises(ZenohConfigError, match="cannot read"):
        load_zenoh_config(tmp_path / "absent.json5")
    broken = tmp_path / "broken.json5"
    broken.write_text("{mode: ")
    with pytest.raises(ZenohConfigError, match="not a valid Zenoh JSON5 config"):
        load_zenoh_config(broken)
    endpoints = load_zenoh_config(EDGE_ZENOH, security=test_pki.edge()).get_json("listen/endpoints")
    assert json.loads(endpoints) == ["tls/127.0.0.1:7447"]


@pytest.fixture
def camera(tmp_path: Path) -> OnnxRunner:
    return OnnxRunner(detector_model(tmp_path / "camera.onnx", side=32), name="camera")


def _client(session: Any, camera: OnnxRunner, channel: Any, **config: Any) -> OffloadClient:
    return OffloadClient(
        session,
        vehicle="ego1",
        tau_s=0.02,
        clock=MonotonicClock(),
        models={"camera": camera},
        config=OffloadConfig(**config),
        channel=channel,
    )


def test_eta_follows_the_rule_and_a_slow_channel_keeps_the_model_local(
    camera: OnnxRunner, test_pki: Any
) -> None:
    session = open_session(
        VEHICLE_ZENOH, connect=[f"tls/127.0.0.1:{free_port()}"], security=test_pki.vehicle("ego1")
    )
    try:
        fast = _client(session, camera, EmulatedChannel(20e6), margin_ms=2.0)
        slow = _client(session, camera, EmulatedChannel(0.05e6), margin_ms=2.0)
        try:
            bits = 8 * camera.inputs[0].dtype.itemsize * math.prod(camera.inputs[0].concrete_shape())
            # before any observation: bits/(mean Rayleigh rate) + margin, rounded up to ticks
            assert fast.eta_ticks("camera") == math.ceil(
                (bits / (20e6 * math.sqrt(math.pi / 2)) + 0.002) / 0.02
            )
            eta = slow.eta_ticks("camera")
            assert eta is not None and eta > 50  # longer than any window: the scheduler will not offload
            # started anyway with a 100 ms deadline: the transmission alone would outlast it
            slow.start("camera", 0, {"image": smooth_image(32)}, slow.clock.now() + 0.1)
            assert not slow.wait_ready("camera", 1.0)
            assert slow.fallback("camera") == "channel_too_slow"
            assert slow.counters()["sent"] == 0
        finally:
            fast.close()
            slow.close()
    finally:
        session.close()


def test_the_emulated_transmission_delays_the_request(
    tmp_path: Path, camera: OnnxRunner, test_pki: Any
) -> None:
    with EdgeProcess({"camera": camera.path}) as edge:
        session = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego1"))
        try:
            edge.wait_reachable(session)
            # ~12 kB at ≈ 1.25 Mbps (Rayleigh scale 1 Mbps): tens of milliseconds on the emulated link
            channel = EmulatedChannel(1e6, seed=1)
            expected_rate = EmulatedChannel(1e6, seed=1).draw_rate_bps()
            radio = WifiRadio.from_config(RadioConfig())
            ledger = EnergyLedger({"camera": ModelEnergy(0.017, 7.0, 0.02)}, radio)
            client = OffloadClient(
                session,
                vehicle="ego1",
                tau_s=0.02,
                clock=MonotonicClock(),
                models={"camera": camera},
                config=OffloadConfig(encoding="raw"),
                radio=radio,
                ledger=ledger,
                channel=channel,
            )
            try:
                start = time.monotonic()
                client.start("camera", 0, {"image": smooth_image(32)}, client.clock.now() + 2.0)
                assert client.wait_ready("camera", 3.0)
                elapsed = time.monotonic() - start
                assert client.ready_now() == {"camera"}
                client.accept("camera")
                counters = client.counters()
            finally:
                client.close()
        finally:
            session.close()
    hold = counters["tx_bits"] / expected_rate
    assert elapsed >= hold > 0.02
    # E_tx at the drawn rate plus E_rx of the reply, both charged to the ledger
    expected = radio.tx_energy_j(counters["tx_bits"], expected_rate) + radio.rx_energy_j(
        counters["rx_bits"], expected_rate
    )
    assert ledger.accounts["camera"].radio_j == pytest.approx(expected)
    assert counters["tx_j"] + counters["rx_j"] == pytest.approx(expected)


def test_measured_channel_sends_at_once_and_learns_the_effective_rate(
    camera: OnnxRunner, test_pki: Any
) -> None:
    with EdgeProcess({"camera": camera.path}) as edge:
        session = open_session(VEHICLE_ZENOH, connect=[edge.endpoint], security=test_pki.vehicle("ego1"))
        try:
            edge.wait_reachable(session)
            radio = WifiRadio.from_config(RadioConfig())
            client = OffloadClient(
                session,
                vehicle="ego1",
                tau_s=0.02,
                clock=MonotonicClock(),
                models={"camera": camera},
                config=OffloadConfig(channel="measured", rayleigh_scale_mbps=0.01),  # a 10 kbps prior
                radio=radio,
            )
            try:
                assert client.estimate("camera")["rate_bps"] == pytest.approx(1e4)
                for window in range(5):
                    client.start("camera", window, {"image": smooth_image(32)}, client.clock.now() + 2.0)
                    assert client.wait_ready("camera", 3.0)  # at 10 kbps the request alone would take ~4 s
                    client.accept("camera")
                estimate = client.estimate("camera")
                counters = client.counters()
            finally:
                client.close()
        finally:
            session.close()
    assert estimate["transmit_s"] == 0.0  # the transmission is inside the measured round trip
    assert estimate["rate_bps"] > 1e6  # loopback: far faster than the prior
    assert counters["accepted"] == 5 and counters["tx_j"] > 0


def test_direct_callbacks_run_on_zenohs_thread_in_this_zenoh_version() -> None:
    # indirect=False is "unstable" in eclipse-zenoh; direct_callback falls back if it goes away. Say so here.
    handler = direct_callback(lambda _: None, lambda: None)
    assert isinstance(handler, zenoh.handlers.Callback) and handler.indirect is False
