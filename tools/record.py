"""seo-record: run a scenario closed loop with the built-in policy and record it to a directory
(can.log, sensors.mcap, meta.yaml — formats in seod_drivers.recording).

    seo-record --scenario straight_2 --out runs/s2 --seed 7 [--pace realtime] [--force]

--out must be a new or empty directory (--force: replace what is in it). The exit code is 0 when the
recording is complete, whatever the drive did (a collision is a fact in meta.yaml, not a failure of the
recording). SIGTERM or SIGINT ends the drive early with every file finished (can.log flushed, MCAP
footer, meta.yaml with ``result.interrupted: true``); the exit code is then 0, as for seod stopped by a
signal.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import sys
import threading
from pathlib import Path
from types import FrameType

from seod_tools import cli

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


def main(argv: list[str] | None = None) -> int:
    stop = threading.Event()

    def handler(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    # Before the slow imports: a stop then still ends with finished files. Restored at the end, so a
    # caller (a test, a script) gets its own handlers back.
    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        return _main(argv, stop)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-record", __doc__.split("\n\n")[0])
    p.add_argument(
        "--scenario", required=True, help="scenario file or name (a shipped scenarios/<name>.yaml)"
    )
    p.add_argument("--out", required=True, type=Path, help="output directory (new or empty)")
    p.add_argument("--force", action="store_true", help="--out may hold files: they are replaced")
    p.add_argument("--seed", type=cli.non_negative_int, default=None, help="obstacle seed (default: the scenario's)")
    p.add_argument("--tau-ms", type=cli.positive_float, default=20.0, help="control tick τ (default 20 ms)")
    p.add_argument(
        "--world",
        choices=("sim", "highway-env"),
        default="sim",
        help="sim: the project's simulator (default); highway-env: highway-env at τ (replay it with "
        "--config config/highway_env.yaml)",
    )
    cli.add_duration(p, "longest drive (s of simulated time; default 60)")
    p.set_defaults(duration_s=60.0)
    p.add_argument(
        "--pace",
        choices=("asap", "realtime"),
        default="asap",
        help="asap: as fast as the simulator runs (default); realtime: at the drive's own pace",
    )
    p.add_argument(
        "--radar",
        choices=("seod", "ars408"),
        default="seod",
        help="radar protocol in can.log: seod (config/seod.dbc, default) or a Continental ARS 408-21 "
        "(config/ars408.dbc; options from --config's ars408_radar pipeline)",
    )
    cli.add_config(p)
    return p


def _main(argv: list[str] | None, stop: threading.Event) -> int:
    return cli.run(parser(), lambda args: record(args, stop), argv)


def record(args: argparse.Namespace, stop: threading.Event) -> int:
    from seod_sim.recorder import record_scenario
    from seod_sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise cli.UsageError(f"--out {out}: not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not args.force:
            raise cli.UsageError(f"--out {out} is not empty; pass --force to replace its contents")
        shutil.rmtree(out)
    ars408 = None
    if args.radar == "ars408":
        from seod_drivers.ars408_codec import Ars408Options

        from seod.config import load_config

        config = load_config(args.config)
        radar = next((p for p in config.pipelines if p.driver == "ars408_radar"), None)
        try:
            ars408 = Ars408Options.parse(radar.driver_options if radar is not None else {})
        except ValueError as exc:
            raise cli.UsageError(str(exc)) from None
    summary = record_scenario(
        scenario,
        out,
        args.seed,
        args.tau_ms / 1000.0,
        args.duration_s,
        pace=args.pace,
        stop=stop,
        world=args.world,
        ars408=ars408,
    )
    print(
        json.dumps(
            {
                "out": str(summary.directory),
                "ticks": summary.ticks,
                "t_s": summary.t,
                "finished": summary.finished,
                "collided": summary.collided,
                "off_road": summary.off_road,
                "counts": summary.counts,
                "interrupted": summary.interrupted,
            }
        )
    )
    if summary.collided or summary.off_road:
        print(
            f"seo-record: the drive {'collided' if summary.collided else 'left the road'} (recorded in {out})",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
