"""What the protocol's drives add up to: per-cell summaries (`summarise`), the markdown tables
(tables.md) and results.json (`results_document`)."""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from seod_experiments.closed_loop import OUTCOMES
from seod_experiments.grid import EXPIRATIONS, Cell, EvaluationGrid
from seod_experiments.runs import RunResult, mean

from seod.config import Config
from seod.resources import portable_name


@dataclass
class CellSummary:
    tau_ms: float
    control: str
    obstacles: int | str
    method: str
    expiration: str
    runs: int
    outcomes: dict[str, int]
    gain: dict[str, float]
    mean_delta_max: float
    min_barrier_h: float
    ticks_h_negative: int
    min_distance_m: float
    max_output_age_ms: float
    freshness_violations: int
    interventions: int
    braking_ticks: int
    delta_max_histogram: dict[int, int] = field(default_factory=dict)
    # highway-env: how many drives our simulator's own test calls collided / off road (`outcomes` are
    # highway-env's verdict), and the commands its action space clipped. Empty in `sim`.
    own_outcomes: dict[str, int] = field(default_factory=dict)
    clipped: dict[str, int] = field(default_factory=dict)
    net_gain: dict[str, float] = field(default_factory=dict)  # as `gain`, the runtime's energy counted
    overhead_j: float = 0.0  # mean per drive
    runtime_cpu_ms_per_tick: float = 0.0
    expiration_cpu_ms_per_tick: float = 0.0
    online_fallbacks: int = 0


def summarise(results: Sequence[RunResult]) -> list[CellSummary]:
    by_cell: dict[Cell, list[RunResult]] = {}
    for r in results:
        by_cell.setdefault(r.spec.cell, []).append(r)
    out = []
    for cell, rs in sorted(by_cell.items()):
        counts = Counter(r.outcome for r in rs)
        models = sorted({m for r in rs for m in r.gain})
        deltas = [d for r in rs for d in r.window_delta_max]
        out.append(
            CellSummary(
                tau_ms=cell[0],
                control=cell[1],
                obstacles=cell[2],
                method=cell[3],
                expiration=cell[4],
                runs=len(rs),
                outcomes={o: counts.get(o, 0) for o in OUTCOMES},
                gain={m: mean(r.gain[m] for r in rs) for m in models},
                mean_delta_max=mean(deltas),
                min_barrier_h=min(r.min_barrier_h for r in rs),
                ticks_h_negative=sum(r.ticks_h_negative for r in rs),
                min_distance_m=min(r.min_distance_m for r in rs),
                max_output_age_ms=max(r.max_output_age_ms for r in rs),
                freshness_violations=sum(r.freshness_violations for r in rs),
                interventions=sum(r.interventions for r in rs),
                braking_ticks=sum(r.braking_ticks for r in rs),
                delta_max_histogram=dict(sorted(Counter(deltas).items())),
                own_outcomes=_own_outcomes(rs),
                clipped=dict(sum((Counter(r.clipped) for r in rs), Counter())),
                net_gain={m: mean(r.net_gain[m] for r in rs) for m in models if all(m in r.net_gain for r in rs)},
                overhead_j=mean(r.overhead_j for r in rs),
                runtime_cpu_ms_per_tick=1e3 * sum(r.runtime_cpu_s for r in rs) / max(1, sum(r.ticks for r in rs)),
                expiration_cpu_ms_per_tick=1e3 * sum(r.expiration_cpu_s for r in rs) / max(1, sum(r.ticks for r in rs)),
                online_fallbacks=sum(r.online_fallbacks for r in rs),
            )
        )
    return out


def _own_outcomes(rs: Sequence[RunResult]) -> dict[str, int]:
    if not any(r.own_verdict for r in rs):
        return {}
    return {k: sum(int(r.own_verdict.get(k, False)) for r in rs) for k in ("collided", "off_road")}


def _pct(value: float | None) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.1%}"


def _num(value: float, fmt: str = ".1f") -> str:
    return "∞" if value == math.inf else "—" if not math.isfinite(value) else format(value, fmt)


def _ratio(a: float | None, b: float | None) -> str:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b <= 0:
        return "—"
    return f"{a / b:.2f}"


def markdown_tables(cells: Sequence[CellSummary], models: Sequence[str] | None = None) -> str:
    """Gains and mean δmax with the expirations side by side, then outcomes and safety per cell."""
    names = list(models) if models else sorted({m for c in cells for m in c.gain} - {"average", "combined"})
    expirations = [e for e in EXPIRATIONS if any(c.expiration == e for c in cells)]
    lines = ["# SEO evaluation (SEO.md §9)", ""]
    for tau in sorted({c.tau_ms for c in cells}):
        index = {(c.control, c.obstacles, c.method, c.expiration): c for c in cells if c.tau_ms == tau}
        rows = sorted({k[:3] for k in index})
        head = " | ".join(f"{e} avg | {e} δmax" for e in expirations)
        lines += [
            f"## τ = {tau:g} ms — average energy gain of {', '.join(names)} and mean δmax (ticks), "
            "per expiration",
            "",
            f"| control | obstacles | method | {head} | path / lipschitz (gain) | path / lipschitz (δmax) |",
            "| --- | ---: | --- |" + " ---: | ---: |" * len(expirations) + " ---: | ---: |",
        ]
        for control, n, method in rows:
            parts = []
            for e in expirations:
                c = index.get((control, n, method, e))
                parts.append(f"{_pct(c.gain.get('average'))} | {_num(c.mean_delta_max)}" if c else "— | —")
            p, lip = index.get((control, n, method, "path")), index.get((control, n, method, "lipschitz"))
            ratio_g = _ratio(p.gain.get("average"), lip.gain.get("average")) if p and lip else "—"
            ratio_d = _ratio(p.mean_delta_max, lip.mean_delta_max) if p and lip else "—"
            lines.append(f"| {control} | {n} | {method} | {' | '.join(parts)} | {ratio_g} | {ratio_d} |")
        model_head = " | ".join(names)
        lines += [
            "",
            f"## τ = {tau:g} ms — per cell: gains per model, outcomes and ground-truth safety",
            "",
            f"| control | obstacles | method | expiration | runs | {model_head} | combined | net (combined) | finished | "
            "stopped | collided | off road | min h | ticks h < 0 | min r (m) | max output age (ms) | "
            "freshness violations | Ψ interventions | braking ticks |",
            "| --- | ---: | --- | --- | ---: |" + " ---: |" * len(names) + " ---: |" * 13,
        ]
        for (control, n, method, expiration), c in sorted(index.items()):
            o = c.outcomes
            gains = " | ".join(_pct(c.gain.get(m)) for m in names)
            lines.append(
                f"| {control} | {n} | {method} | {expiration} | {c.runs} | {gains} | {_pct(c.gain.get('combined'))} | "
                f"{_pct(c.net_gain.get('combined'))} | "
                f"{o['finished']} | {o['stopped']} | {o['collided']} | {o['off_road']} | "
                f"{_num(c.min_barrier_h, '.3f')} | {c.ticks_h_negative} | {_num(c.min_distance_m, '.2f')} | "
                f"{_num(c.max_output_age_ms, '.0f')} | {c.freshness_violations} | {c.interventions} | "
                f"{c.braking_ticks} |"
            )
        lines.append("")
    return "\n".join(lines)


def results_document(
    grid: EvaluationGrid, base: Config, cells: Sequence[CellSummary], results: Sequence[RunResult]
) -> dict[str, Any]:
    """The content of results.json (README: "results.json")."""
    return {
        "protocol": grid.as_dict() | {"config": portable_name(base.source)},
        "cells": [dataclasses.asdict(c) for c in cells],
        "runs": [r.as_dict() for r in results],
    }
