"""seo-eval: a small protocol subset end to end, every drive counted, --config honoured, the Dask
backend, sensor gating by hand."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from seod_experiments.executors import dask_map
from seod_experiments.grid import EvaluationGrid, deterministic_part
from seod_experiments.runs import run_grid
from seod_experiments.sensor_gating import sensor_gating_table
from seod_tools import eval as eval_cli

from seod.config import DEFAULT_CONFIG, load_config

SUBSET = ["--runs", "1", "--obstacles", "2", "--tau-ms", "20", "--controls", "filtered", "--seed", "3"]
CELL_KEYS = {
    "tau_ms", "control", "obstacles", "method", "expiration", "runs", "outcomes", "gain", "mean_delta_max",
    "min_barrier_h", "max_output_age_ms",
}


def results_of(out: Path) -> dict[str, Any]:
    text = (out / "results.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    return json.loads(text)  # type: ignore[no-any-return]


def test_protocol_subset_writes_every_output_and_is_deterministic(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    assert eval_cli.main([*SUBSET, "--out", str(a), "--workers", "2"]) == 0
    assert eval_cli.main([*SUBSET, "--out", str(b), "--backend", "serial"]) == 0
    for name in ("results.json", "tables.md", "gains_tau20.png", "delta_max_hist_tau20.png"):
        assert (a / name).stat().st_size > 0, name
    # Same seed ⇒ same results; only the measured runtime CPU time (and the net gain it enters) differ.
    assert deterministic_part(results_of(a)) == deterministic_part(results_of(b)), "same seed ⇒ same results"
    results = results_of(a)
    cells = {(c["method"], c["expiration"]): c for c in results["cells"]}
    assert set(cells) == {(m, e) for m in ("gating", "offloading") for e in ("lipschitz", "path", "oracle")}
    for cell in cells.values():
        assert set(cell) >= CELL_KEYS
        assert cell["runs"] == 1 and sum(cell["outcomes"].values()) == 1, "every drive counted once"
        assert set(cell["outcomes"]) >= {"finished", "stopped", "collided", "off_road"}
        assert {"camera", "lidar", "average", "combined"} <= set(cell["gain"])
        assert 0.0 < cell["gain"]["combined"] < 1.0
        # The runtime's measured energy is counted: the net gain is below the gross, by a little.
        assert {"camera", "lidar", "average", "combined"} <= set(cell["net_gain"]) and cell["overhead_j"] > 0.0
        assert cell["gain"]["combined"] - 0.05 < cell["net_gain"]["combined"] < cell["gain"]["combined"]
        assert sum(cell["delta_max_histogram"].values()) > 0
    # The paper's bound is far more conservative than the path method on the same drive.
    for method in ("gating", "offloading"):
        assert cells[(method, "lipschitz")]["mean_delta_max"] < cells[(method, "path")]["mean_delta_max"]
        assert cells[(method, "lipschitz")]["gain"]["average"] < cells[(method, "path")]["gain"]["average"]
    runs = results["runs"]
    assert len(runs) == 6 and {r["spec"]["seed"] for r in runs} == {3}, "same seed in every cell, none replaced"
    assert any(r["offloads"] > 0 for r in runs if r["spec"]["method"] == "offloading")
    assert all(r["offloads"] == 0 for r in runs if r["spec"]["method"] == "gating")
    tables = (a / "tables.md").read_text()
    assert "| filtered | 2 | gating |" in tables and "path / lipschitz" in tables


@pytest.fixture
def config_tree(tmp_path: Path) -> Path:
    """A copy of config/ (models reached through a link), so variants can `extends: default.yaml`."""
    shutil.copytree(DEFAULT_CONFIG.parent, tmp_path / "config")
    (tmp_path / "models").symlink_to(DEFAULT_CONFIG.parent.parent / "models")
    return tmp_path / "config"


def one_drive(config: Path, out: Path) -> dict[str, Any]:
    args = ["--config", str(config), "--runs", "1", "--obstacles", "2", "--tau-ms", "20", "--seed", "1"]
    args += ["--controls", "filtered", "--methods", "gating", "--expiration", "path", "--backend", "serial"]
    assert eval_cli.main([*args, "--out", str(out)]) == 0
    (run,) = results_of(out)["runs"]
    return run  # type: ignore[no-any-return]


def test_config_max_window_caps_every_window(config_tree: Path, tmp_path: Path) -> None:
    capped = config_tree / "capped.yaml"
    capped.write_text("extends: default.yaml\nruntime: {max_window: 10}\n")
    default = one_drive(config_tree / "default.yaml", tmp_path / "default")
    assert max(default["window_delta_max"]) > 10, "the drive has windows the cap can cut"
    run = one_drive(capped, tmp_path / "capped")
    assert max(run["window_delta_max"]) <= 10
    assert run["gain"]["average"] < default["gain"]["average"]


def test_config_platform_profile_sets_the_energy(config_tree: Path, tmp_path: Path) -> None:
    jetson = config_tree / "jetson.yaml"
    jetson.write_text("extends: default.yaml\nplatform: platforms/jetson-orin-nano.yaml\n")
    px2 = one_drive(config_tree / "default.yaml", tmp_path / "px2")
    orin = one_drive(jetson, tmp_path / "orin")
    assert orin["window_delta_max"] == px2["window_delta_max"], "same drive, other platform"
    for model in ("camera", "lidar"):
        ratio = orin["energy_j"][model]["baseline"] / px2["energy_j"][model]["baseline"]
        assert ratio == pytest.approx((0.021 * 9.0) / (0.016211 * 7.0), rel=1e-9), model


def test_a_cell_whose_table_cannot_load_is_refused_before_any_drive(
    config_tree: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = config_tree / "other.yaml"
    other.write_text("extends: default.yaml\nsafety: {sigma: 0.5}\n")  # the shipped tables are for σ = 0.48
    assert eval_cli.main(["--config", str(other), *SUBSET, "--out", str(tmp_path / "o")]) == 2
    assert "built for other safety parameters" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_dask_backend_gives_the_local_results() -> None:
    distributed = pytest.importorskip("distributed")
    protocol = EvaluationGrid(
        taus_ms=[20.0], controls=["filtered"], obstacles=[0], methods=["gating"], expirations=["path"], runs=1
    )
    base = load_config()
    local = run_grid(protocol, base)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        remote = run_grid(protocol, base, dask_map(cluster.scheduler_address))
    same = deterministic_part  # the measured runtime CPU time differs between any two runs
    assert [same(r.as_dict()) for r in remote] == [same(r.as_dict()) for r in local]


def test_sensor_gating_matches_the_hand_calculation() -> None:
    config = load_config()
    tau = config.runtime.tau_s
    rows = {(r["sensor"], r["period_ticks"]): r for r in sensor_gating_table(config, window=4)}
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


def test_seo_demo_takes_its_safety_parameters_from_the_config(
    config_tree: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from seod_tools import demo

    wider = config_tree / "wider.yaml"
    wider.write_text("extends: default.yaml\nsafety: {r_bar_m: 6.0}\n")

    def mean_delta_max(config: Path) -> float:
        assert demo.main(["--config", str(config)]) == 0
        line = capsys.readouterr().out.splitlines()[0]
        return float(line.split("mean δmax ")[1].split(" ")[0])

    # A larger safety radius r̄ moves r_min(π) = r̄/(1 − σ) out: shorter expirations, smaller windows.
    assert mean_delta_max(wider) < mean_delta_max(config_tree / "default.yaml")
