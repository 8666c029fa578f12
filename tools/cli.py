"""The one command-line convention of every seod command.

- `--version`, `--help` (every option has a help text), `-v/--verbose` (DEBUG), `-q/--quiet` (only
  warnings and errors; twice: only errors); one log format on stderr.
- One name per concept: `--config`, `--duration-s`, `--tau-ms`, `--out`, `--seed`.
- Exit codes, the same everywhere (README, "Exit codes"):
  0 ok · 1 the job failed (a drive that collided, a replay that differs, a process that died) ·
  2 usage or config error (a bad flag value, a missing or invalid input file) ·
  3 damaged input (a truncated or corrupt recording; what could be read was processed).
- A user's mistake is one line on stderr — `PROG: error: WHAT` — never a traceback; an unexpected
  error is one line too, with the traceback only under `-v`.

A command builds its parser with `parser()`, adds its options (the `add_*` helpers and the checked
types below), and hands its job to `run()`, which sets up logging and maps exceptions to exit codes.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

from seod import __version__

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_DAMAGED = 3

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"

log = logging.getLogger(__name__)


class UsageError(Exception):
    """A user's mistake in flags, values or input files: exit 2."""


class JobFailed(Exception):
    """The job ran and failed (a collision in a drive that must not collide, a replay difference): exit 1."""


class DamagedInput(Exception):
    """An input file is damaged; what could be read was processed: exit 3."""


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option's help ends with its default, unless the text already says it (`default: …`).

    A default of None, False or an empty list means "not given", which the help text explains."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (
            not action.option_strings
            or "default" in text
            or "%(default)" in text
            or default is None
            or default is False
            or default == []
            or default is argparse.SUPPRESS
            or isinstance(action, argparse._CountAction)
        ):
            return text
        if isinstance(default, (list, tuple)):
            shown = " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in default)
        elif isinstance(default, float):
            shown = f"{default:g}"
        else:
            shown = str(default)
        return f"{text} (default: {shown.replace('%', '%%')})"


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (`PROG: error: WHAT (see PROG --help)`), exit 2; help
    texts show each option's default (HelpFormatter), sub-commands' too."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def parser(prog: str, description: str, *, epilog: str | None = None) -> Parser:
    """A command's parser with --version, -v/--verbose and -q/--quiet."""
    p = Parser(
        prog=prog,
        description=description,
        epilog=epilog,
        formatter_class=HelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"{prog} (seod) {__version__}")
    verbosity = p.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="count", default=0, help="more log output (debug)")
    verbosity.add_argument(
        "-q", "--quiet", action="count", default=0, help="less log output: warnings and errors (-qq: errors)"
    )
    return p


def subparsers(p: argparse.ArgumentParser) -> argparse._SubParsersAction[Parser]:
    """Sub-commands whose parsers follow the convention too (one-line errors)."""
    return p.add_subparsers(dest="command", required=True, parser_class=Parser)


# --- checked value types (argparse turns their ValueError/ArgumentTypeError into one usage line) -------


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    value = _number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected an integer > 0, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def zenoh_endpoint(text: str) -> str:
    """PROTOCOL/ADDRESS:PORT, checked here rather than by Zenoh (whose errors name its Rust sources)."""
    from seod.endpoints import EndpointError, parse_locator

    try:
        parse_locator(text)
    except EndpointError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def existing_file(text: str) -> Path:
    path = Path(text).expanduser()
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return path


def config_file(text: str) -> Path:
    """A user's config file, or a shipped one named `shipped:NAME` (`shipped:inprocess.yaml`)."""
    from seod import resources

    if text.startswith(resources.SHIPPED):
        try:
            return resources.resolve_shipped(text)
        except FileNotFoundError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    path = Path(text).expanduser()
    if not path.is_file():
        hint = ""
        if text in resources.shipped_configs():
            hint = f" (the shipped one is shipped:{text})"
        raise argparse.ArgumentTypeError(f"{text}: no such file{hint}")
    return path


def existing_dir(text: str) -> Path:
    path = Path(text).expanduser()
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: no such directory")
    return path


# --- the shared options ---------------------------------------------------------------------------------


def add_config(p: argparse.ArgumentParser) -> None:
    from seod.config import DEFAULT_CONFIG

    p.add_argument(
        "--config",
        type=config_file,
        default=DEFAULT_CONFIG,
        help="vehicle config: a YAML file, or shipped:NAME for a shipped one (shipped:inprocess.yaml; "
        "default: shipped:default.yaml)",
    )


def add_duration(p: argparse.ArgumentParser, what: str = "stop after this long (s)") -> None:
    p.add_argument("--duration-s", type=positive_float, default=None, help=what)


def add_tau(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tau-ms", type=positive_float, default=None, help="tick period τ (default: the config's)"
    )


def add_zenoh(p: argparse.ArgumentParser, default: Path) -> None:
    """--zenoh-config FILE and --zenoh-listen ENDPOINT (repeatable): the same names in every command."""
    p.add_argument(
        "--zenoh-config",
        type=existing_file,
        default=default,
        help=f"Zenoh JSON5 config (default: {default.name})",
    )
    p.add_argument(
        "--zenoh-listen",
        action="append",
        type=zenoh_endpoint,
        metavar="ENDPOINT",
        help="listen here instead of the config's endpoints (repeatable), e.g. tls/127.0.0.1:7450 "
        "(default: the Zenoh config's endpoints)",
    )


def add_force(p: argparse.ArgumentParser, what: str = "replace output files that exist") -> None:
    p.add_argument("--force", action="store_true", help=what)


def refuse_existing(path: Path | None, force: bool, flag: str) -> None:
    """Outputs never overwrite: an existing `path` (a non-empty directory) is a usage error without --force."""
    if path is None or force:
        return
    if (path.is_dir() and any(path.iterdir())) or path.is_file():
        raise UsageError(f"{flag} {path}: exists; pass --force to replace it")


def require_extra(extra: str, modules: Sequence[str], why: str) -> None:
    """Refuse before any work when an optional dependency group is not installed."""
    import importlib.util

    def absent(module: str) -> bool:
        try:
            return importlib.util.find_spec(module) is None
        except (ImportError, ValueError):  # a broken install counts as missing
            return True

    missing = [m for m in modules if absent(m)]
    if missing:
        raise UsageError(
            f"{why} needs {', '.join(missing)} (the {extra!r} extra): pip install 'seod[{extra}]'"
        )


def progress(**kwargs: Any) -> Any:
    """A tqdm bar on stderr, drawn only on a terminal (a log file gets no \\r bars)."""
    from tqdm import tqdm

    return tqdm(file=sys.stderr, disable=not sys.stderr.isatty(), **kwargs)


# --- human output: numbers formatted, never a Python repr ------------------------------------------------


def percent(fraction: float | None, digits: int = 1) -> str:
    """0.9326 → '93.3 %'; None → '—'."""
    if fraction is None or not math.isfinite(fraction):
        return "—"
    return f"{100.0 * fraction:.{digits}f} %"


def counts(mapping: Mapping[Any, int]) -> str:
    """{'not_sent': 2, 'late': 1} → 'not_sent 2, late 1' (none: '—')."""
    return ", ".join(f"{k} {v}" for k, v in mapping.items()) or "—"


def setup_logging(verbose: int = 0, quiet: int = 0) -> None:
    level = logging.DEBUG if verbose else {0: logging.INFO, 1: logging.WARNING}.get(quiet, logging.ERROR)
    logging.basicConfig(level=level, format=LOG_FORMAT, stream=sys.stderr, force=True)
    # Libraries that log their life story at INFO (Dask's client and comm layer) speak only under -v.
    for chatty in ("distributed", "dask"):
        logging.getLogger(chatty).setLevel(logging.DEBUG if verbose else max(level, logging.WARNING))


_RUST_SOURCE = re.compile(r" at /\S+?\.rs:\d+(:\d+)?\.?")


def fail(prog: str, message: str) -> None:
    # Zenoh's errors carry the Rust source location of their origin: of no use to a user (issue 20).
    print(f"{prog}: error: {_RUST_SOURCE.sub('', message)}", file=sys.stderr)


def run(
    p: argparse.ArgumentParser,
    job: Callable[[argparse.Namespace], int | None],
    argv: Sequence[str] | None = None,
) -> int:
    """Parse, set up logging, run `job(args)`; map what it raises to the exit codes above."""
    from seod.config import ConfigError
    from seod.drivers import DriverError
    from seod.safety.table import LutError

    try:
        args = p.parse_args(argv)
    except SystemExit as exc:  # --help, --version, a usage error: already printed; return its code
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    setup_logging(getattr(args, "verbose", 0), getattr(args, "quiet", 0))
    try:
        code = job(args)
    except (UsageError, ConfigError, LutError) as exc:
        fail(p.prog, str(exc))
        return EXIT_USAGE
    except DriverError as exc:  # a bus or session the config names that cannot be opened
        fail(p.prog, str(exc))
        return EXIT_USAGE
    except DamagedInput as exc:
        fail(p.prog, str(exc))
        return EXIT_DAMAGED
    except JobFailed as exc:
        fail(p.prog, str(exc))
        return EXIT_FAILED
    except KeyboardInterrupt:
        fail(p.prog, "interrupted")
        return 130
    except BrokenPipeError:  # the reader went away (`| head`): nothing more to say to it
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED
    except Exception as exc:  # a bug or an environment problem: still one line unless asked for more
        if getattr(args, "verbose", 0):
            log.exception("unexpected error")
        fail(p.prog, f"{type(exc).__name__}: {exc} (run with -v for the traceback)")
        return EXIT_FAILED
    return EXIT_OK if code is None else code
