"""What the edge sends back: the model's outputs, or an error body; and the test-only fault injection.

An error reply is JSON {"error": code, "detail": …, tag}; a refusal for lack of room (would_miss,
overloaded, expired) also says the edge's backlog and service time, so the vehicle's δ̂ learns how
full the edge is. A reply echoes the request's encoding (raw or zlib).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import zenoh

from seod.offload import codec
from seod.offload.codec import Header

FaultMode = Literal["none", "garbage", "error", "wrong-window"]


@dataclass(frozen=True)
class FaultInjection:
    """Test-only faults; the defaults inject nothing."""

    delay_ms: float = 0.0
    mode: FaultMode = "none"

    @property
    def active(self) -> bool:
        return self.delay_ms > 0 or self.mode != "none"


def send_outputs(
    query: Any,
    header: Header,
    outputs: Mapping[str, Any],
    *,
    mode: FaultMode,
    server_ms: float,
    queue_ms: float,
    backlog_ms: float,
) -> str:
    """Reply to `query` with `outputs` (or the injected fault); what was sent, for the counters."""
    if mode == "error":
        send_error(query, header.tag, "injected", "fault injection: error replies")
        return "injected_error"
    if mode == "garbage":
        query.reply(query.key_expr, os.urandom(64), attachment=os.urandom(16), encoding=codec.ZENOH_ENCODING)
        return "injected_garbage"
    message = codec.encode(
        "reply", outputs, vehicle=header.vehicle, model=header.model,
        window=header.window + 1 if mode == "wrong-window" else header.window, seq=header.seq,
        encoding=header.encoding, server_ms=round(server_ms, 3), queue_ms=round(queue_ms, 3),
        backlog_ms=round(backlog_ms, 3),
    )  # fmt: skip
    query.reply(query.key_expr, message.payload, attachment=message.attachment, encoding=codec.ZENOH_ENCODING)
    return "ok"


def send_error(
    query: Any,
    tag: tuple[str, str, int, int] | None,
    code: str,
    detail: str,
    backlog_ms: float | None = None,
    service_ms: float | None = None,
) -> None:
    body: dict[str, Any] = {"error": code, "detail": detail}
    if backlog_ms is not None:  # a refusal for lack of room says how much room there is
        body["backlog_ms"] = round(backlog_ms, 3)
    if service_ms is not None:
        body["service_ms"] = round(service_ms, 3)
    if tag is not None:
        body.update(vehicle=tag[0], model=tag[1], window=tag[2], seq=tag[3])
    query.reply_err(json.dumps(body).encode(), encoding=zenoh.Encoding.APPLICATION_JSON)
