"""Assemble the loop's ports from a config: the same assembly for the daemon, replay and evaluation.

Only the clock, the drivers and (for offloading) the Zenoh session differ between those callers.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from seod.clock import Clock, VirtualClock
from seod.config import Config, ConfigError, SafetyConfig
from seod.controller import make_controller
from seod.detectors import OnnxDetector
from seod.drivers import (
    ActuatorSink,
    DriverContext,
    DriverError,
    SensorSource,
    create_driver,
)
from seod.energy import EnergyLedger, WifiRadio
from seod.loop import SeoLoop
from seod.loop_ports import Obstacles, OffloadPort, Shielded
from seod.records import RoadGeometry
from seod.safety.expiration import true_delta_max
from seod.safety.filter import SafetyFilter
from seod.safety.model import beta_from_steering, cbf_condition, steering_from_beta
from seod.safety.online import OnlineExpiration
from seod.safety.road import RoadView, keeps_road
from seod.safety.table import ExpirationTable, default_table

log = logging.getLogger(__name__)

# Makes the edge client of a loop from its ledger (radio energy is charged there) and its detectors.
OffloadFactory = Callable[[EnergyLedger, Mapping[str, OnnxDetector]], OffloadPort]


class TableSafety:
    """The runtime safety port: Ψ in closed form, the braking fallback, Δmax from the table T (O(1)).

    Filtered control (SEO.md §3 and `seod.safety.road`): π's steering if it is admissible and the car
    can still stop on the road with it; else the admissible steering nearest to π's that keeps the
    road; else — no admissible steering keeps the car both clear of the obstacles and on the road —
    the braking fallback: full brake, with the steering that keeps the road (course parallel to it, or
    any other that keeps it) and has the longest certified way to the barrier (the table's arc-length
    bound, min over obstacles; then the largest control-barrier margin).
    """

    def __init__(self, cfg: SafetyConfig, table: ExpirationTable | None = None, tau_s: float = 0.02) -> None:
        self.cfg = cfg
        self.tau_s = tau_s
        self.filter = SafetyFilter(cfg)
        self.table = table if table is not None else default_table(cfg)  # cfg.lut, else the shipped one
        n = 32
        self._grid = [-self.filter.beta_max + 2.0 * self.filter.beta_max * k / n for k in range(n + 1)]

    def closer(self, obstacles: Obstacles) -> Obstacles:
        """The obstacles as Ψ and T see them: `range_margin_m` closer (the radar's range uncertainty)."""
        m = self.cfg.range_margin_m
        return [(max(r - m, 1e-6), xi) if r == r else (r, xi) for r, xi in obstacles] if m > 0.0 else obstacles

    def shield(self, obstacles: Obstacles, steering_rad: float, road: RoadView | None = None) -> Shielded:
        obstacles = self.closer(obstacles)
        try:
            steering, result = self.filter.filter_steering(obstacles, steering_rad)
        except (ValueError, ArithmeticError) as exc:  # a bad critical state: the fail-safe handles Δmax
            log.warning("safety filter skipped: %s", exc)
            return Shielded(steering_rad, False, [])
        h = list(result.h)
        fb = self.cfg.fallback
        if not self.cfg.filtered or road is None or not fb.enabled:
            return Shielded(steering, result.intervened, h)
        cfg = self.cfg

        def on_road(beta: float) -> bool:
            return keeps_road(road, beta, self.tau_s, cfg.a_max_mps2, self.filter.beta_max, cfg.l_r_m, fb)

        if result.feasible and on_road(result.beta):
            return Shielded(steering, result.intervened, h)
        desired = beta_from_steering(steering_rad)
        for beta in self.filter.admissible_candidates(obstacles, desired):
            if on_road(beta):
                return Shielded(steering_from_beta(beta), True, h)
        # Braking: course parallel to the road (β = −heading) always keeps it (seod.safety.road); another
        # steering that keeps it is preferred if its certified way to the barrier is longer.
        align = max(-self.filter.beta_max, min(self.filter.beta_max, -road.heading_rad))
        kept = [b for b in (*self._grid, desired, beta_from_steering(road.steering_rad)) if on_road(b)]

        def rank(beta: float) -> tuple[float, float]:
            margin = min((cbf_condition(r, xi, beta, cfg) for r, xi in obstacles), default=math.inf)
            return (self.arclength_bound(obstacles, beta), margin)

        best = max([align, *kept], key=rank) if kept else align
        return Shielded(steering_from_beta(best), True, h, brake=True)

    def arclength_bound(self, obstacles: Obstacles, beta: float) -> float:
        """A lower bound of the arc length to the barrier holding β, min over obstacles (from T)."""
        scale = 1.0 if self.table.method == "path" else self.cfg.v_max_mps  # lipschitz: time at v_max
        return min((self.table.cell_value(r, xi, beta) * scale for r, xi in obstacles), default=math.inf)

    def expiration_s(self, obstacles: Obstacles, steering_rad: float, speed_mps: float) -> float:
        if not math.isfinite(steering_rad):
            return 0.0
        return self.table.delta_max(self.closer(obstacles), beta_from_steering(steering_rad), speed_mps)


class OracleSafety(TableSafety):
    """Δmax computed directly (φ, not the table): the limit SEO can approach. For evaluation only."""

    def expiration_s(self, obstacles: Obstacles, steering_rad: float, speed_mps: float) -> float:
        if not math.isfinite(steering_rad):
            return 0.0
        return true_delta_max(self.closer(obstacles), beta_from_steering(steering_rad), speed_mps, self.cfg)


class OnlineSafety(TableSafety):
    """Δmax computed on-line by the certified walk, within its budget, T where it runs out
    (`safety.expiration: online`, seod.safety.online). `wall_budget`: the time budget applies (a real
    clock); in virtual time only the step budget does, so decisions are the same on every machine."""

    def __init__(
        self,
        cfg: SafetyConfig,
        table: ExpirationTable | None = None,
        tau_s: float = 0.02,
        *,
        cap_s: float = math.inf,
        wall_budget: bool = True,
    ) -> None:
        super().__init__(cfg, table, tau_s)
        clock = time.perf_counter if wall_budget else None
        self.online = OnlineExpiration(self.table, cap_s, cfg.online, clock=clock)

    def expiration_s(self, obstacles: Obstacles, steering_rad: float, speed_mps: float) -> float:
        if not math.isfinite(steering_rad):
            return 0.0
        return self.online.delta_max(self.closer(obstacles), beta_from_steering(steering_rad), speed_mps)


def build_detectors(config: Config, threads: int = 1) -> dict[str, OnnxDetector]:
    detectors = {}
    for p in config.optimizable:
        if p.model is None:
            raise ValueError(f"{config.source}: pipeline {p.name} has no model")
        detectors[p.name] = OnnxDetector(p.model, name=p.name, threads=threads)
    return detectors


def build_loop(
    config: Config,
    clock: Clock,
    *,
    offload_factory: OffloadFactory | None = None,
    oracle: bool = False,
    detectors: Mapping[str, OnnxDetector] | None = None,
    table: ExpirationTable | None = None,
) -> SeoLoop:
    """The loop for `config`. `offload_factory(ledger, detectors) -> OffloadPort` makes the edge client
    (it charges radio energy to the loop's ledger); None: no offloading (offload models are gated)."""
    detectors = dict(detectors) if detectors is not None else build_detectors(config)
    rt = config.runtime
    safety: TableSafety
    if oracle:
        safety = OracleSafety(config.safety, table, rt.tau_s)
    elif config.safety.expiration == "online":
        cap = (rt.max_window + 1) * rt.tau_s  # a longer Δmax gives the same window
        real = not isinstance(clock, VirtualClock)
        safety = OnlineSafety(config.safety, table, rt.tau_s, cap_s=cap, wall_budget=real)
    else:
        safety = TableSafety(config.safety, table, rt.tau_s)
    ledger = EnergyLedger.from_config(config)
    offload: OffloadPort | None = offload_factory(ledger, detectors) if offload_factory is not None else None
    return SeoLoop(
        config,
        clock=clock,
        safety=safety,
        controller=make_controller(config.controller),
        detectors=detectors,
        offload=offload,
        ledger=ledger,
    )


def zenoh_offload_factory(config: Config, clock: Clock, session: Any) -> OffloadFactory:
    """An OffloadClient over an open Zenoh session, for `build_loop(offload_factory=...)`."""
    from seod.offload.client import OffloadClient

    def make(ledger: EnergyLedger, detectors: Mapping[str, OnnxDetector]) -> OffloadPort:
        offloaded = {
            n: d.runner for n, d in detectors.items() if config.pipeline(n).optimization == "offload"
        }
        return OffloadClient(
            session,
            vehicle=config.vehicle,
            tau_s=config.runtime.tau_s,
            clock=clock,
            models=offloaded,
            config=config.offload,
            radio=WifiRadio.from_config(config.radio),
            ledger=ledger,
        )

    return make


@dataclass
class Drivers:
    """The drivers of one vehicle, made from the config's driver names."""

    radar: SensorSource
    sources: dict[str, SensorSource]
    actuator: ActuatorSink
    ground_truth: SensorSource | None = None
    context: DriverContext | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    road: RoadGeometry | None = None  # the simulated road, for drawing the scene

    def close(self) -> None:
        for driver in (self.radar, *self.sources.values(), self.actuator, self.ground_truth):
            if driver is not None:
                driver.close()


def _create(name: str, role: str, context: DriverContext) -> Any:
    try:
        return create_driver(name, context)
    except (DriverError, ConfigError):  # a ConfigError names the file and the option's key itself
        raise
    except Exception as exc:  # a bus or session that cannot be opened: say which driver, for what
        raise DriverError(
            f"{context.config.source}: driver {name!r} for {role} failed to start: {exc}"
        ) from exc


def build_drivers(config: Config, clock: Clock, shared: dict[str, Any] | None = None) -> Drivers:
    """Create every driver the config names; `shared` holds per-process resources (one bus, one sim)."""
    context = DriverContext(config, clock, shared=shared if shared is not None else {})
    critical = config.critical
    if len(critical) != 1:
        raise ValueError(
            f"{config.source}: expected exactly one critical pipeline (the radar), got {len(critical)}"
        )
    radar = _create(critical[0].driver, critical[0].name, context.for_pipeline(critical[0]))
    sources = {p.name: _create(p.driver, p.name, context.for_pipeline(p)) for p in config.optimizable}
    actuator_context = DriverContext(
        config, clock, None, dict(config.actuator.driver_options), context.shared, "actuator.driver_options"
    )
    actuator = _create(config.actuator.driver, "the actuators", actuator_context)
    truth = None
    if config.ground_truth is not None:
        truth_context = DriverContext(
            config, clock, None, dict(config.ground_truth.driver_options), context.shared, "ground_truth.driver_options"
        )
        truth = _create(config.ground_truth.driver, "the ground truth", truth_context)
    for name, driver in [(critical[0].name, radar), *sources.items(), ("ground truth", truth)]:
        if driver is not None and not isinstance(driver, SensorSource):
            raise TypeError(f"driver for {name} is not a sensor source: {type(driver).__name__}")
    if not isinstance(actuator, ActuatorSink):
        raise TypeError(f"actuator driver {config.actuator.driver!r} is not an actuator sink")
    return Drivers(radar, sources, actuator, truth, context, road=road_geometry(truth))


def road_geometry(truth: SensorSource | None) -> RoadGeometry | None:
    """The road the ground truth comes from: the truth driver's own (`road` attribute: the in-process
    simulator, a recording); None without one (a real vehicle: no road is drawn; a separate plant's
    road comes from its scenario, `seod_sim.drivers.scenario_road`, which the daemon's start-up adds)."""
    road = getattr(truth, "road", None)
    return road if isinstance(road, RoadGeometry) else None
