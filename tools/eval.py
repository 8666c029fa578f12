"""seo-eval: reproduce the experiment protocol of SEO.md §9 in virtual time; tables, plots, JSON.

seo-eval --out DIR [--config F] [--runs N] [--obstacles 0 2 4] [--methods offloading gating]
         [--controls filtered unfiltered] [--expiration lipschitz path oracle] [--tau-ms 20 25]
         [--seed S] [--backend process|dask|serial] [--workers N] [--scheduler tcp://127.0.0.1:8786]
         [--world sim|highway-env] [--scenario F [F …]]
seo-eval sensor-gating [--config F] [--window W] [--tau-ms T] [--runs N] --json
seo-eval fleet [--vehicles 1 8 64 256] [--edges 1 4] [--json]   (seod_tools.eval_fleet)
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from seod_experiments import executors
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


def _protocol_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "seo-eval",
        "Reproduce the SEO experiment protocol (SEO.md §9); `seo-eval sensor-gating --help` for §6.",
        epilog=CELL_OVERRIDES,
    )
    p.add_argument(
        "--config", type=cli.config_file, default=DEFAULT_CONFIG, help="base config of every cell"
    )
    p.add_argument("--out", type=Path, required=True, help="output directory (refused if not empty, unless --force)")
    cli.add_force(p, "write into a non-empty --out directory (replacing results.json, tables.md, the plots)")
    p.add_argument(
        "--runs", type=cli.positive_int, default=25, help="drives per cell, seeds S … S+N−1 (default 25)"
    )
    p.add_argument(
        "--obstacles", type=cli.non_negative_int, nargs="+", default=list(OBSTACLES), help="obstacle counts"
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
    p.add_argument(
        "--seed", type=cli.non_negative_int, default=0, help="first seed (>= 0); every cell runs the same seeds"
    )
    p.add_argument(
        "--backend", choices=("process", "dask", "serial"), default="process", help="where drives run"
    )
    p.add_argument("--workers", type=cli.positive_int, default=default_workers(), help="worker processes")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address, needed with --backend dask (default: none)")
    p.add_argument(
        "--world",
        choices=("sim", "highway-env"),
        default="sim",
        help="who drives: sim (the project's simulator, default) or highway-env (its vehicle, road and "
        "verdict; --config must be of its vehicle, e.g. config/highway_env.yaml)",
    )
    p.add_argument(
        "--scenario",
        nargs="+",
        default=None,
        metavar="F",
        help="scenario files (or shipped names) in place of the straight_N grid of --obstacles: the "
        "obstacle column is each file's name; a layout with no way through is refused (default: none)",
    )
    _add_timeout(p)
    return p


def _add_timeout(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--drive-timeout-s",
        type=cli.positive_float,
        default=executors.TIMEOUT_S,
        help=f"a drive without a result after this long stops the run, exit 1 (default {executors.TIMEOUT_S:g})",
    )


def world_options(args: argparse.Namespace, base: Config) -> dict[str, Any]:
    """--world and --scenario as EvaluationGrid fields, every file checked before the first drive: it
    loads, has a way through (on the world's road too), and the config fits the world's vehicle."""
    from seod_sim.scenario import load_scenario
    from seod_sim.worlds import check_config, world_scenario

    from seod.config import ConfigError

    files = args.scenario or [f"straight_{n}" for n in args.obstacles]
    scenarios: dict[str, str] = {}
    for f in files:
        try:
            scenario = load_scenario(f)
        except ConfigError as exc:
            if args.scenario is not None:
                raise
            raise cli.UsageError(f"argument --obstacles: no scenario for {f[9:]} obstacles ({exc})") from None
        check_config(args.world, base, world_scenario(args.world, scenario))
        if args.scenario is not None:
            if scenario.name in scenarios:
                raise cli.UsageError(f"--scenario: two files are named {scenario.name!r}")
            scenarios[scenario.name] = str(scenario.source)
    return {"world": args.world, "scenarios": scenarios}


def _sensor_parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-eval sensor-gating", "Sensor-gating energy gains (SEO.md §6).")
    cli.add_config(p)
    p.add_argument(
        "--window", type=cli.positive_int, default=4, help="fixed δmax window W (ticks; default 4)"
    )
    p.add_argument("--tau-ms", type=cli.positive_float, default=20.0, help="tick period τ (default 20)")
    p.add_argument(
        "--runs", type=cli.positive_int, default=None, help="also average over this many filtered gating runs (default: none, the fixed window only)"
    )
    p.add_argument("--seed", type=cli.non_negative_int, default=0, help="first seed (>= 0) of those runs")
    p.add_argument("--json", action="store_true", help="print strict JSON (default: a table)")
    _add_timeout(p)
    return p


def _mapper(args: argparse.Namespace) -> Mapper:
    watchdog_s = args.drive_timeout_s + executors.GRACE_S
    if args.backend == "dask":
        if not args.scheduler:
            raise cli.UsageError("argument --backend: dask needs --scheduler ADDR")
        import distributed  # noqa: F401  (its logging config applies at import: quiet it after, unless -v)

        cli.setup_logging(args.verbose, args.quiet)
        return dask_map(args.scheduler, watchdog_s=watchdog_s)
    if args.scheduler:
        raise cli.UsageError(f"argument --scheduler: only with --backend dask (not {args.backend})")
    if args.backend == "process" and args.workers > 1:
        return process_map(args.workers, watchdog_s)
    return serial_map


def _drives(
    protocol: EvaluationGrid,
    base: Config,
    mapper: Mapper,
    timeout_s: float,
    progress: Callable[[int], None] | None = None,
) -> list[Any]:
    """The protocol's drives; a drive that fails stops the run: its config error is the user's (exit 2),
    anything else, a timeout included, fails the job (exit 1)."""
    try:
        return run_grid(protocol, base, mapper, progress, timeout_s)
    except executors.BackendUnavailable as exc:
        raise cli.UsageError(str(exc)) from None
    except executors.TaskFailed as exc:
        if exc.usage:
            raise cli.UsageError(str(exc)) from None
        raise cli.JobFailed(f"{exc} (the run stops at the first failed drive)") from None


def run_protocol(args: argparse.Namespace) -> int:
    # Everything that can refuse the run does so before the first drive.
    modules = ["matplotlib"] + (["distributed"] if args.backend == "dask" else [])
    cli.require_extra("eval", modules, "seo-eval (plots, --backend dask)")
    cli.refuse_existing(args.out, args.force, "--out")
    base = load_config(args.config)
    protocol = EvaluationGrid(
        taus_ms=args.tau_ms,
        controls=args.controls,
        obstacles=args.obstacles,
        methods=args.methods,
        expirations=args.expiration,
        runs=args.runs,
        seed=args.seed,
        **world_options(args, base),
    )
    check_cells(base, protocol)
    mapper = _mapper(args)
    if args.out.exists() and not args.out.is_dir():
        raise cli.UsageError(f"argument --out: {args.out} exists and is not a directory")
    start = time.perf_counter()
    with cli.progress(total=len(protocol.specs()), desc="seo-eval", unit="run") as bar:
        results = _drives(protocol, base, mapper, args.drive_timeout_s, bar.update)
    wall = time.perf_counter() - start
    cells = summarise(results)
    args.out.mkdir(parents=True, exist_ok=True)
    document = results_document(protocol, base, cells, results)
    (args.out / "results.json").write_text(strict_json.dumps(document, indent=1, sort_keys=True) + "\n")
    models = [p.name for p in base.optimizable]
    tables = markdown_tables(cells, models)
    (args.out / "tables.md").write_text(tables)
    plots = plot(cells, args.out, results)
    print(tables)
    counts = {o: sum(c.outcomes[o] for c in cells) for o in OUTCOMES}
    print(f"{len(results)} drives ({cli.counts(counts)}), {wall:.1f} s wall")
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
        mapper = process_map(default_workers(), args.drive_timeout_s + executors.GRACE_S)
        results = _drives(protocol, load_config(args.config), mapper, args.drive_timeout_s)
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
