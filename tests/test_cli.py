"""The one CLI convention (seod_tools.cli): --version/--help, checked values, one-line errors, exit codes."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
from pathlib import Path

import pytest
from seod_tools import cli

from seod import __version__
from seod.config import ConfigError

# Commands on the convention: console script → its parser functions ("module:function").
COMMANDS = {
    "seo-demo": ["seod_tools.demo:parser"],
    "seo-lut": ["seod_tools.lut:parser"],
    "seo-plant": ["seod_tools.plant:parser"],
    "seo-replay": ["seod_tools.replay:parser"],
    "seod": ["seod_tools.daemon:parser"],
    "seo-record": ["seod_tools.record:parser"],
    "seo-edge": ["seod_tools.edge:parser"],
    "seo-run": ["seod_tools.run:parser"],
    "seo-pki": ["seod_tools.pki:parser"],
    "seo-eval": [
        "seod_tools.eval:_protocol_parser",
        "seod_tools.eval:_sensor_parser",
        "seod_tools.eval_fleet:parser",
    ],
}
BIN = Path(sys.executable).parent


def run(command: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / command), *args], capture_output=True, text=True, timeout=60, check=False, cwd=cwd
    )


def one_line_error(proc: subprocess.CompletedProcess[str], command: str) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    head, sep, _ = lines[0].partition(": error: ")
    assert sep and head.split()[0] == command, lines[0]  # `seo-lut query: error: …` for a sub-command
    assert "Traceback" not in proc.stderr
    return lines[0]


def _actions(p: argparse.ArgumentParser) -> list[tuple[str, argparse.Action]]:
    found = [(p.prog, a) for a in p._actions]
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                found += _actions(sub)
    return found


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_version_and_help_exit_0(command: str, tmp_path: Path) -> None:
    proc = run(command, "--version", cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip() == f"{command} (seod) {__version__}"
    proc = run(command, "--help", cwd=tmp_path)
    assert proc.returncode == 0 and "--verbose" in proc.stdout and "--quiet" in proc.stdout


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_option_has_help_text(command: str) -> None:
    missing = [
        f"{prog} {a.option_strings or a.dest}"
        for builder in COMMANDS[command]
        for prog, a in _actions(
            getattr(importlib.import_module(builder.split(":")[0]), builder.split(":")[1])()
        )
        if not a.help and not isinstance(a, argparse._SubParsersAction)
    ]
    assert missing == []


@pytest.mark.parametrize(
    ("command", "args", "expected"),
    [
        ("seo-demo", ["--speed-kmh", "-3"], "expected a number > 0"),
        ("seo-demo", ["--road-m", "nan"], "expected a finite number"),
        ("seo-plant", ["--duration-s", "-3"], "expected a number > 0"),
        ("seo-plant", ["--tau-ms", "fast"], "expected a number"),
        ("seo-lut", ["build", "--out", "t.npz", "--workers", "0"], "expected an integer > 0"),
        ("seo-demo", ["--no-such-flag"], "unrecognized arguments"),
        ("seo-eval", ["--out", "x", "--runs", "-1"], "expected an integer > 0"),
        ("seo-eval", ["sensor-gating", "--tau-ms", "0"], "expected a number > 0"),
        ("seo-eval", ["--runs", "2"], "the following arguments are required: --out"),
        ("seo-eval", ["fleet", "--vehicles", "0"], "expected an integer > 0"),
        ("seod", ["--duration-s", "-3"], "expected a number > 0"),
        ("seod", ["--keep-runs", "0"], "expected an integer > 0"),
        ("seo-record", ["--scenario", "straight_0", "--out", "r", "--tau-ms", "0"], "expected a number > 0"),
        ("seo-edge", ["--workers", "0"], "expected an integer > 0"),
        ("seo-edge", ["--model", "camera"], "expected NAME=PATH"),
        ("seo-run", ["--duration-s", "-3"], "expected a number > 0"),
        ("seo-pki", ["init", "x", "--days", "0"], "expected an integer > 0"),
        ("seo-demo", ["--verbose", "--quiet"], "not allowed with"),
    ],
)
def test_a_bad_flag_value_is_one_line_and_exit_2(
    command: str, args: list[str], expected: str, tmp_path: Path
) -> None:
    proc = run(command, *args, cwd=tmp_path)
    assert proc.returncode == 2
    assert expected in one_line_error(proc, command)


@pytest.mark.parametrize(
    ("command", "args"),
    [
        ("seo-demo", ["--config", "absent.yaml"]),
        ("seo-plant", ["--config", "absent.yaml"]),
        ("seo-lut", ["query", "absent.csv"]),
        ("seo-lut", ["query", "--lut", "absent.npz"]),
        ("seo-replay", ["absent.dir"]),
        ("seo-eval", ["sensor-gating", "--config", "absent.yaml"]),
        ("seod", ["--config", "absent.yaml"]),
        ("seo-record", ["--scenario", "absent.yaml", "--out", "r"]),
        ("seo-edge", ["--config", "absent.yaml"]),
        ("seo-edge", ["--model", "camera=absent.onnx"]),
        ("seo-run", ["--config", "absent.yaml"]),
        ("seo-pki", ["show", "absent.pem"]),
    ],
)
def test_a_missing_input_file_is_one_line_and_exit_2(command: str, args: list[str], tmp_path: Path) -> None:
    proc = run(command, *args, cwd=tmp_path)
    assert proc.returncode == 2
    assert "absent." in one_line_error(proc, command)


def test_an_invalid_config_is_one_line_naming_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: default.yaml\nruntime: {tau_ms: -20}\n", encoding="utf-8")
    proc = run("seo-demo", "--config", str(bad), cwd=tmp_path)
    assert proc.returncode == 2
    line = one_line_error(proc, "seo-demo")
    assert "bad.yaml" in line and "runtime.tau_ms" in line


def _job_raising(exc: BaseException) -> int:
    raise exc


@pytest.mark.parametrize(
    ("exc", "code"),
    [
        (cli.UsageError("bad value"), cli.EXIT_USAGE),
        (ConfigError(Path("c.yaml"), "k", "a number", "x"), cli.EXIT_USAGE),
        (cli.JobFailed("the drive collided"), cli.EXIT_FAILED),
        (cli.DamagedInput("can.log: damaged at byte 12"), cli.EXIT_DAMAGED),
        (RuntimeError("surprise"), cli.EXIT_FAILED),
    ],
)
def test_run_maps_exceptions_to_exit_codes_with_one_line(
    exc: BaseException, code: int, capsys: pytest.CaptureFixture[str]
) -> None:
    p = cli.parser("seo-x", "test")
    assert cli.run(p, lambda args: _job_raising(exc), []) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("seo-x: error: ")


def test_verbose_shows_the_traceback_of_an_unexpected_error(capsys: pytest.CaptureFixture[str]) -> None:
    p = cli.parser("seo-x", "test")
    assert cli.run(p, lambda args: _job_raising(RuntimeError("surprise")), ["-v"]) == cli.EXIT_FAILED
    assert "Traceback" in capsys.readouterr().err


def test_run_returns_the_jobs_code_and_0_for_none() -> None:
    p = cli.parser("seo-x", "test")
    assert cli.run(p, lambda args: None, []) == 0
    assert cli.run(p, lambda args: 1, []) == 1
    assert cli.run(p, lambda args: 0, ["--bogus"]) == cli.EXIT_USAGE


def test_seo_record_refuses_a_non_empty_directory_without_force(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    out.mkdir()
    (out / "notes.txt").write_text("mine", encoding="utf-8")
    args = ["--scenario", "straight_0", "--out", str(out), "--duration-s", "0.5"]
    proc = run("seo-record", *args, cwd=tmp_path)
    assert proc.returncode == 2 and "not empty; pass --force" in one_line_error(proc, "seo-record")
    assert (out / "notes.txt").read_text(encoding="utf-8") == "mine" and sorted(out.iterdir()) == [
        out / "notes.txt"
    ]
    proc = run("seo-record", *args, "--force", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not (out / "notes.txt").exists() and (out / "meta.yaml").is_file()
    (tmp_path / "file").write_text("x", encoding="utf-8")
    proc = run("seo-record", "--scenario", "straight_0", "--out", str(tmp_path / "file"), cwd=tmp_path)
    assert proc.returncode == 2 and "not a directory" in one_line_error(proc, "seo-record")


def test_seod_start_up_mistakes_are_one_line(tmp_path: Path) -> None:
    bad_bus = tmp_path / "bus.yaml"
    bad_bus.write_text(
        "extends: inprocess.yaml\n"
        "pipelines:\n"
        "  - {name: radar, subset: critical, period_ms: 20, sensor: navtech_cts350x, driver: no_such_driver}\n",
        encoding="utf-8",
    )
    proc = run("seod", "--config", str(bad_bus), "--no-offload", "--duration-s", "0.2", cwd=tmp_path)
    assert proc.returncode == 2
    assert "no_such_driver" in one_line_error(proc, "seod")
