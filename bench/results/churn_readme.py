"""Write the churn figures of the README's "Security" section from bench/results/churn.json.

    .venv/bin/python bench/results/churn_readme.py [--check]

Replaces the text between `<!-- churn:begin -->` and `<!-- churn:end -->`; `--check`: exit 1 if the
README is not what the file says. (Beside the result files, so that `make bench` does not run it.)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent.parent
RESULT = ROOT / "bench" / "results" / "churn.json"
KNOBS = ROOT / "bench" / "results" / "churn_knobs.json"
BEGIN, END = "<!-- churn:begin -->", "<!-- churn:end -->"


def _recovery(case: dict[str, Any]) -> str:
    return "none" if case["recovery_s"] is None else f"**{case['recovery_s']:g} s**"


def section(r: dict[str, Any]) -> str:
    rows = [
        "| accept queue | attacker's connects completed | CLOSE-WAIT 0.5 s after | edge's descriptors | "
        "a fresh session answers after the burst | fresh sessions during a sustained churn |",
        "|---|---|---|---|---|---|",
    ]
    sustained = {c["listen_backlog"]: c for c in r.get("sustained", [])}
    for c in r["cases"]:
        s = sustained.get(c["listen_backlog"])
        during = (
            f"{s['vehicle_ok']} of {s['vehicle_tries']} ({round(s['attacker']['seconds']):g} s)" if s else "—"
        )
        name = "Zenoh's (1,024)" if c["listen_backlog"] == 1024 else f"seo-edge's ({c['listen_backlog']})"
        rows.append(
            f"| {name} | {c['attacker']['completed']} of {c['attacker']['attempted']} | "
            f"{c['close_wait_after_0.5s']} | {c['edge_fds_after_0.5s']} | {_recovery(c)} | {during} |"
        )
    return "\n".join(
        [
            f"`bench/churn.py --write` ({r['churn']:,} connect+close, the edge given a soft file limit of 1,024, on the shared 2-core VM; "
            f"bench/results/churn.json; recovery {r['ratio_recovery']}× faster):",
            "",
            *rows,
        ]
    )


def knobs_section(k: dict[str, Any] | None) -> list[str]:
    if k is None:
        return ["", "*(bench/results/churn_knobs.json missing)*"]
    tried = "; ".join(f"{c['zenoh']}: {_recovery(c)}" for c in k["cases"])
    return [
        "",
        f"Zenoh's own settings, tried with its queue (`bench/churn.py --knobs`, {k['churn']} connect+close, "
        f"bench/results/churn_knobs.json), time to a fresh session: {tried}.",
    ]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true")
    p.add_argument(
        "--readme", type=Path, default=ROOT / "README.md", help="the README (default: the checkout's)"
    )
    args = p.parse_args()
    readme = args.readme
    text = readme.read_text(encoding="utf-8")
    head, _, rest = text.partition(BEGIN)
    _, _, tail = rest.partition(END)
    knobs = json.loads(KNOBS.read_text(encoding="utf-8")) if KNOBS.exists() else None
    body = "\n".join([section(json.loads(RESULT.read_text(encoding="utf-8"))), *knobs_section(knobs)])
    new = f"{head}{BEGIN}\n{body}\n{END}{tail}"
    if args.check:
        return 0 if new == text else 1
    readme.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
