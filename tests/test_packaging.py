"""Shipped files are found through seod.resources (importlib.resources), from any directory; written
files name inputs without a machine's paths. The wheel itself is checked by `make wheel-check`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from seod import resources
from seod.config import ConfigError, load_config

DATA = Path(__file__).resolve().parent / "data"


def test_every_shipped_file_is_found() -> None:
    assert resources.default_config().is_file()
    assert resources.dbc().is_file()
    assert {p.stem for p in resources.scenario_dir().glob("*.yaml")} >= {
        "straight_0",
        "straight_2",
        "straight_4",
    }
    assert (resources.zenoh_dir() / "vehicle.json5").is_file()
    for name in ("policy.onnx", "camera_detector.onnx", "lidar_detector.onnx"):
        assert resources.model(name).is_file(), name
    for method in ("path", "lipschitz"):
        assert resources.lut(method).is_file(), method


def test_the_default_config_loads_from_any_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    config = load_config()
    for p in config.optimizable:
        assert p.model is not None and p.model.is_file(), p.name
    assert config.safety.lut_path.is_file()
    assert config.scenario is not None and config.scenario.is_file()


def test_a_site_config_anywhere_extends_the_shipped_default(tmp_path: Path) -> None:
    site = tmp_path / "etc" / "site.yaml"
    site.parent.mkdir()
    site.write_text("extends: default.yaml\nvehicle: ego7\n", encoding="utf-8")
    config = load_config(site)
    assert config.vehicle == "ego7"
    assert config.runtime.tau_ms == load_config().runtime.tau_ms
    # A file beside it wins over the shipped one of the same name.
    (site.parent / "default.yaml").write_text(
        resources.default_config().read_text(encoding="utf-8").replace("vehicle: ego1", "vehicle: local"),
        encoding="utf-8",
    )
    (site.parent / "base.yaml").write_text("extends: default.yaml\n", encoding="utf-8")
    with pytest.raises(ConfigError):  # the local copy's relative paths (platforms/…) do not exist here
        load_config(site.parent / "base.yaml")


def test_extending_a_missing_file_names_the_file_and_the_key(tmp_path: Path) -> None:
    site = tmp_path / "site.yaml"
    site.write_text("extends: nosuch.yaml\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_config(site)
    assert "site.yaml" in str(err.value) and "extends" in str(err.value) and "nosuch.yaml" in str(err.value)


def _strings(node: Any) -> list[str]:
    if isinstance(node, dict):
        return [s for v in node.values() for s in _strings(v)]
    if isinstance(node, list):
        return [s for v in node for s in _strings(v)]
    return [node] if isinstance(node, str) else []


def test_the_committed_recording_names_no_machine_paths() -> None:
    meta = yaml.safe_load((DATA / "drive" / "meta.yaml").read_text(encoding="utf-8"))
    paths = [s for s in _strings(meta) if s.startswith("/") or "\\" in s]
    assert paths == []
    assert meta["dbc"] == "shipped:config/seod.dbc"
    assert meta["scenario"]["file"] == "short_drive.yaml"


def test_portable_names() -> None:
    assert (
        resources.portable_name(resources.scenario_dir() / "straight_2.yaml")
        == "shipped:config/scenarios/straight_2.yaml"
    )
    assert resources.portable_name(resources.lut("path")) == "shipped:models/luts/path.npz"
    assert resources.portable_name("/somewhere/else/my_scenario.yaml") == "my_scenario.yaml"
