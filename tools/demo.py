"""seo-demo: Algorithm 1 and the energy ledger over a generated Δmax profile, in virtual time.

The simplest real job of the core: a vehicle approaches a static obstacle head-on at constant speed
and passes it; Δmax is the exact head-on expiration (r − r_min(π))/v while it approaches — r_min(π) =
r̄/(1 − σ) from the config's safety parameters — and infinite once the obstacle is behind. Prints
per-model energy and gains against the baseline (τ, periods, max_window, platform from the config).
"""

from __future__ import annotations

import argparse
import functools
import math

from seod_tools import cli

from seod.clock import Ratekeeper, VirtualClock
from seod.config import SafetyConfig, load_config
from seod.energy import EnergyLedger
from seod.scheduler import Scheduler


def head_on_delta_max(distance_m: float, speed_mps: float, safety: SafetyConfig) -> float:
    r_min = safety.r_bar_m / (1.0 - safety.sigma)  # r_min(π) of SEO.md §3
    if distance_m < 0:
        return math.inf  # obstacle behind
    return max(0.0, (distance_m - r_min) / speed_mps)


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-demo", __doc__.split("\n\n")[0])
    cli.add_config(p)
    p.add_argument("--speed-kmh", type=cli.positive_float, default=40.0, help="constant speed (default: 40)")
    p.add_argument("--road-m", type=cli.positive_float, default=100.0, help="road length (default: 100)")
    p.add_argument(
        "--obstacle-m",
        type=cli.non_negative_float,
        default=80.0,
        help="obstacle position on the road (default: 80)",
    )
    return p


def demo(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    clock = VirtualClock()
    keeper = Ratekeeper(config.runtime.tau_s, clock)
    scheduler = Scheduler.from_config(config)
    ledger = EnergyLedger.from_config(config)
    speed = args.speed_kmh / 3.6
    windows: list[int] = []
    position = 0.0
    while position < args.road_m:
        distance = args.obstacle_m - position
        plan = scheduler.step(functools.partial(head_on_delta_max, distance, speed, config.safety))
        if plan.new_window:
            windows.append(plan.delta_max)
        for name, decision in plan.decisions.items():
            ledger.record(name, decision)
        keeper.keep_time()
        position += speed * config.runtime.tau_s

    summary = ledger.summary()
    print(
        f"seo-demo: {scheduler.tick} ticks of {config.runtime.tau_ms:g} ms, {len(windows)} windows, "
        f"mean δmax {sum(windows) / len(windows):.1f} ticks (offloading needs seo-edge: gated here)"
    )
    print(f"{'model':<10}{'baseline J':>12}{'SEO J':>10}{'gain':>8}  decisions")
    for name, account in ledger.accounts.items():
        print(
            f"{name:<10}{account.baseline_j:>12.3f}{account.seo_j:>10.3f}{account.gain:>8.1%}  "
            f"{dict(sorted(account.decisions.items()))}"
        )
    print(
        f"{'combined':<10}{ledger.baseline_j:>12.3f}{ledger.seo_j:>10.3f}{summary['gain']['combined']:>8.1%}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), demo, argv)


if __name__ == "__main__":
    raise SystemExit(main())
