"""`extends:` — a config file on top of another: mappings merged key by key, anything else (lists
included) replaced by the extending file, and a driver reference naming another driver replaced whole
(with its own options only); the base's relative paths stay relative to the base."""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, get_args, get_origin

from seod import resources
from seod.config.loader import ConfigError, load_yaml
from seod.config.schema import Config


def load_with_base(path: Path, depth: int = 0) -> Any:
    """YAML of `path`; with `extends: BASE.yaml`, BASE deep-merged under it. BASE is the file of that
    name beside `path`, else the shipped config of that name (so a site file anywhere can extend
    `default.yaml`).

    Mappings merge key by key; anything else (lists included) is replaced by the extending file, and so
    is a driver reference (`actuator`, `ground_truth`) that names another driver.
    """
    data = load_yaml(path)
    if not isinstance(data, dict) or "extends" not in data:
        return data
    base_name = data.pop("extends")
    if not isinstance(base_name, str) or "/" in base_name or depth > 8:
        raise ConfigError(path, "extends", "the name of a config file in the same directory", base_name)
    base = path.parent / base_name
    try:
        if not base.exists() and (resources.config_dir() / base_name).is_file():
            base = resources.config_dir() / base_name
        found = base.is_file()
    except (OSError, ValueError):  # found by make fuzz: a name too long for the file system (errno 36)
        raise ConfigError(path, "extends", "a file name the file system accepts", base_name) from None
    if not found:
        raise ConfigError(
            path, "extends", f"a config file beside it or a shipped one ({resources.config_dir()})", base_name
        )
    base_data = load_with_base(base, depth + 1)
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
        if "driver" in override and override["driver"] != base.get("driver"):
            return override  # another driver: the base's driver_options are not options of this one
        return {**base, **{k: _merge(base.get(k), v) for k, v in override.items()}}
    return override
