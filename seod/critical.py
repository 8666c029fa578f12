"""What may be the critical state: the checks a radar scan must pass before the loop takes it as x
(SEO.md §5's fail-safe: a scan that fails is counted by kind and forces δmax = 0). No I/O."""

from __future__ import annotations

import math

from seod.drivers import RadarScan

MIN_RANGE_M = 0.01  # a radar object closer than this is not a measurement


def as_float(value: object) -> float:
    """`value` as a float; NaN for anything that is not a real number (a string, None, a huge int)."""
    if isinstance(value, bool):
        return math.nan
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        return math.nan


def check_scan(
    radar: RadarScan, held: RadarScan | None, now: float, v_max_mps: float, tau_s: float
) -> tuple[str, str] | None:
    """(fault kind, detail) if `radar` cannot be the critical state after `held` at clock time `now`
    (Ψ and T hold up to `v_max_mps`; a stamp more than one tick `tau_s` ahead is in the future), else None."""
    stamp, speed = as_float(radar.timestamp), as_float(radar.ego_speed_mps)
    if not math.isfinite(stamp):
        return "bad_stamp", f"scan {radar.seq}: non-finite stamp {radar.timestamp!r}"
    if not math.isfinite(speed):
        return "bad_speed", f"scan {radar.seq}: non-finite ego speed {radar.ego_speed_mps!r}"
    if not 0.0 <= speed <= v_max_mps:
        # Ψ and T are checked at the worst-case speed v_max: beyond it their guarantee is void.
        return "speed_out_of_range", f"scan {radar.seq}: ego speed {speed:g} m/s not in [0, v_max]"
    for o in radar.objects:
        r = as_float(getattr(o, "r", math.nan))
        if not r >= MIN_RANGE_M:  # NaN too; below 1 cm is no measurement (and Ψ divides by r²)
            return "bad_state", f"scan {radar.seq}: object {getattr(o, 'id', '?')} at range {r!r} m"
    if held is not None and stamp < held.timestamp:
        return (
            "out_of_order",
            f"scan {radar.seq} stamped {stamp:.6f} before the held {held.timestamp:.6f}",
        )
    if stamp > now + tau_s:
        # A stamp ahead of the clock would stay "fresh" for as long as it lies ahead, and would
        # make every honest scan after it look out of order.
        return "future_stamp", f"scan {radar.seq} stamped {stamp - now:.3f} s in the future"
    return None
