"""Config loading: the shipped files load; every error names the file, the key and what was expected."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from seod.config import DEFAULT_CONFIG, ConfigError, load_config, period_ticks


def test_default_config_loads_with_its_platform_and_sensor_sheets() -> None:
    config = load_config()
    assert config.runtime.tau_ms == 20
    assert [p.name for p in config.optimizable] == ["camera", "lidar"]
    assert [config.period_ticks(p) for p in config.optimizable] == [1, 2]
    assert config.platform_profile.models["camera"].inference_s == pytest.approx(0.016211)
    assert config.sensor_sheets.sensors["velodyne_hdl32e"].p_mech_w == pytest.approx(2.4)


def test_period_ticks_rounds_up_when_not_a_multiple() -> None:
    assert period_ticks(40, 20) == 2
    assert period_ticks(50, 20) == 3
    assert period_ticks(60, 25) == 3
    assert period_ticks(10, 20) == 1


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of the shipped config tree that a test may break."""
    shutil.copytree(DEFAULT_CONFIG.parent, tmp_path / "config")
    return tmp_path / "config" / "default.yaml"


def mutate(path: Path, change: object) -> None:
    data = yaml.safe_load(path.read_text())
    change(data)  # type: ignore[operator]
    path.write_text(yaml.safe_dump(data))


def error_of(path: Path) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message, "one clear line"
    return message


def test_missing_key(tree: Path) -> None:
    mutate(tree, lambda d: d["pipelines"][1].pop("period_ms"))
    assert error_of(tree) == f"{tree}: pipelines[1].period_ms: expected a number (the key is missing)"


def test_wrong_type(tree: Path) -> None:
    mutate(tree, lambda d: d["runtime"].update(tau_ms="fast"))
    assert error_of(tree) == f"{tree}: runtime.tau_ms: expected a number, got 'fast'"


def test_unknown_key(tree: Path) -> None:
    mutate(tree, lambda d: d["pipelines"][0].update(perod_ms=20))
    message = error_of(tree)
    assert message.startswith(
        f"{tree}: pipelines[0].perod_ms: expected one of the keys name, subset, period_ms"
    )
    assert message.endswith("got 'an unknown key'")


def test_bad_period(tree: Path) -> None:
    mutate(tree, lambda d: d["pipelines"][2].update(period_ms=-40))
    assert error_of(tree) == f"{tree}: pipelines[2].period_ms: expected a finite number > 0, got -40"


def test_bad_choice(tree: Path) -> None:
    mutate(tree, lambda d: d["pipelines"][1].update(optimization="turbo"))
    message = error_of(tree)
    assert (
        "pipelines[1].optimization: expected one of 'none', 'gating', 'sensor_gating', 'offload'" in message
    )


def test_error_in_a_referenced_file_names_that_file(tree: Path) -> None:
    platform = tree.parent / "platforms" / "px2.yaml"
    mutate(platform, lambda d: d["models"]["lidar"].update(power_w=None))
    assert error_of(tree) == f"{platform}: models.lidar.power_w: expected a number, got None"


def test_unknown_sensor_reference(tree: Path) -> None:
    mutate(tree, lambda d: d["pipelines"][1].update(sensor="zed2"))
    assert "pipelines[1].sensor: expected a sensor of sensors.yaml: zed, navtech_cts350x" in error_of(tree)


def test_yaml_syntax_error_names_line(tree: Path) -> None:
    tree.write_text("vehicle: ego\npipelines: [\n")
    assert error_of(tree).startswith(f"{tree}: <syntax at line 3")


def test_missing_file(tmp_path: Path) -> None:
    assert "expected a readable YAML file" in error_of(tmp_path / "nope.yaml")


def test_extends_merges_mappings_and_replaces_lists(tree: Path) -> None:
    variant = tree.parent / "variant.yaml"
    variant.write_text("extends: default.yaml\nruntime: {tau_ms: 25}\ncan: {interface: socketcan, channel: vcan0}\n")
    config = load_config(variant)
    base = load_config(tree)
    assert config.runtime.tau_ms == 25 and config.runtime.max_window == base.runtime.max_window
    assert config.can.interface == "socketcan" and config.pipelines == base.pipelines


def test_extends_outside_the_directory_is_an_error(tree: Path) -> None:
    variant = tree.parent / "variant.yaml"
    variant.write_text("extends: ../elsewhere/default.yaml\n")
    assert "extends: expected the name of a config file in the same directory" in error_of(variant)


def test_the_derived_fields_are_not_keys_of_a_file(tree: Path) -> None:
    mutate(tree, lambda d: d.update(source="elsewhere.yaml"))
    message = error_of(tree)
    assert message.startswith(f"{tree}: source: expected one of the keys vehicle, pipelines")
    assert "platform_profile" not in message and message.endswith("got 'an unknown key'")


def test_the_variants_change_only_what_they_name() -> None:
    base = load_config()
    camera, lidar = (base.pipeline(n) for n in ("camera", "lidar"))
    slower = base.with_tau(25.0)
    assert slower.runtime.tau_ms == 25.0 and slower.pipeline("lidar").period_ms == lidar.period_ms
    assert slower.runtime.max_window == base.runtime.max_window
    scaled = base.with_tau(25.0, scale_periods=True)
    assert [scaled.period_ticks(p) for p in scaled.pipelines] == [base.period_ticks(p) for p in base.pipelines]
    assert scaled.pipeline("lidar").period_ms == pytest.approx(lidar.period_ms * 1.25)
    gated = base.with_optimization("gating")
    assert {p.name: p.optimization for p in gated.pipelines} == {
        p.name: "gating" if p.subset == "optimizable" else p.optimization for p in base.pipelines
    }
    seeded = base.with_driver_options({"seed": 7}, pipelines=["camera"])
    assert seeded.pipeline("camera").driver_options == {**camera.driver_options, "seed": 7}
    assert seeded.pipeline("lidar").driver_options == lidar.driver_options
    assert base.pipeline("camera").driver_options == camera.driver_options, "the base is not changed"
    for variant in (slower, scaled, gated, seeded):
        assert variant.source == base.source and variant.platform_profile is base.platform_profile
        assert variant.sensor_sheets is base.sensor_sheets


def test_a_driver_reference_naming_another_driver_does_not_inherit_the_bases_options() -> None:
    from seod import resources

    inprocess = load_config(resources.shipped_config("inprocess.yaml"))
    base = load_config()
    assert base.ground_truth is not None and base.ground_truth.driver_options  # zenoh_truth's connect
    assert inprocess.ground_truth is not None
    assert (inprocess.ground_truth.driver, inprocess.ground_truth.driver_options) == ("sim_truth", {})


def test_a_driver_reference_naming_the_same_driver_merges_its_options(tree: Path) -> None:
    site = tree.parent / "site.yaml"
    site.write_text("extends: default.yaml\nground_truth: {driver_options: {stale_after_ms: 500}}\n")
    truth = load_config(site).ground_truth
    assert truth is not None and truth.driver == "zenoh_truth"
    assert truth.driver_options == {"connect": "tls/127.0.0.1:7450", "stale_after_ms": 500}
