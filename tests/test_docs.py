"""The README's figures cannot drift (issue 20 item 7): `make docs` writes every table of figures from the
committed result files, so on those files it leaves README.md (and docs/fleet_capacity.png) unchanged; and
the deterministic result files are what the code computes today.

The deterministic re-checks run part of each (seconds, not the minute each full file takes):
* the virtual fleet sweep at 1 and 8 vehicles × 1 and 4 edges (the README's 64 and 256 are left to
  `make docs-results`: ~45 CPU-s more), on the same drives, seeds and durations as the recorded command;
* the sensor-gating table's fixed-window column for every sensor and period (its other column averages the
  δmax windows of 15 closed-loop drives, ~20 CPU-s; `make docs-results` re-makes it).
Counts, flags and names compare exactly; the fractions (gains: float64 energy sums over ≤ 2¹⁸ ticks;
utilisation: a float64 sum of service times; fairness and acceptance: a few operations on integer counts)
within 2⁻³⁰ relative, seod_experiments.decisions.ENERGY_TOLERANCE, whose derivation covers them all. Both
depend on drives recorded closed-loop with the float32 networks: a Δmax at a table cell's edge could flip
on another CPU, which this test would report as the difference it is.

The one table typed by hand on purpose, the replay tolerances (each with its derivation), is checked
against the tolerances the comparison uses.
"""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from seod_experiments.decisions import ENERGY_TOLERANCE
from seod_tools import readme_tables

ROOT = Path(__file__).resolve().parent.parent


def _recorded(name: str) -> tuple[list[str], Any]:
    doc = json.loads((ROOT / name).read_text())
    assert set(doc) == {"command", "date", "output"}
    return shlex.split(doc["command"]), doc["output"]


def _same(got: dict[str, Any], expected: dict[str, Any]) -> list[str]:
    problems = []
    for key in sorted(set(got) | set(expected)):
        a, b = got.get(key), expected.get(key)
        if isinstance(a, float) and isinstance(b, float):
            if not ENERGY_TOLERANCE.allows(a, b):
                problems.append(f"{key}: {a!r} vs {b!r}")
        elif type(a) is not type(b) or a != b:
            problems.append(f"{key}: {a!r} vs {b!r}")
    return problems


@pytest.mark.integration
def test_make_docs_on_the_committed_files_leaves_the_readme_unchanged(tmp_path: Path) -> None:
    readme, png = tmp_path / "README.md", tmp_path / "fleet_capacity.png"
    shutil.copy(ROOT / "README.md", readme)
    subprocess.run(
        ["make", "-s", "-o", ".venv/.installed", "docs", f"DOCS_README={readme}", f"FLEET_PNG={png}"],
        cwd=ROOT, check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    assert readme.read_text() == (ROOT / "README.md").read_text(), "README.md is out of date: run make docs"
    assert readme_tables._same_png(png, ROOT / "docs" / "fleet_capacity.png"), "run make docs"


def test_every_table_is_followed_by_its_file_command_and_date() -> None:
    text = (ROOT / "README.md").read_text()
    for name, (source, _) in readme_tables.BLOCKS.items():
        block = text.split(f"<!-- {name} -->", 1)[1].split(f"<!-- /{name} -->", 1)[0]
        assert f"from `{source}`, made by `" in block and " on 2026-" in block, name


def test_check_reports_a_figure_changed_by_hand(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    readme = tmp_path / "README.md"
    text = (ROOT / "README.md").read_text()
    block = text.split("<!-- fleet-sweep -->", 1)[1].split("<!-- /fleet-sweep -->", 1)[0]
    row = next(line for line in block.splitlines() if line.startswith("| 64 | 4 |"))
    readme.write_text(text.replace(row, row.replace("| 64 | 4 |", "| 64 | 4 | 1", 1)))
    png = ROOT / "docs" / "fleet_capacity.png"
    assert readme_tables.main(["--readme", str(readme), "--png", str(png), "--check"]) == 1
    assert "is not what the result files say" in capsys.readouterr().err
    readme_tables.main(["--readme", str(readme), "--png", str(tmp_path / "f.png")])
    assert readme.read_text() == text


def test_a_readme_without_a_block_is_an_error() -> None:
    with pytest.raises(ValueError, match="exactly one <!-- fleet-sweep -->"):
        readme_tables.replace_block("no markers here", "fleet-sweep", "x")


def test_the_virtual_fleet_sweep_replays_to_its_result_file() -> None:
    from seod_experiments import fleet_sweep
    from seod_tools import eval_fleet

    command, rows = _recorded(readme_tables.FLEET_SWEEP)
    assert command[:2] == ["seo-eval", "fleet"]
    args = eval_fleet.parser().parse_args(command[2:])
    assert sorted({r["vehicles"] for r in rows}) == sorted(args.vehicles) == [1, 8, 64, 256]
    vehicles, edges = [1, 8], list(args.edges)
    results = fleet_sweep.sweep(
        vehicles, edges, duration_s=args.duration_s, seed=args.seed, drives=args.drives,
        config_path=args.config,
    )  # fmt: skip
    expected = {(r["vehicles"], r["edges"]): r for r in rows}
    assert len(results) == len(vehicles) * len(edges)
    for got in (r.row() for r in results):
        assert _same(got, expected[(got["vehicles"], got["edges"])]) == [], (got["vehicles"], got["edges"])


def test_the_sensor_gating_table_replays_to_its_result_file() -> None:
    from seod_experiments.sensor_gating import sensor_gating_table
    from seod_tools import eval as eval_cli

    from seod.config import load_config

    command, rows = _recorded(readme_tables.SENSOR_GATING)
    assert command[:2] == ["seo-eval", "sensor-gating"]
    args = eval_cli._sensor_parser().parse_args(command[2:])
    config = load_config(args.config).with_tau(args.tau_ms)
    got = sensor_gating_table(config, args.window)  # the fixed-window column (no drives)
    assert len(got) == len(rows) == 2 * len(config.pipelines)
    for a, b in zip(got, rows, strict=True):
        assert _same(a | {"gain_avg": None}, b | {"gain_avg": None}) == [], a["sensor"]
        assert (b["gain_avg"] is None) == (args.runs is None)


def _powers_of_two(text: str) -> list[float]:
    """2⁻¹³, 2⁻³⁶ … in a README cell, as numbers."""
    import re

    digits = str.maketrans("⁰¹²³⁴⁵⁶⁷⁸⁹⁻", "0123456789-")
    return [2.0 ** int(e.translate(digits)) for e in re.findall(r"2([⁻⁰¹²³⁴⁵⁶⁷⁸⁹]+)", text)]


def test_the_replay_tolerance_table_is_the_code_s() -> None:
    """The README's table of replay tolerances (typed with its derivation) names every continuous field of
    seod_experiments.decisions and the tolerance the comparison really uses."""
    from seod_experiments.decisions import CONTINUOUS, CONTROL_TOLERANCE, EPS64

    text = (ROOT / "README.md").read_text()
    table = text.split("| fields | made by | tolerance |", 1)[1].split("\n\n", 1)[0]
    rows = [line.split(" | ") for line in table.splitlines()[2:]]
    fields = {f.strip("`| ") for row in rows for f in row[0].split(", ")}
    assert fields == set(CONTINUOUS)
    for row in rows:
        names, stated = [f.strip("`| ") for f in row[0].split(", ")], row[2]
        tolerance = CONTINUOUS[names[0]]
        assert all(CONTINUOUS[n] == tolerance for n in names)
        if "× the control tolerance" in stated:
            factor = float(stated.split("×")[0])
            assert tolerance.abs == pytest.approx(factor * CONTROL_TOLERANCE.abs, rel=0.01)
            continue
        (power, *_) = _powers_of_two(stated)
        if "relative" in stated and "absolute" not in stated:
            assert (tolerance.abs, tolerance.rel) == (0.0, power)
        else:
            assert tolerance.abs == power
            assert tolerance.rel == (64 * EPS64 if "64·ε64 relative" in stated else 0.0)


def test_record_keeps_a_command_s_json_with_its_command_line_and_date(tmp_path: Path) -> None:
    import sys

    out = tmp_path / "r.json"
    code = "import json; print('progress'); print(json.dumps([{'a': 1}]))"
    assert readme_tables.main(["record", "--out", str(out), "--", sys.executable, "-c", code]) == 0
    doc = json.loads(out.read_text())
    assert doc["output"] == [{"a": 1}] and doc["command"].startswith(".venv/bin/python -c ")
    assert len(doc["date"]) == 10
    assert len(doc["load_average"]) == 2 and all(x >= 0 for x in doc["load_average"])
    assert readme_tables.main(["record", "--out", str(out), "--", sys.executable, "-c", "exit(3)"]) == 1
    assert readme_tables.main(["record", "--out", str(out), "--", sys.executable, "-c", "print('x')"]) == 1
