"""Real-time behaviour of the main job: a 60 s drive at τ = 20 ms across processes on this machine.

seo-run starts the CAN hub, seo-edge, seod and seo-plant on free loopback ports, on a 700 m road (so the
drive outlasts the 60 s). Reports seod's tick jitter (wake-up lateness) p50/p99 and overruns from its
summary, and the CPU use of each process (sampled from /proc). Baseline, measured in the same run:
a bare Ratekeeper loop with no work for 10 s — the timing floor of this machine; the ratio is seod's
p99 jitter over the floor's. Last line: one JSON object.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

from seod_tools import run as run_cli
from seod_tools.testbed import config_tree

from seod.clock import MonotonicClock, Ratekeeper

DURATION_S = float(os.environ.get("SEO_BENCH_DURATION_S", "60"))
NAMES = {"seod": "seod", "seo-plant": "seo-plant", "seo-edge": "seo-edge", "seod_drivers.can_hub": "can-hub"}
TICK_S = os.sysconf("SC_CLK_TCK")


def bare_floor(seconds: float) -> tuple[float, float]:
    keeper = Ratekeeper(0.02, MonotonicClock())
    for _ in range(round(seconds / 0.02)):
        keeper.keep_time()
    return keeper.stats.percentile_ms(50), keeper.stats.percentile_ms(99)


def sleep_overshoot_p99_ms(fifo: bool, n: int = 500) -> float | None:
    """p99 of how late a plain time.sleep(10 ms) wakes up: the machine's own floor (None: no SCHED_FIFO)."""
    if fifo:
        try:
            previous = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        except (OSError, AttributeError):
            return None
    late = []
    for _ in range(n):
        start = time.monotonic()
        time.sleep(0.01)
        late.append((time.monotonic() - start - 0.01) * 1000.0)
    if fifo:
        os.sched_setscheduler(0, previous[0], previous[1])
    late.sort()
    return round(late[int(0.99 * (n - 1))], 3)


def sample_cpu(stop: threading.Event, cpu: dict[str, float], started: dict[str, float]) -> None:
    """CPU seconds per process name, from /proc/<pid>/stat (utime + stime), sampled every 0.5 s."""
    by_pid: dict[int, tuple[str, float]] = {}
    while not stop.is_set():
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            name = next(
                (label for key, label in NAMES.items() if f"/{key} " in cmdline or f"-m {key} " in cmdline),
                None,
            )
            if name is None:
                continue
            seconds = (int(fields[11]) + int(fields[12])) / TICK_S
            pid = int(entry)
            if pid not in by_pid:
                started[name] = time.monotonic()
            by_pid[pid] = (name, seconds)
        for name in set(n for n, _ in by_pid.values()):
            cpu[name] = sum(s for n, s in by_pid.values() if n == name)
        stop.wait(0.5)


def main() -> dict[str, object]:
    floor_p50, floor_p99 = bare_floor(10.0)
    sleep_p99, sleep_fifo_p99 = sleep_overshoot_p99_ms(False), sleep_overshoot_p99_ms(True)
    with tempfile.TemporaryDirectory() as tmp:
        scenario = Path(tmp) / "long_road.yaml"
        scenario.write_text("name: long_road\nseed: 3\nroad_length_m: 700\nobstacles: 4\n")
        config, _ = config_tree(Path(tmp), scenario=str(scenario))
        out = Path(tmp) / "out"
        cpu: dict[str, float] = {}
        started: dict[str, float] = {}
        stop = threading.Event()
        sampler = threading.Thread(target=sample_cpu, args=(stop, cpu, started), daemon=True)
        sampler.start()
        wall_start = time.monotonic()
        code = run_cli.main(["--config", str(config), "--out", str(out), "--duration-s", str(DURATION_S)])
        wall = time.monotonic() - wall_start
        stop.set()
        sampler.join()
        if code != 0:
            print(f"seo-run failed with {code}", file=sys.stderr)
            raise SystemExit(1)
        summary = json.loads((out / "summary.json").read_text())
    cpu_share = {name: round(seconds / wall, 3) for name, seconds in sorted(cpu.items())}
    result: dict[str, object] = {
        "ticks": summary["ticks"],
        "jitter_p50_ms": round(summary["tick_jitter_p50_ms"], 3),
        "jitter_p99_ms": round(summary["tick_jitter_p99_ms"], 3),
        "overruns": summary["overruns"],
        "tick_work_p99_ms": round(summary["tick_work_p99_ms"], 3),
        "floor_jitter_p50_ms": round(floor_p50, 3),
        "floor_jitter_p99_ms": round(floor_p99, 3),
        "sleep_10ms_overshoot_p99_ms": sleep_p99,
        "sleep_10ms_overshoot_p99_ms_fifo": sleep_fifo_p99,
        "ratio_p99_to_floor": round(summary["tick_jitter_p99_ms"] / floor_p99, 2) if floor_p99 > 0 else None,
        "cpu_share": cpu_share,
        "combined_gain": round(summary["gain"]["combined"], 4),
    }
    print(f"{summary['ticks']} ticks in {DURATION_S:g} s at τ = 20 ms; overruns {summary['overruns']}")
    print(
        f"tick jitter p50 {result['jitter_p50_ms']} ms, p99 {result['jitter_p99_ms']} ms "
        f"(bare Ratekeeper floor p50 {result['floor_jitter_p50_ms']} ms, p99 {result['floor_jitter_p99_ms']} ms; "
        f"ratio {result['ratio_p99_to_floor']}×); work per tick p99 {result['tick_work_p99_ms']} ms"
    )
    print(
        f"a plain time.sleep(10 ms) wakes late by {sleep_p99} ms at p99 ({sleep_fifo_p99} ms under SCHED_FIFO)"
    )
    print("CPU share of one core per process: " + ", ".join(f"{k} {v:.0%}" for k, v in cpu_share.items()))
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
