"""seo-replay: run a recorded drive through seod in lock-step on a virtual clock (open loop).

    seo-replay DIR [--config F] [--out decisions.jsonl] [--ref reference.jsonl]

The replay itself is `seod.replay`. With --ref the decision log is compared with a reference, ignoring
timing fields (like openpilot's process replay); any difference is printed and the exit code is 1.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from seod.config import DEFAULT_CONFIG, ConfigError
from seod.decisions import compare, read_decisions
from seod.replay import replay

log = logging.getLogger("seo-replay")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="seo-replay", description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path, help="a recording directory (seo-record --out)")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--out", type=Path, default=None, help="decision log (default: DIR/decisions.jsonl)")
    parser.add_argument("--ref", type=Path, default=None, help="reference decision log to compare with")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s %(levelname)s %(message)s")
    out = args.out or args.recording / "decisions.jsonl"
    try:
        summary = replay(args.recording, out, args.config)
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        print(f"seo-replay: {exc}", file=sys.stderr)
        return 2
    for problem in summary.get("damage", []):
        print(f"seo-replay: damaged recording, replayed up to it: {problem}", file=sys.stderr)
    print(f"replayed {summary['ticks']} ticks, combined gain {summary['gain']['combined']:.1%}; decisions: {out}")
    if args.ref is None:
        return 0
    _, got = read_decisions(out)
    _, expected = read_decisions(args.ref)
    differences = list(compare(got, expected))
    for d in differences[:50]:
        print(f"DIFF {d}")
    if differences:
        print(f"seo-replay: {len(differences)} differences from {args.ref}", file=sys.stderr)
        return 1
    print(f"identical to {args.ref} (timing fields ignored)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
