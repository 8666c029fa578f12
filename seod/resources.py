"""Where seod's shipped files are: configs, platform profiles, sensor sheets, scenarios, the DBC, Zenoh
configs, the ONNX models and the expiration tables.

Found with `importlib.resources` in the packages `seod.share.config` and `seod.share.models` (the
repository's `config/` and `models/`), so a checkout (editable install) and an installed wheel see the
same files, whatever the current directory. A user's own files are paths of the user's: nothing here
resolves a user path. The data must be installed as files (pip does; a zipped install is refused).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

CONFIG_PACKAGE = "seod.share.config"
MODELS_PACKAGE = "seod.share.models"


def _directory(package: str) -> Path:
    root = files(package)
    if not isinstance(root, Path):  # a zip import: configs resolve relative paths on the file system
        raise RuntimeError(f"{package} is not installed as files ({root!r}); reinstall seod with pip")
    return root


def config_dir() -> Path:
    """The shipped configuration directory (default.yaml, inprocess.yaml, platforms/, scenarios/, …)."""
    return _directory(CONFIG_PACKAGE)


def models_dir() -> Path:
    """The shipped models directory (*.onnx with their cards, luts/)."""
    return _directory(MODELS_PACKAGE)


def default_config() -> Path:
    """The embedded default vehicle config (the SEO.md §9 setup)."""
    return config_dir() / "default.yaml"


def shipped_config(name: str) -> Path:
    """A shipped config by file name (`inprocess.yaml`, `vcan.yaml`)."""
    return config_dir() / name


SHIPPED = "shipped:"


def shipped_configs() -> list[str]:
    """The names `shipped:NAME` accepts for a vehicle config (`default.yaml`, `inprocess.yaml`, …)."""
    root = config_dir()
    names = [p.name for p in root.glob("*.yaml") if p.name not in ("fleet.yaml", "sensors.yaml")]
    return sorted(names) + sorted(f"site/{p.name}" for p in (root / "site").glob("*.yaml"))


def resolve_shipped(name: str) -> Path:
    """`shipped:inprocess.yaml` (or `shipped:config/…`, `shipped:models/…`, what a recording's meta.yaml
    writes) → the installed file; FileNotFoundError naming what exists."""
    rest = name.removeprefix(SHIPPED)
    root = config_dir()
    for prefix, directory in (("config/", config_dir()), ("models/", models_dir())):
        if rest.startswith(prefix):
            rest, root = rest.removeprefix(prefix), directory
    parts = Path(rest).parts
    if not rest or Path(rest).is_absolute() or ".." in parts:
        raise FileNotFoundError(f"{name}: expected shipped:NAME, NAME one of {', '.join(shipped_configs())}")
    path = root / rest
    if not path.is_file():
        raise FileNotFoundError(f"{name}: no such shipped file (configs: {', '.join(shipped_configs())})")
    return path


def scenario_dir() -> Path:
    return config_dir() / "scenarios"


def zenoh_dir() -> Path:
    return config_dir() / "zenoh"


def dbc() -> Path:
    """The radar/actuator CAN database."""
    return config_dir() / "seod.dbc"


def model(name: str) -> Path:
    """A shipped model file (`policy.onnx`, `camera_detector.onnx`)."""
    return models_dir() / name


def lut(method: str) -> Path:
    """The shipped expiration table of `method` (path | lipschitz), as `make luts` writes it."""
    return models_dir() / "luts" / f"{method}.npz"


def portable_name(path: Path | str) -> str:
    """How a written file (a recording's meta.yaml) names an input file without a machine's paths:
    a shipped file as `shipped:<path inside config/ or models/>`, any other file by its name."""
    p = Path(path).resolve()
    for prefix, root in (("config", config_dir()), ("models", models_dir())):
        if p.is_relative_to(root.resolve()):
            return f"shipped:{prefix}/{p.relative_to(root.resolve()).as_posix()}"
    return p.name
