"""Energy models of SEO.md §6 against hand-computed cases."""

from __future__ import annotations

import pytest

from seod.config import load_config
from seod.energy import EnergyLedger, ModelEnergy, WifiRadio
from seod.scheduler import Decision, ModelSpec, Scheduler

PX2 = {"inference_s": 0.016211, "power_w": 7.0}
TAU = 0.02


def zed(include_sensor: bool) -> ModelEnergy:
    return ModelEnergy(period_s=TAU, p_meas_w=1.9, p_mech_w=0.0, include_sensor=include_sensor, **PX2)


@pytest.mark.parametrize(("optimization", "include_sensor"), [("gating", False), ("sensor_gating", True)])
def test_camera_gated_over_window_of_four_saves_three_quarters(
    optimization: str, include_sensor: bool
) -> None:
    ledger = EnergyLedger({"camera": zed(include_sensor)})
    scheduler = Scheduler([ModelSpec("camera", 1, optimization)], TAU, 50)  # type: ignore[arg-type]
    for _ in range(4 * 25):  # 25 whole windows of δmax = 4
        plan = scheduler.step(lambda: 4.5 * TAU)
        ledger.record("camera", plan.decisions["camera"])
    assert ledger.accounts["camera"].gain == pytest.approx(0.75)


def test_local_inference_energy_is_t_times_p() -> None:
    assert zed(False).local_j == pytest.approx(0.016211 * 7.0)


def test_sensor_gating_energies_follow_the_data_sheet() -> None:
    lidar = ModelEnergy(period_s=2 * TAU, p_meas_w=9.6, p_mech_w=2.4, include_sensor=True, **PX2)
    assert lidar.sample_j(Decision.SENSOR_GATE) == pytest.approx(0.04 * 2.4)
    assert lidar.sample_j(Decision.COMPUTE) == pytest.approx(0.04 * (2.4 + 9.6) + 0.016211 * 7.0)
    # Over a window with one computed and one gated sample: gain = 1 − (E_N + E_Ω) / 2E_N.
    e_n, e_omega = lidar.sample_j(Decision.COMPUTE), lidar.sample_j(Decision.SENSOR_GATE)
    ledger = EnergyLedger({"lidar": lidar})
    ledger.record("lidar", Decision.SENSOR_GATE)
    ledger.record("lidar", Decision.COMPUTE)
    assert ledger.accounts["lidar"].gain == pytest.approx(1 - (e_n + e_omega) / (2 * e_n))


def test_wifi_radio_energy_is_bits_over_rate_times_linear_power() -> None:
    radio = WifiRadio(283.17e-9, 137.01e-9, 0.13286)  # W per bit/s, W
    bits, rate = 8 * 30_000, 20e6
    assert radio.tx_energy_j(bits, rate) == pytest.approx(bits / rate * (0.28317 * 20 + 0.13286))
    assert radio.rx_energy_j(bits, rate) == pytest.approx(bits / rate * (0.13701 * 20 + 0.13286))
    assert radio.tx_energy_j(0, rate) == 0.0


def test_offload_energy_is_radio_plus_fallback_compute() -> None:
    config = load_config()
    ledger = EnergyLedger.from_config(config)
    assert ledger.radio is not None
    local = ledger.models["camera"].local_j
    ledger.record("camera", Decision.OFFLOAD_START)
    radio = ledger.record_offload("camera", tx_bits=80_000, uplink_bps=20e6, rx_bits=800, downlink_bps=20e6)
    ledger.record("camera", Decision.FALLBACK)
    account = ledger.accounts["camera"]
    assert radio == pytest.approx(
        ledger.radio.tx_energy_j(80_000, 20e6) + ledger.radio.rx_energy_j(800, 20e6)
    )
    assert account.seo_j == pytest.approx(radio + local)
    assert account.baseline_j == pytest.approx(2 * local)
    assert ledger.summary()["energy_j"]["per_model"]["camera"]["radio"] == pytest.approx(radio)


def test_combined_gain_weights_models_by_their_baseline() -> None:
    ledger = EnergyLedger({"camera": zed(False), "lidar": zed(False)})
    for _ in range(4):
        ledger.record("camera", Decision.GATE)
        ledger.record("lidar", Decision.COMPUTE)
    assert ledger.accounts["camera"].gain == pytest.approx(1.0)
    assert ledger.accounts["lidar"].gain == pytest.approx(0.0)
    assert ledger.gain == pytest.approx(0.5)
