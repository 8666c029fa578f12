"""What the offload policy counts and charges: its counters, and radio energy as values.

The policy (seod.offload.policy) never touches an EnergyLedger: it returns `Charge`s, and whoever owns
the ledger books them on its own thread (`book_charges`) — the client on the loop thread (the ledger is
not thread-safe), the virtual edge and the virtual fleet at their ticks.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class Charge:
    """Radio energy to book for one model: bits sent up at `up_bps`, bits received at `down_bps`."""

    model: str
    tx_bits: float
    up_bps: float
    rx_bits: float
    down_bps: float


@dataclass
class OffloadStats:
    offloads: int = 0  # start() calls
    sent: int = 0  # requests that left
    accepted: int = 0  # replies used as the model's output
    fallbacks: Counter[str] = field(default_factory=Counter)
    replies: int = 0  # every reply received, good or bad
    malformed_replies: int = 0
    wrong_window_replies: int = 0
    error_replies: int = 0
    late_replies: int = 0
    timeouts: int = 0
    skipped_backoff: int = 0  # eta_ticks said "not now" because the model is backing off
    skipped_full: int = 0  # … because every live edge is full
    skipped_no_edge: int = 0  # … because no edge is alive
    edges_lost: int = 0  # liveliness tokens that vanished
    superseded: int = 0  # a new start() replaced an offload that was never concluded
    tx_bits: int = 0
    raw_bits: int = 0
    rx_bits: int = 0
    tx_j: float = 0.0
    rx_j: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["fallbacks"] = {str(k): v for k, v in self.fallbacks.items()}
        return data


def book_charges(ledger: Any, charges: list[Charge]) -> None:
    """Book `charges` on an EnergyLedger (the loop thread's; the ledger is not thread-safe)."""
    for c in charges:
        if c.tx_bits > 0:
            ledger.record_offload(c.model, c.tx_bits, c.up_bps)
        if c.rx_bits > 0:
            ledger.record_offload(c.model, 0.0, c.up_bps, c.rx_bits, c.down_bps)
