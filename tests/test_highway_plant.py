"""seo-plant and seo-record in highway-env: the same CAN frames as the simulator's plant; replay."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
pytest.importorskip("highway_env", reason="the optional extra `highway` (make test installs it)")

from seod_drivers.can_bus import open_bus
from seod_experiments.decisions import compare, read_decisions
from seod_sim.scenario import load_scenario
from seod_sim.worlds import make_world

from seod import resources
from seod.clock import VirtualClock
from seod.config import CanConfig, load_config
from seod.drivers import ActuatorCommand, DriverContext, create_driver

HIGHWAY_CONFIG = resources.config_dir() / "highway_env.yaml"
BIN = Path(sys.executable).parent


def test_plant_drives_highway_env_over_can() -> None:
    from seod_sim.plant import Plant

    channel = f"hw-plant-{os.getpid()}"
    config = dataclasses.replace(load_config(HIGHWAY_CONFIG), can=CanConfig(interface="virtual", channel=channel))
    plant_bus = open_bus(config.can)
    ctx = DriverContext(config, VirtualClock())
    radar = create_driver("can_radar", ctx)
    act = create_driver("can_actuator", ctx)
    world = make_world("highway-env", load_scenario("straight_2"), seed=1, tau_s=0.02)
    plant = Plant(world, plant_bus, None, ctx.clock, 0.02, until_command="brake")
    try:
        for _ in range(25):
            act.send(ActuatorCommand(steering_rad=-0.1, throttle=1.0))  # type: ignore[union-attr]
            plant.tick()
            ctx.clock.advance(0.02)  # type: ignore[attr-defined]
        scans = radar.read()  # type: ignore[union-attr]
        assert len(scans) == 25 and plant.stats.commands == 25
        ego = world.env.unwrapped.vehicle  # type: ignore[union-attr]
        assert float(ego.heading) < -0.05 and plant.truth.yaw_rad == pytest.approx(float(ego.heading))
        assert plant.truth.speed_mps > world.target_speed_mps
        assert scans[-1].ego_speed_mps == pytest.approx(plant.truth.speed_mps, abs=0.1)
    finally:
        radar.close()
        act.close()
        plant_bus.shutdown()


def run(*args: str) -> subprocess.CompletedProcess[str]:
    env = os.environ | {"SDL_VIDEODRIVER": "dummy"}
    return subprocess.run(args, capture_output=True, text=True, timeout=300, env=env, check=False)


def test_seo_plant_refuses_highway_env_with_the_default_config() -> None:
    done = run(str(BIN / "seo-plant"), "--world", "highway-env", "--no-zenoh", "--can-interface", "virtual",
               "--duration-s", "0.1")  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "safety.l_r_m: expected 2.5 (highway-env's vehicle; use config/highway_env.yaml)" in done.stderr


def test_seo_plant_runs_highway_env() -> None:
    done = run(str(BIN / "seo-plant"), "--config", str(HIGHWAY_CONFIG), "--world", "highway-env",
               "--no-zenoh", "--can-interface", "virtual", "--duration-s", "0.3")  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = [json.loads(line) for line in done.stdout.splitlines()]
    assert lines[0]["event"] == "ready" and lines[0]["world"] == "highway-env"
    assert lines[-1]["event"] == "stopped" and lines[-1]["radar_scans"] == lines[-1]["ticks"] >= 3


def test_record_in_highway_env_then_replay_gives_identical_decisions(tmp_path: Path) -> None:
    drive = tmp_path / "drive"
    scenario = str(Path(__file__).parent / "data" / "short_drive.yaml")
    done = run(str(BIN / "seo-record"), "--world", "highway-env", "--scenario", scenario, "--out", str(drive),
               "--seed", "5")  # fmt: skip
    assert done.returncode == 0, done.stderr
    meta = yaml.safe_load((drive / "meta.yaml").read_text())
    assert meta["world"] == "highway-env" and meta["scenario_parameters"]["road_width_m"] == 10.5
    first, second = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    replay = [str(BIN / "seo-replay"), str(drive), "--config", str(HIGHWAY_CONFIG)]
    done = run(*replay, "--out", str(first))
    assert done.returncode == 0, done.stderr
    done = run(*replay, "--out", str(second), "--ref", str(first))
    assert done.returncode == 0, done.stdout + done.stderr
    _, a = read_decisions(first)
    _, b = read_decisions(second)
    assert len(a) > 50 and not list(compare(a, b))
    default = run(str(BIN / "seo-replay"), str(drive), "--out", str(tmp_path / "c.jsonl"))
    assert default.returncode == 2 and "safety.l_r_m: expected 2.5" in default.stderr  # the wrong vehicle
