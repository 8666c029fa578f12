"""Safety expiration time Δmax = φ(x, u): how long u = (v, β) can be held before h could turn negative.

Two methods (SEO.md §4):

* ``path`` — the exact expiration under constant control. Both ṙ and ξ̇ are proportional to v, so the
  path does not depend on v and is integrated in arc length s; Δmax = the time needed to cover s* with a
  speed that starts at v and grows at most at a_max up to v_max (`time_from_arclength`).
* ``lipschitz`` — the conservative bound of the original method (`lipschitz_time`, derivation there).

Geometry used throughout. Put the obstacle at the origin and write a state (r, ξ) as the vehicle at
position p = r·(cos ξ, sin ξ) with heading ψ = 0 (then atan2(p) − ψ = ξ). With β constant the velocity
direction is ψ + β and ψ turns at κ = sin β / l_r per metre, so the path is a circle of radius 1/κ (a
line for β = 0), known in closed form: no integration error. Two consequences make the bounds rigorous:

1. Two states with the same β follow congruent paths translated by p' − p: their distance never grows.
2. Changing β by δβ (so κ by ≤ δβ/l_r = δκ) moves the position at arc length s by ≤ δβ·s + ½·δκ·s² and
   the heading by ≤ δκ·s.

If the position is within D and the heading within E of a reference state (r_q, ξ_q), then
r ≥ r_q − D and |ξ| ≤ |ξ_q| + asin(D/r_q) + E (wrapped, capped at π), and since h increases with r and
decreases with |ξ|, h ≥ H(r_q, ξ_q, D, E) := (σ·cos(min(π, |ξ_q| + asin(D/r_q) + E)/2) + 1 − σ)/r̄
− 1/(r_q − D). `certified_arclength` walks a reference path and certifies each step [s, s + Δ] with
H(q(s), D(s + Δ) + Δ, E(s + Δ) + |κ|·Δ) ≥ 0 (the step itself moves the point by ≤ Δ and turns it by
≤ |κ|·Δ), so no grazing dip between samples can be missed. It stops at the first step of the smallest
size it cannot certify: the result is a lower bound of the true s*, tight to about that step size.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

from seod.config import SafetyConfig
from seod.safety.model import Array, barrier_np, r_min, r_min_np, wrap_angle

BoundMethod = Literal["path", "lipschitz"]  # how φ bounds Δmax (safety.method); not the evaluation's Technique

DEFAULT_MIN_STEP_M = 0.002  # smallest certified step of the path walk (m)
_LEVELS = 12  # candidate steps min_step·2^k, k < _LEVELS (up to ~8 m)
_MAX_ITERATIONS = 400  # a walk not finished by then stops where it is (still a lower bound)


def table_offset_limit(cfg: SafetyConfig) -> float:
    """Offset r − r_min(ξ) beyond which no crossing is possible within the horizon.

    |dr/ds| ≤ 1 and h < 0 needs r < r_min(ξ) ≤ r_min(π), so s* ≥ r − r_min(π); with
    r − r_min(ξ) ≥ horizon + r_min(π) − r̄ that exceeds the horizon.
    """
    return cfg.horizon_m + r_min(math.pi, cfg) - cfg.r_bar_m


# --- beyond the horizon ----------------------------------------------------------------------------------


def never_unsafe(r: float, xi: float, beta: float, cfg: SafetyConfig) -> bool:
    """Whether holding β forever never enters h < 0: the whole path (a circle, or a line for β = 0)
    stays more than L = r_min(π)·(1 + 10⁻⁹) (r_min(π) = max_ξ r_min(ξ)) from the obstacle. Closed
    form, O(1), two sines.

    Obstacle at the origin, vehicle at p = r·(cos ξ, sin ξ), heading 0, travelling in direction β;
    write S = sin(ξ − β). A line comes within r if it recedes (cos(ξ − β) ≥ 0), else within r·|S|.
    A circle of radius R = |k|, k = l_r/sin β, around c = p + k·(−sin β, cos β) has
    ‖c‖² = r² + k² + 2·k·r·S and comes within |‖c‖ − R| of the origin, so it stays beyond L iff
    ‖c‖ > R + L or ‖c‖ < R − L. Divided by 2·R (with u = |sin β|/(2·l_r) = 1/(2·R)) and without a
    square root: W := u·r² + sgn(sin β)·r·S > L + u·L², or R > L and W < u·L² − L.
    """
    if not (r > 0.0 and math.isfinite(r) and math.isfinite(xi) and math.isfinite(beta)):
        return False
    limit = r_min(math.pi, cfg) * (1.0 + 1e-9)
    sd = math.sin(xi - beta)
    sb = math.sin(beta)
    if abs(sb) < 1e-12:
        closest = r if math.cos(xi - beta) >= 0.0 else abs(r * sd)
        return closest > limit
    u = abs(sb) / (2.0 * cfg.l_r_m)
    w = u * r * r + (r * sd if sb > 0.0 else -r * sd)
    return w > limit + u * limit * limit or (u * limit < 0.5 and w < u * limit * limit - limit)


def never_unsafe_np(r: Array, xi: Array, beta: Array, cfg: SafetyConfig) -> npt.NDArray[np.bool_]:
    """Vectorised `never_unsafe` (the same arithmetic)."""
    r, xi, beta = (np.asarray(a, dtype=np.float64) for a in np.broadcast_arrays(r, xi, beta))
    limit = r_min(math.pi, cfg) * (1.0 + 1e-9)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        sd = np.sin(xi - beta)
        sb = np.sin(beta)
        line = np.where(np.cos(xi - beta) >= 0.0, r, np.abs(r * sd)) > limit
        u = np.abs(sb) / (2.0 * cfg.l_r_m)
        w = u * r * r + np.where(sb > 0.0, r * sd, -r * sd)
        circle = (w > limit + u * limit * limit) | ((u * limit < 0.5) & (w < u * limit * limit - limit))
        ok = np.isfinite(r) & (r > 0.0) & np.isfinite(xi) & np.isfinite(beta)
    return ok & np.where(np.abs(sb) < 1e-12, line, circle)


def beyond_horizon_arclength(r: float, xi: float, beta: float, cfg: SafetyConfig) -> float:
    """Lower bound of s* for a state certified safe over the horizon: inf only if `never_unsafe`,
    else max(horizon, r − r_min(π)) (|dr/ds| ≤ 1 and h < 0 needs r < r_min(π)) — finite."""
    if never_unsafe(r, xi, beta, cfg):
        return math.inf
    return max(cfg.horizon_m, r - r_min(math.pi, cfg))


def beyond_horizon_arclength_np(r: Array, xi: Array, beta: Array, cfg: SafetyConfig) -> Array:
    """Vectorised `beyond_horizon_arclength`."""
    r = np.asarray(r, dtype=np.float64)
    bound = np.maximum(cfg.horizon_m, r - r_min(math.pi, cfg))
    return np.where(never_unsafe_np(r, xi, beta, cfg), np.inf, bound)


# --- the path method -------------------------------------------------------------------------------------


def path_points(r0: Array, xi0: Array, beta: Array, s: Array, cfg: SafetyConfig) -> tuple[Array, Array]:
    """(r, ξ) after arc length s under constant β, in closed form (broadcasting)."""
    kappa = np.sin(beta) / cfg.l_r_m
    half = 0.5 * kappa * s
    chord = s * np.sinc(half / np.pi)  # 2·sin(κs/2)/κ, exact also at κ → 0
    direction = beta + half
    x = r0 * np.cos(xi0) + chord * np.cos(direction)
    y = r0 * np.sin(xi0) + chord * np.sin(direction)
    r = np.hypot(x, y)
    xi = np.arctan2(y, x) - kappa * s
    return r, np.arctan2(np.sin(xi), np.cos(xi))


def inflated_barrier(r: Array, xi: Array, d: Array, e: Array, cfg: SafetyConfig) -> Array:
    """H(r, ξ, D, E): a lower bound of h over every state within position D and heading E of (r, ξ)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.minimum(d / r, 1.0)
        theta = np.minimum(np.abs(xi) + np.arcsin(ratio) + e, np.pi)
        c = cfg.sigma * np.cos(theta / 2.0) + 1.0 - cfg.sigma
        gap = r - d
        h = c / cfg.r_bar_m - 1.0 / gap
    return np.where(gap > 0.0, h, -np.inf)


def certified_arclength(
    r0: Array,
    xi0: Array,
    beta: Array,
    cfg: SafetyConfig,
    *,
    position_slack: Array | float = 0.0,
    beta_slack: float = 0.0,
    min_step: float = DEFAULT_MIN_STEP_M,
) -> Array:
    """Lower bound of s* (arc length to the first h < 0) for every state within the slack, or inf.

    `position_slack` (D0, m) and `beta_slack` (δβ, rad) widen the certificate to every state whose
    position is within D0 of (r0, ξ0) (same heading) and whose β is within δβ: the table build uses them
    so that one walk covers a neighbourhood. inf means certified safe over the whole horizon.
    """
    r0, xi0, beta = (np.asarray(a, dtype=np.float64).ravel() for a in np.broadcast_arrays(r0, xi0, beta))
    d0 = np.broadcast_to(np.asarray(position_slack, dtype=np.float64), r0.shape).ravel()
    dk = beta_slack / cfg.l_r_m
    kappa = np.abs(np.sin(beta)) / cfg.l_r_m
    steps = min_step * 2.0 ** np.arange(_LEVELS)
    horizon = cfg.horizon_m

    out = np.full(r0.shape, np.inf)
    s = np.zeros(r0.shape)
    active = np.arange(r0.size)
    for _ in range(_MAX_ITERATIONS):
        if active.size == 0:
            break
        sa = s[active]
        r, xi = path_points(r0[active], xi0[active], beta[active], sa, cfg)
        end = sa[:, None] + steps[None, :]
        slack_d = d0[active, None] + beta_slack * end + 0.5 * dk * end * end + steps[None, :]
        slack_e = dk * end + kappa[active, None] * steps[None, :]
        ok = inflated_barrier(r[:, None], xi[:, None], slack_d, slack_e, cfg) >= 0.0
        # H decreases with the step, so the certified steps are a prefix: count them.
        n_ok = np.where(ok.all(axis=1), _LEVELS, np.argmin(ok, axis=1))
        stuck = n_ok == 0
        out[active[stuck]] = sa[stuck]
        advance = np.where(stuck, 0.0, steps[np.maximum(n_ok - 1, 0)])
        s_new = sa + advance
        s[active] = s_new
        keep = ~stuck & (s_new < horizon)
        active = active[keep]
    out[active] = s[active]  # unfinished walks: the certified part is still a valid lower bound
    return out


def sampled_arclength(r0: float, xi0: float, beta: float, cfg: SafetyConfig, *, step: float = 0.005) -> float:
    """Reference s*: the first sample (fixed `step`) with h < 0, refined by bisection; inf if none.

    Not certified (a dip between samples is missed): it is an *upper* estimate of the true s*, used by
    the tests as the yardstick that no lower bound may exceed.
    """
    n = math.ceil(cfg.horizon_m / step) + 1
    s = np.linspace(0.0, step * (n - 1), n)
    start = np.array([r0]), np.array([xi0]), np.array([beta])
    r, xi = path_points(*start, s, cfg)
    neg = np.flatnonzero(barrier_np(r, xi, cfg) < 0.0)
    if neg.size == 0:
        return math.inf
    k = int(neg[0])
    if k == 0:
        return 0.0
    lo, hi = float(s[k - 1]), float(s[k])
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        rm, xm = path_points(*start, np.array([mid]), cfg)
        if float(barrier_np(rm, xm, cfg)[0]) < 0.0:
            hi = mid
        else:
            lo = mid
    return hi


def time_from_arclength(s: float, v: float, cfg: SafetyConfig) -> float:
    """Shortest time to cover arc length s starting at speed v, accelerating at ≤ a_max up to v_max.

    A speed above v_max (outside the model) is taken as constant. s = inf gives inf.
    """
    if s <= 0.0:
        return 0.0
    if math.isinf(s):
        return math.inf
    a, vmax = cfg.a_max_mps2, cfg.v_max_mps
    if v >= vmax:
        return s / v
    if a <= 0.0:
        return s / v if v > 0.0 else math.inf
    s_ramp = (vmax * vmax - v * v) / (2.0 * a)
    if s <= s_ramp:
        return 2.0 * s / (v + math.sqrt(v * v + 2.0 * a * s))  # root of v·t + ½·a·t² = s, stable form
    return (vmax - v) / a + (s - s_ramp) / vmax


def time_from_arclength_np(s: Array, v: Array, cfg: SafetyConfig) -> Array:
    """Vectorised `time_from_arclength`."""
    s, v = np.broadcast_arrays(np.asarray(s, dtype=np.float64), np.asarray(v, dtype=np.float64))
    a, vmax = cfg.a_max_mps2, cfg.v_max_mps
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if a > 0.0:
            s_ramp = (vmax * vmax - v * v) / (2.0 * a)
            ramp = 2.0 * s / (v + np.sqrt(v * v + 2.0 * a * s))
            cruise = (vmax - v) / a + (s - s_ramp) / vmax
            t = np.where(s <= s_ramp, ramp, cruise)
        else:
            t = np.where(v > 0.0, s / v, np.inf)
        t = np.where(v >= vmax, s / v, t)
        t = np.where(np.isinf(s), np.inf, t)
    return np.where(s <= 0.0, 0.0, t)


# --- the Lipschitz method --------------------------------------------------------------------------------


def band_constants(band_m: float, cfg: SafetyConfig) -> tuple[float, float, float]:
    """(L_h, L_f, cap) for the offset band starting at `band_m` m above r_min; see `lipschitz_time`."""
    rho = cfg.r_bar_m + 0.5 * band_m
    l_h = math.sqrt(rho**-4 + (cfg.sigma / (2.0 * cfg.r_bar_m)) ** 2)
    l_f = cfg.v_max_mps * math.sqrt(1.0 + rho**-2 + rho**-4)
    cap = 0.5 * band_m / cfg.v_max_mps
    return l_h, l_f, cap


def band_of(offset: Array, cfg: SafetyConfig) -> npt.NDArray[np.intp]:
    """Index of the largest band ≤ offset (−1 below the smallest band)."""
    bands = np.asarray(sorted(cfg.bands_m), dtype=np.float64)
    return np.searchsorted(bands, offset, side="right") - 1


def lipschitz_bound(h0: Array, speed_norm: Array, band: npt.NDArray[np.intp], cfg: SafetyConfig) -> Array:
    """Largest Δ with √2·L_h·‖f‖·Δ·e^(L_f·Δ) ≤ h0 (and Δ ≤ the band's cap), per element; 0 for band −1."""
    bands = sorted(cfg.bands_m)
    consts = np.array([band_constants(b, cfg) for b in bands], dtype=np.float64)
    b = np.clip(band, 0, len(bands) - 1)
    l_h, l_f, cap = consts[b, 0], consts[b, 1], consts[b, 2]
    a = math.sqrt(2.0) * l_h * speed_norm
    h0 = np.maximum(h0, 0.0)
    lo = np.zeros_like(h0)
    hi = np.minimum(h0 / a, cap)  # e^(L_f·Δ) ≥ 1, so Δ ≤ h0/a
    done = a * hi * np.exp(l_f * hi) <= h0
    for _ in range(60):  # bisection keeps `lo` feasible
        mid = 0.5 * (lo + hi)
        feasible = a * mid * np.exp(l_f * mid) <= h0
        lo = np.where(feasible, mid, lo)
        hi = np.where(feasible, hi, mid)
    out = np.where(done, hi, lo)
    return np.where(band >= 0, out, 0.0)


def lipschitz_time(r: Array, xi: Array, beta: Array, cfg: SafetyConfig) -> Array:
    """Lipschitz expiration bound at v_max, in seconds (vectorised; `offset < smallest band` → 0).

    Derivation. Work in (r, ξ) with ξ unwrapped; h(r, ξ) = σ·|cos(ξ/2)|/r̄ + (1 − σ)/r̄ − 1/r equals
    the barrier for wrapped ξ. Take a state x0 with offset d = r0 − r_min(ξ0) in band b, d_b ≤ d.

    * Region. |ṙ| ≤ v_max, so for t ≤ cap_b = d_b/(2·v_max):
      r(t) ≥ r0 − d_b/2 ≥ r_min(ξ0) + d_b/2 ≥ r̄ + d_b/2 =: ρ_b. The bound below uses only
      constants over the half-plane R_b = {r ≥ ρ_b}, which is convex, and never claims more than cap_b.
    * L_h. ∂h/∂r = 1/r² ≤ 1/ρ_b², |∂h/∂ξ| ≤ σ/(2·r̄) (|cos(ξ/2)| is ½-Lipschitz), so on R_b
      L_h = √(ρ_b⁻⁴ + (σ/(2·r̄))²).
    * L_f. The Jacobian of f = v·(cos(ξ−β), −sin(ξ−β)/r − sin β/l_r) has entries 0, −v·sin(ξ−β),
      v·sin(ξ−β)/r², −v·cos(ξ−β)/r; its Frobenius norm (≥ the spectral norm) is at most
      L_f = v_max·√(1 + ρ_b⁻² + ρ_b⁻⁴) on R_b.
    * Grönwall. ‖f(x(τ))‖ ≤ ‖f(x0)‖ + L_f·‖x(τ) − x0‖ gives
      ‖x(t) − x0‖ ≤ ‖f(x0)‖·(e^(L_f·t) − 1)/L_f ≤ ‖f(x0)‖·t·e^(L_f·t), hence
      h(x(t)) ≥ h(x0) − L_h·‖f(x0)‖·t·e^(L_f·t) ≥ h(x0) − √2·L_h·‖f(x0)‖·t·e^(L_f·t).
      (The √2 of the original method is kept as extra margin.) So h ≥ 0 up to the returned Δ.
    * Speed. Evaluated at v_max: a slower vehicle covers less of the same path in the same time, so
      the bound holds for any speed profile ≤ v_max.
    Offsets beyond `table_offset_limit` cannot cross within the horizon: (r − r_min(π))/v_max there (a
    finite lower bound, |ṙ| ≤ v_max), inf only if the path never comes near (`never_unsafe`).
    """
    r, xi, beta = np.broadcast_arrays(
        np.asarray(r, dtype=np.float64), np.asarray(xi, dtype=np.float64), np.asarray(beta, dtype=np.float64)
    )
    offset = r - r_min_np(xi, cfg)
    h0 = barrier_np(r, xi, cfg)
    v = cfg.v_max_mps
    f1 = v * np.cos(xi - beta)
    f2 = -(v / r) * np.sin(xi - beta) - (v / cfg.l_r_m) * np.sin(beta)
    out = lipschitz_bound(h0, np.hypot(f1, f2), band_of(offset, cfg), cfg)
    beyond = beyond_horizon_arclength_np(r, xi, beta, cfg) / cfg.v_max_mps
    return np.where(offset >= table_offset_limit(cfg), beyond, out)


# --- φ for one state and the oracle ---------------------------------------------------------------------


def _inflated_barrier_scalar(r: float, xi: float, d: float, e: float, cfg: SafetyConfig) -> float:
    gap = r - d
    if gap <= 0.0:
        return -math.inf
    theta = min(abs(xi) + math.asin(min(d / r, 1.0)) + e, math.pi)
    return (cfg.sigma * math.cos(0.5 * theta) + 1.0 - cfg.sigma) / cfg.r_bar_m - 1.0 / gap


def certified_arclength_scalar(
    r0: float, xi0: float, beta: float, cfg: SafetyConfig, min_step: float
) -> float:
    """`certified_arclength` for one state without slack, in plain floats (the oracle's per-tick use).

    Same walk and candidate steps; the largest certified step is found by bisection over the
    candidates (H falls as the step grows), so it agrees with the vectorised walk.
    """
    kappa = math.sin(beta) / cfg.l_r_m
    abs_kappa = abs(kappa)
    px0, py0 = r0 * math.cos(xi0), r0 * math.sin(xi0)
    steps = [min_step * 2.0**k for k in range(_LEVELS)]
    s = 0.0
    for _ in range(_MAX_ITERATIONS):
        half = 0.5 * kappa * s
        chord = s * (math.sin(half) / half if half != 0.0 else 1.0)
        direction = beta + half
        x, y = px0 + chord * math.cos(direction), py0 + chord * math.sin(direction)
        r = math.hypot(x, y)
        xi = math.atan2(y, x) - kappa * s
        xi = math.atan2(math.sin(xi), math.cos(xi))

        def certified(k: int, r: float = r, xi: float = xi) -> bool:
            return _inflated_barrier_scalar(r, xi, steps[k], abs_kappa * steps[k], cfg) >= 0.0

        if not certified(0):
            return s
        lo, hi = 0, _LEVELS - 1  # invariant: lo certified; find the largest certified index
        if certified(hi):
            lo = hi
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if certified(mid):
                lo = mid
            else:
                hi = mid
        s += steps[lo]
        if s >= cfg.horizon_m:
            return math.inf
    return s


def path_arclength(r: float, xi: float, beta: float, cfg: SafetyConfig, *, min_step: float = 0.0005) -> float:
    """Certified s* for one state (no table), 0 below the smallest band; a walk that certifies the whole
    horizon gives `beyond_horizon_arclength` (inf only if the path never comes near)."""
    xi = wrap_angle(xi)
    if r - r_min(xi, cfg) < min(cfg.bands_m):
        return 0.0
    s = certified_arclength_scalar(r, xi, beta, cfg, min_step)
    return beyond_horizon_arclength(r, xi, beta, cfg) if math.isinf(s) else s


def phi(r: float, xi: float, beta: float, v: float, cfg: SafetyConfig, method: BoundMethod | None = None) -> float:
    """φ(x, u) in seconds for one obstacle, computed directly (no table)."""
    method = method or cfg.method
    if method == "path":
        return time_from_arclength(path_arclength(r, xi, beta, cfg), v, cfg)
    at_vmax = float(lipschitz_time(np.array([r]), np.array([wrap_angle(xi)]), np.array([beta]), cfg)[0])
    return at_vmax * cfg.v_max_mps / max(v, cfg.v_max_mps)


def _valid(values: Iterable[float]) -> bool:
    return all(math.isfinite(x) for x in values)


def true_delta_max(
    obstacles: Sequence[tuple[float, float]],
    beta: float,
    v: float,
    cfg: SafetyConfig,
    method: BoundMethod | None = None,
) -> float:
    """The oracle: min over obstacles of φ computed directly. Bad input (NaN/inf/negative) → 0.0."""
    if not _valid([beta, v]) or v < 0.0:
        return 0.0
    best = math.inf
    for r, xi in obstacles:
        if not _valid([r, xi]) or r < 0.0:
            return 0.0
        best = min(best, phi(r, xi, beta, v, cfg, method))
    return best


def phi_np(
    r: Array, xi: Array, beta: Array, v: Array, cfg: SafetyConfig, method: BoundMethod | None = None
) -> Array:
    """Vectorised φ (seconds, one obstacle per element), computed directly; bad input → 0.0.

    For batch evaluation (the oracle over a whole run): one certified walk for all states at once.
    """
    method = method or cfg.method
    r, xi, beta, v = (np.asarray(a, dtype=np.float64).ravel() for a in np.broadcast_arrays(r, xi, beta, v))
    ok = np.isfinite(r) & (r >= 0.0) & np.isfinite(xi) & np.isfinite(beta) & np.isfinite(v) & (v >= 0.0)
    r, xi, beta, v = (np.where(ok, a, fill) for a, fill in ((r, 1.0), (xi, 0.0), (beta, 0.0), (v, 0.0)))
    xi = np.arctan2(np.sin(xi), np.cos(xi))
    below = r - r_min_np(xi, cfg) < min(cfg.bands_m)
    if method == "path":
        s = certified_arclength(np.where(below, 1e9, r), xi, beta, cfg, min_step=0.0005)
        s = np.where(np.isinf(s), beyond_horizon_arclength_np(r, xi, beta, cfg), s)
        t = time_from_arclength_np(s, v, cfg)
    else:
        t = lipschitz_time(r, xi, beta, cfg)
        t = np.where(v > cfg.v_max_mps, t * cfg.v_max_mps / np.maximum(v, 1e-300), t)
    return np.where(ok & ~below, t, 0.0)


def certified_window_s(cfg: SafetyConfig) -> float:
    """The longest Δmax the table certifies by its horizon: horizon_m / v_max (a state it finds safe over
    the whole horizon is answered with at least this). A config whose max_window·τ exceeds it is
    refused (`seod.config.check_window`)."""
    return cfg.horizon_m / cfg.v_max_mps
