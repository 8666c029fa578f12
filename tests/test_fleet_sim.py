"""The virtual fleet (seod_experiments.fleet_sim) and `seo-eval fleet`: deadlines, energy and fairness from
one vehicle to saturation, on closed-loop drives of the simulator."""

from __future__ import annotations

import json
import math

import pytest
from seod_experiments.fleet_drives import FLEET_CONFIG, DriveTrace, offload_config, traces_for
from seod_experiments.fleet_sim import FleetSpec, VirtualFleet
from seod_tools import eval as eval_cli

from seod.config import DEFAULT_CONFIG, load_config

ROW_KEYS = {"vehicles", "edges", "acceptance", "gain", "gain_gating", "late_outputs", "fairness"}


@pytest.fixture(scope="module")
def traces() -> list[DriveTrace]:
    return traces_for(FLEET_CONFIG, drives=2, seed=0)


@pytest.fixture(scope="module")
def config():  # type: ignore[no-untyped-def]
    return offload_config(load_config(FLEET_CONFIG))


def test_a_drive_trace_holds_delta_max_per_tick_and_the_bits_actually_sent(traces: list[DriveTrace]) -> None:
    trace = traces[0]
    assert len(trace.delta_max_s) > 200  # a 100 m drive at ~40 km/h: ~9 s of 20 ms ticks
    assert all(d >= 0 for d in trace.delta_max_s)
    assert any(math.isfinite(d) and d < 1.0 for d in trace.delta_max_s)  # obstacles shorten Δmax
    assert set(trace.request_bits) == {"camera", "lidar"}
    assert trace.request_bits["camera"] > trace.request_bits["lidar"] > 0  # a compressed image vs a scan


def test_one_vehicle_offloads_almost_every_window_and_beats_gating(config, traces: list[DriveTrace]) -> None:  # type: ignore[no-untyped-def]
    r = VirtualFleet(config, traces, FleetSpec(1, 1, duration_s=5.0)).run()
    assert r.late_outputs == 0
    assert r.acceptance > 0.7 and r.would_miss == 0 and not r.saturated
    assert r.gain > r.gain_gating


def test_a_saturated_edge_keeps_every_deadline_is_no_worse_than_gating_and_is_fair(
    config, traces: list[DriveTrace]
) -> None:  # type: ignore[no-untyped-def]
    r = VirtualFleet(config, traces, FleetSpec(64, 1, duration_s=10.0)).run()
    assert r.saturated and r.utilisation > 0.9 and r.would_miss > 0
    assert r.late_outputs == 0
    assert r.gain >= r.gain_gating - 0.02
    assert r.fairness >= 0.9
    assert r.accepted <= r.sent <= r.opportunities
    # one server at T_N = 16.2 ms serves at most duration / T_N requests
    assert r.accepted <= 10.0 / 0.016211 + 1


def test_more_edges_carry_more_vehicles(config, traces: list[DriveTrace]) -> None:  # type: ignore[no-untyped-def]
    one = VirtualFleet(config, traces, FleetSpec(96, 1, duration_s=4.0)).run()
    four = VirtualFleet(config, traces, FleetSpec(96, 4, duration_s=4.0)).run()
    assert four.acceptance > 1.5 * one.acceptance and four.late_outputs == one.late_outputs == 0
    assert four.gain >= one.gain
    assert all(e["served"] > 0 for e in four.per_edge)  # the vehicles spread over the edges


def test_an_edge_killed_mid_run_loses_no_deadline(config, traces: list[DriveTrace]) -> None:  # type: ignore[no-untyped-def]
    r = VirtualFleet(config, traces, FleetSpec(16, 2, duration_s=6.0, kill_edges=((0, 2.0),))).run()
    assert r.late_outputs == 0
    assert r.per_edge[0]["served"] > 0 and r.per_edge[1]["served"] > r.per_edge[0]["served"]
    assert r.acceptance > 0.5  # the surviving edge carries 16 vehicles
    assert all(v["late_outputs"] == 0 for v in r.per_vehicle)


def test_the_same_seed_gives_the_same_fleet(config, traces: list[DriveTrace]) -> None:  # type: ignore[no-untyped-def]
    a = VirtualFleet(config, traces, FleetSpec(12, 2, duration_s=2.0, seed=3)).run()
    b = VirtualFleet(config, traces, FleetSpec(12, 2, duration_s=2.0, seed=3)).run()
    assert a.row() == b.row()


def test_seo_eval_fleet_prints_strict_json_rows(capsys: pytest.CaptureFixture[str]) -> None:
    code = eval_cli.main(
        ["fleet", "--vehicles", "1", "4", "--edges", "1", "--duration-s", "2", "--drives", "2", "--json"]
    )
    assert code == 0
    rows = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    assert [(r["vehicles"], r["edges"]) for r in rows] == [(1, 1), (4, 1)]
    for r in rows:
        assert set(r) >= ROW_KEYS and r["late_outputs"] == 0


def test_seo_eval_fleet_refuses_bad_sizes_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert eval_cli.main(["fleet", "--vehicles", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("seo-eval fleet:") and "\n" not in err


def test_seo_eval_fleet_refuses_a_config_without_the_simulator_in_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert eval_cli.main(["fleet", "--config", str(DEFAULT_CONFIG), "--vehicles", "1", "--drives", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("seo-eval fleet:") and "sim_" in err and "\n" not in err
