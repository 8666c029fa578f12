"""Offloading in virtual time, for evaluation and replay: the vehicle's policy over a modelled link.

The daemon's `OffloadClient` is the offload policy (seod.offload.policy) over a real Zenoh session in
real time. In virtual time (seo-eval, seo-replay) the *same policy* runs over this modelled link
instead: each request is encoded exactly as the client sends it (so the bits — and E_tx — are the
bytes actually sent), its uplink rate is drawn from the same seeded Rayleigh channel and it is held back
by T_tx = bits/φ; the edge answers, with the request's encoding like seo-edge, after the platform's
inference time T_N of the model plus the network round trip, on the injected clock. Its reply is the
output of the same ONNX model the edge would run, with the server time in its header, so δ̂ learns
from it as the client does (seod.offload.edges.EdgeBook, first estimate from the raw input size).
A reply later than the query's timeout (deadline + `late_grace_ms`) is a transport timeout, as on
Zenoh. Deterministic for a given seed.
"""

from __future__ import annotations

import functools
import heapq
import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from seod.clock import Clock
from seod.config import Config
from seod.energy import EnergyLedger
from seod.offload import codec
from seod.offload.accounting import book_charges
from seod.offload.channel import EmulatedChannel, transmit_time_s
from seod.offload.edges import EdgeBook
from seod.offload.policy import Request, RequestState, VehiclePolicy, raw_bits
from seod.offload.replies import deliver, read_error, read_reply

Tensors = dict[str, np.ndarray]


class Infer(Protocol):
    """What the virtual edge runs: `infer(feeds) -> outputs` (an OnnxDetector)."""

    def infer(self, feeds: Tensors) -> Tensors: ...


@dataclass(frozen=True)
class Answer:
    """What a modelled edge sends back, `after_s` after the request left: a reply's or an error's bytes."""

    after_s: float
    payload: bytes
    attachment: bytes | None = None
    error: bool = False


#: A modelled edge: a request that left → its answers (none: silence, the query times out). The
#: default is seo-edge's behaviour at the platform's T_N; tests script others.
Responder = Callable[[Request], Sequence[Answer]]
Schedule = Callable[[float, Callable[[float], None]], None]


def play_answers(
    policy: VehiclePolicy,
    request: Request,
    answers: Sequence[Answer],
    *,
    sent_at: float,
    timeout_at: float,
    vehicle: str,
    expect: Mapping[str, Any] | None,
    at: Schedule,
) -> None:
    """Schedule an edge's `answers` to a request that left at `sent_at` as Zenoh delivers them: each
    read and handed to the policy when it arrives, none after the query's timeout (then a timeout),
    and the query's end after the last."""
    heard = sorted((a for a in answers if sent_at + a.after_s <= timeout_at), key=lambda a: a.after_s)

    def answered(answer: Answer, t: float) -> None:
        if answer.error:
            reply = read_error(answer.payload)
        else:
            reply = read_reply(request, vehicle, answer.attachment, answer.payload, expect)
        deliver(policy, request, t, reply)

    def timed_out(t: float) -> None:
        deliver(policy, request, t, None)

    for answer in heard:
        at(sent_at + answer.after_s, functools.partial(answered, answer))
    if not heard:  # the query times out (Zenoh's own "Timeout")
        at(timeout_at, timed_out)
    at(sent_at + heard[-1].after_s if heard else timeout_at, lambda _t: policy.on_done(request))


def _specs(model: Any, which: str) -> Any:
    runner = getattr(model, "runner", model)
    return getattr(runner, which, None)


class VirtualEdge:
    """An `OffloadPort`: the offload policy over a delay model of the link and the edge."""

    def __init__(
        self,
        config: Config,
        clock: Clock,
        models: Mapping[str, Infer],
        ledger: EnergyLedger,
        *,
        network_rtt_s: float = 0.002,
        seed: int | None = None,
        responder: Responder | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.models = dict(models)
        self.ledger = ledger
        self.network_rtt_s = network_rtt_s
        cfg = config.offload
        self.channel = EmulatedChannel(cfg.rayleigh_scale_mbps * 1e6, cfg.seed if seed is None else seed)
        self.server_s = {
            name: config.platform_profile.models[config.pipeline(name).power_entry].inference_s
            for name in models
        }
        tau = config.runtime.tau_s
        book = EdgeBook(prior_rate_bps=self.channel.mean_rate_bps, window=cfg.estimate_window, min_full_s=tau)
        self.policy = VehiclePolicy(
            {name: float(raw_bits(inputs)) if (inputs := _specs(m, "inputs")) else 0.0 for name, m in models.items()},
            tau_s=tau, config=cfg, book=book, emulated=True, radio=ledger.radio,
        )  # fmt: skip
        self.responder = responder if responder is not None else self._edge
        self._expect = {
            name: {spec.name: spec for spec in outs} if (outs := _specs(m, "outputs")) else None
            for name, m in self.models.items()
        }
        self._feeds: dict[int, Tensors] = {}  # seq → the feeds of a request not yet answered
        self._events: list[tuple[float, int, Callable[[float], None]]] = []
        self._order = itertools.count()

    # --- OffloadPort -----------------------------------------------------------------------------------

    def eta_ticks(self, name: str) -> int | None:
        if name not in self.models:
            return None
        self._advance()
        return self.policy.eta_ticks(name, self.clock.now())

    def start(self, name: str, window: int, feeds: Tensors, deadline_s: float) -> None:
        self._advance()
        now = self.clock.now()
        request = self.policy.start(name, window, deadline_s, now)
        if request.state is not RequestState.QUEUED:
            return
        cfg = self.config.offload
        message = codec.encode(
            "request", feeds, vehicle=self.config.vehicle, model=name, window=window, seq=request.seq,
            encoding=cfg.encoding, level=cfg.zlib_level,
        )  # fmt: skip
        rate = self.channel.draw_rate_bps()
        hold = transmit_time_s(message.wire_bits, rate)
        # Its budget, as the client sends it: the time left to the fallback tick after the transmission.
        message = codec.with_budget(message, max(0.0, (deadline_s - now - hold) * 1000.0))
        holding = self.policy.transmit(
            request, wire_bits=message.wire_bits, raw_bits=8 * message.raw_bytes, rate_bps=rate,
            hold_s=hold, now=now,
        )  # fmt: skip
        if holding:
            self._feeds[request.seq] = feeds
            self._at(now + hold, lambda t: self._sent(request, t))

    def ready_now(self) -> frozenset[str]:
        self._advance()
        return self.policy.ready()

    def accept(self, name: str) -> Tensors:
        self._advance()
        outputs = self.policy.accept(name)
        self._book()
        return outputs

    def fallback(self, name: str) -> str:
        self._advance()
        reason = self.policy.fallback(name, self.clock.now(), lambda _request: True)
        self._book()
        return str(reason)

    def counters(self) -> dict[str, Any]:
        self._advance()
        return self.policy.stats.as_dict()

    # --- the modelled link -----------------------------------------------------------------------------

    def _sent(self, request: Request, t: float) -> None:
        left = self.policy.send(request, t)
        if left is None:
            self._feeds.pop(request.seq, None)
            return
        answers = self.responder(request)
        self._feeds.pop(request.seq, None)
        play_answers(
            self.policy, request, answers, sent_at=t,
            timeout_at=t + left + self.config.offload.late_grace_ms / 1000.0, vehicle=self.config.vehicle,
            expect=self._expect[request.name], at=self._at,
        )  # fmt: skip

    def _edge(self, request: Request) -> list[Answer]:
        """seo-edge at the platform's T_N: the model's outputs, in the request's encoding, after
        T_N + the network round trip."""
        server_s = self.server_s[request.name]
        reply = codec.encode(
            "reply", self.models[request.name].infer(self._feeds[request.seq]), vehicle=self.config.vehicle,
            model=request.name, window=request.window, seq=request.seq, encoding=self.config.offload.encoding,
            server_ms=round(server_s * 1000.0, 3), queue_ms=0.0, backlog_ms=0.0,
        )  # fmt: skip
        return [Answer(server_s + self.network_rtt_s, reply.payload, reply.attachment)]

    def _at(self, t: float, event: Callable[[float], None]) -> None:
        heapq.heappush(self._events, (t, next(self._order), event))

    def _advance(self) -> None:
        """Run every link event up to now (on the loop's own calls: virtual time has no other thread)."""
        now = self.clock.now()
        while self._events and self._events[0][0] <= now:
            t, _, event = heapq.heappop(self._events)
            event(t)
        self._book()

    def _book(self) -> None:
        book_charges(self.ledger, self.policy.take_charges())
