"""The README's tables of figures from committed result files (`make docs`), never typed by hand.

    python -m seod_tools.readme_tables [--readme README.md] [--png docs/fleet_capacity.png] [--check]
    python -m seod_tools.readme_tables record --out bench/results/X.json -- seo-eval … --json

The first form replaces the text between each `<!-- NAME -->` … `<!-- /NAME -->` pair of BLOCKS in the
README with the table written from its result file, followed by the command and date that made the file,
and draws docs/fleet_capacity.png from the fleet sweep's rows; `--check` writes nothing and exits 1 when
the README (or the picture) is not what the files say. `record` runs a command that prints JSON and
stores its output with the command line and the date (`make docs-results` re-makes the deterministic
result files so: the virtual fleet sweep and the sensor-gating table).

The other generators `make docs` runs beside this one: seod_experiments.worlds_table (the two worlds),
bench/can_auth.py --readme (CAN authentication), bench/results/runtime_cost_readme.py (runtime cost) and
bench/results/churn_readme.py (session churn).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from seod_tools import cli

ROOT = Path(__file__).resolve().parent.parent
FLEET_SWEEP = "bench/results/fleet_sweep.json"
SENSOR_GATING = "bench/results/sensor_gating.json"
REAL_FLEET = "bench/results/fleet_2026-12-18_load22.json"
REAL_FLEET_QUIET = "bench/results/fleet.json"
EVALUATION = "results/sim/results.json"
MAIN_JOB = "bench/results/main_job.json"
FUZZ = "bench/results/fuzz_2026-12-18.json"

# Result files written before results carried their command and date: both as the commit that added the
# file says (git log), here once instead of in the README's prose.
PROVENANCE: dict[str, tuple[str, str]] = {
    REAL_FLEET: (".venv/bin/python bench/fleet.py", "2026-12-18"),
    EVALUATION: ("seo-eval --out results/sim", "2026-12-18"),
}


def load(root: Path, name: str) -> Any:
    return json.loads((root / name).read_text(encoding="utf-8"))


def made_by(root: Path, name: str, doc: Any) -> str:
    """The line under a table: which file, which command made it, when."""
    if isinstance(doc, dict) and "command" in doc and "date" in doc:
        command, date = doc["command"], doc["date"]
    else:
        command, date = PROVENANCE[name]
    load = doc.get("load_average") if isinstance(doc, dict) else None
    where = f" (load average {load[0]:g} before, {load[1]:g} after)" if load else ""
    return f"*Written by `make docs` from `{name}`, made by `{command}` on {date}{where}.*"


def _f(x: Any) -> float:
    return float(x)  # strict JSON keeps non-finite numbers as "inf" / "-inf" / "nan"


def _pct(x: float, digits: int = 1) -> str:
    return f"{x:.{digits}%}"


# --- the tables ------------------------------------------------------------------------------------------


def fleet_sweep_table(doc: dict[str, Any]) -> list[str]:
    lines = [
        "| vehicles | edges | acceptance | gain | gain (gating) | late outputs | fairness | edge utilisation | refused |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in doc["output"]:
        refused = r["would_miss"] + r["expired"] + r["overloaded"]
        lines.append(
            f"| {r['vehicles']} | {r['edges']} | {_pct(r['acceptance'])} | {_pct(r['gain'])} | "
            f"{_pct(r['gain_gating'])} | {r['late_outputs']} | {r['fairness']:.3f} | "
            f"{_pct(r['utilisation'], 0)} | {refused} |"
        )
    return lines


def sensor_gating_table(doc: dict[str, Any]) -> list[str]:
    rows = doc["output"]
    window = rows[0]["window"]
    lines = [
        f"| sensor | period | gain at δmax = {window} ticks | gain over the δmax windows of the runs |",
        "| --- | ---: | ---: | ---: |",
    ]
    for r in rows:
        avg = "—" if r["gain_avg"] is None else _pct(_f(r["gain_avg"]))
        period = "τ" if r["period_ticks"] == 1 else f"{r['period_ticks']}τ"
        lines.append(f"| {r['sensor']} | {period} | {_pct(_f(r['gain_at_window']))} | {avg} |")
    return lines


def real_fleet_table(doc: dict[str, Any]) -> list[str]:
    doc = doc.get("output", doc)  # a `record` file keeps bench/fleet.py's line under "output"
    lines = [
        "| vehicles | edges | acceptance | predicted | gain | predicted gain | late outputs | fairness | "
        "edge utilisation | overruns / ticks run (worst vehicle) | CPU s per wall s |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    rows = [*doc["rows"], *([doc["check_3x2"]] if "check_3x2" in doc else [])]
    for r in rows:
        acceptance = f"{r['acceptance']:.0%}" if r["acceptance"] in (0.0, 1.0) else _pct(r["acceptance"])
        predicted = (
            f"{r['predicted_acceptance']:.0%}"
            if r["predicted_acceptance"] in (0.0, 1.0)
            else _pct(r["predicted_acceptance"])
        )
        lines.append(
            f"| {r['vehicles']} | {r['edges']} | {acceptance} | {predicted} | {_pct(r['gain'])} | "
            f"{_pct(r['predicted_gain'])} | {r['late_outputs']} | {r['fairness']:.3f} | "
            f"{' / '.join(_pct(u, 0) for u in r['edge_utilisation'])} | "
            f"{r['overruns_max']} / {r['ticks_min']} | {r['cpu_per_wall_s']:.2f} |"
        )
    busiest = max(u for r in rows for u in r["edge_utilisation"])
    cpu = {r["vehicles"]: r["cpu_per_wall_s"] for r in doc["rows"] if r["edges"] == 1}
    lines += [
        "",
        f"The busiest edge: {_pct(busiest, 0)} utilised; CPU of the whole fleet per wall second on one edge: "
        + ", ".join(f"{cpu[n]:.2f} at {n} vehicle{'s' if n > 1 else ''}" for n in sorted(cpu))
        + f"; late outputs in all: {sum(r['late_outputs'] for r in rows)}.",
    ]
    return lines


EXPIRATIONS = ("lipschitz", "path", "oracle")
OUTCOMES = ("finished", "stopped", "collided", "off_road")


def fuzz_table(doc: dict[str, Any]) -> list[str]:
    lines = [
        "| boundary | inputs | crashes | hangs | invariant | peak RSS | seconds | outcomes (most frequent) |",
        "| --- | ---: | ---: | ---: | --- | ---: | ---: | --- |",
    ]
    for name, b in doc["boundaries"].items():
        top = sorted(b["outcomes"].items(), key=lambda kv: -kv[1])[:3]
        lines.append(
            f"| `{name}` | {b['inputs']:,} | {b['crashes']} | {b['hangs']} | {b['invariant'] or 'held'} | "
            f"{b['peak_rss_mb']} MB | {b['seconds']:g} | {', '.join(f'{k} {v:,}' for k, v in top)} |"
        )
    return [*lines, "", str(doc["note"])]


def main_job_output(doc: dict[str, Any]) -> list[str]:
    from seod.daemon import format_summary

    return ["```", format_summary(doc["output"]), "```"]


def evaluation_table(doc: dict[str, Any]) -> list[str]:
    """The §9 grid, expirations side by side (as the README has it since 2026-12-15)."""
    index = {
        (c["tau_ms"], c["control"], c["obstacles"], c["method"], c["expiration"]): c for c in doc["cells"]
    }
    keys = sorted(
        {k[:4] for k in index}, key=lambda k: (k[0], k[1], k[2], ("gating", "offloading").index(k[3]))
    )
    lines = [
        "| τ | control | obstacles | method | average gain: lipschitz / path / oracle | path ÷ lipschitz | "
        "mean δmax (ticks): lipschitz / path / oracle | outcomes (of 3 × runs): finished / stopped / collided / "
        "off road | min h | max output age |",
        "| --- | --- | ---: | --- | --- | ---: | --- | --- | ---: | ---: |",
    ]
    for key in keys:
        cells = [index[(*key, e)] for e in EXPIRATIONS]
        gains = [_f(c["gain"]["average"]) for c in cells]
        ratio = f"{gains[1] / gains[0]:.1f}×" if gains[0] > 0 else "—"
        deltas = " / ".join(f"{_f(c['mean_delta_max']):.1f}" for c in cells)
        outcomes = " / ".join(str(sum(c["outcomes"][o] for c in cells)) for o in OUTCOMES)
        min_h = min(_f(c["min_barrier_h"]) for c in cells)
        age = max(_f(c["max_output_age_ms"]) for c in cells)
        lines.append(
            f"| {key[0]:g} ms | {key[1]} | {key[2]} | {key[3]} | {' / '.join(_pct(g) for g in gains)} | {ratio} | "
            f"{deltas} | {outcomes} | {'—' if not math.isfinite(min_h) else f'{min_h:.4f}'} | {age:.0f} ms |"
        )
    return lines


#: marker name → (result file, the table written from it)
BLOCKS: dict[str, tuple[str, Callable[[dict[str, Any]], list[str]]]] = {
    "fleet-sweep": (FLEET_SWEEP, fleet_sweep_table),
    "sensor-gating": (SENSOR_GATING, sensor_gating_table),
    "real-fleet": (REAL_FLEET, real_fleet_table),
    "real-fleet-quiet": (REAL_FLEET_QUIET, real_fleet_table),
    "evaluation": (EVALUATION, evaluation_table),
    "main-job": (MAIN_JOB, main_job_output),
    "fuzz": (FUZZ, fuzz_table),
}


def render(root: Path, name: str) -> str:
    source, table = BLOCKS[name]
    doc = load(root, source)
    return "\n".join([*table(doc), "", made_by(root, source, doc)])


def replace_block(text: str, name: str, body: str) -> str:
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    if text.count(start) != 1 or text.count(end) != 1:
        raise ValueError(f"the README needs exactly one {start} … {end} block")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{start}\n{body}\n{end}{tail}"


def readme_text(root: Path, text: str) -> str:
    for name in BLOCKS:
        text = replace_block(text, name, render(root, name))
    return text


def draw_fleet(root: Path, png: Path) -> None:
    from seod_tools.eval_fleet import plot

    plot(load(root, FLEET_SWEEP)["output"], png)


# --- record: a command's JSON output with its command line and date -----------------------------------


def record(out: Path, command: Sequence[str], json_file: Path | None = None) -> dict[str, Any]:
    """Run `command`; keep its last stdout line (or the JSON file it wrote, `json_file`) as "output"."""
    load_start = os.getloadavg()[0]  # what else ran: a timing figure means little without it
    result = subprocess.run(list(command), check=True, capture_output=True, text=True)
    lines = [line for line in result.stdout.splitlines() if line.strip()]
    if json_file is not None:
        lines = [json.dumps(json.loads(json_file.read_text(encoding="utf-8")))]
    shown = [Path(command[0]).name, *command[1:]]  # seo-eval, not .venv/bin/seo-eval
    if shown[0].startswith("python") and len(shown) > 1:
        shown[0] = ".venv/bin/python"  # a script run by the project's interpreter, as the README says
    doc = {
        "command": shlex.join(shown),
        "date": datetime.datetime.now(datetime.UTC).date().isoformat(),
        "load_average": [round(load_start, 2), round(os.getloadavg()[0], 2)],
        "cpus": os.cpu_count(),
        "output": json.loads(lines[-1]),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return doc


def _same_png(a: Path, b: Path) -> bool:
    import matplotlib.image as mpimg
    import numpy as np

    x, y = mpimg.imread(a), mpimg.imread(b)
    return bool(x.shape == y.shape and np.array_equal(x, y))


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "record":
        p = argparse.ArgumentParser(prog="python -m seod_tools.readme_tables record")
        p.add_argument("--out", type=Path, required=True, help="the result file to write")
        p.add_argument("--json-file", type=Path, default=None, help="take the JSON the command wrote here "
                       "(default: its last line on stdout)")  # fmt: skip
        p.add_argument("command", nargs=argparse.REMAINDER, help="-- the command (its last line: JSON)")
        ns = p.parse_args(args[1:])
        command = ns.command[1:] if ns.command[:1] == ["--"] else ns.command
        if not command:
            p.error("no command given (after --)")
        try:
            record(ns.out, command, ns.json_file)
        except subprocess.CalledProcessError as exc:  # the command's own error, then its exit status
            print(f"readme_tables record: {shlex.join(command)} failed:\n{exc.stderr}", file=sys.stderr)
            return cli.EXIT_FAILED
        except (ValueError, IndexError, OSError) as exc:  # nothing, or not JSON, on its last line
            print(f"readme_tables record: {shlex.join(command)} printed no JSON: {exc}", file=sys.stderr)
            return cli.EXIT_FAILED
        print(f"wrote {ns.out}")
        return cli.EXIT_OK
    p = argparse.ArgumentParser(
        prog="python -m seod_tools.readme_tables", description=__doc__.splitlines()[0]
    )
    p.add_argument(
        "--readme", type=Path, default=ROOT / "README.md", help="the README (default: the checkout's)"
    )
    p.add_argument("--png", type=Path, default=ROOT / "docs" / "fleet_capacity.png", help="the fleet picture")
    p.add_argument(
        "--root", type=Path, default=ROOT, help="where the result files are (default: the checkout)"
    )
    p.add_argument(
        "--check", action="store_true", help="write nothing; exit 1 if the README or the picture differ"
    )
    ns = p.parse_args(args)
    text = ns.readme.read_text(encoding="utf-8")
    new = readme_text(ns.root, text)
    if not ns.check:
        ns.readme.write_text(new, encoding="utf-8")
        draw_fleet(ns.root, ns.png)
        return cli.EXIT_OK
    with tempfile.TemporaryDirectory() as tmp:
        drawn = Path(tmp) / "fleet.png"
        draw_fleet(ns.root, drawn)
        stale = [str(ns.readme)] * (new != text) + [str(ns.png)] * (not _same_png(drawn, ns.png))
    for path in stale:
        print(f"readme_tables: {path} is not what the result files say (run make docs)", file=sys.stderr)
    return cli.EXIT_FAILED if stale else cli.EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
