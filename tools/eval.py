"""seo-eval: reproduce the experiment protocol of SEO.md §9 in virtual time; tables, plots, JSON.

seo-eval --out DIR [--config F] [--runs N] [--obstacles 0 2 4] [--methods offloading gating]
         [--controls filtered unfiltered] [--expiration lipschitz path oracle] [--tau-ms 20 25]
         [--seed S] [--backend process|dask|serial] [--workers N] [--scheduler tcp://127.0.0.1:8786]
seo-eval sensor-gating [--config F] [--window W] [--tau-ms T] [--runs N] --json
seo-eval fleet [--vehicles 1 8 64 256] [--edges 1 4] [--json]   (seod_tools.eval_fleet)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from seod_experiments.closed_loop import OUTCOMES
from seod_experiments.executors import Mapper, dask_map, default_workers, process_map, serial_map
from seod_experiments.grid import (
    CONTROLS,
    DEFAULT_EXPIRATIONS,
    EXPIRATIONS,
    OBSTACLES,
    TAUS_MS,
    TECHNIQUES,
    EvaluationGrid,
    RunSpec,
    variant,
)
from seod_experiments.plots import plot
from seod_experiments.report import markdown_tables, results_document, summarise
from seod_experiments.runs import check_variant, run_grid
from seod_experiments.sensor_gating import sensor_gating_table
from seod_tools import cli
from tqdm import tqdm

from seod import strict_json
from seod.config import DEFAULT_CONFIG, Config, load_config

CELL_OVERRIDES = (
    "A protocol cell runs on --config F with these fields overridden: runtime.tau_ms (--tau-ms); the "
    "optimizable pipelines' period_ms, scaled with τ (p = k·τ in F stays k·τ); their optimization "
    "(--methods: gating | offload); safety.filtered (--controls); safety.method and safety.expiration "
    "(--expiration; oracle: Δmax computed directly, no table; online: the certified walk per window within "
    "safety.online's step budget, the table as its fallback). Everything else in F is used as it is: max_window, safety "
    "parameters, platform profile, sensor sheets, radio, controller, models, offload settings."
)


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def _protocol_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "seo-eval",
        "Reproduce the SEO experiment protocol (SEO.md §9); `seo-eval sensor-gating --help` for §6.",
        epilog=CELL_OVERRIDES,
    )
    p.add_argument(
        "--config", type=cli.existing_file, default=DEFAULT_CONFIG, help="base config of every cell"
    )
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument(
        "--runs", type=cli.positive_int, default=25, help="drives per cell, seeds S … S+N−1 (default 25)"
    )
    p.add_argument(
        "--obstacles", type=_non_negative_int, nargs="+", default=list(OBSTACLES), help="obstacle counts"
    )
    p.add_argument(
        "--methods", nargs="+", choices=TECHNIQUES, default=list(TECHNIQUES), help="Λ' optimizations"
    )
    p.add_argument(
        "--controls", nargs="+", choices=CONTROLS, default=list(CONTROLS), help="Ψ on (filtered) or off"
    )
    p.add_argument(
        "--expiration", nargs="+", choices=EXPIRATIONS, default=list(DEFAULT_EXPIRATIONS),
        help="Δmax methods compared side by side (default: lipschitz path oracle; online on request)",
    )  # fmt: skip
    p.add_argument(
        "--tau-ms", type=cli.positive_float, nargs="+", default=list(TAUS_MS), help="tick periods τ (ms)"
    )
    p.add_argument("--seed", type=int, default=0, help="first seed; every cell runs the same seeds")
    p.add_argument(
        "--backend", choices=("process", "dask", "serial"), default="process", help="where drives run"
    )
    p.add_argument("--workers", type=cli.positive_int, default=default_workers(), help="worker processes")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (with --backend dask)")
    return p


def _sensor_parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-eval sensor-gating", "Sensor-gating energy gains (SEO.md §6).")
    cli.add_config(p)
    p.add_argument(
        "--window", type=cli.positive_int, default=4, help="fixed δmax window W (ticks; default 4)"
    )
    p.add_argument("--tau-ms", type=cli.positive_float, default=20.0, help="tick period τ (default 20)")
    p.add_argument(
        "--runs", type=cli.positive_int, default=None, help="also average over this many filtered gating runs"
    )
    p.add_argument("--seed", type=int, default=0, help="first seed of those runs")
    p.add_argument("--json", action="store_true", help="print strict JSON (default: a table)")
    return p


def _mapper(args: argparse.Namespace) -> Mapper:
    if args.backend == "dask":
        if not args.scheduler:
            raise cli.UsageError("--backend dask needs --scheduler ADDR")
        return dask_map(args.scheduler)
    if args.backend == "process" and args.workers > 1:
        return process_map(args.workers)
    return serial_map


def run_protocol(args: argparse.Namespace) -> int:
    base = load_config(args.config)
    protocol = EvaluationGrid(
        taus_ms=args.tau_ms,
        controls=args.controls,
        obstacles=args.obstacles,
        methods=args.methods,
        expirations=args.expiration,
        runs=args.runs,
        seed=args.seed,
    )
    check_cells(base, protocol)
    start = time.perf_counter()
    with tqdm(total=len(protocol.specs()), desc="seo-eval", unit="run", file=sys.stderr) as bar:
        results = run_grid(protocol, base, _mapper(args), bar.update)
    wall = time.perf_counter() - start
    cells = summarise(results)
    args.out.mkdir(parents=True, exist_ok=True)
    document = results_document(protocol, base, cells, results)
    (args.out / "results.json").write_text(strict_json.dumps(document, indent=1, sort_keys=True) + "\n")
    models = [p.name for p in base.optimizable]
    tables = markdown_tables(cells, models)
    (args.out / "tables.md").write_text(tables)
    plots = plot(cells, args.out)
    print(tables)
    counts = {o: sum(c.outcomes[o] for c in cells) for o in OUTCOMES}
    print(f"{len(results)} drives ({counts}), {wall:.1f} s wall")
    print(f"wrote {args.out / 'results.json'}, {args.out / 'tables.md'}, " + ", ".join(str(p) for p in plots))
    return 0


def check_cells(base: Config, protocol: EvaluationGrid) -> None:
    """Fail before the first drive if a cell's variant of the config is not usable (e.g. its table)."""
    for cell in protocol.cells():
        spec = RunSpec(*cell, seed=protocol.seed)  # type: ignore[arg-type]
        check_variant(variant(base, spec))


def run_sensor_gating(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    config = config.with_tau(args.tau_ms)
    run_windows = None
    if args.runs:
        protocol = EvaluationGrid(
            taus_ms=[args.tau_ms],
            controls=["filtered"],
            obstacles=list(OBSTACLES),
            methods=["gating"],
            expirations=["path"],
            runs=args.runs,
            seed=args.seed,
        )
        results = run_grid(protocol, load_config(args.config), process_map(default_workers()))
        run_windows = [d for r in results for d in r.window_delta_max]
    rows = sensor_gating_table(config, args.window, run_windows)
    if args.json:
        print(strict_json.dumps(rows))
    else:
        print(f"{'sensor':<8}{'period':>8}{'window':>8}{'gain@W':>9}{'gain avg':>10}")
        for r in rows:
            avg = "—" if r["gain_avg"] is None else f"{r['gain_avg']:.1%}"
            print(
                f"{r['sensor']:<8}{r['period_ticks']:>7}τ{r['window']:>8}{r['gain_at_window']:>9.1%}{avg:>10}"
            )
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "fleet":  # the virtual fleet: seod_tools.eval_fleet
        from seod_tools import eval_fleet

        return eval_fleet.main(argv[1:])
    if argv and argv[0] == "sensor-gating":
        return cli.run(_sensor_parser(), run_sensor_gating, argv[1:])
    return cli.run(_protocol_parser(), run_protocol, argv)


if __name__ == "__main__":
    raise SystemExit(main())
