"""seo-eval: a small protocol subset end to end, determinism, the Dask backend, sensor gating by hand."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from seod_tools import eval as eval_cli
from seod_tools import evaluation as ev

from seod.config import load_config

SUBSET = ["--runs", "1", "--obstacles", "2", "--tau-ms", "20", "--controls", "filtered", "--seed", "3"]


def test_protocol_subset_writes_every_output_and_is_deterministic(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    assert eval_cli.main([*SUBSET, "--out", str(a), "--workers", "2"]) == 0
    assert eval_cli.main([*SUBSET, "--out", str(b), "--backend", "serial"]) == 0
    for name in ("results.json", "tables.md", "gains_tau20.png", "delta_max_hist_tau20.png"):
        assert (a / name).stat().st_size > 0, name
    assert (a / "results.json").read_text() == (b / "results.json").read_text(), "same seed ⇒ same results"
    results = json.loads((a / "results.json").read_text())
    cells = {(c["method"], c["oracle"]): c for c in results["cells"]}
    assert set(cells) == {("gating", False), ("gating", True), ("offloading", False), ("offloading", True)}
    for cell in cells.values():
        assert cell["runs"] == 1
        assert 0.0 < cell["gain"]["combined"] < 1.0
        assert sum(cell["delta_max_histogram"].values()) > 0
    runs = results["runs"]
    assert all(r["valid"] for r in runs if r["spec"]["seed"] == runs[-1]["spec"]["seed"])
    assert any(r["offloads"] > 0 for r in runs if r["spec"]["method"] == "offloading")
    assert all(r["offloads"] == 0 for r in runs if r["spec"]["method"] == "gating")
    assert "| filtered | 2 | gating |" in (a / "tables.md").read_text()


def test_dask_backend_gives_the_local_results() -> None:
    distributed = pytest.importorskip("distributed")
    protocol = ev.Protocol(
        taus_ms=[20.0], controls=["filtered"], obstacles=[0], methods=["gating"], runs=1, oracle=False
    )
    local = ev.run_protocol(protocol)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        remote = ev.run_protocol(protocol, ev.dask_map(cluster.scheduler_address))
    assert [r.as_dict() for r in remote] == [r.as_dict() for r in local]


def test_sensor_gating_matches_the_hand_calculation() -> None:
    config = load_config()
    tau = config.runtime.tau_s
    rows = {(r["sensor"], r["period_ticks"]): r for r in ev.sensor_gating_table(config, window=4)}
    t_n, p_n = 0.016211, 7.0  # PX2 (SEO.md §6)
    sheets = {"camera": (1.9, 0.0), "radar": (21.6, 2.4), "lidar": (9.6, 2.4)}
    for (sensor, period), row in rows.items():
        p_meas, p_mech = sheets[sensor]
        p = period * tau
        e_n = p * (p_mech + p_meas) + t_n * p_n  # a measured and computed sample
        e_omega = p * p_mech  # a sensor-gated sample
        samples = 4 // period  # in a window of δmax = 4 ticks; one of them is computed
        expected = 1 - (e_n + (samples - 1) * e_omega) / (samples * e_n)
        assert row["gain_at_window"] == pytest.approx(expected, rel=1e-9), (sensor, period)
        assert row["gain_avg"] is None
    assert rows[("camera", 1)]["gain_at_window"] == pytest.approx(0.75)  # P_mech = 0: 3 of 4 samples free


def test_sensor_gating_cli_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert eval_cli.main(["sensor-gating", "--window", "4", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {(r["sensor"], r["period_ticks"]) for r in rows} == {
        (s, p) for s in ("camera", "radar", "lidar") for p in (1, 2)
    }
    assert all(set(r) == {"sensor", "period_ticks", "window", "gain_at_window", "gain_avg"} for r in rows)
