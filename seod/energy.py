"""Energy models of SEO.md §6 and the ledger that charges each decision, next to the baseline.

Baseline ("local"): every model runs at each of its sample ticks, sensor on. All values in SI units
(seconds, watts, joules, bits per second).

- local inference:  E_N = T_N·P_N
- model gating:     a gated sample costs 0 compute energy
- sensor gating:    E_Ω = p·P_mech (gated),  E_N = p·(P_mech + P_meas) + T_N·P_N (computed)
- offloading:       E = E_tx + 𝟙[fallback]·T_N·P_N,  E_tx = (bits/φ)·(α·φ + β) per direction

Sensor energy is charged (in both the baseline and SEO) only for models whose Ω is sensor gating —
for the others it is the same on both sides and would only dilute the gain.

Runtime overhead (SEO.md §6, beyond the original): the CPU time of seod's own work — the loop thread
outside inference, and seod's other threads — at the platform profile's `cpu_power_w`. Both sides pay
it: the baseline for what it runs too (drivers, x, π and Ψ, actuation, telemetry), SEO for all of it
(plus the window logic, Δmax and the offload client). It is kept beside the detectors' accounts (the
per-model `seo_j` and the gross gain stay what they were, deterministic), and the **net gain** counts
it: 1 − (detectors + radio + runtime)/(baseline detectors + baseline runtime), combined and per model
(each model carrying a share of the runtime proportional to its baseline energy).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from seod.config import Config, PipelineConfig, RadioConfig
from seod.scheduler import Decision


@dataclass(frozen=True)
class ModelEnergy:
    """Power figures of one pipeline: its model on the platform and its sensor's data sheet."""

    inference_s: float  # T_N
    power_w: float  # P_N
    period_s: float  # p_i
    p_meas_w: float = 0.0
    p_mech_w: float = 0.0
    include_sensor: bool = False

    @property
    def local_j(self) -> float:
        return self.inference_s * self.power_w

    @property
    def sensor_on_j(self) -> float:
        return self.period_s * (self.p_mech_w + self.p_meas_w) if self.include_sensor else 0.0

    @property
    def sensor_off_j(self) -> float:
        return self.period_s * self.p_mech_w if self.include_sensor else 0.0

    def baseline_sample_j(self) -> float:
        return self.sensor_on_j + self.local_j

    def sample_j(self, decision: Decision) -> float:
        """Energy of one sample under `decision` (radio energy is charged separately)."""
        if decision is Decision.IDLE:
            return 0.0
        if decision.runs_locally:
            return self.sensor_on_j + self.local_j
        if decision is Decision.SENSOR_GATE:
            return self.sensor_off_j
        return self.sensor_on_j  # GATE, OFFLOAD_START, ACCEPT_OFFLOAD: no local compute

    @classmethod
    def from_pipeline(cls, config: Config, pipeline: PipelineConfig) -> ModelEnergy:
        power = config.platform_profile.models.get(pipeline.power_entry)
        sheet = config.sensor_sheets.sensors[pipeline.sensor]
        return cls(
            inference_s=power.inference_s if power else 0.0,
            power_w=power.power_w if power else 0.0,
            period_s=pipeline.period_ms / 1000.0,
            p_meas_w=sheet.p_meas_w,
            p_mech_w=sheet.p_mech_w,
            include_sensor=pipeline.optimization == "sensor_gating",
        )


@dataclass(frozen=True)
class WifiRadio:
    """Linear Wi-Fi power model: P = α·φ + β (α in W per bit/s, β in W)."""

    alpha_up_w_per_bps: float
    alpha_down_w_per_bps: float
    beta_w: float

    @classmethod
    def from_config(cls, radio: RadioConfig) -> WifiRadio:
        per_mbps = 1e-3 / 1e6  # mW per Mbit/s → W per bit/s
        return cls(
            radio.alpha_up_mw_per_mbps * per_mbps,
            radio.alpha_down_mw_per_mbps * per_mbps,
            radio.beta_mw * 1e-3,
        )

    def uplink_power_w(self, rate_bps: float) -> float:
        return self.alpha_up_w_per_bps * rate_bps + self.beta_w

    def downlink_power_w(self, rate_bps: float) -> float:
        return self.alpha_down_w_per_bps * rate_bps + self.beta_w

    def tx_energy_j(self, bits: float, rate_bps: float) -> float:
        """E_tx = T_tx·P_up with T_tx = bits/φ."""
        return bits / rate_bps * self.uplink_power_w(rate_bps) if bits > 0 else 0.0

    def rx_energy_j(self, bits: float, rate_bps: float) -> float:
        return bits / rate_bps * self.downlink_power_w(rate_bps) if bits > 0 else 0.0


@dataclass
class ModelAccount:
    baseline_j: float = 0.0
    seo_j: float = 0.0
    compute_j: float = 0.0
    sensor_j: float = 0.0
    radio_j: float = 0.0
    decisions: Counter[str] = field(default_factory=Counter)

    @property
    def gain(self) -> float:
        return 1.0 - self.seo_j / self.baseline_j if self.baseline_j > 0 else 0.0

    def energy_j(self) -> dict[str, float]:
        """The energy fields, named without their `_j` (the summary's `energy_j.per_model.<model>`)."""
        return {
            f.name.removesuffix("_j"): getattr(self, f.name) for f in dataclasses.fields(self) if f.name.endswith("_j")
        }


@dataclass
class RuntimeAccount:
    """CPU time of seod's own work and its energy at the platform's CPU power."""

    cpu_power_w: float = 0.0
    seo_cpu_s: float = 0.0  # all of seod's work outside inference
    baseline_cpu_s: float = 0.0  # the part the baseline runs too
    ticks: int = 0

    @property
    def seo_j(self) -> float:
        return self.seo_cpu_s * self.cpu_power_w

    @property
    def baseline_j(self) -> float:
        return self.baseline_cpu_s * self.cpu_power_w


class EnergyLedger:
    """Charges each sample's decision and its baseline; radio energy per offload exchange; the
    runtime's CPU time (`record_runtime`) beside them."""

    def __init__(
        self, models: Mapping[str, ModelEnergy], radio: WifiRadio | None = None, cpu_power_w: float = 0.0
    ) -> None:
        self.models = dict(models)
        self.radio = radio
        self.accounts = {name: ModelAccount() for name in models}
        self.runtime = RuntimeAccount(cpu_power_w)

    @classmethod
    def from_config(cls, config: Config, pipelines: Iterable[PipelineConfig] | None = None) -> EnergyLedger:
        chosen = list(config.optimizable if pipelines is None else pipelines)
        return cls(
            {p.name: ModelEnergy.from_pipeline(config, p) for p in chosen},
            WifiRadio.from_config(config.radio),
            config.platform_profile.cpu_power_w,
        )

    def record(self, name: str, decision: Decision) -> float:
        """Charge one tick's decision for `name`; returns the SEO energy charged (J)."""
        if decision is Decision.IDLE:
            return 0.0
        model = self.models[name]
        account = self.accounts[name]
        charged = model.sample_j(decision)
        sensor = model.sensor_off_j if decision is Decision.SENSOR_GATE else model.sensor_on_j
        account.baseline_j += model.baseline_sample_j()
        account.seo_j += charged
        account.sensor_j += sensor
        account.compute_j += charged - sensor
        account.decisions[decision.value] += 1
        return charged

    def record_offload(
        self,
        name: str,
        tx_bits: float,
        uplink_bps: float,
        rx_bits: float = 0.0,
        downlink_bps: float | None = None,
    ) -> float:
        """Charge an offload exchange: request on the uplink, reply (if any) on the downlink."""
        if self.radio is None:
            raise ValueError("the ledger has no radio model")
        energy = self.radio.tx_energy_j(tx_bits, uplink_bps)
        if rx_bits > 0:
            energy += self.radio.rx_energy_j(rx_bits, downlink_bps or uplink_bps)
        account = self.accounts[name]
        account.seo_j += energy
        account.radio_j += energy
        return energy

    def record_runtime(self, seo_cpu_s: float, baseline_cpu_s: float) -> None:
        """Charge one tick's runtime CPU time: SEO's whole runtime work and the baseline's part of it."""
        rt = self.runtime
        rt.seo_cpu_s += max(seo_cpu_s, 0.0)
        rt.baseline_cpu_s += max(min(baseline_cpu_s, seo_cpu_s), 0.0)
        rt.ticks += 1

    @property
    def overhead_j(self) -> float:
        """SEO's runtime energy (J)."""
        return self.runtime.seo_j

    def net_gains(self) -> dict[str, Any]:
        """Net gain {per model, `average`, `combined`}: the runtime charged on both sides."""
        base_total = self.baseline_j
        rt = self.runtime
        per_model = {}
        for name, a in self.accounts.items():
            share = a.baseline_j / base_total if base_total > 0 else 0.0
            base = a.baseline_j + share * rt.baseline_j
            per_model[name] = 1.0 - (a.seo_j + share * rt.seo_j) / base if base > 0 else 0.0
        base = base_total + rt.baseline_j
        combined = 1.0 - (self.seo_j + rt.seo_j) / base if base > 0 else 0.0
        average = sum(per_model.values()) / len(per_model) if per_model else 0.0
        return {"combined": combined, "average": average, "per_model": per_model}

    @property
    def net_gain(self) -> float:
        return float(self.net_gains()["combined"])

    @property
    def baseline_j(self) -> float:
        return sum(a.baseline_j for a in self.accounts.values())

    @property
    def seo_j(self) -> float:
        return sum(a.seo_j for a in self.accounts.values())

    @property
    def gain(self) -> float:
        """Combined gain 1 − ΣE_SEO/ΣE_baseline."""
        baseline = self.baseline_j
        return 1.0 - self.seo_j / baseline if baseline > 0 else 0.0

    def summary(self) -> dict[str, Any]:
        return {
            "energy_j": {
                "baseline": self.baseline_j,
                "seo": self.seo_j,
                "per_model": {n: a.energy_j() for n, a in self.accounts.items()},
            },
            "gain": {"combined": self.gain, "per_model": {n: a.gain for n, a in self.accounts.items()}},
            "decisions": {n: dict(a.decisions) for n, a in self.accounts.items()},
            "overhead_j": self.overhead_j,
            "baseline_overhead_j": self.runtime.baseline_j,
            "runtime_cpu_s": {
                "seo": self.runtime.seo_cpu_s,
                "baseline": self.runtime.baseline_cpu_s,
                "ticks": self.runtime.ticks,
                "cpu_power_w": self.runtime.cpu_power_w,
            },
            "net_gain": self.net_gains(),
        }
