"""Typed configuration, loaded from YAML with errors that name the file, the key and what was expected.

Every section is a frozen dataclass (`seod.config.schema`), built from parsed YAML by the generic loader
(`seod.config.loader`: types, ranges, unknown keys); a file may extend another (`seod.config.merging`);
a loaded config is cross-checked (`seod.config.checks`). Relative paths are resolved against the
directory of the file that names them, so a config tree can be moved as a whole.
"""

from __future__ import annotations

from pathlib import Path

from seod.config.checks import check_network, check_references, check_window
from seod.config.loader import Check, ConfigError, build, load_yaml, meta, yaml_fields
from seod.config.merging import load_with_base
from seod.config.schema import (
    DEFAULT_CONFIG,
    CanConfig,
    Config,
    ControllerConfig,
    DriverRef,
    FallbackConfig,
    LutGridConfig,
    ModelPower,
    OffloadConfig,
    OnlineExpirationConfig,
    Optimization,
    PipelineConfig,
    PlatformProfile,
    RadioConfig,
    RuntimeConfig,
    SafetyConfig,
    SecurityConfig,
    SensorSheet,
    SensorSheets,
    Subset,
    TelemetryConfig,
    in_range,
    non_empty,
    non_negative,
    period_ticks,
    positive,
)

__all__ = [
    "DEFAULT_CONFIG",
    "CanConfig",
    "Check",
    "Config",
    "ConfigError",
    "ControllerConfig",
    "DriverRef",
    "FallbackConfig",
    "LutGridConfig",
    "ModelPower",
    "OffloadConfig",
    "OnlineExpirationConfig",
    "Optimization",
    "PipelineConfig",
    "PlatformProfile",
    "RadioConfig",
    "RuntimeConfig",
    "SafetyConfig",
    "SecurityConfig",
    "SensorSheet",
    "SensorSheets",
    "Subset",
    "TelemetryConfig",
    "build",
    "check_window",
    "in_range",
    "load_config",
    "load_yaml",
    "meta",
    "non_empty",
    "non_negative",
    "period_ticks",
    "positive",
    "yaml_fields",
]


def load_config(path: Path | str = DEFAULT_CONFIG) -> Config:
    """Read a vehicle config and the platform profile and sensor sheets it names; check references."""
    path = Path(path).resolve()
    config = build(Config, load_with_base(path), file=path)
    config = config.replace(
        source=path,
        platform_profile=build(PlatformProfile, load_yaml(config.platform), file=config.platform),
        sensor_sheets=build(SensorSheets, load_yaml(config.sensors), file=config.sensors),
    )
    check_references(config, path)
    check_window(config)
    check_network(config, path)
    return config
