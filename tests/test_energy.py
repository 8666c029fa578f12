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


def test_net_gain_charges_the_runtime_on_both_sides() -> None:
    ledger = EnergyLedger({"camera": zed(False), "lidar": zed(False)}, cpu_power_w=2.0)
    for _ in range(4):
        ledger.record("camera", Decision.GATE)
        ledger.record("lidar", Decision.COMPUTE)
        ledger.record_runtime(seo_cpu_s=0.002, baseline_cpu_s=0.001)  # 2 ms of work, 1 ms the baseline's too
    local = PX2["inference_s"] * PX2["power_w"]
    assert ledger.overhead_j == pytest.approx(4 * 0.002 * 2.0)
    assert ledger.runtime.baseline_j == pytest.approx(4 * 0.001 * 2.0)
    net = ledger.net_gains()
    base = 8 * local + 4 * 0.001 * 2.0
    assert net["combined"] == pytest.approx(1.0 - (4 * local + 4 * 0.002 * 2.0) / base)
    assert net["combined"] < ledger.gain  # SEO's extra work costs a little of the gross gain
    # Each model carries the runtime in proportion to its baseline energy (here half each).
    half_base = 4 * local + 2 * 0.001 * 2.0
    assert net["per_model"]["camera"] == pytest.approx(1.0 - 2 * 0.002 * 2.0 / half_base)
    assert net["per_model"]["lidar"] == pytest.approx(1.0 - (4 * local + 2 * 0.002 * 2.0) / half_base)
    assert net["average"] == pytest.approx((net["per_model"]["camera"] + net["per_model"]["lidar"]) / 2)
    summary = ledger.summary()
    assert summary["overhead_j"] == pytest.approx(ledger.overhead_j) and summary["net_gain"] == net
    # The per-model accounts (and the gross gain) do not move: the runtime is kept beside them.
    assert ledger.accounts["camera"].seo_j == 0.0 and ledger.gain == pytest.approx(0.5)


def test_no_cpu_power_means_net_equals_gross() -> None:
    ledger = EnergyLedger({"camera": zed(False)})
    ledger.record("camera", Decision.GATE)
    ledger.record("camera", Decision.COMPUTE)
    ledger.record_runtime(0.01, 0.005)
    assert ledger.net_gain == pytest.approx(ledger.gain) and ledger.overhead_j == 0.0
    ledger.record_runtime(0.001, 0.5)  # the baseline's part never exceeds the whole
    assert ledger.runtime.baseline_cpu_s == pytest.approx(0.006)


def test_phase_timer_charges_every_moment_to_one_phase() -> None:
    from seod.phases import PHASES, PhaseTimer, format_phases

    now = [0.0]
    timer = PhaseTimer(cpu=lambda: now[0] / 2, wall=lambda: now[0])
    timer.start()
    for phase, dt in (("sense", 0.001), ("control", 0.002), ("schedule", 0.0005), ("expiration", 0.003)):
        now[0] += dt
        timer.lap(phase)
    assert timer.cpu_of(("control", "expiration")) == pytest.approx(0.0025)
    tick = timer.finish()
    assert tick["expiration"] == pytest.approx(3.0) and sum(tick.values()) == pytest.approx(6.5)
    assert set(tick) == set(PHASES) and timer.cpu_s["sense"] == 0.0  # reset for the next tick
    summary = timer.summary()
    assert summary["control"]["cpu_s"] == pytest.approx(0.001) and summary["control"]["wall_max_ms"] == pytest.approx(2.0)
    assert format_phases(tick).startswith("expiration 3.00, control 2.00, sense 1.00")
