"""seo-eval --world highway-env and --scenario F: the protocol on highway-env and on scenario files."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
pytest.importorskip("highway_env", reason="the optional extra `highway` (make test installs it)")

from seod_experiments import worlds_table
from seod_experiments.grid import sibling_table
from seod_tools.eval import main as seo_eval

from seod import resources

HIGHWAY_CONFIG = str(resources.config_dir() / "highway_env.yaml")
ONE_CELL = ["--runs", "1", "--tau-ms", "20", "--controls", "filtered", "--methods", "gating", "--backend", "serial"]


def test_protocol_on_scenario_files_in_highway_env(tmp_path: Path) -> None:
    out = tmp_path / "hw"
    code = seo_eval(["--out", str(out), "--config", HIGHWAY_CONFIG, "--world", "highway-env",
                     "--scenario", "listed_2", "--expiration", "path", *ONE_CELL])  # fmt: skip
    assert code == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["protocol"]["world"] == "highway-env"
    assert list(doc["protocol"]["scenarios"]) == ["listed_2"]
    (cell,) = doc["cells"]
    assert cell["obstacles"] == "listed_2" and cell["outcomes"]["finished"] == 1
    assert cell["own_outcomes"] == {"collided": 0, "off_road": 0}  # our test, beside highway-env's verdict
    (run,) = doc["runs"]
    assert run["spec"]["world"] == "highway-env" and run["spec"]["scenario"].endswith("listed_2.yaml")
    assert run["own_verdict"] == {"collided": False, "off_road": False}
    assert float(run["min_barrier_h"]) >= 0.0
    assert "| filtered | listed_2 | gating |" in (out / "tables.md").read_text()
    # the README table from two result files of the same seeds (here the same file twice)
    block = worlds_table.render(doc, doc)
    assert "| 20 ms | filtered | listed_2 | gating |" in block
    readme = f"intro\n{worlds_table.START}\nold\n{worlds_table.END}\nrest\n"
    assert worlds_table.replace_in(readme, block) == f"intro\n{block}\nrest\n"


def test_highway_env_with_the_default_config_is_refused_before_any_drive(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = seo_eval(["--out", str(tmp_path / "x"), "--world", "highway-env", "--obstacles", "2", *ONE_CELL])
    assert code == 2
    assert "safety.l_r_m: expected 2.5 (highway-env's vehicle" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_scenario_without_way_through_is_refused_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "closed.yaml"
    bad.write_text("name: closed\nobstacles:\n  - {x_m: 70.0, y_m: 2.0}\n  - {x_m: 80.0, y_m: -2.0}\n")
    code = seo_eval(["--out", str(tmp_path / "x"), "--scenario", str(bad), *ONE_CELL])
    assert code == 2
    err = capsys.readouterr().err
    assert "closed.yaml: obstacles: expected a layout with a way through" in err


def test_the_other_methods_table_is_found_beside_the_configured_one() -> None:
    luts = resources.models_dir() / "luts"
    assert sibling_table(luts / "highway_path.npz", "lipschitz") == luts / "highway_lipschitz.npz"
    assert sibling_table(luts / "highway_lipschitz.npz", "path") == luts / "highway_path.npz"
    assert sibling_table(None, "path") is None
    assert sibling_table(luts / "nowhere_path.npz", "lipschitz") is None  # then the shipped one
