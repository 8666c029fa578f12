"""The ports of the loop (`seod.loop.SeoLoop`): what it needs from outside, as small protocols —
Ψ and the table T, the controller π, each optimizable model, the edge client — so the daemon, replay
and the evaluation plug in their own."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from seod.aggregate import Theta
from seod.drivers import ActuatorCommand, Frame
from seod.safety.road import RoadView

Tensors = dict[str, np.ndarray]
Obstacles = Sequence[tuple[float, float]]  # (r, ξ) per obstacle, SEO.md §3


@dataclass(frozen=True)
class Shielded:
    """Ψ's verdict on one steering command."""

    steering_rad: float
    intervened: bool
    barrier_h: list[float]
    brake: bool = False  # the braking fallback: full brake (no admissible steering keeps the road)


class SafetyPort(Protocol):
    """Ψ and the table T, in steering terms (the port converts to the slip angle β)."""

    def shield(self, obstacles: Obstacles, steering_rad: float, road: RoadView | None = None) -> Shielded:
        """Ψ, and with `road` the braking fallback of the filtered control (seod.safety.road)."""
        ...

    def expiration_s(self, obstacles: Obstacles, steering_rad: float, speed_mps: float) -> float:
        """Δmax for holding this control; 0 for bad input, ∞ with nothing in range."""
        ...


class ControllerPort(Protocol):
    """π: Θ → actuator command."""

    def control(self, theta: Theta) -> ActuatorCommand: ...


class DetectorPort(Protocol):
    """One optimizable model N_i: turns its sensor frame into input tensors and runs locally."""

    def prepare(self, frame: Frame) -> Tensors: ...

    def infer(self, feeds: Tensors) -> Tensors: ...

    @property
    def last_latency_ms(self) -> float: ...


class OffloadPort(Protocol):
    """The edge client (SEO.md §7; seod.offload.client.OffloadClient). Nothing here blocks the loop.

    The client charges the radio energy of each exchange to the loop's ledger itself.
    """

    def eta_ticks(self, name: str) -> int | None:
        """δ̂ for `name` in ticks (rounded up); None when offloading is impossible now."""
        ...

    def ready_now(self) -> frozenset[str]:
        """Models whose reply for their current window has arrived (valid, in time)."""
        ...

    def start(self, name: str, window: int, feeds: Tensors, deadline_s: float) -> None:
        """Send `feeds` for `window`; the reply is useful only until `deadline_s` (clock time)."""
        ...

    def accept(self, name: str) -> Tensors:
        """The edge's outputs for `name`'s current window (at ACCEPT_OFFLOAD)."""
        ...

    def fallback(self, name: str) -> str:
        """Conclude `name`'s offload without a usable reply (at FALLBACK); returns the reason."""
        ...
