"""Write the README's "Benchmarks" table from the committed result files in bench/results/.

    .venv/bin/python bench/results/benchmarks_readme.py [--readme README.md] [--check]

(Not a benchmark: it lives beside the result files so that `make bench` does not run it.)

One row per script under bench/; its figures come from that script's result file — the files written
by `python -m seod_tools.readme_tables record --out bench/results/NAME.json -- .venv/bin/python
bench/NAME.py` carry the command, the date and the load average — and a script whose file is missing
says so instead of a figure. Replaces the text between `<!-- benchmarks:begin -->` and
`<!-- benchmarks:end -->`; `--check` writes nothing and exits 1 when the README is not what the files say.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent.parent
RESULTS = ROOT / "bench" / "results"
BEGIN, END = "<!-- benchmarks:begin -->", "<!-- benchmarks:end -->"


def _load(name: str) -> Any:
    path = RESULTS / name
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else None


def _recorded(name: str, figures: Callable[[dict[str, Any]], str]) -> str:
    """Figures of a `readme_tables record` file, then where they came from."""
    doc = _load(name)
    if doc is None:
        return f"*(no result file: bench/results/{name})*"
    load = doc.get("load_average")
    when = f"{doc['date']}, load average {load[0]:g} → {load[1]:g}" if load else doc["date"]
    return f"{figures(doc['output'])} (`{doc['command']}`, {when}; `bench/results/{name}`)"


def _line(name: str, figures: Callable[[dict[str, Any]], str]) -> str:
    """Figures of a JSON-line result file (a bench's --json-out), whose command another section names."""
    doc = _load(name)
    return f"*(no result file: bench/results/{name})*" if doc is None else f"{figures(doc)} (`bench/results/{name}`)"


def sim_speed(o: dict[str, Any]) -> str:
    return (
        f"{o['sim_per_wall']:g} sim s / wall s with every sensor rendered, {o['physics_only_sim_per_wall']:g} "
        f"physics and policy only; {o['speedup_vs_naive']:g}× a per-pixel renderer ({o['runs']} runs)"
    )


def inference(o: dict[str, Any]) -> str:
    names = {"camera_detector": "camera", "lidar_detector": "LiDAR", "policy": "policy"}
    parts = [
        f"{names.get(m, m)} {v['p50_ms_1t'] * 1e3:.0f} / {v['p99_ms_1t'] * 1e3:.0f} µs" for m, v in o.items()
    ]
    return "p50 / p99 at 1 thread: " + ", ".join(parts)


def offload_rtt(o: dict[str, Any]) -> str:
    return (
        f"mTLS: client p50 {o['client_p50_ms']:.2f} vs bare {o['bare_p50_ms']:.2f} ms = {o['ratio_p50']:.2f}×; "
        f"mTLS / TCP (client p50) {o['tls_over_tcp_p50']:.2f}×; set-up {o['setup_ms']['mtls']:.1f} ms mTLS vs "
        f"{o['setup_ms']['tcp']:.1f} ms TCP; E_tx camera {o['etx_j']['raw'] * 1e3:.0f} mJ raw, "
        f"{o['etx_j']['zlib'] * 1e3:.0f} mJ zlib"
    )


def eval_speed(o: dict[str, Any]) -> str:
    finished = o["outcomes"].get("finished", 0)
    return (
        f"{o['wall_s']:g} s wall, {o['cpu_s']:g} CPU-s for {o['runs']} drives in {o['cells']} cells on "
        f"{o['workers']} processes, {o['runs_per_s']:g} runs/s; serial {o['serial_runs_per_s']:g} runs/s in the "
        f"same run ({o['ratio_to_serial']:g}×); {finished} finished, filtered: {o['filtered_collided']} collided, "
        f"{o['filtered_off_road']} off the road"
    )


def tick_overhead(o: dict[str, Any]) -> str:
    return (
        f"p50 {o['p50_us']:g} µs, p99 {o['p99_us']:g} µs = {o['ratio_p99_to_tau']:.2%} of τ; "
        f"{o['ratio_p50_to_baseline']:g}× a bare local-accounting loop"
    )


def lut_probe(o: dict[str, Any]) -> str:
    return (
        f"probe {o['probe_median_us']:g} µs median (thread CPU {o['probe_cpu_median_us']:g} µs, load average "
        f"{o['load_average_1min']:g}); {o['direct_over_probe']:g}× φ computed directly"
    )


def realtime(o: dict[str, Any]) -> str:
    return (
        f"{o['duration_s']:g} s beside {o['load']} hogs: {o['overruns']} overrun(s) in {o['ticks']} ticks, "
        f"jitter p99 {o['jitter_p99_ms']:g} ms"
    )


def step_time(o: dict[str, Any]) -> str:
    return (
        f"p50 {o['step_p50_ms']:g} ms with the telemetry writer thread vs {o['bare_p50_ms']:g} ms bare = "
        f"{o['ratio_p50_to_bare']:g}× ({'paced' if o['paced'] else 'unpaced'})"
    )


def can_auth(o: dict[str, Any]) -> str:
    return (
        f"MAC p50 {o['mac_p50_us']:g} µs, verify {o['verify_p50_us']:g} µs; tick work {o['tick_work_ratio']:g}× "
        f"unauthenticated; {o['rejected_forged']} / {o['attack_frames']} forged and {o['rejected_replayed']} / "
        f"{o['attack_frames']} replayed frames refused"
    )


def churn(o: dict[str, Any]) -> str:
    cases = {c["listen_backlog"]: c for c in o["cases"]}
    return "recovery after the burst: " + ", ".join(
        f"{c['recovery_s']:g} s at accept queue {q}" for q, c in sorted(cases.items(), reverse=True)
    )


def fleet(o: dict[str, Any]) -> str:
    rows = [*o["rows"], *([o["check_3x2"]] if "check_3x2" in o else [])]
    acceptance = [r["acceptance"] for r in rows]
    late = sum(r["late_outputs"] for r in rows)
    return (
        f"{len(rows)} fleets of {min(r['vehicles'] for r in rows)}–{max(r['vehicles'] for r in rows)} vehicles: "
        f"acceptance {min(acceptance):.1%}–{max(acceptance):.1%}, {late} late outputs in all"
    )


# script, what it measures, its figures (text to the right of the description)
ROWS: list[tuple[str, str, Callable[[], str]]] = [
    ("tick_overhead", "scheduler + energy bookkeeping per tick, 3 models (goal ≤ 1 % of τ at p99)",
     lambda: _line("tick_overhead.json", tick_overhead) + "; see Runtime cost"),
    ("lut_probe", "table probe and Ψ; T against the exact expiration over random and drive states "
     "(goal ≤ 2 µs median, 0 optimistic)", lambda: _line("lut_probe_timing.json", lut_probe) + "; sweeps under Runtime cost"),
    ("sim_speed", "simulator: simulated s per wall s, closed-loop 100 m runs, all sensors rendered",
     lambda: _recorded("sim_speed.json", sim_speed)),
    ("inference", "p50/p99 latency of the detectors and the policy at 1 and 2 threads",
     lambda: _recorded("inference.json", inference)),
    ("offload_rtt", "offload round trip via seod's client vs a bare `get`, over mutual TLS and plain TCP in "
     "the same run (goal p50 ≤ 1.5×); connection set-up; E_tx per encoding", lambda: _recorded("offload_rtt.json", offload_rtt)),
    ("realtime", "the main job at τ = 20 ms across processes beside CPU hogs, with and without seod's "
     "real-time settings (goal: 0 overruns, jitter p99 ≤ 2 ms)", lambda: _line("realtime.json", realtime) + "; see Runtime cost"),
    ("step_time", "one daemon step in-process on a virtual clock, with Rerun telemetry vs none (goal ≤ 1.2×)",
     lambda: _line("step_time.json", step_time) + "; see Runtime cost"),
    ("eval_speed", "the full §9 protocol, every drive counted (goal ≤ 3 min on 2 cores)",
     lambda: _recorded("eval_speed.json", eval_speed)),
    ("fleet", "the real fleet (router, edges, daemons on mTLS) beside the virtual fleet's prediction",
     lambda: _recorded("fleet.json", fleet) + "; tables under The real fleet"),
    ("can_auth", "SecOC-style authentication of the CAN frames (goal: tick work ≤ 1.1×)",
     lambda: _line("can_auth.json", can_auth) + "; see CAN"),
    ("churn", "an edge under a connect+close burst: descriptors, CLOSE-WAIT, time until a fresh session answers",
     lambda: _line("churn.json", churn) + "; see the session-churn table"),
]  # fmt: skip


def table() -> str:
    lines = ["| script | measures | result |", "| --- | --- | --- |"]
    lines += [f"| `bench/{name}.py` | {what} | {figures()} |" for name, what, figures in ROWS]
    return "\n".join(lines)


def updated(text: str) -> str:
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        raise SystemExit(f"the README needs exactly one {BEGIN} … {END} block")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{table()}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--readme", type=Path, default=ROOT / "README.md")
    p.add_argument("--check", action="store_true", help="exit 1 if the README is not what the files say")
    args = p.parse_args(argv)
    text = args.readme.read_text(encoding="utf-8")
    new = updated(text)
    if args.check:
        return 0 if new == text else 1
    args.readme.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
