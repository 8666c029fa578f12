"""The main job across processes (CAN hub + seo-edge + seo-plant + seod on loopback), and seod as a service.

Real processes, real buses and sessions on free ports of 127.0.0.1; each test stops what it started.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from seod_tools import run as run_cli
from seod_tools.testbed import config_tree

from seod import resources
from seod.adapters.rrd_reader import read_scalars

BIN = Path(sys.executable).parent


def check_summary(summary: dict[str, object], rrd: Path, min_ticks: int, strict_gains: bool = True) -> None:
    energy = summary["energy_j"]
    assert isinstance(energy, dict)
    per_model = energy["per_model"]
    assert energy["seo"] == pytest.approx(sum(m["seo"] for m in per_model.values()))
    assert energy["baseline"] == pytest.approx(sum(m["baseline"] for m in per_model.values()))
    gains = summary["gain"]
    assert isinstance(gains, dict)
    # A run stopped within the first window may not have computed a model yet: its gain is then exactly 1.
    low, high = (0.0, 1.0)
    for name, gain in [("combined", gains["combined"]), *gains["per_model"].items()]:
        assert (low < gain < high) if strict_gains else (low <= gain <= high), name
    ticks = summary["ticks"]
    assert isinstance(ticks, int) and ticks >= min_ticks
    delta_max = read_scalars(rrd, "seo/delta_max_ticks")
    assert len(delta_max) >= ticks - 1
    total = read_scalars(rrd, "energy/total/seo")
    assert total[max(total)] == pytest.approx(energy["seo"], rel=1e-6)


@pytest.mark.integration
def test_main_job_across_processes(tmp_path: Path) -> None:
    config, ports = config_tree(tmp_path)
    out = tmp_path / "out"
    assert run_cli.main(["--config", str(config), "--out", str(out), "--duration-s", "4"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    check_summary(summary, out / "run.rrd", min_ticks=150)
    assert summary["collisions"] == 0
    assert summary["offloads"] > 0, "the camera and LiDAR offload to the real seo-edge"
    # Every offload sent ends accepted or in a fallback; a fallback for a window whose request was never
    # sent (no frame yet when the offload was due) is reported apart, as "not_sent".
    not_sent = summary["fallback_reasons"].get("not_sent", 0)
    assert summary["accepted_offloads"] + summary["fallbacks"] - not_sent <= summary["offloads"]
    assert summary["ticks"] == pytest.approx(summary["run_s"] / 0.02, rel=0.1), "seod keeps τ = 20 ms"
    # The drive is the plant's 4 s, from its own start: a slow start-up of the plant does not shorten it.
    plant = plant_summary(out / "logs" / "seo-plant.log")
    assert plant["ticks"] == pytest.approx(4.0 / 0.02, rel=0.1), "the plant keeps τ = 20 ms for its 4 s"
    assert summary["ticks"] >= plant["ticks"], "seod ran through the whole drive (it starts first)"
    for port in ports:  # every process seo-run started is gone: nothing listens on its ports
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", port)) != 0, port


@pytest.mark.integration
def test_the_main_job_driven_to_the_end_of_the_road_exits_0(tmp_path: Path) -> None:
    """seod stops itself at the plant's last frame; seo-run waits for its close (it once SIGTERMed a
    closing seod: exit 1 after a complete drive)."""
    config, _ = config_tree(tmp_path)
    out = tmp_path / "out"
    assert run_cli.main(["--config", str(config), "--out", str(out), "--duration-s", "60"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] is True and summary["collisions"] == 0
    assert plant_summary(out / "logs" / "seo-plant.log")["truth"]["finished"] is True  # type: ignore[index]


def plant_summary(log: Path) -> dict[str, object]:
    """The plant's last JSON line (`"event": "stopped"`): what it drove."""
    lines = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]
    stopped = [line for line in lines if line.get("event") == "stopped"]
    assert stopped, f"the plant wrote no summary in {log}"
    return stopped[-1]


@pytest.mark.integration
def test_seod_notifies_systemd_and_stops_cleanly_on_sigterm(tmp_path: Path) -> None:
    notify_path = tmp_path / "notify.sock"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_path))
    notify.settimeout(30.0)
    rrd, summary_path = tmp_path / "run.rrd", tmp_path / "summary.json"
    proc = subprocess.Popen(
        [
            str(BIN / "seod"),
            "--config",
            str(resources.shipped_config("inprocess.yaml")),
            "--no-offload",
            "--rrd",
            str(rrd),
            "--summary-json",
            str(summary_path),
        ],
        env={**os.environ, "NOTIFY_SOCKET": str(notify_path), "WATCHDOG_USEC": "400000"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        messages: list[str] = []
        deadline = time.monotonic() + 30
        while "WATCHDOG=1" not in messages and time.monotonic() < deadline:
            messages += notify.recv(4096).decode().splitlines()
        assert "READY=1" in messages and "WATCHDOG=1" in messages
        assert messages.index("READY=1") < messages.index("WATCHDOG=1")
        time.sleep(1.0)  # mid-run: the in-process drive takes ~9 s
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        notify.close()
    summary = json.loads(summary_path.read_text())
    check_summary(summary, rrd, min_ticks=25, strict_gains=False)
    assert summary["finished"] is False, "stopped mid-run, before the end of the road"


@pytest.mark.integration
def test_a_failed_plant_stops_the_main_job(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config, ports = config_tree(tmp_path, scenario=str(tmp_path / "no_such_scenario.yaml"))
    start = time.monotonic()
    code = run_cli.main(["--config", str(config), "--out", str(tmp_path / "out"), "--duration-s", "30"])
    assert code == 1
    assert "seo-plant exited with code" in capsys.readouterr().err
    assert time.monotonic() - start < 25, "seod was stopped, not left to drive on stale radar"
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["stale_critical_ticks"] == summary["ticks"]  # never a radar scan: full rate throughout
    for port in ports:
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", port)) != 0, port
