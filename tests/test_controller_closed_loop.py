"""Closed loop on the simulator (seod_experiments.closed_loop): the committed detectors feed Θ, π drives, Ψ filters.

The §9 scenarios (0, 2 and 4 obstacles) on fixed seeds must be driven to the finish line without a
collision and without leaving the road — with Ψ active and the detectors at full rate, and with Ψ
active while SEO gates the detectors (their outputs then reach Θ up to a window old and are used
with that age).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import pytest
from seod_experiments.closed_loop import DriveResult, simulate

from seod.config import Config, load_config
from seod.detectors import OnnxDetector
from seod.runtime import build_detectors

SEEDS = {"straight_0": (1, 2), "straight_2": (2, 7), "straight_4": (2, 7)}
CASES = [(name, seed) for name, seeds in SEEDS.items() for seed in seeds]


@pytest.fixture(scope="module")
def detectors() -> dict[str, OnnxDetector]:
    return build_detectors(load_config())


def setup(
    *,
    optimization: Literal["none", "gating"] = "none",
    filtered: bool = True,
    kind: Literal["classical", "neural"] = "neural",
) -> Config:
    base = load_config().with_optimization(optimization)
    return base.replace(
        safety=dataclasses.replace(base.safety, filtered=filtered),
        controller=dataclasses.replace(base.controller, kind=kind),
    )


def assert_finished(result: DriveResult, what: str) -> None:
    assert result.outcome == "finished", f"{what}: {result.outcome} (closest approach {result.safety.min_distance_m:.2f} m)"


@pytest.mark.parametrize(("scenario", "seed"), CASES)
def test_neural_controller_with_safety_filter_finishes_without_collision(
    scenario: str, seed: int, detectors: dict[str, OnnxDetector]
) -> None:
    result, loop = simulate(setup(), scenario, seed, detectors=detectors)
    assert_finished(result, f"{scenario} seed {seed}")
    assert set(loop.ledger.accounts["camera"].decisions) == {"compute"}, "full rate: nothing gated"
    if scenario != "straight_0":
        assert result.safety.min_distance_m < 15.0  # it did meet the obstacles


@pytest.mark.parametrize(("scenario", "seed"), [("straight_2", 2), ("straight_4", 2)])
def test_neural_controller_with_gated_detections_still_finishes(
    scenario: str, seed: int, detectors: dict[str, OnnxDetector]
) -> None:
    result, loop = simulate(setup(optimization="gating"), scenario, seed, detectors=detectors)
    # The outputs really were stale: gated for whole windows, used with their age.
    assert loop.ledger.accounts["camera"].decisions["gate"] > 100
    assert result.safety.max_output_age_ms >= 200.0
    assert result.safety.freshness_violations == 0
    assert_finished(result, f"{scenario} seed {seed}, detectors gated by SEO")


@pytest.mark.parametrize(("scenario", "seed"), [("straight_2", 2), ("straight_4", 2)])
def test_controllers_alone_without_the_filter(
    scenario: str, seed: int, detectors: dict[str, OnnxDetector]
) -> None:
    """π alone (Ψ off): both implementations avoid the obstacles from the detectors' outputs."""
    for kind in ("neural", "classical"):
        result, loop = simulate(setup(filtered=False, kind=kind), scenario, seed, detectors=detectors)
        assert loop.counters.filter_interventions == 0
        assert_finished(result, f"{kind} controller on {scenario} seed {seed} without Ψ")
