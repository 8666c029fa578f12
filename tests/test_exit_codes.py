"""The README's exit-code table, walked with the real commands as subprocesses (issue 20).

| code | meaning |
| 0 | ok |
| 1 | the job failed (… a replay differs from its reference …) |
| 2 | usage or config error: a bad flag or value, a missing or invalid input file, … a bus or session
      that cannot be opened |
| 3 | damaged input (replayed up to the damage, which is named) |

Every case: the code, one line naming what is wrong on stderr, no traceback, no Rust source path, and
(where the issue timed it) an answer in seconds.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"
BIN = Path(sys.executable).parent


@dataclass(frozen=True)
class Case:
    id: str
    argv: list[str]
    code: int
    says: str  # on stderr
    within_s: float = 120.0


def closed_port() -> int:
    with socket.socket() as s:  # bound, then closed: nothing listens there
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run(argv: list[str], cwd: Path, timeout_s: float) -> tuple[subprocess.CompletedProcess[str], float]:
    start = time.monotonic()
    try:
        done = subprocess.run(
            [str(BIN / argv[0]), *argv[1:]],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"{' '.join(argv)}: no exit within {timeout_s:g} s")
    return done, time.monotonic() - start


def check(case: Case, cwd: Path) -> subprocess.CompletedProcess[str]:
    done, seconds = run(case.argv, cwd, case.within_s + 60)
    assert done.returncode == case.code, (done.returncode, done.stderr[-1500:])
    assert case.says in done.stderr, done.stderr[-1500:]
    assert "Traceback" not in done.stderr and ".rs:" not in done.stderr, done.stderr[-1500:]
    assert seconds < case.within_s, seconds
    return done


DRIVE = DATA / "drive"  # the reference drive (make replay-ref) and its decisions
REFERENCE = DATA / "drive.decisions.jsonl"


USAGE = [
    Case(
        "record --seed -1",
        ["seo-record", "--seed", "-1", "--out", "r"],
        2,
        "argument --seed: expected an integer >= 0",
    ),
    Case(
        "eval --seed -1",
        ["seo-eval", "--seed", "-1", "--out", "d"],
        2,
        "argument --seed: expected an integer >= 0",
    ),
    Case(
        "sensor-gating --seed -1",
        ["seo-eval", "sensor-gating", "--seed", "-1"],
        2,
        "argument --seed: expected an integer >= 0",
    ),
    Case(
        "eval --obstacles 3 (no scenario)",
        ["seo-eval", "--obstacles", "3", "--runs", "1", "--out", "d"],
        2,
        "argument --obstacles: no scenario for 3 obstacles",
        60,
    ),
    Case(
        "eval on an unreachable Dask scheduler",
        [
            "seo-eval",
            "--backend",
            "dask",
            "--scheduler",
            "tcp://127.0.0.1:{port}",
            "--runs",
            "1",
            "--obstacles",
            "0",
            "--methods",
            "gating",
            "--controls",
            "filtered",
            "--expiration",
            "path",
            "--tau-ms",
            "20",
            "--out",
            "d",
        ],
        2,
        "no Dask scheduler answered within 5 s",
        # seo-eval's connect timeout (Dask's own default is 30 s; the connection alone is timed in
        # test_eval_failures): the whole command, Python and Dask start-up included, on a loaded machine
        45,
    ),
    Case(
        "edge --zenoh-listen garbage", ["seo-edge", "--zenoh-listen", "garbage"], 2, "argument --zenoh-listen"
    ),
    Case("replay: not a recording", ["seo-replay", "."], 2, "seo-replay: error:"),
]


@pytest.mark.parametrize("case", USAGE, ids=[c.id for c in USAGE])
def test_usage_and_config_errors_exit_2(case: Case, tmp_path: Path) -> None:
    argv = [a.replace("{port}", str(closed_port())) for a in case.argv]
    check(Case(case.id, argv, case.code, case.says, case.within_s), tmp_path)
    assert not (tmp_path / "d").exists() and not (tmp_path / "r").exists()  # refused before any work


def test_a_bus_that_cannot_be_opened_exits_2_with_its_cause(tmp_path: Path) -> None:
    if Path("/sys/class/net/vcan0").exists():
        pytest.skip("this host has vcan0: seo-run --config config/vcan.yaml would run")
    # config/vcan.yaml with gating instead of offloading: no seo-edge on the fixed port 7447, which
    # another run on this machine may hold (the case is the CAN bus, not the edge).
    import yaml

    pipelines = yaml.safe_load((ROOT / "config" / "default.yaml").read_text())["pipelines"]
    for p in pipelines:
        if p.get("optimization") == "offload":
            p["optimization"] = "gating"
        if "model" in p:
            p["model"] = str((ROOT / "config" / p["model"]).resolve())
    site = tmp_path / "vcan_site.yaml"
    site.write_text(yaml.safe_dump({"extends": "vcan.yaml", "pipelines": pipelines}))  # the shipped one
    done = check(
        Case(
            "run vcan without vcan0",
            ["seo-run", "--config", str(site), "--out", str(tmp_path / "o")],
            2,
            "[Errno 97]",
        ),
        tmp_path,
    )
    assert "driver 'can_radar' for radar failed to start" in done.stderr


@pytest.mark.parametrize(
    ("damage", "says"),
    [("missing", "meta.yaml: No such file or directory"), ("not YAML", "meta.yaml: not valid YAML")],
)
def test_a_missing_or_damaged_meta_yaml_exits_3_naming_it(tmp_path: Path, damage: str, says: str) -> None:
    drive = tmp_path / "drive"
    shutil.copytree(DRIVE, drive)
    meta = drive / "meta.yaml"
    if damage == "missing":
        meta.unlink()
    else:
        meta.write_text("x: [\n")
    done = check(Case(damage, ["seo-replay", str(drive), "--out", "d.jsonl"], 3, says), tmp_path)
    assert "damaged recording" in done.stderr
    assert len((tmp_path / "d.jsonl").read_text().splitlines()) > 100  # the drive replayed in full


def test_meta_yaml_of_another_shape_or_format_is_named(tmp_path: Path) -> None:
    from seod_tools.replay import meta_problem

    drive = tmp_path / "drive"
    shutil.copytree(DRIVE, drive)
    assert meta_problem(drive) is None
    (drive / "meta.yaml").write_text("- 1\n")
    assert "meta.yaml: expected a mapping, got list" in str(meta_problem(drive))
    (drive / "meta.yaml").write_text("format: other/9\n")
    assert "meta.yaml: format: expected 'seod-recording/2', got 'other/9'" in str(meta_problem(drive))


def test_a_replay_that_matches_is_0_and_one_that_differs_is_1(tmp_path: Path) -> None:
    check(
        Case("matches", ["seo-replay", str(DRIVE), "--out", "d0.jsonl", "--ref", str(REFERENCE)], 0, ""),
        tmp_path,
    )
    lines = REFERENCE.read_text().splitlines()
    row = json.loads(lines[5])
    row["window"] += 1
    lines[5] = json.dumps(row)
    (tmp_path / "changed.jsonl").write_text("\n".join(lines) + "\n")
    done = check(
        Case(
            "differs",
            ["seo-replay", str(DRIVE), "--out", "d1.jsonl", "--ref", "changed.jsonl"],
            1,
            "differences",
        ),
        tmp_path,
    )
    assert f"DIFF tick {row['tick']}: window" in done.stdout
