"""seo-lut: build the safety expiration table T, or query it (SEO.md §4).

    seo-lut build --out F [--config F] [--method path|lipschitz] [--workers N] [--force]
    seo-lut query [--config F] [--lut F] [--method path|lipschitz] [CSV]

`build` writes only where `--out` says and never over an existing file without `--force` (the shipped
tables change through `make luts`). `query` reads rows `r,xi,beta,v` (header optional) from CSV or
stdin and prints one JSON object per row.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TextIO

from seod_tools import cli

from seod import strict_json
from seod.config import SafetyConfig, load_config
from seod.safety.expiration import BoundMethod
from seod.safety.table import ExpirationTable, load_table
from seod.safety.table_build import build_table, build_work

FIELDS = ("r", "xi", "beta", "v")
QUERY_UNITS = """\
input rows (CSV, header `r,xi,beta,v` optional; `#` starts a comment line):
  r     distance from the vehicle's reference point to the obstacle, m (>= 0)
  xi    relative angle ξ = atan2(y_v − y_o, x_v − x_o) − yaw, rad, wrapped to [−π, π]:
        ξ = ±π heads straight at the obstacle, ξ = 0 heads away from it
  beta  slip angle β = atan(l_r/(l_f+l_r)·tan δ_f), rad, within ±β_max of the table (the steering range)
  v     speed, m/s (>= 0)
output: one strict-JSON object per row, the inputs and `delta_max_s` — Δmax in seconds (a finite lower
  bound beyond the table's horizon; "inf" only where the held path provably never comes near).
example:
  printf 'r,xi,beta,v\\n10,3.0,0.0,10\\n' | seo-lut query
"""


class InputError(cli.UsageError):
    """A query row that is not four finite numbers in range."""


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-lut", __doc__.split("\n\n")[0])
    sub = cli.subparsers(p)
    b = sub.add_parser("build", help="build a table from the configured safety parameters")
    q = sub.add_parser(
        "query",
        help="print Δmax for rows r,xi,beta,v",
        description="Print the safety expiration time Δmax for each state row `r,xi,beta,v` (SEO.md §3–§4).",
        epilog=QUERY_UNITS,
    )
    for s in (b, q):
        cli.add_config(s)
        s.add_argument(
            "--method", choices=("path", "lipschitz"), help="expiration method (default: safety.method)"
        )
    b.add_argument("--out", type=Path, required=True, help="output .npz file")
    b.add_argument("--force", action="store_true", help="replace --out if it exists")
    b.add_argument(
        "--workers", type=cli.positive_int, default=min(2, os.cpu_count() or 1), help="processes (default: 2)"
    )
    q.add_argument("--lut", type=cli.existing_file, help="table file (default: the configured table)")
    q.add_argument("csv", nargs="?", type=cli.existing_file, help="CSV file (default: stdin)")
    return p


def _safety(config: Path, method: str | None) -> SafetyConfig:
    cfg = load_config(config).safety
    if method is not None and method != cfg.method:
        # The configured `lut` names the table of the configured method only.
        cfg = dataclasses.replace(cfg, method=method, lut=None)  # type: ignore[arg-type]
    return cfg


def build(args: argparse.Namespace) -> int:
    cfg = _safety(args.config, args.method)
    method: BoundMethod = cfg.method
    out: Path = args.out
    if out.exists() and not args.force:
        raise cli.UsageError(f"{out} exists; pass --force to replace it")
    start = time.monotonic()
    with cli.progress(total=build_work(cfg, method), unit="node", unit_scale=True, desc=f"T[{method}]") as bar:
        table = build_table(cfg, method, out, workers=max(1, args.workers), progress=bar.update)
    print(
        f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB, cells {table.values.shape}, "
        f"{time.monotonic() - start:.1f} s)"
    )
    return 0


def _rows(stream: TextIO, name: str) -> Iterator[tuple[int, tuple[float, float, float, float]]]:
    for line_no, row in enumerate(csv.reader(stream), start=1):
        cells = [c.strip() for c in row]
        if not cells or all(not c for c in cells) or cells[0].startswith("#"):
            continue
        if line_no == 1 and [c.lower() for c in cells] == list(FIELDS):
            continue  # header
        if len(cells) != 4:
            raise InputError(f"{name}:{line_no}: expected 4 values r,xi,beta,v, got {len(cells)}")
        try:
            values = tuple(float(c) for c in cells)
        except ValueError:
            raise InputError(f"{name}:{line_no}: not a number in {','.join(cells)!r}") from None
        yield line_no, (values[0], values[1], values[2], values[3])


def _check_row(where: str, row: tuple[float, float, float, float], table: ExpirationTable) -> None:
    for key, value in zip(FIELDS, row, strict=True):
        if not math.isfinite(value):
            raise InputError(f"{where}: {key} = {value} is not finite")
    r, _, beta, v = row
    if r < 0.0:
        raise InputError(f"{where}: r = {r} is negative (a distance)")
    if v < 0.0:
        raise InputError(f"{where}: v = {v} is negative (a speed)")
    limit = table.grid.beta_max
    if abs(beta) > limit * (1.0 + 1e-12):
        raise InputError(f"{where}: beta = {beta} is outside the steering range ±{limit:.6f} rad")


def query(args: argparse.Namespace) -> int:
    cfg = _safety(args.config, args.method)
    table = load_table(args.lut or cfg.lut_path, cfg, cfg.method)
    name = str(args.csv) if args.csv else "<stdin>"
    try:
        stream: TextIO = args.csv.open(encoding="utf-8", newline="") if args.csv else sys.stdin
    except OSError as exc:
        raise InputError(f"{name}: cannot read ({exc.strerror})") from None
    try:
        for line_no, row in _rows(stream, name):
            _check_row(f"{name}:{line_no}", row, table)
            r, xi, beta, v = row
            result = {
                "r": r,
                "xi": xi,
                "beta": beta,
                "v": v,
                "delta_max_s": table.delta_max([(r, xi)], beta, v),
            }
            print(strict_json.dumps(result), flush=False)  # ∞ is written "inf"
    finally:
        if args.csv:
            stream.close()
    sys.stdout.flush()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return cli.run(parser(), lambda args: build(args) if args.command == "build" else query(args), argv)


if __name__ == "__main__":
    sys.exit(main())
