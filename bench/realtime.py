"""Real-time behaviour of the main job: a 60 s drive at τ = 20 ms across processes on this machine,
with and without seod's real-time settings (seod/realtime.py), beside N CPU hogs.

    python bench/realtime.py [--load N] [--duration-s S] [--runs K] [--no-baseline] [--json-out F]

seo-run starts the CAN hub, seo-edge, seod and seo-plant on free loopback ports, on a 700 m road (so the
drive outlasts the 60 s). `--load N` starts N busy-looping processes first (each stops itself when the
bench should be over, and is ended by the bench). The drive runs twice in the same load: with the
settings (SEOD_REALTIME=auto: SCHED_FIFO for the loop thread, mlockall, gc frozen and run in slack
time, a 1 ms GIL switch interval — each when permitted), then without (SEOD_REALTIME=off). Reports
seod's tick jitter (wake-up lateness) p50/p99, overruns and late window ends from its summary, and
the CPU use of each process (sampled from /proc). Baselines, measured in the same run: a bare
Ratekeeper loop with no work for 10 s under the same load (the timing floor), and the drive without
the settings; the ratio is the p99 jitter without over with. The machine's own floor: a bare
Ratekeeper loop with no work under SCHED_FIFO (what the settings give the loop thread) for `--floor-s` (20 s) under
the same load, its jitter and missed ticks reported, and seod's p99 as a ratio of it. `--runs K`
repeats the drive with the settings K times in a row (the goal: 0 overruns in each); seod's per-phase
tick timing (`phases` in its summary) and the overruns' log lines (each with its phases) are reported.
Last line: one JSON object (also written to `--json-out`).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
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


def fifo_floor(seconds: float) -> dict[str, float] | None:
    """A bare Ratekeeper loop (no work) under SCHED_FIFO: jitter p50/p99/max and missed ticks (None: not
    permitted)."""
    try:
        previous = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except (OSError, AttributeError):
        return None
    steal: list[tuple[float, int]] = []
    stop = threading.Event()
    sampler = threading.Thread(target=sample_steal, args=(stop, steal), daemon=True)
    sampler.start()
    missed_at: list[float] = []  # wall clock of each missed tick, for the steal around it
    try:
        keeper = Ratekeeper(0.02, MonotonicClock())
        for _ in range(round(seconds / 0.02)):
            if keeper.keep_time():
                missed_at.append(time.time())
    finally:
        os.sched_setscheduler(0, previous[0], previous[1])
        stop.set()
        sampler.join()
    lags = sorted(keeper.stats.lags_s)
    return {
        "jitter_p50_ms": round(keeper.stats.percentile_ms(50), 4),
        "jitter_p99_ms": round(keeper.stats.percentile_ms(99), 4),
        "jitter_max_ms": round(lags[-1] * 1e3, 3) if lags else 0.0,
        "overruns": keeper.stats.overruns,
        "ticks": round(seconds / 0.02),
        "seconds": seconds,
        "missed_steal_ms": [round(steal_ms(steal, t - 0.2, t), 1) for t in missed_at][:20],
    }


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


def sample_steal(stop: threading.Event, samples: list[tuple[float, int]]) -> None:
    """(wall clock, steal jiffies of all CPUs) every 50 ms, from /proc/stat: time the hypervisor ran
    someone else on our virtual CPUs, which no priority inside this machine can win back."""
    while not stop.is_set():
        samples.append((time.time(), _steal_jiffies()))
        stop.wait(0.05)


def _steal_jiffies() -> int:
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    return int(fields[8]) if len(fields) > 8 else 0


def steal_ms(samples: list[tuple[float, int]], start: float, end: float) -> float:
    """Steal (CPU ms, all CPUs) between the last sample before `start` and the first after `end`."""
    before = [j for t, j in samples if t <= start]
    after = [j for t, j in samples if t >= end]
    if not before or not after:
        return float("nan")
    return (after[0] - before[-1]) * 1000.0 / TICK_S


def overrun_lines(lines: list[str], samples: list[tuple[float, int]]) -> list[dict[str, object]]:
    """seod's overrun log lines, each with the steal around it (the 200 ms before it was logged)."""
    found: list[dict[str, object]] = []
    for line in lines:
        if "overran" not in line:
            continue
        stamp, _, message = line.partition(" WARNING ")
        try:
            when = time.mktime(time.strptime(stamp[:19], "%Y-%m-%d %H:%M:%S")) + int(stamp[20:23]) / 1000.0
        except ValueError:
            when = float("nan")
        found.append({"line": message, "steal_ms_200ms_before": round(steal_ms(samples, when - 0.2, when), 1)})
    return found[:20]


def hog(deadline: float) -> None:
    """Burn one core until `deadline` (monotonic): a bounded load that stops itself."""
    x = 0
    while time.monotonic() < deadline:
        for _ in range(100_000):
            x = (x * 1103515245 + 12345) & 0x7FFFFFFF


def drive(seconds: float, realtime: str) -> tuple[dict[str, object], dict[str, float], float]:
    """One main-job drive with SEOD_REALTIME=`realtime`; (seod's summary, CPU s per process, wall s)."""
    os.environ["SEOD_REALTIME"] = realtime  # seo-run's children inherit it: seod reads it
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
        steal: list[tuple[float, int]] = []
        steal_sampler = threading.Thread(target=sample_steal, args=(stop, steal), daemon=True)
        steal_sampler.start()
        wall_start = time.monotonic()
        code = run_cli.main(["--config", str(config), "--out", str(out), "--duration-s", str(seconds)])
        wall = time.monotonic() - wall_start
        stop.set()
        sampler.join()
        steal_sampler.join()
        if code != 0:
            print(f"seo-run failed with {code}", file=sys.stderr)
            raise SystemExit(1)
        summary: dict[str, object] = json.loads((out / "summary.json").read_text())
        # Which ticks overran, from seod's own log (rate-limited there: the first five, then every 100th).
        log_file = out / "logs" / "seod.log"
        lines = log_file.read_text(errors="replace").splitlines() if log_file.exists() else []
        overruns = overrun_lines(lines, steal)
        summary["overrun_log"] = [str(o["line"]) for o in overruns]
        summary["overrun_steal_ms"] = [o["steal_ms_200ms_before"] for o in overruns]
        total = steal_ms(steal, steal[0][0], steal[-1][0]) if len(steal) > 1 else float("nan")
        summary["steal_fraction"] = round(total / 1000.0 / (wall * (os.cpu_count() or 1)), 4)
    return summary, cpu, wall


def main(argv: list[str] | None = None) -> dict[str, object]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--load", type=int, default=0, help="CPU hogs running beside the main job")
    parser.add_argument("--duration-s", type=float, default=DURATION_S, help="each drive (default 60)")
    parser.add_argument("--runs", type=int, default=1, help="drives with the settings, one after the other")
    parser.add_argument("--no-baseline", action="store_true", help="skip the drive without the settings")
    parser.add_argument("--json-out", type=Path)
    parser.add_argument(
        "--floor-s", type=float, default=20.0, help="how long the bare SCHED_FIFO floor runs (default 20 s)"
    )
    args = parser.parse_args(argv)
    hogs: list[multiprocessing.Process] = []
    if args.load > 0:
        deadline = time.monotonic() + 40.0 + args.floor_s + (args.runs + 1) * (args.duration_s + 30.0)
        context = multiprocessing.get_context("fork")
        hogs = [context.Process(target=hog, args=(deadline,), daemon=True) for _ in range(args.load)]
        for h in hogs:
            h.start()
    try:
        floor_p50, floor_p99 = bare_floor(10.0)
        steal0, t0 = _steal_jiffies(), time.monotonic()
        floor_fifo = fifo_floor(args.floor_s)
        floor_steal = (_steal_jiffies() - steal0) / TICK_S / ((time.monotonic() - t0) * (os.cpu_count() or 1))
        sleep_p99, sleep_fifo_p99 = sleep_overshoot_p99_ms(False), sleep_overshoot_p99_ms(True)
        runs = [drive(args.duration_s, "auto") for _ in range(max(1, args.runs))]
        rt, cpu, wall = runs[0]
        no_rt = rt if args.no_baseline else drive(args.duration_s, "off")[0]
    finally:
        for h in hogs:
            h.terminate()
            h.join(5.0)

    def f(summary: dict[str, object], key: str) -> float:
        return round(float(summary[key]), 3)  # type: ignore[arg-type]

    cpu_share = {name: round(seconds / wall, 3) for name, seconds in sorted(cpu.items())}
    p99, p99_no = f(rt, "tick_jitter_p99_ms"), f(no_rt, "tick_jitter_p99_ms")
    result: dict[str, object] = {
        "load": args.load,
        "duration_s": args.duration_s,
        "ticks": rt["ticks"],
        "jitter_p50_ms": f(rt, "tick_jitter_p50_ms"),
        "jitter_p99_ms": p99,
        "overruns": rt["overruns"],
        "late_window_ends": rt.get("late_window_ends", 0),
        "tick_work_p99_ms": f(rt, "tick_work_p99_ms"),
        "realtime": rt.get("realtime", {}),
        "overrun_log": rt.get("overrun_log", []),
        "overrun_log_no_rt": no_rt.get("overrun_log", []),
        "ticks_no_rt": no_rt["ticks"],
        "jitter_p50_ms_no_rt": f(no_rt, "tick_jitter_p50_ms"),
        "jitter_p99_ms_no_rt": p99_no,
        "overruns_no_rt": no_rt["overruns"],
        "steal_fraction_no_rt": no_rt.get("steal_fraction"),
        "late_window_ends_no_rt": no_rt.get("late_window_ends", 0),
        "ratio_p99_no_rt_to_rt": round(p99_no / p99, 2) if p99 > 0 else None,
        "floor_jitter_p50_ms": round(floor_p50, 3),
        "floor_jitter_p99_ms": round(floor_p99, 3),
        "sleep_10ms_overshoot_p99_ms": sleep_p99,
        "sleep_10ms_overshoot_p99_ms_fifo": sleep_fifo_p99,
        "cpu_share": cpu_share,
        "combined_gain": round(float(rt["gain"]["combined"]), 4),  # type: ignore[index]
        "runs": [
            {
                "ticks": r["ticks"],
                "overruns": r["overruns"],
                "jitter_p99_ms": f(r, "tick_jitter_p99_ms"),
                "tick_work_p99_ms": f(r, "tick_work_p99_ms"),
                "late_window_ends": r.get("late_window_ends", 0),
                "overrun_log": r.get("overrun_log", []),
                "overrun_steal_ms": r.get("overrun_steal_ms", []),
                "steal_fraction": r.get("steal_fraction"),
                "phases": r.get("phases", {}),
                "net_gain": r.get("net_gain", {}),
                "overhead_j": r.get("overhead_j"),
            }
            for r, _, _ in runs
        ],
        "overruns_per_run": [r["overruns"] for r, _, _ in runs],
        "floor_fifo": floor_fifo,
        "floor_fifo_steal_fraction": round(floor_steal, 4),
        "ratio_jitter_p99_to_fifo_floor": (
            round(p99 / floor_fifo["jitter_p99_ms"], 2)
            if floor_fifo and floor_fifo["jitter_p99_ms"] > 0
            else None
        ),
        "load_average_1min_end": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        "baseline_skipped": args.no_baseline,
    }
    print(
        f"load: {args.load} CPU hog(s) on {os.cpu_count()} cores; each drive {args.duration_s:g} s at τ = 20 ms"
    )
    print(
        f"with real-time settings ({', '.join(f'{k} {v}' for k, v in result['realtime'].items())}):"  # type: ignore[union-attr]
        f" jitter p50 {result['jitter_p50_ms']} ms, p99 {p99} ms, overruns {result['overruns']},"
        f" late window ends {result['late_window_ends']}, work per tick p99 {result['tick_work_p99_ms']} ms"
    )
    print(
        f"without them: jitter p50 {result['jitter_p50_ms_no_rt']} ms, p99 {p99_no} ms,"
        f" overruns {result['overruns_no_rt']}, late window ends {result['late_window_ends_no_rt']}"
        f" (ratio of p99s {result['ratio_p99_no_rt_to_rt']}×)"
    )
    print(
        f"bare Ratekeeper floor under the same load: p50 {result['floor_jitter_p50_ms']} ms, p99 {result['floor_jitter_p99_ms']} ms;"
        f" a plain time.sleep(10 ms) wakes late by {sleep_p99} ms at p99 ({sleep_fifo_p99} ms under SCHED_FIFO)"
    )
    if floor_fifo is not None:
        print(
            f"bare SCHED_FIFO Ratekeeper floor ({floor_fifo['seconds']:g} s, same load): p50 {floor_fifo['jitter_p50_ms']} ms, p99 "
            f"{floor_fifo['jitter_p99_ms']} ms, max {floor_fifo['jitter_max_ms']} ms, missed ticks "
            f"{floor_fifo['overruns']} of {floor_fifo['ticks']}; seod's p99 / floor p99 = "
            f"{result['ratio_jitter_p99_to_fifo_floor']}"
        )
    for k, r in enumerate(result["runs"]):  # type: ignore[arg-type]
        print(
            f"run {k + 1} with the settings: overruns {r['overruns']} of {r['ticks']} ticks, jitter p99 "
            f"{r['jitter_p99_ms']} ms, work p99 {r['tick_work_p99_ms']} ms, CPU steal "
            f"{r['steal_fraction']:.1%} of the machine"
        )
        for line, stolen in list(zip(r["overrun_log"], r["overrun_steal_ms"], strict=False))[:5]:
            print(f"    {line}  [steal in the 200 ms before: {stolen:g} CPU ms]")
    print(
        "CPU share of one core per process (with the settings): "
        + ", ".join(f"{k} {v:.0%}" for k, v in cpu_share.items())
    )
    line = json.dumps(result)
    if args.json_out:
        args.json_out.parent.mkdir(parents=True, exist_ok=True)
        args.json_out.write_text(line + "\n", encoding="utf-8")
    print(line)
    return result


if __name__ == "__main__":
    main()
