"""The vehicle's Zenoh transport for the offload policy: a sender thread, queries, replies.

`start` (the loop thread) only queues a request. The sender thread encodes it, holds it back by the
emulated transmission time T_tx = bits/φ (φ drawn per transmission; measured channel: no hold-back)
and issues an asynchronous `session.get` whose reply callback runs on Zenoh's thread. Each reply is
decoded and checked here — it decodes, carries this request's (vehicle, model, window, seq), has the
model's output names, dtypes and shapes — and handed to the policy (seod.offload.policy), which decides
whether it is used. Anything bad is counted, logged (rate-limited) and dropped. The Zenoh query stays
open `late_grace_ms` past the deadline so that late replies are seen, counted and feed δ̂.

A querier per request key, never used to query: its id goes into each request's source info (the edge
matches it to our certificate) and its matching status tells a denial from no server.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import math
import threading
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import zenoh

from seod.clock import Clock
from seod.config import OffloadConfig
from seod.inference import TensorSpec
from seod.keyspace import KeySpace
from seod.offload import codec
from seod.offload.channel import Channel, transmit_time_s
from seod.offload.codec import Message
from seod.offload.policy import FallbackReason, Request, RequestState, VehiclePolicy
from seod.offload.ratelog import RateLimitedLog
from seod.offload.replies import deliver, read_error, read_reply
from seod.offload.session import direct_callback

log = logging.getLogger("seod.offload.client")


class ZenohTransport:
    """Carries `policy`'s requests over `session`; every policy call is made under `lock`."""

    def __init__(
        self,
        session: Any,
        policy: VehiclePolicy,
        lock: threading.Condition,
        settled: threading.Condition,
        *,
        vehicle: str,
        keys: KeySpace,
        config: OffloadConfig,
        clock: Clock,
        channel: Channel,
        outputs: Mapping[str, Mapping[str, TensorSpec]],
        warn: RateLimitedLog,
        poll_due: Callable[[float], float | None] | None = None,
    ) -> None:
        self.session = session
        self.policy = policy
        self._wake = lock
        self._settled = settled
        self.vehicle = vehicle
        self.keys = keys
        self.config = config
        self.clock = clock
        self.channel = channel
        self._outputs = outputs
        self._warn = warn
        self._poll_due = poll_due  # now → None (a health poll is due now) or the seconds to the next one
        self._heap: list[tuple[float, int, Request]] = []  # (due time, seq, request)
        self._feeds: dict[int, dict[str, np.ndarray]] = {}  # seq → feeds, until encoded
        self._message_for: dict[int, Message] = {}  # seq → encoded request, between encoding and sending
        self._matchers: dict[str, Any] = {}
        self._matcher_lock = threading.Lock()
        self._closed = False
        for name in outputs:
            self._matcher(keys.offload(vehicle, name))
        self._source_id = next((q.id for q in self._matchers.values() if q is not None), None)
        self.on_poll: Callable[[], None] | None = None  # the discovery's poll, run on the sender thread
        self._sender = threading.Thread(target=self._send_loop, name="offload-sender", daemon=True)
        self._sender.start()

    # --- the loop thread (lock held) -----------------------------------------------------------------

    def enqueue(self, request: Request, feeds: dict[str, np.ndarray], now: float) -> None:
        self._feeds[request.seq] = feeds
        heapq.heappush(self._heap, (now, request.seq, request))
        self._wake.notify()

    def still_matched(self, request: Request) -> bool:
        return self._matching(self.keys.offload(self.vehicle, request.name, request.edge))

    def close(self) -> None:
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._sender.join(timeout=2.0)
        for querier in self._matchers.values():
            if querier is not None:
                with contextlib.suppress(Exception):
                    querier.undeclare()
        self._matchers.clear()

    # --- the sender thread ---------------------------------------------------------------------------

    def _send_loop(self) -> None:
        while True:
            poll = False
            with self._wake:
                while not self._closed:
                    now = self.clock.now()
                    wait_poll = self._poll_due(now) if self._poll_due is not None else math.inf
                    if wait_poll is None:
                        poll = True
                        break
                    if self._heap and self._heap[0][0] <= now:
                        break
                    waits = [self._heap[0][0] - now] if self._heap else []
                    if math.isfinite(wait_poll):
                        waits.append(wait_poll)
                    self._wake.wait(timeout=min(waits) if waits else None)
                if self._closed:
                    return
                if not poll:
                    _, _, request = heapq.heappop(self._heap)
                    feeds = self._feeds.pop(request.seq, None)
                    if request.concluded or request.state not in (RequestState.QUEUED, RequestState.HOLDING):
                        self._message_for.pop(request.seq, None)
                        continue
            if poll:
                if self.on_poll is not None:
                    self.on_poll()
                continue
            if request.state is RequestState.QUEUED and feeds is not None:
                self._prepare(request, feeds)  # encode (off the lock), then hold back by T_tx
            else:
                self._send(request)

    def _prepare(self, request: Request, feeds: dict[str, np.ndarray]) -> None:
        try:
            message = codec.encode(
                "request", feeds, vehicle=self.vehicle, model=request.name, window=request.window,
                seq=request.seq, encoding=self.config.encoding, level=self.config.zlib_level,
            )  # fmt: skip
        except ValueError as exc:
            with self._wake:
                self._warn.warn("encode", f"{request.name}: cannot encode the request: {exc}")
                self.policy.send_failed(request)
                self._settled.notify_all()
            return
        if self.channel.emulated:
            rate = self.channel.draw_rate_bps()
            hold = transmit_time_s(message.wire_bits, rate)
        else:  # a real link: no hold-back; E_tx at the effective rate measured from recent round trips
            with self._wake:
                rate = self.policy.book.rate(request.name).value
            hold = 0.0
        now = self.clock.now()
        # The server drops a request that waited in its queue past the time the vehicle still waits.
        message = codec.with_budget(message, max(0.0, (request.deadline - now - hold) * 1000.0))
        with self._wake:
            holding = self.policy.transmit(
                request, wire_bits=message.wire_bits, raw_bits=8 * message.raw_bytes, rate_bps=rate,
                hold_s=hold, now=now,
            )  # fmt: skip
            if not holding:
                self._settled.notify_all()
                return
            self._message_for[request.seq] = message
            if hold > 0:
                heapq.heappush(self._heap, (now + hold, request.seq, request))
                return
        self._send(request)  # nothing to wait for (measured channel): send at once

    def _send(self, request: Request) -> None:
        with self._wake:
            message = self._message_for.pop(request.seq, None)
            if message is None:
                return
            left = self.policy.send(request, self.clock.now())
            if left is None:
                self._settled.notify_all()
                return
        key = self.keys.offload(self.vehicle, request.name, request.edge)
        request.matched = self._matching(key)
        try:
            self.session.get(
                key,
                direct_callback(  # on Zenoh's thread: the callback is short and never blocks
                    lambda reply: self._on_reply(request, reply), lambda: self._on_done(request)
                ),
                payload=message.payload,
                attachment=message.attachment,
                encoding=codec.ZENOH_ENCODING,
                timeout=left + self.config.late_grace_ms / 1000.0,
                express=True,
                **self._source_info(request.seq),
            )
        except Exception as exc:  # a closed session, a transport error: fall back, never crash the sender
            with self._wake:
                self._warn.warn("send", f"{request.name}: session.get failed: {exc}")
                self.policy.send_failed(request)
                self._settled.notify_all()

    # --- Zenoh's threads: replies --------------------------------------------------------------------

    def _on_reply(self, request: Request, reply: Any) -> None:
        now = self.clock.now()
        ok = reply.ok
        if ok is None:
            err = reply.err
            answer = read_error(err.payload.to_bytes() if err is not None else b"")
            # None: Zenoh's own "Timeout" (the query outlived its timeout) or another transport error
        else:
            attachment = ok.attachment.to_bytes() if ok.attachment is not None else None
            answer = read_reply(
                request, self.vehicle, attachment, ok.payload.to_bytes(), self._outputs.get(request.name)
            )
        with self._wake:
            problem = deliver(self.policy, request, now, answer)
            if answer is not None and answer.code is None and problem is None:
                self._settled.notify_all()  # accepted
            elif problem is FallbackReason.LATE:
                late_ms = 1000 * (now - request.deadline)
                self._warn.warn("late", f"{request.name}: dropped a reply {late_ms:.1f} ms late")
            elif problem is FallbackReason.ERROR_REPLY and answer is not None:
                self._warn.warn(
                    "error_reply", f"{request.name}: the edge answered {answer.code}: {answer.detail}"
                )
            elif problem in (FallbackReason.MALFORMED, FallbackReason.WRONG_WINDOW) and answer is not None:
                self._warn.warn(str(problem), f"{request.name}: dropped a reply: {answer.detail}")

    def _on_done(self, request: Request) -> None:
        with self._wake:
            self.policy.on_done(request)
            self._settled.notify_all()

    # --- who we are, and whether anyone serves a key --------------------------------------------------

    def _matcher(self, key: str) -> Any:
        with self._matcher_lock:
            if key not in self._matchers and not self._closed:
                self._matchers[key] = _querier(self.session, key)
            return self._matchers.get(key)

    def _matching(self, key: str) -> bool:
        """Whether a queryable covers `key` now (False when Zenoh cannot tell)."""
        querier = self._matcher(key)
        try:
            if querier is None:
                return False
            status = querier.matching_status  # a MatchingStatus (older versions: a bool)
            return bool(getattr(status, "matching", status))
        except Exception:  # a closing session
            return False

    def _source_info(self, seq: int) -> dict[str, Any]:
        """Who sends (this session's querier id): the edge matches it to our certificate."""
        if self._source_id is None:
            return {}
        return {"source_info": zenoh.SourceInfo(self._source_id, seq)}


def _querier(session: Any, key: str) -> Any:
    """A querier on `key` (None where the session has none: an older Zenoh, a test double)."""
    try:
        return session.declare_querier(key)
    except Exception:
        return None
