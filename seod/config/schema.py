"""The schema of a vehicle config: every section a frozen dataclass, each field typed, with its range
check and description (`meta`). `Config` is the whole; its `with_*` methods make the variants
experiments and tools run (another τ, another optimization, other driver options).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from seod import resources
from seod.config.loader import Check, meta
from seod.names import name_problem

DEFAULT_CONFIG = resources.default_config()


# --- range checks attached to fields: each returns None when fine, else what was expected -------------


def _finite(value: Any) -> bool:
    # math.isfinite(10**400) raises OverflowError (found by make fuzz): an int is finite by nature.
    return isinstance(value, int) or math.isfinite(value)


def positive(value: Any) -> str | None:
    return None if value > 0 and _finite(value) else "a finite number > 0"


def non_negative(value: Any) -> str | None:
    return None if value >= 0 and _finite(value) else "a finite number >= 0"


def in_range(low: float, high: float) -> Check:
    def check(value: Any) -> str | None:
        return None if low <= value <= high else f"a number in [{low}, {high}]"

    return check


def non_empty(value: Any) -> str | None:
    return None if len(value) > 0 else "a non-empty list"


# --- the sections ---------------------------------------------------------------------------------------

Subset = Literal["critical", "optimizable"]
Optimization = Literal["none", "gating", "sensor_gating", "offload"]


@dataclass(frozen=True)
class RuntimeConfig:
    tau_ms: float = field(default=20.0, metadata=meta(check=positive, doc="base period τ"))
    max_window: int = field(default=50, metadata=meta(check=non_negative, doc="cap on δmax, in ticks"))
    stale_after_ms: float = field(
        default=100.0, metadata=meta(check=positive, doc="critical state freshness")
    )

    @property
    def tau_s(self) -> float:
        return self.tau_ms / 1000.0


@dataclass(frozen=True)
class PipelineConfig:
    """One sensor pipeline: a sensor, its driver and (optionally) the neural model fed by it."""

    name: str
    subset: Subset
    period_ms: float = field(metadata=meta(check=positive))
    sensor: str = field(metadata=meta(doc="entry in the sensor data sheets"))
    driver: str = field(metadata=meta(doc="name in the driver registry"))
    model: Path | None = None
    optimization: Optimization = "none"
    power: str | None = field(default=None, metadata=meta(doc="platform profile entry; default: name"))
    phase_ticks: int = field(default=0, metadata=meta(check=non_negative))
    driver_options: dict[str, Any] = field(default_factory=dict)

    @property
    def power_entry(self) -> str:
        return self.power or self.name


@dataclass(frozen=True)
class ModelPower:
    inference_s: float = field(metadata=meta(check=positive, doc="T_N"))
    power_w: float = field(metadata=meta(check=non_negative, doc="P_N"))
    description: str = ""


@dataclass(frozen=True)
class PlatformProfile:
    name: str
    models: dict[str, ModelPower]
    description: str = ""


@dataclass(frozen=True)
class SensorSheet:
    p_meas_w: float = field(metadata=meta(check=non_negative, doc="P_meas"))
    p_mech_w: float = field(metadata=meta(check=non_negative, doc="P_mech"))
    description: str = ""


@dataclass(frozen=True)
class SensorSheets:
    sensors: dict[str, SensorSheet]


@dataclass(frozen=True)
class RadioConfig:
    """Wi-Fi radio power model, linear in rate (SEO.md §6)."""

    alpha_up_mw_per_mbps: float = field(default=283.17, metadata=meta(check=non_negative))
    alpha_down_mw_per_mbps: float = field(default=137.01, metadata=meta(check=non_negative))
    beta_mw: float = field(default=132.86, metadata=meta(check=non_negative))


def _positive_list(value: Any) -> str | None:
    ok = len(value) > 0 and all(v > 0 and math.isfinite(v) for v in value)
    return None if ok else "a non-empty list of finite numbers > 0"


@dataclass(frozen=True)
class LutGridConfig:
    """Cells of the expiration table T over (r − r_min(ξ), |ξ|, β) (SEO.md §4). Owned by seod.safety."""

    offset_step_m: float = field(default=0.25, metadata=meta(check=positive))
    xi_cells: int = field(default=90, metadata=meta(check=positive, doc="cells over |ξ| ∈ [0, π]"))
    beta_cells: int = field(default=48, metadata=meta(check=positive, doc="cells over [−β_max, β_max]"))
    refine: int = field(default=2, metadata=meta(check=positive, doc="sub-grid steps per cell and axis"))
    min_step_m: float = field(default=0.002, metadata=meta(check=positive, doc="smallest certified step"))


@dataclass(frozen=True)
class FallbackConfig:
    """The braking fallback of the filtered control (seod.safety.road): a steering is applied only if
    the car can still straighten up on the road after it; otherwise it brakes. Road and body: the vehicle's."""

    enabled: bool = field(default=True, metadata=meta(doc="false: Ψ alone, the road is not checked"))
    road_half_width_m: float = field(default=5.25, metadata=meta(check=positive, doc="centre line to edge"))
    body_length_m: float = field(default=4.6, metadata=meta(check=positive))
    body_width_m: float = field(default=1.8, metadata=meta(check=positive))
    edge_margin_m: float = field(default=0.4, metadata=meta(check=non_negative, doc="kept to the road edge"))
    heading_margin_rad: float = field(
        default=0.1, metadata=meta(check=non_negative, doc="uncertainty of the heading relative to the road")
    )


@dataclass(frozen=True)
class SafetyConfig:
    """Safety filter Ψ and expiration table T (SEO.md §3–§4). Owned by seod.safety."""

    sigma: float = field(default=0.48, metadata=meta(check=in_range(0.0, 1.0)))
    r_bar_m: float = field(default=4.0, metadata=meta(check=positive, doc="safety radius r̄"))
    l_r_m: float = field(default=2.0, metadata=meta(check=positive))
    delta_f_max_rad: float = field(default=math.pi / 4, metadata=meta(check=in_range(0.0, math.pi / 2)))
    v_max_mps: float = field(default=20.0, metadata=meta(check=positive))
    a_max_mps2: float = field(default=3.0, metadata=meta(check=non_negative))
    filtered: bool = field(default=True, metadata=meta(doc="Ψ active; false passes u through"))
    method: Literal["path", "lipschitz"] = "path"
    lut: Path | None = field(default=None, metadata=meta(doc="table file; default: the shipped one"))
    bands_m: tuple[float, ...] = field(
        default=(1.0, 2.0, 4.0, 6.0, 8.0, 16.0),
        metadata=meta(check=_positive_list, doc="offset bands above r_min; Δmax = 0 below the first"),
    )
    horizon_m: float = field(
        default=50.0, metadata=meta(check=positive, doc="arc length checked; beyond it Δmax = inf")
    )
    margin_m: float = field(default=0.05, metadata=meta(check=non_negative, doc="ε subtracted per cell"))
    grid: LutGridConfig = field(default_factory=LutGridConfig)
    range_margin_m: float = field(
        default=0.3, metadata=meta(check=non_negative, doc="radar range uncertainty: Ψ and T see obstacles this much closer")
    )
    memory_s: float = field(
        default=2.0, metadata=meta(check=non_negative, doc="keep radar objects this long after their last detection")
    )
    fallback: FallbackConfig = field(default_factory=FallbackConfig)

    @property
    def lut_path(self) -> Path:
        """The table file: `lut` if set, else the shipped table for `method` (models/luts/)."""
        return self.lut if self.lut is not None else resources.lut(self.method)


@dataclass(frozen=True)
class CanConfig:
    """The CAN bus carrying radar object frames in and actuator commands out (SEO.md §8)."""

    interface: Literal["socketcan", "virtual", "remote"] = field(
        default="virtual", metadata=meta(doc="socketcan (Linux), virtual (in-process), remote (seod's CAN hub)")
    )
    channel: str = field(
        default="seod",
        metadata=meta(doc="vcan0 / a virtual channel name / remote: unix or tcp/127.0.0.1:PORT (0: any) for the hub"),
    )
    dbc: Path | None = field(default=None, metadata=meta(doc="default: config/seod.dbc"))
    secoc: bool = field(
        default=False, metadata=meta(doc="authenticate the actuator command and the radar frames (SecOC on CAN FD)")
    )
    secoc_keys: Path | None = field(
        default=None, metadata=meta(doc="SecOC pair keys (seo-pki secoc); default: the PKI directory's secoc/")
    )
    secoc_max_delay_ms: float = field(
        default=100.0, metadata=meta(check=positive, doc="an authenticated frame older than this is refused as stale")
    )


@dataclass(frozen=True)
class DriverRef:
    """A driver that is not a sensor pipeline: the actuator sink, the plant's ground truth."""

    driver: str = field(metadata=meta(doc="name in the driver registry"))
    driver_options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TelemetryConfig:
    """Rerun recording of the run (seod.adapters.telemetry)."""

    rrd: Path | None = field(default=None, metadata=meta(doc="default .rrd file; --rrd overrides"))


@dataclass(frozen=True)
class OffloadConfig:
    """Offloading to seo-edge over Zenoh (SEO.md §7). Owned by seod.offload."""

    zenoh: Path | None = field(default=None, metadata=meta(doc="Zenoh JSON5 config of the vehicle session"))
    connect: list[str] | None = field(
        default=None,
        metadata=meta(doc="the edge endpoints the vehicle dials (default: the Zenoh file's); beyond loopback "
        "only those listed in security.remote_endpoints"),
    )
    edge_zenoh: Path = field(
        default=resources.zenoh_dir() / "edge.json5", metadata=meta(doc="seo-edge's Zenoh config")
    )
    key_prefix: str = field(default="seo", metadata=meta(check=name_problem, doc="first key chunk"))
    encoding: Literal["raw", "zlib"] = "zlib"
    channel: Literal["emulated", "measured"] = "emulated"
    rayleigh_scale_mbps: float = field(default=20.0, metadata=meta(check=positive))
    seed: int = 0
    zlib_level: int = field(default=1, metadata=meta(check=in_range(0, 9), doc="1: fastest"))
    estimate_window: int = field(default=8, metadata=meta(check=positive, doc="samples in δ̂'s averages"))
    margin_ms: float = field(default=2.0, metadata=meta(check=non_negative, doc="added to δ̂"))
    retry_after_ms: float = field(
        default=1000.0, metadata=meta(check=non_negative, doc="back-off after a failed offload")
    )
    late_grace_ms: float = field(
        default=20.0, metadata=meta(check=non_negative, doc="query open past the deadline: late replies counted")
    )
    edge_id: str = field(
        default="edge0", metadata=meta(check=name_problem, doc="seo-edge instance whose health key is queried")
    )
    discovery: Literal["static", "liveliness"] = field(
        default="static",
        metadata=meta(
            doc="static: the one edge the session reaches (plain key); liveliness: every edge whose token "
            "is alive, each request addressed to the one expected to answer soonest (a fleet)"
        ),
    )
    health_period_ms: float = field(
        default=250.0, metadata=meta(check=positive, doc="liveliness discovery: how often edges' load is polled")
    )


@dataclass(frozen=True)
class SecurityConfig:
    """Mutual TLS and access control of every Zenoh link (seod.pki, seod.roster, seod.offload.session)."""

    pki: Path = field(
        default=Path("out") / "pki",
        metadata=meta(doc="CA + NAME.pem/NAME.key (default: out/pki in the current directory); $SEOD_PKI overrides"),
    )
    roster: Path = field(
        default=resources.config_dir() / "fleet.yaml", metadata=meta(doc="fleet roster; $SEOD_ROSTER overrides")
    )
    remote_endpoints: list[str] = field(
        default_factory=list,
        metadata=meta(doc="opt-in: endpoints beyond loopback this node may dial or listen on, each "
        "tls/IP:PORT (an edge beside the road); empty in every shipped config"),
    )


@dataclass(frozen=True)
class ControllerConfig:
    """The main controller π (seod.controller): classical law or its behaviour-cloned ONNX policy."""

    kind: Literal["classical", "neural"] = "classical"
    model: Path | None = field(default=None, metadata=meta(doc="neural policy; default: models/policy.onnx"))
    target_speed_mps: float = field(default=11.1, metadata=meta(check=positive, doc="40 km/h"))
    speed_gain: float = field(default=0.5, metadata=meta(check=non_negative, doc="accel command per m/s"))
    heading_gain: float = field(default=2.0, metadata=meta(check=positive, doc="steering per rad"))
    max_steering_rad: float = field(default=0.5, metadata=meta(check=in_range(0.0, math.pi / 2)))
    preview_time_s: float = field(default=0.8, metadata=meta(check=positive))
    min_preview_m: float = field(default=6.0, metadata=meta(check=positive))
    half_width_m: float = field(default=3.9, metadata=meta(check=positive, doc="usable lateral range"))
    profile_bins: int = field(default=29, metadata=meta(check=positive, doc="lateral occupancy bins"))
    clearance_m: float = field(default=4.5, metadata=meta(check=positive, doc="obstacle blocks ± this"))
    lookahead_m: float = field(default=40.0, metadata=meta(check=positive))
    block_weight: float = field(default=4.0, metadata=meta(check=non_negative))
    centre_weight: float = field(default=0.3, metadata=meta(check=non_negative))
    stay_weight: float = field(default=0.1, metadata=meta(check=non_negative, doc="< centre_weight"))
    path_weight: float = field(default=0.0, metadata=meta(check=non_negative, doc="classical only; off"))
    presence_threshold: float = field(default=0.5, metadata=meta(check=in_range(0.0, 1.0)))
    use_radar: bool = field(default=True, metadata=meta(doc="also avoid the radar's objects"))


@dataclass(frozen=True)
class Config:
    """The whole configuration of one vehicle; `source` is the file it was read from."""

    vehicle: str = field(metadata=meta(check=name_problem, doc="vehicle id: key chunk and certificate CN"))
    pipelines: list[PipelineConfig] = field(metadata=meta(check=non_empty))
    platform: Path
    sensors: Path
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    radio: RadioConfig = field(default_factory=RadioConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    can: CanConfig = field(default_factory=CanConfig)
    offload: OffloadConfig = field(default_factory=OffloadConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    scenario: Path | None = field(default=None, metadata=meta(doc="scenario file for the simulator"))
    actuator: DriverRef = field(default_factory=lambda: DriverRef("sim_actuator"))
    ground_truth: DriverRef | None = field(
        default=None, metadata=meta(doc="plant status (collisions, end of road); none on a real vehicle")
    )
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    security: SecurityConfig = field(default_factory=SecurityConfig)
    # Derived at load (seod.config.load_config), never read from YAML: the file, and what it names.
    source: Path = field(default=Path("<memory>"), compare=False, metadata=meta(derived=True))
    platform_profile: PlatformProfile = field(
        default_factory=lambda: PlatformProfile("", {}), compare=False, repr=False, metadata=meta(derived=True)
    )
    sensor_sheets: SensorSheets = field(
        default_factory=lambda: SensorSheets({}), compare=False, repr=False, metadata=meta(derived=True)
    )

    def replace(self, **changes: Any) -> Config:
        """A copy with `changes` (e.g. for an experiment's variant); derived fields carry over."""
        return dataclasses.replace(self, **changes)

    def with_tau(self, tau_ms: float, *, scale_periods: bool = False) -> Config:
        """τ = `tau_ms`; with `scale_periods` every pipeline's period scales with it (p = k·τ stays k·τ)."""
        scale = tau_ms / self.runtime.tau_ms
        pipelines = (
            [dataclasses.replace(p, period_ms=p.period_ms * scale) for p in self.pipelines]
            if scale_periods
            else self.pipelines
        )
        return self.replace(runtime=dataclasses.replace(self.runtime, tau_ms=tau_ms), pipelines=pipelines)

    def with_optimization(self, optimization: Optimization) -> Config:
        """Every optimizable pipeline (Λ') under `optimization`; the critical ones unchanged."""
        return self.replace(
            pipelines=[
                dataclasses.replace(p, optimization=optimization) if p.subset == "optimizable" else p
                for p in self.pipelines
            ]
        )

    def with_driver_options(self, options: Mapping[str, Any], *, pipelines: Collection[str] | None = None) -> Config:
        """`options` merged into the driver options of the pipelines named (default: every pipeline)."""
        return self.replace(
            pipelines=[
                dataclasses.replace(p, driver_options={**p.driver_options, **options})
                if pipelines is None or p.name in pipelines
                else p
                for p in self.pipelines
            ]
        )

    def pipeline(self, name: str) -> PipelineConfig:
        for p in self.pipelines:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def optimizable(self) -> list[PipelineConfig]:
        return [p for p in self.pipelines if p.subset == "optimizable"]

    @property
    def critical(self) -> list[PipelineConfig]:
        return [p for p in self.pipelines if p.subset == "critical"]

    def period_ticks(self, pipeline: PipelineConfig) -> int:
        """δ_i = p_i/τ if p_i is a multiple of τ, else ⌊p_i/τ⌋ + 1 (SEO.md §2)."""
        return period_ticks(pipeline.period_ms, self.runtime.tau_ms)


def period_ticks(period_ms: float, tau_ms: float) -> int:
    ratio = period_ms / tau_ms
    nearest = round(ratio)
    # Periods are written in ms; tolerate float noise so 40/20 is exactly 2.
    if nearest >= 1 and abs(ratio - nearest) < 1e-9:
        return int(nearest)
    return math.floor(ratio) + 1


