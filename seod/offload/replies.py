"""What a vehicle makes of an edge's answer, sans-I/O: the bytes of a reply or an error → a `LinkReply`.

The real transport (Zenoh replies), the virtual edge (the bytes a modelled edge sends) and scripted
edges in tests all read answers here, then hand the `LinkReply` to the policy (`deliver`):
a reply is valid only if it decodes, carries this request's (vehicle, model, seq) and window, and has
the model's output names, dtypes and shapes; an error reply's JSON names its code (and, for a refusal
for lack of room, the edge's backlog and service time).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from seod.inference import TensorSpec
from seod.offload import codec
from seod.offload.codec import CodecError
from seod.offload.policy import FallbackReason, Request, VehiclePolicy

Tensors = dict[str, np.ndarray]


@dataclass(frozen=True)
class LinkReply:
    """One answer to a request as the vehicle received it (`code` set: an error reply)."""

    rx_bits: int
    outputs: Tensors | None = None  # a valid reply's outputs
    problem: FallbackReason | None = None  # malformed / wrong_window: dropped
    detail: str = ""
    server_ms: float | None = None
    queue_ms: float | None = None
    backlog_ms: float | None = None
    code: str | None = None  # an error reply's code
    backlog_s: float | None = None  # (error replies)
    service_s: float | None = None

    @property
    def error(self) -> bool:
        return self.code is not None


def read_reply(
    request: Request,
    vehicle: str,
    attachment: bytes | None,
    payload: bytes,
    expect: Mapping[str, TensorSpec] | None,
) -> LinkReply:
    """A reply's bytes checked against `request` (vehicle, model, seq, window) and the model's outputs."""
    rx_bits = 8 * (len(payload) + (len(attachment) if attachment else 0))
    try:
        header, outputs = codec.decode(attachment, payload, kind="reply", expect=expect)
    except CodecError as exc:
        return LinkReply(rx_bits, problem=FallbackReason.MALFORMED, detail=str(exc))
    if (header.vehicle, header.model, header.seq) != (vehicle, request.name, request.seq):
        return LinkReply(
            rx_bits, problem=FallbackReason.MALFORMED, detail=f"reply tag {header.tag} is not this request's"
        )
    if header.window != request.window:
        detail = f"reply for window {header.window}, request window {request.window}"
        return LinkReply(rx_bits, problem=FallbackReason.WRONG_WINDOW, detail=detail)
    return LinkReply(
        rx_bits, outputs={k: v.copy() for k, v in outputs.items()}, server_ms=header.server_ms,
        queue_ms=header.queue_ms, backlog_ms=header.backlog_ms,
    )  # fmt: skip


def read_error(text: bytes) -> LinkReply | None:
    """An error reply's JSON body; None if it is none of the edge's (the transport's own "Timeout")."""
    try:
        body: Any = json.loads(text)
        if not isinstance(body, dict) or "error" not in body:
            return None
        code = str(body["error"])[:64]
        detail = str(body.get("detail", ""))[:200]
    except (ValueError, RecursionError):  # (UnicodeDecodeError is a ValueError; so is str(10**5000))
        return None
    return LinkReply(
        8 * len(text), code=code, detail=detail, backlog_s=seconds(body.get("backlog_ms")),
        service_s=seconds(body.get("service_ms")),
    )  # fmt: skip


def seconds(ms: Any) -> float | None:
    """A non-negative finite number of milliseconds from a peer's JSON, in seconds; None otherwise."""
    if isinstance(ms, bool) or not isinstance(ms, (int, float)):
        return None
    if isinstance(ms, int) and not 0 <= ms <= 10**12:  # (math.isfinite(10**400) raises OverflowError)
        return None
    if not math.isfinite(ms) or ms < 0:
        return None
    return float(ms) / 1000.0


def deliver(
    policy: VehiclePolicy, request: Request, now: float, reply: LinkReply | None
) -> FallbackReason | None:
    """Hand `reply` (None: the transport's own timeout) to `policy`; what it made of it: None when the
    reply was accepted (or was a timeout), else the problem (malformed, wrong_window, late,
    error_reply, edge_full)."""
    if reply is None:
        policy.on_error(request, now, None)
        return None
    if reply.code is not None:
        return policy.on_error(
            request,
            now,
            reply.code,
            rx_bits=reply.rx_bits,
            backlog_s=reply.backlog_s,
            service_s=reply.service_s,
        )
    if reply.outputs is None:
        policy.on_reply(request, now, rx_bits=reply.rx_bits, outputs=None, problem=reply.problem)
        return reply.problem or FallbackReason.MALFORMED
    accepted = policy.on_reply(
        request, now, rx_bits=reply.rx_bits, outputs=reply.outputs, server_ms=reply.server_ms,
        queue_ms=reply.queue_ms, backlog_ms=reply.backlog_ms,
    )  # fmt: skip
    return None if accepted else FallbackReason.LATE
