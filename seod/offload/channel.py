"""The uplink: emulated (Rayleigh-distributed rate, SEO.md §7) or measured, and the estimate δ̂ uses.

`EmulatedChannel` draws the uplink rate φ of each transmission from a Rayleigh distribution (scale
20 Mbps by default, seeded numpy Generator); the client holds the request back by T_tx = bits/φ before
it leaves, which is what the transmission would have taken on that link. `MeasuredChannel` adds no
delay: on a real link the measured round trip already contains the transmission, and the rate is
inferred from it. Either way the energy of a transmission is E_tx = T_tx·P_up(φ) (seod.energy.WifiRadio).

`MovingAverage` is what δ̂'s terms are made of (seod.offload.edges.EdgeBook, the one estimator).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Protocol

import numpy as np

MIN_RATE_BPS = 1e3  # a Rayleigh draw can be arbitrarily close to 0: cap T_tx at bits/1 kbps


class Channel(Protocol):
    emulated: bool

    def draw_rate_bps(self) -> float:
        """The uplink rate of the next transmission."""
        ...


class EmulatedChannel:
    """Rayleigh fading: φ ~ Rayleigh(scale) per transmission, drawn from a seeded Generator."""

    emulated = True

    def __init__(self, scale_bps: float = 20e6, seed: int = 0) -> None:
        if not scale_bps > 0:
            raise ValueError("the Rayleigh scale must be positive")
        self.scale_bps = scale_bps
        self._rng = np.random.default_rng(seed)

    @property
    def mean_rate_bps(self) -> float:
        return self.scale_bps * math.sqrt(math.pi / 2)

    def draw_rate_bps(self) -> float:
        return max(MIN_RATE_BPS, float(self._rng.rayleigh(self.scale_bps)))


class MeasuredChannel:
    """A real link: no emulated delay; the rate is whatever the link gives (estimated from round trips)."""

    emulated = False

    def __init__(self, nominal_rate_bps: float = 20e6) -> None:
        self.nominal_rate_bps = nominal_rate_bps
        self.mean_rate_bps = nominal_rate_bps

    def draw_rate_bps(self) -> float:
        return self.nominal_rate_bps


def transmit_time_s(bits: float, rate_bps: float) -> float:
    return bits / max(rate_bps, MIN_RATE_BPS)


class MovingAverage:
    """Mean of the last `size` samples; `prior` until the first one."""

    def __init__(self, size: int, prior: float) -> None:
        if size < 1:
            raise ValueError("the window must hold at least one sample")
        self._samples: deque[float] = deque(maxlen=size)
        self._sum = 0.0
        self.prior = prior

    def add(self, value: float) -> None:
        if not math.isfinite(value):
            return
        if len(self._samples) == self._samples.maxlen:
            self._sum -= self._samples[0]
        self._samples.append(value)
        self._sum += value

    @property
    def count(self) -> int:
        return len(self._samples)

    @property
    def value(self) -> float:
        return self._sum / len(self._samples) if self._samples else self.prior
