"""Inference latency of the project's ONNX models (camera, LiDAR detectors, policy) at 1 and 2 threads.

Each model runs through seod.inference.OnnxRunner on real inputs (simulator frames, controller
features) for a fixed number of timed runs after warm-up; p50/p99 of session.run wall time. The
baseline in the same run is a copy of each input through numpy (the floor any model pays to touch
its input), printed as a ratio. Last line: one JSON object
{"<model>": {"p50_ms_1t", "p99_ms_1t", "p50_ms_2t", "p99_ms_2t"}, ...}.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from seod_experiments.dataset import generate

from seod import resources
from seod.config import load_config
from seod.controller import features
from seod.inference import OnnxRunner


def percentiles(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def time_model(path: Path, feeds: list[dict[str, np.ndarray]], threads: int, runs: int) -> list[float]:
    runner = OnnxRunner(path, threads=threads, warmup_runs=20)
    out: list[float] = []
    for i in range(runs):
        runner.run(feeds[i % len(feeds)])
        assert runner.last_latency_s is not None
        out.append(runner.last_latency_s)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2000)
    args = parser.parse_args(argv)
    samples = generate(64, seed=99)
    config = load_config()
    from seod.aggregate import Aggregate, RadarState

    feats = []
    for i in range(64):
        agg = Aggregate([])
        agg.update_radar(RadarState((), (), 11.0), 0.0)
        feats.append({"features": features(agg.snapshot(0.0), config.controller)[None]})
        feats[-1]["features"][0, i % config.controller.profile_bins] = 0.3
    models = {
        "camera_detector": (
            resources.model("camera_detector.onnx"),
            [{"image": im[None]} for im in samples.images],
        ),
        "lidar_detector": (
            resources.model("lidar_detector.onnx"),
            [{"ranges": r[None]} for r in samples.ranges],
        ),
        "policy": (resources.model("policy.onnx"), feats),
    }
    result: dict[str, dict[str, float]] = {}
    for name, (path, feeds) in models.items():
        copies: list[float] = []
        for i in range(args.runs):
            t = time.perf_counter()
            {k: v.copy() for k, v in feeds[i % len(feeds)].items()}
            copies.append(time.perf_counter() - t)
        base50, _ = percentiles(copies)
        entry: dict[str, float] = {}
        for threads in (1, 2):
            p50, p99 = percentiles(time_model(path, feeds, threads, args.runs))
            entry[f"p50_ms_{threads}t"] = round(p50, 4)
            entry[f"p99_ms_{threads}t"] = round(p99, 4)
        result[name] = entry
        print(
            f"{name:16s} {path.stat().st_size / 1024:6.0f} KiB  1 thread p50 {entry['p50_ms_1t']:.3f} ms "
            f"p99 {entry['p99_ms_1t']:.3f} ms | 2 threads p50 {entry['p50_ms_2t']:.3f} ms p99 {entry['p99_ms_2t']:.3f} ms"
            f" | input copy p50 {base50 * 1e3:.1f} µs (model/copy {entry['p50_ms_1t'] / max(base50, 1e-9):.0f}×)"
        )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
