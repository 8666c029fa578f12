"""SeoLoop against real parts: a bad edge reply turns into a local fallback, and is charged as one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper
from seod_experiments.closed_loop import LazyFrames
from seod_experiments.virtual_edge import VirtualEdge
from seod_sim.scenario import load_scenario
from seod_sim.world import Simulator

from seod.clock import VirtualClock
from seod.config import load_config
from seod.detectors import OnnxDetector
from seod.energy import EnergyLedger
from seod.runtime import build_detectors, build_loop
from seod.scheduler import Decision


def nan_camera_model(path: Path) -> Path:
    """The camera detector's interface, every output NaN (an edge whose model went bad)."""
    outputs, nodes = [], []
    for name, shape in (
        ("presence", [1, 16]),
        ("range_m", [1, 16]),
        ("bearing_rad", [1, 16]),
        ("lane", [1, 2]),
    ):
        nodes.append(
            helper.make_node(
                "Constant", [], [name], value=numpy_helper.from_array(np.full(shape, np.nan, np.float32))
            )
        )
        outputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, shape))
    image = helper.make_tensor_value_info("image", TensorProto.UINT8, [1, 64, 128, 3])
    model = helper.make_model(
        helper.make_graph(nodes, "nan", [image], outputs), opset_imports=[helper.make_opsetid("", 17)]
    )
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def test_a_reply_that_does_not_fit_theta_falls_back_and_is_charged_as_local_compute(tmp_path: Path) -> None:
    config = load_config()
    clock = VirtualClock()
    local = build_detectors(config)
    bad_edge_camera = OnnxDetector(nan_camera_model(tmp_path / "nan.onnx"), name="camera")

    def edge(ledger: EnergyLedger, detectors: dict[str, OnnxDetector]) -> VirtualEdge:
        return VirtualEdge(config, clock, {"camera": bad_edge_camera, "lidar": detectors["lidar"]}, ledger)

    loop = build_loop(config, clock, offload_factory=edge, detectors=local)
    sim = Simulator(load_scenario("straight_0"), seed=1, sensors=("radar",))
    frames = LazyFrames(sim, ["camera", "lidar"])
    radar = sim.observe().radar
    planned_vs_done = []
    for _ in range(300):
        loop.state_update(radar, frames)
        command = loop.controls_update()
        plan, record = loop.optimize_update()
        planned_vs_done.append((plan.decisions["camera"], record.decisions["camera"]))
        out = sim.step(command, config.runtime.tau_s)
        clock.advance(config.runtime.tau_s)
        radar = out.radar
    converted = [done for planned, done in planned_vs_done if planned is Decision.ACCEPT_OFFLOAD]
    assert converted, "the camera never had an edge reply to accept"
    assert set(converted) == {"fallback"}, "a reply that does not fit Θ is replaced by a local run"
    assert loop.counters.bad_outputs["camera"] == len(converted)
    account = loop.ledger.accounts["camera"]
    assert "accept_offload" not in account.decisions
    assert account.decisions["fallback"] >= len(converted)
    # The local run is charged: compute energy = T_N·P_N per local run (compute or fallback).
    local_runs = account.decisions["compute"] + account.decisions["fallback"]
    assert account.compute_j == pytest.approx(loop.ledger.models["camera"].local_j * local_runs)
    # The LiDAR's edge is sound: its replies are used.
    assert loop.ledger.accounts["lidar"].decisions["accept_offload"] > 0
