"""seo-replay: run a recorded drive through seod in lock-step on a virtual clock (open loop).

    seo-replay DIR [--config F] [--out decisions.jsonl] [--force] [--ref reference.jsonl]

The replay itself is `seod_experiments.replay`. The decision log goes to --out (default: decisions.jsonl in the
current directory, never into the recording) and never over an existing file without --force. With
--ref the log is compared with a reference, ignoring timing fields (like openpilot's process replay):
any difference is printed and the exit code is 1. A damaged recording replays up to the damage, says
where, and exits 3; so does a recording whose meta.yaml is missing or damaged (the drive itself
replays from can.log and sensors.mcap). A recording of the old layout (seod-recording/1: JSON copies
of the Foxglove schemas) replays not at all: exit 3, saying so.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from seod_experiments.decisions import compare, read_decisions
from seod_experiments.replay import replay
from seod_tools import cli


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-replay", __doc__.split("\n\n")[0])
    p.add_argument("recording", type=cli.existing_dir, help="a recording directory (seo-record --out)")
    cli.add_config(p)
    p.add_argument(
        "--out", type=Path, default=Path("decisions.jsonl"), help="decision log (default: ./decisions.jsonl)"
    )
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.add_argument(
        "--ref", type=cli.existing_file, default=None, help="reference decision log to compare with (default: none, no comparison)"
    )
    return p


def meta_problem(recording: Path) -> str | None:
    """What is wrong with the recording's meta.yaml (missing, not YAML, not a seod recording), or None."""
    from seod_drivers.recording import RecordingError, RecordingReader

    try:
        meta = RecordingReader(recording).meta()
    except RecordingError as exc:
        return str(exc)
    from seod_drivers.recording_format import FORMAT as expected

    if meta.get("format") != expected:
        return f"{recording / 'meta.yaml'}: format: expected {expected!r}, got {meta.get('format')!r}"
    return None


def run_replay(args: argparse.Namespace) -> int:
    out: Path = args.out
    if out.exists() and not args.force:
        raise cli.UsageError(f"{out} exists; pass --force to replace it")
    from seod_drivers.recording import RecordingReader
    from seod_drivers.recording_format import OldLayoutError

    try:  # before anything runs: a drive of the old layout cannot replay at all
        RecordingReader(args.recording).check_layout()
    except OldLayoutError as exc:
        raise cli.DamagedInput(str(exc)) from None
    try:
        summary = replay(args.recording, out, args.config)
    except (FileNotFoundError, ValueError) as exc:  # not a recording (no meta.yaml, an unknown format)
        raise cli.UsageError(str(exc)) from None
    damage = list(summary.get("damage", []))
    for problem in damage:
        print(f"seo-replay: damaged recording, replayed up to it: {problem}", file=sys.stderr)
    meta = meta_problem(args.recording)
    if meta is not None:  # the drive replays from can.log and sensors.mcap; its description is damaged
        print(f"seo-replay: damaged recording (replayed from can.log and sensors.mcap): {meta}", file=sys.stderr)
        damage.append(meta)
    print(
        f"replayed {summary['ticks']} ticks, combined gain {summary['gain']['combined']:.1%}; decisions: {out}"
    )
    code = cli.EXIT_DAMAGED if damage else cli.EXIT_OK
    if args.ref is None:
        return code
    _, got = read_decisions(out)
    _, expected = read_decisions(args.ref)
    differences = list(compare(got, expected))
    for d in differences[:50]:
        print(f"DIFF {d}")
    if differences:
        print(f"seo-replay: {len(differences)} differences from {args.ref}", file=sys.stderr)
        return code or cli.EXIT_FAILED
    print(f"identical to {args.ref} (timing fields ignored)")
    return code


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), run_replay, argv)


if __name__ == "__main__":
    raise SystemExit(main())
