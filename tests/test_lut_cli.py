"""seo-lut: build (main(argv)) and query (real subprocesses reading CSV from stdin or a file)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from seod_tools.lut import main

from seod import resources
from seod.config import load_config
from seod.safety.table import load_table

SEO_LUT = [sys.executable, "-m", "seod_tools.lut"]

SMALL_YAML = """
vehicle: test
platform: {root}/platforms/px2.yaml
sensors: {root}/sensors.yaml
pipelines:
  - {{name: radar, subset: critical, period_ms: 20, sensor: navtech_cts350x, driver: sim_radar}}
safety:
  sigma: {sigma}
  horizon_m: 20.0
  grid: {{offset_step_m: 1.0, xi_cells: 24, beta_cells: 8, refine: 2}}
"""


def write_config(directory: Path, name: str, sigma: float = 0.48) -> Path:
    path = directory / name
    path.write_text(SMALL_YAML.format(root=resources.config_dir(), sigma=sigma), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("cli")
    config = write_config(d, "small.yaml")
    out = d / "small_path.npz"
    assert (
        main(["build", "--config", str(config), "--method", "path", "--out", str(out), "--workers", "1"]) == 0
    )
    return config, out


def run(args: list[str], stdin: str = "") -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        SEO_LUT + args, input=stdin, capture_output=True, text=True, timeout=60, check=False
    )


def test_build_writes_a_loadable_table_without_a_bar_off_a_terminal(
    built: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    config, out = built
    table = load_table(out, load_config(config).safety, "path")
    assert table.values.ndim == 3 and math.isfinite(float(table.values.min()))
    lip = out.with_name("small_lipschitz.npz")
    assert main(["build", "--config", str(config), "--method", "lipschitz", "--out", str(lip)]) == 0
    captured = capsys.readouterr()
    assert "T[lipschitz]" not in captured.err and "\r" not in captured.err  # tqdm draws only on a terminal
    assert f"wrote {lip}" in captured.out
    load_table(lip, load_config(config).safety, "lipschitz")


def _no_constant(name: str) -> float:
    raise AssertionError(f"not strict JSON: {name}")


def test_query_stdin_with_header(built: tuple[Path, Path]) -> None:
    config, out = built
    rows = "r,xi,beta,v\n12,3.14159,0,10\n1000,0,0,5\n8,3.1,0.1,10\n"
    proc = run(["query", "--config", str(config), "--lut", str(out)], rows)
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line, parse_constant=_no_constant) for line in proc.stdout.splitlines()]  # strict JSON
    assert [list(obj) for obj in lines] == [["r", "xi", "beta", "v", "delta_max_s"]] * 3
    table = load_table(out, load_config(config).safety, "path")
    assert lines[0]["delta_max_s"] == table.delta_max([(12.0, 3.14159)], 0.0, 10.0) > 0.0
    assert lines[1]["delta_max_s"] == "inf"  # heading away on a line: never unsafe; ∞ is written "inf"
    assert lines[2]["delta_max_s"] == 0.0  # within the first band of the barrier


def test_query_file_without_header(built: tuple[Path, Path], tmp_path: Path) -> None:
    config, out = built
    csv = tmp_path / "rows.csv"
    csv.write_text("15,2.5,0.2,8\n15,-2.5,-0.2,8\n", encoding="utf-8")
    proc = run(["query", "--config", str(config), "--lut", str(out), str(csv)])
    assert proc.returncode == 0, proc.stderr
    a, b = (json.loads(line) for line in proc.stdout.splitlines())
    assert a["delta_max_s"] == b["delta_max_s"]  # mirror symmetry


def test_query_uses_the_shipped_default_table() -> None:
    proc = run(["query"], "20,3.141592653589793,0,10\n")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    # Head-on at 20 m: s* = 20 − 7.69 = 12.3 m, ~1 s at 10 m/s accelerating at 3 m/s².
    assert 0.8 < result["delta_max_s"] < 1.05


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ("nan,0,0,1", "r = nan is not finite"),
        ("10,inf,0,1", "xi = inf is not finite"),
        ("-3,0,0,1", "r = -3.0 is negative"),
        ("10,0,0,-2", "v = -2.0 is negative"),
        ("10,0,0.9,2", "outside the steering range"),
        ("10,0,0", "expected 4 values"),
        ("10,zero,0,1", "not a number"),
    ],
)
def test_query_bad_rows_are_clear_errors(built: tuple[Path, Path], row: str, message: str) -> None:
    config, out = built
    proc = run(["query", "--config", str(config), "--lut", str(out)], f"12,3,0,10\n{row}\n")
    assert proc.returncode == 2
    assert "<stdin>:2:" in proc.stderr and message in proc.stderr
    assert len(proc.stdout.splitlines()) == 1  # the good row before it was answered


def test_query_rejects_table_of_other_parameters(built: tuple[Path, Path], tmp_path: Path) -> None:
    _, out = built
    other = write_config(tmp_path, "other.yaml", sigma=0.4)
    proc = run(["query", "--config", str(other), "--lut", str(out)], "12,3,0,10\n")
    assert proc.returncode == 2
    assert "other safety parameters" in proc.stderr and "sigma: table 0.48, configured 0.4" in proc.stderr


def test_query_rejects_corrupted_and_missing_files(built: tuple[Path, Path], tmp_path: Path) -> None:
    config, out = built
    broken = tmp_path / "broken.npz"
    broken.write_bytes(out.read_bytes()[:-100])
    proc = run(["query", "--config", str(config), "--lut", str(broken)], "12,3,0,10\n")
    assert proc.returncode == 2 and "not a readable seod table file" in proc.stderr
    proc = run(["query", "--config", str(config), "--lut", str(tmp_path / "none.npz")], "12,3,0,10\n")
    assert proc.returncode == 2 and "none.npz: no such file" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert main(["query", "--config", str(tmp_path / "none.yaml")]) == 2


def test_build_writes_only_where_out_says_and_never_over_a_file(built: tuple[Path, Path]) -> None:
    config, out = built
    proc = run(["build", "--config", str(config)])
    assert proc.returncode == 2 and "--out" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    before = out.read_bytes()
    proc = run(["build", "--config", str(config), "--method", "path", "--out", str(out), "--workers", "1"])
    assert proc.returncode == 2 and "exists; pass --force" in proc.stderr
    assert out.read_bytes() == before
    proc = run(
        ["build", "--config", str(config), "--method", "path", "--out", str(out), "--workers", "1", "--force"]
    )
    assert proc.returncode == 0, proc.stderr
    assert load_table(out, load_config(config).safety, "path").values.shape
