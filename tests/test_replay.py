"""seo-replay: the reference drive replays to the reference decisions; changes and damage are reported."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from seod_tools import replay as replay_cli

DATA = Path(__file__).resolve().parent / "data"
DRIVE = DATA / "drive"
REFERENCE = DATA / "drive.decisions.jsonl"


def test_reference_drive_replays_to_the_reference_decisions(tmp_path: Path) -> None:
    assert replay_cli.main([str(DRIVE), "--out", str(tmp_path / "d.jsonl"), "--ref", str(REFERENCE)]) == 0


def test_a_changed_decision_is_a_difference(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = REFERENCE.read_text().splitlines()
    for i, line in enumerate(lines[1:], start=1):  # flip the first gated decision of the camera
        row = json.loads(line)
        if row["decisions"].get("camera") == "gate":
            row["decisions"]["camera"] = "compute"
            lines[i] = json.dumps(row)
            tick = row["tick"]
            break
    else:
        pytest.fail("the reference drive has no gated camera sample")
    changed = tmp_path / "changed.jsonl"
    changed.write_text("\n".join(lines) + "\n")
    assert replay_cli.main([str(DRIVE), "--out", str(tmp_path / "d.jsonl"), "--ref", str(changed)]) == 1
    assert f"DIFF tick {tick}: decisions.camera: got 'gate', reference 'compute'" in capsys.readouterr().out


def test_truncated_drive_replays_up_to_the_damage_and_says_where(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    drive = tmp_path / "drive"
    shutil.copytree(DRIVE, drive)
    log = drive / "can.log"
    data = log.read_bytes()
    cut = len(data) // 2 + 7  # mid-line
    log.write_bytes(data[:cut])
    out = tmp_path / "d.jsonl"
    assert replay_cli.main([str(drive), "--out", str(out)]) == 3  # damaged input
    err = capsys.readouterr().err
    assert "damaged recording, replayed up to it" in err and "can.log: damaged at byte" in err
    replayed = len(out.read_text().splitlines()) - 1
    full = len(REFERENCE.read_text().splitlines()) - 1
    assert 0 < replayed < full


def test_the_log_goes_to_the_current_directory_and_never_over_a_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in DRIVE.iterdir())
    assert replay_cli.main([str(DRIVE)]) == 0
    assert (tmp_path / "decisions.jsonl").is_file()
    assert sorted(p.name for p in DRIVE.iterdir()) == before  # nothing written into the recording
    capsys.readouterr()
    assert replay_cli.main([str(DRIVE)]) == 2
    assert "decisions.jsonl exists; pass --force" in capsys.readouterr().err
    assert replay_cli.main([str(DRIVE), "--force"]) == 0


def test_not_a_recording_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert replay_cli.main([str(tmp_path / "absent")]) == 2
    assert replay_cli.main([str(tmp_path), "--out", str(tmp_path / "d.jsonl")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("seo-replay: error: ") for line in err)
