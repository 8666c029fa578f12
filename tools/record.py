"""seo-record: run a scenario closed loop with the built-in policy and record it to a directory
(can.log, sensors.mcap, meta.yaml — formats in seod_drivers.recording).

    seo-record --scenario straight_2 --out runs/s2 --seed 7
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from seod.config import ConfigError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="seo-record", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenario", required=True, help="scenario file or name (config/scenarios/<name>.yaml)"
    )
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--seed", type=int, default=None, help="default: the scenario's seed")
    parser.add_argument("--dt-ms", type=float, default=20.0, help="control tick (default 20 ms)")
    parser.add_argument("--max-time-s", type=float, default=60.0)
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
    summary = record_scenario(scenario, args.out, args.seed, args.dt_ms / 1000.0, args.max_time_s)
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
            }
        )
    )
    return 0 if summary.finished else 1


if __name__ == "__main__":
    sys.exit(main())
