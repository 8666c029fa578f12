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
    "seo-service": ["seod_tools.service:parser"],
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


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_option_shows_its_default(command: str) -> None:
    """In the rendered help: an option that is not a switch, a counter or required says its default."""
    silent = []
    for builder in COMMANDS[command]:
        module, function = builder.split(":")
        for prog, a in _actions(getattr(importlib.import_module(module), function)()):
            switch = isinstance(a, (argparse._StoreTrueAction, argparse._CountAction, argparse._HelpAction,
                                    argparse._VersionAction, argparse._SubParsersAction))  # fmt: skip
            if not a.option_strings or switch or a.required:
                continue
            text = cli.HelpFormatter(prog)._get_help_string(a) or ""
            if "default" not in text and "required" not in text:
                silent.append(f"{prog} {a.option_strings[0]}")
    assert silent == []


def test_help_renders_list_and_float_defaults_plainly() -> None:
    proc = run("seo-eval", "--help")
    text = " ".join(proc.stdout.split())
    assert "obstacle counts (default: 0 2 4)" in text and "(default: 20 25)" in text and "[0, 2, 4]" not in text


def test_seo_lut_query_help_states_units_and_the_angle_convention() -> None:
    text = run("seo-lut", "query", "--help").stdout
    for needle in ("m (>= 0)", "rad, wrapped to [−π, π]", "ξ = ±π heads straight at the obstacle", "m/s",
                   "Δmax in seconds"):  # fmt: skip
        assert needle in text, needle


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


# --- the wheel as a user meets it (issue 20 item 6) -------------------------------------------------


def test_a_shipped_config_can_be_named_from_any_directory(tmp_path: Path) -> None:
    proc = run("seo-demo", "--config", "shipped:inprocess.yaml", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    proc = run("seo-demo", "--config", "shipped:config/vcan.yaml", cwd=tmp_path)  # as meta.yaml names it
    assert proc.returncode == 0, proc.stderr
    proc = run("seod", "--config", "inprocess.yaml", cwd=tmp_path)  # a bare name is a user's path
    assert proc.returncode == 2 and "(the shipped one is shipped:inprocess.yaml)" in one_line_error(proc, "seod")


@pytest.mark.parametrize("name", ["shipped:nope.yaml", "shipped:../../../etc/passwd", "shipped:"])
def test_an_unknown_shipped_name_lists_the_shipped_configs(name: str, tmp_path: Path) -> None:
    proc = run("seo-demo", "--config", name, cwd=tmp_path)
    assert proc.returncode == 2
    line = one_line_error(proc, "seo-demo")
    assert "inprocess.yaml" in line and "default.yaml" in line


BLOCK_MATPLOTLIB = """
import sys
class Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("matplotlib", "distributed"):
            raise ModuleNotFoundError(name)
        return None
sys.meta_path.insert(0, Absent())
from seod_tools.eval import main
sys.exit(main(sys.argv[1:]))
"""


def test_seo_eval_without_the_eval_extra_fails_before_the_first_drive(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", BLOCK_MATPLOTLIB, "--out", str(tmp_path / "r"), "--runs", "1"],
        capture_output=True, text=True, timeout=60, check=False, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == cli.EXIT_USAGE
    assert "pip install 'seod[eval]'" in one_line_error(proc, "seo-eval") and "matplotlib" in proc.stderr
    assert not (tmp_path / "r").exists() and "drives" not in proc.stdout


def test_seo_eval_refuses_a_non_empty_out_without_force(tmp_path: Path) -> None:
    out = tmp_path / "r"
    out.mkdir()
    (out / "results.json").write_text("{}", encoding="utf-8")
    proc = run("seo-eval", "--out", str(out), "--runs", "1", cwd=tmp_path)
    assert proc.returncode == 2 and "pass --force" in one_line_error(proc, "seo-eval")
    assert (out / "results.json").read_text(encoding="utf-8") == "{}"


def test_seod_refuses_to_overwrite_its_outputs_without_force(tmp_path: Path) -> None:
    for flag in ("--summary-json", "--rrd"):
        existing = tmp_path / f"x{flag}"
        existing.write_text("keep", encoding="utf-8")
        proc = run("seod", "--config", "shipped:inprocess.yaml", flag, str(existing), cwd=tmp_path)
        assert proc.returncode == 2 and f"{flag} {existing}: exists; pass --force" in one_line_error(proc, "seod")
        assert existing.read_text(encoding="utf-8") == "keep"


# --- output as a person reads it (issue 20 item 8) --------------------------------------------------


def test_numbers_are_formatted_never_python_reprs() -> None:
    from seod.daemon import format_summary

    assert cli.percent(0.9325570294139158) == "93.3 %" and cli.percent(None) == "—"
    assert cli.counts({"not_sent": 2, "late": 1}) == "not_sent 2, late 1" and cli.counts({}) == "—"
    summary = {
        "ticks": 485, "stale_critical_ticks": 3, "filter_interventions": 9, "offloads": 20,
        "accepted_offloads": 18, "fallbacks": 2, "fallback_reasons": {"not_sent": 2},
        "energy_j": {"baseline": 82.611, "seo": 15.169, "per_model": {"camera": {"baseline": 55.0, "seo": 10.1}}},
        "gain": {"combined": 0.8163778, "per_model": {"camera": 0.8163636}},
    }  # fmt: skip
    text = format_summary(summary)
    assert "fallbacks 2: not_sent 2)" in text and "81.6 %" in text
    assert "{" not in text and "0.816" not in text


def test_progress_bars_only_on_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    with cli.progress(total=3, desc="x") as bar:  # stderr is captured here: not a terminal
        bar.update(3)
    assert capsys.readouterr().err == ""


def test_dask_is_quiet_unless_verbose() -> None:
    import logging

    pytest.importorskip("distributed")
    try:
        cli.setup_logging(0, 0)
        assert not logging.getLogger("distributed.client").isEnabledFor(logging.INFO)
        assert not logging.getLogger("distributed.comm.tcp").isEnabledFor(logging.INFO)
        cli.setup_logging(1, 0)
        assert logging.getLogger("distributed.comm.tcp").isEnabledFor(logging.INFO)
    finally:
        cli.setup_logging(0, 0)
