"""make fuzz: ≥ 10⁵ inputs per boundary, counts per outcome, 0 crashes, 0 hangs, bounded memory.

    python -m tests.fuzz [--inputs 100000] [--seed 13] [--only can_radar,config]

Prints a table per boundary (inputs, seconds, peak RSS, counts per outcome) and, as the last line,
one JSON object. Exit status 1 when any input crashed or hung a boundary, a boundary's invariant
check failed, or the process grew past MAX_RSS_MB.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import resource
import sys
import tempfile
import time
from pathlib import Path

from tests.fuzz.boundaries import BOUNDARIES, iter_boundaries

MAX_RSS_MB = 2048


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.fuzz", description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", type=int, default=100_000, help="inputs per boundary (default 10^5)")
    parser.add_argument("--seed", type=int, default=13)
    parser.add_argument("--only", default="", help=f"comma-separated, of: {', '.join(BOUNDARIES)}")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.ERROR
    )  # the boundaries log what they drop; rate-limited, but quiet here
    names = [n for n in args.only.split(",") if n] or None
    if names and (unknown := [n for n in names if n not in BOUNDARIES]):
        print(f"fuzz: unknown boundary {', '.join(unknown)}", file=sys.stderr)
        return 2
    report: dict[str, object] = {}
    failed = False
    with tempfile.TemporaryDirectory(prefix="seod-fuzz-") as tmp:
        for cls in iter_boundaries(names):
            boundary = cls()
            rng = random.Random(f"{args.seed}:{cls.name}")
            start, rss0 = time.monotonic(), rss_mb()
            peak = rss0

            def progress(i: int) -> None:
                nonlocal peak
                peak = max(peak, rss_mb())

            boundary.setup(Path(tmp))
            try:
                counts, examples = boundary.run(args.inputs, rng, progress)
                problem = boundary.check()
            finally:
                boundary.close()
            seconds = time.monotonic() - start
            peak = max(peak, rss_mb())
            bad = {k: v for k, v in counts.items() if k.startswith(("CRASH", "HANG"))}
            failed |= bool(bad) or problem is not None or peak > MAX_RSS_MB
            total = sum(counts.values())
            print(
                f"== {cls.name}: {total} inputs in {seconds:.0f} s, RSS {rss0:.0f} → peak {peak:.0f} MB"
                + (f", INVARIANT BROKEN: {problem}" if problem else "")
            )
            for outcome, n in counts.most_common():
                print(f"   {n:>8}  {outcome}")
            for kind, example in examples.items():
                print(f"   first {kind}: {example}")
            report[cls.name] = {
                "inputs": total,
                "seconds": round(seconds, 1),
                "peak_rss_mb": round(peak),
                "crashes": sum(v for k, v in bad.items() if k.startswith("CRASH")),
                "hangs": sum(v for k, v in bad.items() if k.startswith("HANG")),
                "invariant": problem,
                "outcomes": dict(counts.most_common()),
            }
            sys.stdout.flush()
    print(json.dumps({"ok": not failed, "boundaries": report}))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
