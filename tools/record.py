"""seo-record: run a scenario closed loop with the built-in policy and record it to a directory
(can.log, sensors.mcap, meta.yaml — formats in seod_drivers.recording).

    seo-record --scenario straight_2 --out runs/s2 --seed 7 [--pace realtime]

SIGTERM or SIGINT ends the drive early with every file finished (can.log flushed, MCAP footer,
meta.yaml with ``result.interrupted: true``); the exit code is then 0, as for seod stopped by a signal.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from types import FrameType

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


def _main(argv: list[str] | None, stop: threading.Event) -> int:
    from seod.config import ConfigError

    parser = argparse.ArgumentParser(prog="seo-record", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenario", required=True, help="scenario file or name (config/scenarios/<name>.yaml)"
    )
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--seed", type=int, default=None, help="default: the scenario's seed")
    parser.add_argument("--dt-ms", type=float, default=20.0, help="control tick (default 20 ms)")
    parser.add_argument("--max-time-s", type=float, default=60.0)
    parser.add_argument(
        "--pace",
        choices=("asap", "realtime"),
        default="asap",
        help="asap: as fast as the simulator runs (default); realtime: at the drive's own pace",
    )
    args = parser.parse_args(argv)

    from seod_sim.recorder import record_scenario
    from seod_sim.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"seo-record: {exc}", file=sys.stderr)
        return 2
    if args.dt_ms <= 0:
        print("seo-record: --dt-ms must be > 0", file=sys.stderr)
        return 2
    summary = record_scenario(
        scenario, args.out, args.seed, args.dt_ms / 1000.0, args.max_time_s, pace=args.pace, stop=stop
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
    return 0 if summary.finished or summary.interrupted else 1


if __name__ == "__main__":
    sys.exit(main())
