"""Closed loop on the simulator: the committed detectors feed Θ, the neural policy drives, Ψ filters.

The §9 scenarios (0, 2 and 4 obstacles) on fixed seeds must be driven to the finish line without a
collision and without leaving the road — with Ψ active, and with Ψ active while the detectors run only
at every 5th frame (their outputs then reach Θ up to 100 ms / 200 ms old and are used with that age).
"""

from __future__ import annotations

import dataclasses

import pytest
from seod.share.models.closed_loop import DriveResult, drive, safety_shield
from seod_sim.scenario import load_scenario

from seod.config import load_config
from seod.controller import ClassicalController, NeuralController
from seod.detectors import OnnxDetector

SEEDS = {"straight_0": (1, 2), "straight_2": (2, 7), "straight_4": (2, 7)}
CASES = [(name, seed) for name, seeds in SEEDS.items() for seed in seeds]


@pytest.fixture(scope="module")
def detectors() -> dict[str, OnnxDetector]:
    config = load_config()
    return {p.name: OnnxDetector(p.model, name=p.name) for p in config.optimizable if p.model is not None}


@pytest.fixture(scope="module")
def neural() -> NeuralController:
    return NeuralController(dataclasses.replace(load_config().controller, kind="neural"))


def assert_finished(result: DriveResult, what: str) -> None:
    assert not result.collided, f"{what}: collision (closest approach {result.min_gap_m:.2f} m)"
    assert not result.off_road, f"{what}: left the road"
    assert result.finished, f"{what}: did not reach the finish in time"


@pytest.mark.parametrize(("scenario", "seed"), CASES)
def test_neural_controller_with_safety_filter_finishes_without_collision(
    scenario: str, seed: int, detectors: dict[str, OnnxDetector], neural: NeuralController
) -> None:
    result = drive(load_scenario(scenario), seed, neural, detectors, shield=safety_shield())
    assert_finished(result, f"{scenario} seed {seed}")
    if scenario != "straight_0":
        assert result.min_gap_m < 15.0  # it did meet the obstacles


@pytest.mark.parametrize(("scenario", "seed"), [("straight_2", 2), ("straight_4", 2)])
def test_neural_controller_with_stale_detections_still_finishes(
    scenario: str, seed: int, detectors: dict[str, OnnxDetector], neural: NeuralController
) -> None:
    result = drive(
        load_scenario(scenario),
        seed,
        neural,
        detectors,
        shield=safety_shield(),
        detector_every={"camera": 5, "lidar": 5},
    )
    # The outputs really were stale: camera frames every 20 ms, LiDAR every 40 ms, 4 of 5 skipped.
    assert result.max_age_s["camera"] >= 0.08 and result.max_age_s["lidar"] >= 0.16
    assert_finished(result, f"{scenario} seed {seed}, detectors at 1/5 rate")


@pytest.mark.parametrize(("scenario", "seed"), [("straight_2", 2), ("straight_4", 2)])
def test_controllers_alone_without_the_filter(
    scenario: str, seed: int, detectors: dict[str, OnnxDetector], neural: NeuralController
) -> None:
    """π alone (Ψ off): both implementations avoid the obstacles from the detectors' outputs."""
    for controller in (neural, ClassicalController(neural.config)):
        result = drive(load_scenario(scenario), seed, controller, detectors)
        assert_finished(result, f"{type(controller).__name__} on {scenario} seed {seed} without Ψ")
