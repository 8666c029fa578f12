"""The README's table of the protocol in both worlds, written from the committed result files.

    python -m seod_experiments.worlds_table results/sim/results.json results/highway-env/results.json \
        [--readme README.md]

Per cell (τ, control, obstacles, method): the average gain of each expiration and the outcomes summed
over the expirations, in `sim` and in `highway-env` on the same seeds; then the figures the issue asks
for (filtered drives' collisions and departures by highway-env's verdict, h, the path ÷ lipschitz ratio
and the oracle gap per world). With `--readme` the text between the markers
`<!-- worlds-table -->` and `<!-- /worlds-table -->` is replaced; else it is printed.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

START, END = "<!-- worlds-table -->", "<!-- /worlds-table -->"
EXPIRATIONS = ("lipschitz", "path", "oracle")
OUTCOME_KEYS = ("finished", "stopped", "collided", "off_road")


def load(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data


def _f(x: Any) -> float:
    return float(x)  # strict JSON: "inf"/"nan" are strings


def _pct(x: float) -> str:
    return f"{x:.1%}" if math.isfinite(x) else "—"


def _mean(xs: Iterable[float]) -> float:
    items = [x for x in xs if math.isfinite(x)]
    return sum(items) / len(items) if items else math.nan


def _index(doc: dict[str, Any]) -> dict[tuple[Any, ...], dict[str, Any]]:
    return {(c["tau_ms"], c["control"], c["obstacles"], c["method"], c["expiration"]): c for c in doc["cells"]}


def table(sim: dict[str, Any], hw: dict[str, Any]) -> str:
    a, b = _index(sim), _index(hw)
    rows = sorted({k[:4] for k in a} | {k[:4] for k in b}, key=lambda k: (k[0], k[1], str(k[2]), k[3]))
    runs = hw["protocol"]["runs"]
    lines = [
        f"| τ | control | obstacles | method | average gain sim: lipschitz / path / oracle | highway-env | "
        f"outcomes sim (of 3 × {runs}): finished / stopped / collided / off road | highway-env (its verdict) "
        "| our test in highway-env: collided / off road | min h sim | min h highway-env |",
        "| --- | --- | ---: | --- | --- | --- | --- | --- | --- | ---: | ---: |",
    ]
    for key in rows:
        cells = [[idx.get((*key, e)) for e in EXPIRATIONS] for idx in (a, b)]
        gains = [" / ".join(_pct(_f(c["gain"]["average"])) if c else "—" for c in cs) for cs in cells]
        outcomes = [
            " / ".join(str(sum(c["outcomes"][o] for c in cs if c)) for o in OUTCOME_KEYS) for cs in cells
        ]
        own = [c.get("own_outcomes", {}) for c in cells[1] if c]
        own_text = " / ".join(str(sum(o.get(k, 0) for o in own)) for k in ("collided", "off_road"))
        min_h = [min((_f(c["min_barrier_h"]) for c in cs if c), default=math.inf) for cs in cells]
        h_text = ["—" if not math.isfinite(h) else f"{h:.4f}" for h in min_h]
        lines.append(
            f"| {key[0]:g} ms | {key[1]} | {key[2]} | {key[3]} | {gains[0]} | {gains[1]} | {outcomes[0]} | "
            f"{outcomes[1]} | {own_text} | {h_text[0]} | {h_text[1]} |"
        )
    return "\n".join(lines)


def figures(doc: dict[str, Any]) -> dict[str, float]:
    """Totals over the filtered drives and the method comparisons, per world."""
    cells = doc["cells"]
    filt = [c for c in cells if c["control"] == "filtered"]
    runs = [r for r in doc["runs"] if r["spec"]["control"] == "filtered"]
    by = _index(doc)

    def ratio(e1: str, e2: str) -> float:
        rs = [
            _f(by[(*k[:4], e1)]["gain"]["average"]) / _f(by[(*k[:4], e2)]["gain"]["average"])
            for k in by
            if k[4] == e1 and (*k[:4], e2) in by and k[2] not in (0, "0") and _f(by[(*k[:4], e2)]["gain"]["average"]) > 0
        ]
        return _mean(rs)

    def gap() -> float:
        return _mean(
            _f(by[(*k[:4], "oracle")]["gain"]["average"]) - _f(c["gain"]["average"])
            for k, c in by.items()
            if k[4] == "path" and (*k[:4], "oracle") in by and k[2] not in (0, "0")
        )

    return {
        "filtered_drives": len(runs),
        "filtered_collided": sum(c["outcomes"]["collided"] for c in filt),
        "filtered_off_road": sum(c["outcomes"]["off_road"] for c in filt),
        "filtered_stopped": sum(c["outcomes"]["stopped"] for c in filt),
        "filtered_min_h": min((_f(c["min_barrier_h"]) for c in filt), default=math.inf),
        "filtered_ticks_h_negative": sum(c["ticks_h_negative"] for c in filt),
        "filtered_min_distance_m": min((_f(c["min_distance_m"]) for c in filt), default=math.inf),
        "unfiltered_collided": sum(c["outcomes"]["collided"] for c in cells if c["control"] == "unfiltered"),
        "unfiltered_off_road": sum(c["outcomes"]["off_road"] for c in cells if c["control"] == "unfiltered"),
        "path_over_lipschitz": ratio("path", "lipschitz"),
        "oracle_minus_path_points": 100 * gap(),
        "interventions": sum(c["interventions"] for c in filt),
        "braking_ticks": sum(c["braking_ticks"] for c in filt),
        "clipped": sum(sum(c.get("clipped", {}).values()) for c in cells),
    }


def summary(sim: dict[str, Any], hw: dict[str, Any]) -> str:
    s, h = figures(sim), figures(hw)
    names = (
        ("filtered_drives", "filtered drives", "d"),
        ("filtered_collided", "filtered: collided", "d"),
        ("filtered_off_road", "filtered: off road", "d"),
        ("filtered_stopped", "filtered: stopped safely", "d"),
        ("filtered_min_h", "filtered: smallest true h (every tick)", ".4f"),
        ("filtered_ticks_h_negative", "filtered: ticks with h < 0", "d"),
        ("filtered_min_distance_m", "filtered: closest approach to an obstacle centre (m)", ".2f"),
        ("unfiltered_collided", "unfiltered: collided", "d"),
        ("unfiltered_off_road", "unfiltered: off road", "d"),
        ("path_over_lipschitz", "gain path ÷ lipschitz (mean over cells with obstacles)", ".2f"),
        ("oracle_minus_path_points", "oracle − path (points of gain, mean over cells with obstacles)", ".1f"),
        ("interventions", "filtered: Ψ interventions", "d"),
        ("braking_ticks", "filtered: braking ticks", "d"),
        ("clipped", "commands clipped by highway-env's action space", "d"),
    )
    lines = ["| figure | sim | highway-env |", "| --- | ---: | ---: |"]
    for key, label, fmt in names:
        lines.append(f"| {label} | {_fmt(s[key], fmt)} | {_fmt(h[key], fmt)} |")
    return "\n".join(lines)


def _fmt(x: float, fmt: str) -> str:
    if isinstance(x, float) and not math.isfinite(x):
        return "—"
    return format(int(x), fmt) if fmt == "d" else format(x, fmt)


def render(sim: dict[str, Any], hw: dict[str, Any]) -> str:
    return f"{START}\n{table(sim, hw)}\n\n{summary(sim, hw)}\n{END}"


def replace_in(text: str, block: str) -> str:
    if START not in text or END not in text:
        raise ValueError(f"the README has no {START} … {END} block")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    return head + block + tail


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sim", type=Path, help="results.json of seo-eval --world sim")
    p.add_argument("highway", type=Path, help="results.json of seo-eval --world highway-env")
    p.add_argument("--readme", type=Path, default=None, help="replace the marked block in this file")
    args = p.parse_args(argv)
    sim, hw = load(args.sim), load(args.highway)
    if sim["protocol"]["seed"] != hw["protocol"]["seed"] or sim["protocol"]["runs"] != hw["protocol"]["runs"]:
        p.error("the two result files are not on the same seeds")
    block = render(sim, hw)
    if args.readme is None:
        print(block)
    else:
        args.readme.write_text(replace_in(args.readme.read_text(encoding="utf-8"), block), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
