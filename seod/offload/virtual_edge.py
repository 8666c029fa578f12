"""Offloading in virtual time, for evaluation and replay: the edge as a model of its delays.

The daemon's `OffloadClient` needs a real Zenoh session and real time. In virtual time (seo-eval,
seo-replay) the same decision rule runs against this port instead: each request is encoded exactly
as the client would send it (so the bits — and E_tx — are the bytes actually sent), its uplink rate is
drawn from the same seeded Rayleigh channel, and the reply is ready after

    T_tx (bits/φ) + server time (the platform's inference time T_N of the model) + network round trip

on the injected clock; it is the output of the same ONNX model the edge would run. δ̂ uses the same
`ResponseEstimator` as the client. Deterministic for a given seed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from seod.clock import Clock
from seod.config import Config
from seod.energy import EnergyLedger
from seod.offload import codec
from seod.offload.channel import EmulatedChannel, ResponseEstimator, transmit_time_s

Tensors = dict[str, np.ndarray]


class Infer(Protocol):
    """What the virtual edge runs: `infer(feeds) -> outputs` (an OnnxDetector)."""

    def infer(self, feeds: Tensors) -> Tensors: ...


@dataclass
class _Pending:
    window: int
    ready_at: float
    deadline_s: float
    outputs: Tensors
    reply_bits: int
    rate_bps: float
    sent_at: float


class VirtualEdge:
    """An `OffloadPort` whose edge is a delay model on the injected clock."""

    def __init__(
        self,
        config: Config,
        clock: Clock,
        models: Mapping[str, Infer],
        ledger: EnergyLedger,
        *,
        network_rtt_s: float = 0.002,
        seed: int | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.models = dict(models)
        self.ledger = ledger
        self.tau_s = config.runtime.tau_s
        self.network_rtt_s = network_rtt_s
        cfg = config.offload
        self.channel = EmulatedChannel(cfg.rayleigh_scale_mbps * 1e6, cfg.seed if seed is None else seed)
        self.server_s = {
            name: config.platform_profile.models[config.pipeline(name).power_entry].inference_s
            for name in models
        }
        self._estimators = {
            name: ResponseEstimator(prior_rate_bps=self.channel.mean_rate_bps, window=cfg.estimate_window)
            for name in models
        }
        self._bits_hint: dict[str, float] = {}
        self._pending: dict[str, _Pending] = {}
        self._seq = 0
        self.stats = {"offloads": 0, "accepted": 0, "timeouts": 0}

    def eta_ticks(self, name: str) -> int | None:
        if name not in self.models:
            return None
        bits = self._bits_hint.get(name)
        if bits is None:
            return 1  # first request: optimistic probe; the deadline still bounds it
        estimate = self._estimators[name].estimate(bits)
        seconds = estimate.total_s + self.config.offload.margin_ms / 1000.0
        return max(1, math.ceil(seconds / self.tau_s - 1e-9))

    def start(self, name: str, window: int, feeds: Tensors, deadline_s: float) -> None:
        cfg = self.config.offload
        self._seq += 1
        request = codec.encode(
            "request", feeds, vehicle=self.config.vehicle, model=name, window=window, seq=self._seq,
            encoding=cfg.encoding, level=cfg.zlib_level,
        )  # fmt: skip
        outputs = self.models[name].infer(feeds)
        reply = codec.encode(
            "reply",
            outputs,
            vehicle=self.config.vehicle,
            model=name,
            window=window,
            seq=self._seq,
            encoding="raw",
        )
        rate = self.channel.draw_rate_bps()
        now = self.clock.now()
        transmit = transmit_time_s(request.wire_bits, rate)
        ready_at = now + transmit + self.server_s[name] + self.network_rtt_s
        self._bits_hint[name] = float(request.wire_bits)
        self._estimators[name].rate.add(rate)
        self._pending[name] = _Pending(window, ready_at, deadline_s, outputs, reply.wire_bits, rate, now)
        self.ledger.record_offload(name, request.wire_bits, rate, reply.wire_bits, rate)
        self.stats["offloads"] += 1

    def ready_now(self) -> frozenset[str]:
        now = self.clock.now()
        return frozenset(n for n, p in self._pending.items() if p.ready_at <= now <= p.deadline_s + 1e-12)

    def accept(self, name: str) -> Tensors:
        pending = self._pending.pop(name)
        self._observe(name, pending)
        self.stats["accepted"] += 1
        return pending.outputs

    def fallback(self, name: str) -> str:
        pending = self._pending.pop(name, None)
        if pending is not None:
            self._observe(name, pending)
        self.stats["timeouts"] += 1
        return "timeout"

    def _observe(self, name: str, pending: _Pending) -> None:
        total = pending.ready_at - pending.sent_at
        transmit = transmit_time_s(self._bits_hint[name], pending.rate_bps)
        self._estimators[name].observe_reply(
            bits=self._bits_hint[name], round_trip_s=total - transmit, server_s=self.server_s[name]
        )

    def counters(self) -> dict[str, int]:
        return dict(self.stats)
