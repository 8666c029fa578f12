"""Rerun telemetry: a real recording written and read back."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from seod import resources
from seod.adapters.rrd_reader import (
    annotation_labels,
    blueprint_views,
    entity_paths,
    read_components,
    read_scalars,
)
from seod.adapters.telemetry import DECISION_CODES, RerunTelemetry
from seod.clock import VirtualClock
from seod.config import load_config
from seod.records import RoadGeometry, Scene, TickRecord
from seod.runtime import build_drivers
from seod.scheduler import Decision

ROAD = RoadGeometry(length_m=100.0, width_m=10.5, lanes=3, vehicle_length_m=4.6, vehicle_width_m=1.8)


def record(tick: int) -> TickRecord:
    return TickRecord(
        tick=tick,
        time_s=tick * 0.02,
        window=tick // 4,
        window_tick=tick % 4,
        delta_max_ticks=4,
        new_window=tick % 4 == 0,
        stale=False,
        decisions={"camera": "gate" if tick % 4 < 3 else "compute"},
        delta_max_s=0.09 if tick % 4 == 0 else None,
        barrier_h=[0.1 * tick],
        energy_seo_j={"camera": 0.1 * (tick // 4)},
        energy_baseline_j={"camera": 0.1 * tick},
        tick_ms=0.5,
    )


def test_ticks_are_read_back_from_the_rrd_file(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    telemetry = RerunTelemetry(path, recording_id="test")
    scene = Scene((1.0, 0.0), 0.0, [(80.0, 1.0, 0.5)], ROAD)
    for tick in range(8):
        telemetry.log_tick(record(tick), scene, np.zeros((64, 128, 3), np.uint8))
    telemetry.event(3, "radar stale")
    telemetry.close()

    assert read_scalars(path, "seo/delta_max_ticks") == {t: 4.0 for t in range(8)}
    assert read_scalars(path, "seo/delta_max_s") == {0: 0.09, 4: 0.09}
    decisions = read_scalars(path, "decision/camera")
    assert decisions[0] == DECISION_CODES["gate"] and decisions[3] == DECISION_CODES["compute"]
    assert read_scalars(path, "energy/camera/baseline")[7] == 0.1 * 7
    paths = entity_paths(path)
    for entity in (
        "/scene/world/road",
        "/scene/world/ego",
        "/scene/world/obstacles",
        "/scene/world/decisions",
        "/camera/image",
        "/events",
        "/safety/h/0",
    ):
        assert entity in paths, entity


def test_decision_codes_are_stable_and_cover_every_decision() -> None:
    # Pinned: a recording made today must mean the same after the enum is reordered or extended.
    assert DECISION_CODES == {
        "idle": 0,
        "compute": 1,
        "gate": 2,
        "sensor_gate": 3,
        "offload_start": 4,
        "accept_offload": 5,
        "fallback": 6,
    }
    assert {d.value for d in Decision} == set(DECISION_CODES)


def test_the_recording_carries_the_blueprint_the_labels_and_a_true_to_size_scene(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    telemetry = RerunTelemetry(path, recording_id="test")
    yaw = 0.3
    telemetry.log_tick(record(0), Scene((10.0, 1.0), yaw, [(80.0, 1.0, 0.5)], ROAD))
    telemetry.close()

    views = blueprint_views(path)
    kinds = sorted(kind for kind, _ in views.values())
    assert kinds.count("TimeSeries") == 8 and kinds.count("2D") == 2 and kinds.count("StateTimeline") == 1
    assert {"TextLog", "TextDocument"} <= set(kinds)
    origins = {origin for _, origin in views.values()}
    assert {"/scene", "/camera", "/events", "/legend"} <= origins

    labels = annotation_labels(path)
    assert labels == {code: name for name, code in DECISION_CODES.items()}
    markers = read_components(path, "scene/world/decisions", "Points2D:class_ids")
    assert markers[0] == [DECISION_CODES["gate"]]

    # The view follows the ego (the world shifted by its x), and its y axis points down while the
    # world's y points left: a flip in the same transform, not mirrored data.
    assert read_components(path, "scene/world", "Transform3D:scale")[0] == [[1.0, -1.0, 1.0]]
    assert read_components(path, "scene/world", "Transform3D:translation")[0] == [[-10.0, 0.0, 0.0]]
    road = read_components(path, "scene/world/road", "LineStrips2D:strips")[-1]
    edge_ys = sorted({round(y, 6) for strip in road for _, y in strip})
    assert edge_ys[0] == pytest.approx(-5.25) and edge_ys[-1] == pytest.approx(5.25)
    assert any(abs(y - (-5.25 + 3.5)) < 1e-6 for y in edge_ys)  # lane lines at width/lanes
    outline = np.array(read_components(path, "scene/world/ego", "LineStrips2D:strips")[0][0])
    sides = np.diff(outline, axis=0)
    lengths = np.hypot(sides[:, 0], sides[:, 1])
    assert sorted(lengths.round(5)) == pytest.approx([1.8, 1.8, 4.6, 4.6], abs=1e-4)
    long_side = sides[np.argmax(lengths)]
    assert abs(math.atan2(long_side[1], long_side[0])) % math.pi == pytest.approx(yaw, abs=1e-5)
    assert outline[:4].mean(axis=0) == pytest.approx([10.0, 1.0], abs=1e-5)
    names = read_components(path, "energy/camera/seo", "SeriesLines:names")
    assert names[-1] == ["camera seo"]


def test_the_daemon_draws_the_scenario_road_not_a_default() -> None:
    config = load_config(resources.shipped_config("inprocess.yaml"))  # straight_2: 10.5 m, 3 lanes
    drivers = build_drivers(config, VirtualClock())
    try:
        assert drivers.road == RoadGeometry(100.0, 10.5, 3, 4.6, 1.8)
    finally:
        drivers.close()


def test_pipeline_names_come_from_the_config(tmp_path: Path) -> None:
    from seod.daemon import Seod
    from seod.runtime import build_loop

    models = resources.models_dir()
    config_file = tmp_path / "renamed.yaml"
    config_file.write_text(
        f"""extends: inprocess.yaml
pipelines:
  - {{name: front_radar, subset: critical, period_ms: 20, sensor: navtech_cts350x, driver: sim_radar}}
  - {{name: front_cam, subset: optimizable, period_ms: 20, sensor: zed, driver: sim_camera, power: camera,
     model: {models / "camera_detector.onnx"}, optimization: gating}}
  - {{name: roof_lidar, subset: optimizable, period_ms: 40, sensor: velodyne_hdl32e, driver: sim_lidar,
     power: lidar, model: {models / "lidar_detector.onnx"}, optimization: gating}}
""",
        encoding="utf-8",
    )
    config = load_config(config_file)
    clock = VirtualClock()
    rrd = tmp_path / "run.rrd"
    daemon = Seod.from_drivers(
        build_loop(config, clock),
        build_drivers(config, clock),
        clock,
        telemetry=RerunTelemetry(rrd, recording_id="t"),
    )
    daemon.run(duration_s=1.0)
    summary = daemon.summary()
    daemon.close()
    assert set(summary["gain"]["per_model"]) == {"front_cam", "roof_lidar"}
    assert set(summary["driver_errors"]) == {"front_radar", "front_cam", "roof_lidar"}
    paths = entity_paths(rrd)
    assert {"/decision/front_cam", "/decision/roof_lidar", "/camera/image"} <= set(paths)


def test_an_unreadable_scenario_only_costs_the_road_drawing(tmp_path: Path) -> None:
    from seod_sim.drivers import scenario_road

    config = load_config(resources.default_config())
    config = config.replace(scenario=tmp_path / "absent.yaml")
    assert scenario_road(config) is None  # a ground-truth driver without a road (a separate plant)


def test_decisions_are_state_lanes_named_and_coloured_per_model(tmp_path: Path) -> None:
    """decision/<model> carries its state as rr.StateChange, sent when it changes; an idle tick (no frame
    due) continues the state of the model's latest frame; the fail-safe and Ψ have lanes of their own."""
    from seod.adapters.telemetry_layout import DECISION_COLORS

    path = tmp_path / "run.rrd"
    telemetry = RerunTelemetry(path, recording_id="test", threaded=False)
    lidar = ["idle", "compute", "idle", "gate", "idle", "gate", "idle", "compute"]
    for tick in range(8):
        r = record(tick)
        r.decisions["lidar"] = lidar[tick]
        r.stale, r.intervened = tick == 0, tick in (5, 6)
        telemetry.log_tick(r)
    telemetry.close()
    assert read_components(path, "decision/camera", "StateChange:state") == {
        0: ["gate"], 3: ["compute"], 4: ["gate"], 7: ["compute"]
    }
    assert read_components(path, "decision/lidar", "StateChange:state") == {
        0: ["idle"], 1: ["compute"], 3: ["gate"], 7: ["compute"]
    }
    assert read_components(path, "seo/stale", "StateChange:state") == {0: ["stale"], 1: ["fresh"]}
    assert read_components(path, "safety/intervention", "StateChange:state") == {
        0: ["passed"], 5: ["intervened"], 7: ["passed"]
    }
    values = read_components(path, "decision/camera", "StateConfiguration:values")[-1]
    assert values == list(DECISION_CODES) == list(DECISION_COLORS)  # every decision has a label and colour
    assert read_scalars(path, "decision/lidar")[2] == DECISION_CODES["idle"]  # the codes stay per tick


# The unit of every scalar series the telemetry writes, and how a panel's title names it.
UNITS = [
    ("/seo/delta_max_ticks", "ticks"),
    ("/seo/window_tick", "ticks"),
    ("/seo/delta_max_s", "(s)"),
    ("/energy/gain", "1 − SEO/baseline"),
    ("/energy/total/", "J"),
    ("/energy/", "J"),
    ("/timing/", "ms"),
    ("/safety/h/", "1/m"),
    ("/control/steering", "rad"),
    ("/control/throttle", "0–1"),
    ("/control/brake", "0–1"),
]


def _unit(entity: str) -> str:
    return next(unit for prefix, unit in UNITS if entity.startswith(prefix))


def _shows(contents: str | list[str], entity: str) -> bool:
    """Rerun's view query: `+ rule` / `- rule` (a bare rule includes); `/**` the subtree; the last
    matching rule decides."""
    shown = False
    for rule in [contents] if isinstance(contents, str) else contents:
        sign, _, expr = rule.rpartition(" ")
        root = expr.removesuffix("/**")
        if entity == root or (expr.endswith("/**") and entity.startswith(root + "/")):
            shown = sign != "-"
    return shown


def test_each_time_series_panel_has_one_unit_named_in_its_title(tmp_path: Path) -> None:
    import rerun.blueprint as rrb

    from seod.adapters.telemetry_layout import blueprint

    path = tmp_path / "run.rrd"
    telemetry = RerunTelemetry(path, recording_id="test", threaded=False)
    for tick in range(4):
        r = record(tick)
        r.inference_ms, r.offload_ms, r.lag_ms = {"camera": 1.0}, {"camera": 9.0}, 0.1
        telemetry.log_tick(r)
    telemetry.close()
    scalars = {
        e for e in entity_paths(path) if not e.startswith(("/scene", "/camera", "/events", "/legend", "/decision"))
    } - {"/", "/__properties", "/seo/stale", "/safety/intervention"}  # the codes and flags: state lanes

    def views(part: object) -> list[object]:
        return [v for c in part.contents for v in views(c)] if isinstance(part, rrb.Container) else [part]

    plots = [v for v in views(blueprint().root_container) if isinstance(v, rrb.TimeSeriesView)]
    seen = set()
    for view in plots:
        shown = {e for e in scalars if _shows(view.contents, e)}
        units = {_unit(e) for e in shown}
        assert len(units) == 1 and next(iter(units)) in str(view.name), (view.name, shown)
        seen |= shown
    # every series is drawn but the totals (their ratio is the gain panel)
    assert seen == scalars - {"/energy/total/seo", "/energy/total/baseline"}
    # a model keeps its hue across panels: SEO energy and inference full, baseline and offload lighter
    def color(entity: str) -> object:
        return read_components(path, entity, "SeriesLines:colors")[-1]

    assert color("energy/camera/seo") == color("timing/inference_ms/camera") != color("energy/camera/baseline")
    assert color("energy/camera/baseline") == color("timing/offload_ms/camera")
