"""Typed configuration, loaded from YAML with errors that name the file, the key and what was expected.

Every section is a frozen dataclass; `build()` turns parsed YAML into it, checking types, ranges
(`meta(check=...)`) and unknown keys. Relative paths are resolved against the directory of the file
that names them, so a config tree can be moved as a whole.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

import yaml

from seod import resources
from seod.names import name_problem

T = TypeVar("T")

DEFAULT_CONFIG = resources.default_config()


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, out of range or unknown."""

    def __init__(self, file: Path | str, key: str, expected: str, got: Any = dataclasses.MISSING) -> None:
        self.file = str(file)
        self.key = key or "<top level>"
        self.expected = expected
        tail = "" if got is dataclasses.MISSING else f", got {_show(got)}"
        super().__init__(f"{self.file}: {self.key}: expected {expected}{tail}")


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# --- range checks attached to fields: each returns None when fine, else what was expected -------------

Check = Callable[[Any], "str | None"]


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


def meta(*, check: Check | None = None, doc: str = "") -> dict[str, Any]:
    """Field metadata: a range check and a one-line description."""
    return {"check": check, "doc": doc}


# --- the generic builder ------------------------------------------------------------------------------


def load_yaml(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(path, "", "a readable YAML file", exc.strerror) from None
    except UnicodeDecodeError as exc:  # found by make fuzz: a traceback, not a config error
        raise ConfigError(path, "", "UTF-8 text", f"a byte that is not UTF-8 at offset {exc.start}") from None
    try:
        return yaml.safe_load(text)
    except RecursionError:  # found by make fuzz: YAML nested thousands deep
        raise ConfigError(path, "", "valid YAML", "nesting too deep") from None
    except ValueError as exc:  # an integer of more than 4300 digits (int_max_str_digits)
        raise ConfigError(path, "", "valid YAML", str(exc)[:100]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "?"
        raise ConfigError(
            path, f"<syntax at {where}>", "valid YAML", getattr(exc, "problem", str(exc))
        ) from None


def build(cls: type[T], data: Any, *, file: Path, key: str = "") -> T:
    """Build dataclass `cls` from parsed YAML `data`; `key` is the path of `data` inside `file`."""
    return typing.cast(T, _convert(cls, data, file, key))


def _join(key: str, name: str | int) -> str:
    if isinstance(name, int):
        return f"{key}[{name}]"
    return f"{key}.{name}" if key else name


def _type_name(tp: Any) -> str:
    if tp is type(None):
        return "null"
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin is list or origin is tuple:
        return f"a list of {_type_name(get_args(tp)[0])}"
    if origin is dict:
        return f"a mapping of {_type_name(get_args(tp)[1])}"
    if dataclasses.is_dataclass(tp):
        return f"a mapping ({getattr(tp, '__name__', tp)})"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false", Path: "a path"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _convert(tp: Any, value: Any, file: Path, key: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _build_dataclass(tp, value, file, key)
    if origin in (types.UnionType, typing.Union):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(option, value, file, key)
            except ConfigError:
                if len([o for o in options if o is not type(None)]) == 1:
                    raise
        raise ConfigError(file, key, _type_name(tp), value)
    if origin is Literal:
        if value in get_args(tp):
            return value
        raise ConfigError(file, key, _type_name(tp), value)
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(file, key, _type_name(tp), value)
        items = [_convert(get_args(tp)[0], v, file, _join(key, i)) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(file, key, _type_name(tp), value)
        value_type = get_args(tp)[1]
        out: dict[str, Any] = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(file, _join(key, str(k)), "a string key", k)
            out[k] = _convert(value_type, v, file, _join(key, k))
        return out
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(file, key, "true or false", value)
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(file, key, "an integer", value)
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            try:
                number = float(value)
            except OverflowError:  # found by make fuzz: an integer beyond a float's range
                raise ConfigError(file, key, "a number in a float's range", "an integer too large") from None
            if math.isnan(number):
                raise ConfigError(file, key, "a number", value)
            return number
        raise ConfigError(file, key, "a number", value)
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(file, key, "a string", value)
    if tp is Path:
        if isinstance(value, str) and value:
            path = Path(value).expanduser()
            return path if path.is_absolute() else (file.parent / path).resolve()
        raise ConfigError(file, key, "a path", value)
    raise TypeError(f"config type {tp!r} is not supported")  # a programming error, not a user's


def _build_dataclass(cls: type, value: Any, file: Path, key: str) -> Any:
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise ConfigError(file, key, _type_name(cls), value)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(value) - set(fields), key=str)
    if unknown:
        raise ConfigError(
            file, _join(key, str(unknown[0])), "one of the keys " + ", ".join(fields), "an unknown key"
        )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        sub = _join(key, name)
        if name not in value:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(file, sub, f"{_type_name(hints[name])} (the key is missing)")
            continue
        converted = _convert(hints[name], value[name], file, sub)
        check: Check | None = f.metadata.get("check")
        if check is not None and converted is not None:
            problem = check(converted)
            if problem is not None:
                raise ConfigError(file, sub, problem, value[name])
        kwargs[name] = converted
    return cls(**kwargs)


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
    cpu_power_w: float = field(
        default=0.0,
        metadata=meta(check=non_negative, doc="power of one busy CPU core: the runtime's own work is charged at it"),
    )
    cpu_power_source: str = ""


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
class OnlineExpirationConfig:
    """The on-line expiration (`safety.expiration: online`, seod.safety.online): φ per window by the
    certified walk, the table where its budget runs out."""

    budget_steps: int = field(default=2400, metadata=meta(check=positive, doc="walk steps per window start"))
    budget_ms: float = field(
        default=2.0, metadata=meta(check=non_negative, doc="wall time per window start, real clock (0: none)")
    )
    min_step_m: float = field(default=0.0005, metadata=meta(check=positive, doc="smallest certified step"))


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
    expiration: Literal["table", "online"] = field(
        default="table", metadata=meta(doc="Δmax from the table T, or computed on-line (T as its fallback)")
    )
    online: OnlineExpirationConfig = field(default_factory=OnlineExpirationConfig)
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
        default="virtual", metadata=meta(doc="socketcan (Linux), virtual (in-process), remote (python-can-remote hub)")
    )
    channel: str = field(
        default="seod", metadata=meta(doc="vcan0 / a virtual channel name / ws://127.0.0.1:PORT/ for remote")
    )
    dbc: Path | None = field(default=None, metadata=meta(doc="default: config/seod.dbc"))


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
    source: Path = field(default=Path("<memory>"), init=False, compare=False)
    platform_profile: PlatformProfile = field(init=False, compare=False, repr=False)
    sensor_sheets: SensorSheets = field(init=False, compare=False, repr=False)

    def replace(self, **changes: Any) -> Config:
        """A copy with `changes` (e.g. for an experiment's variant); derived fields carry over."""
        copy = dataclasses.replace(self, **changes)
        for name in ("source", "platform_profile", "sensor_sheets"):
            _set(copy, name, getattr(self, name))
        return copy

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


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)  # frozen dataclass: fill the derived fields once, at load


def load_config(path: Path | str = DEFAULT_CONFIG) -> Config:
    """Read a vehicle config and the platform profile and sensor sheets it names; check references."""
    path = Path(path).resolve()
    config = build(Config, _load_with_base(path), file=path)
    _set(config, "source", path)
    platform = build(PlatformProfile, load_yaml(config.platform), file=config.platform)
    sheets = build(SensorSheets, load_yaml(config.sensors), file=config.sensors)
    _set(config, "platform_profile", platform)
    _set(config, "sensor_sheets", sheets)
    _check_references(config, path)
    check_window(config)
    _check_network(config, path)
    return config


def check_window(config: Config) -> None:
    """Refuse a cap on δmax longer than the table certifies: max_window·τ ≤ horizon_m / v_max (the
    least Δmax T gives a state it certified safe over its whole horizon, `certified_window_s`)."""
    rt, safety = config.runtime, config.safety
    certified = safety.horizon_m / safety.v_max_mps
    try:
        too_long = rt.max_window * rt.tau_s > certified * (1.0 + 1e-12)
    except OverflowError:  # an integer beyond a float's range (found by make fuzz)
        too_long = True
    if too_long:
        raise ConfigError(
            config.source,
            "runtime.max_window",
            f"at most {math.floor(certified / rt.tau_s + 1e-9)} ticks of τ = {rt.tau_ms:g} ms: the table "
            f"certifies Δmax up to safety.horizon_m / safety.v_max_mps = {certified:g} s",
            rt.max_window,
        )


def _load_with_base(path: Path, depth: int = 0) -> Any:
    """YAML of `path`; with `extends: BASE.yaml`, BASE deep-merged under it. BASE is the file of that
    name beside `path`, else the shipped config of that name (so a site file anywhere can extend
    `default.yaml`).

    Mappings merge key by key; anything else (lists included) is replaced by the extending file.
    """
    data = load_yaml(path)
    if not isinstance(data, dict) or "extends" not in data:
        return data
    base_name = data.pop("extends")
    if not isinstance(base_name, str) or "/" in base_name or depth > 8:
        raise ConfigError(path, "extends", "the name of a config file in the same directory", base_name)
    base = path.parent / base_name
    if not base.exists() and (resources.config_dir() / base_name).is_file():
        base = resources.config_dir() / base_name
    if not base.is_file():
        raise ConfigError(
            path, "extends", f"a config file beside it or a shipped one ({resources.config_dir()})", base_name
        )
    base_data = _load_with_base(base, depth + 1)
    if base.parent.resolve() != path.parent.resolve():  # the base's relative paths stay the base's
        base_data = _anchor_paths(Config, base_data, base.parent)
    return _merge(base_data, data)


def _anchor_paths(tp: Any, value: Any, directory: Path) -> Any:
    """`value` (raw YAML of type `tp`) with its relative path values made absolute against `directory`."""
    origin = get_origin(tp)
    if tp is Path:
        if isinstance(value, str) and value and not Path(value).expanduser().is_absolute():
            return str((directory / value).resolve())
        return value
    if origin in (types.UnionType, typing.Union):
        for option in get_args(tp):
            if option is Path or dataclasses.is_dataclass(option) or get_origin(option) in (list, tuple):
                value = _anchor_paths(option, value, directory)
        return value
    if origin in (list, tuple) and isinstance(value, list):
        return [_anchor_paths(get_args(tp)[0], v, directory) for v in value]
    if dataclasses.is_dataclass(tp) and isinstance(tp, type) and isinstance(value, dict):
        hints = typing.get_type_hints(tp)
        return {k: _anchor_paths(hints[k], v, directory) if k in hints else v for k, v in value.items()}
    return value


def _merge(base: Any, override: Any) -> Any:
    if isinstance(base, dict) and isinstance(override, dict):
        return {**base, **{k: _merge(base.get(k), v) for k, v in override.items()}}
    return override


def _check_references(config: Config, path: Path) -> None:
    seen: set[str] = set()
    for i, p in enumerate(config.pipelines):
        key = f"pipelines[{i}]"
        if p.name in seen:
            raise ConfigError(path, f"{key}.name", "a pipeline name used once", p.name)
        seen.add(p.name)
        if p.sensor not in config.sensor_sheets.sensors:
            raise ConfigError(
                path,
                f"{key}.sensor",
                f"a sensor of {config.sensors.name}: {', '.join(config.sensor_sheets.sensors)}",
                p.sensor,
            )
        if p.model is not None and p.power_entry not in config.platform_profile.models:
            raise ConfigError(
                path,
                f"{key}.power",
                f"a model entry of {config.platform.name}: {', '.join(config.platform_profile.models)}",
                p.power_entry,
            )
        if p.subset == "critical" and p.optimization != "none":
            raise ConfigError(path, f"{key}.optimization", "'none' for a critical pipeline", p.optimization)
        if p.optimization != "none" and p.model is None:
            raise ConfigError(path, f"{key}.model", f"a model file for optimization {p.optimization!r}")


def _check_network(config: Config, path: Path) -> None:
    """Endpoints parsed at load (seod.endpoints): loopback IP literals only, nothing string-matched."""
    from seod.endpoints import EndpointError, parse_hub_url, require_loopback

    if config.can.interface == "remote":
        try:
            parse_hub_url(config.can.channel)
        except EndpointError as exc:
            raise ConfigError(path, "can.channel", "ws://127.0.0.1:PORT/ (a loopback IP literal)", str(exc)) from None
    refs = [(f"pipelines[{i}]", p.driver_options) for i, p in enumerate(config.pipelines)]
    if config.ground_truth is not None:
        refs.append(("ground_truth", config.ground_truth.driver_options))
    for key, options in refs:
        connect = options.get("connect")
        if connect is not None and not isinstance(connect, (str, list)):  # found by make fuzz
            raise ConfigError(path, f"{key}.driver_options.connect", "an endpoint or a list of endpoints", connect)
        for endpoint in [connect] if isinstance(connect, str) else (connect or []):
            try:
                require_loopback(endpoint)
            except EndpointError as exc:
                raise ConfigError(
                    path, f"{key}.driver_options.connect", "a loopback endpoint such as tls/127.0.0.1:7450", str(exc)
                ) from None

