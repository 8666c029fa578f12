"""A cap on the Zenoh sessions one certificate may hold at the edge (issue 23: one vehicle's certificate
held 63 of the edge's 64 sessions, and a new ego1 session failed).

Zenoh 1.10 has none: `max_sessions` counts every peer together, `max_links` counts the links of one
session (a new session id per `zenoh.open`), the access control decides what flows, not who connects, and
its Python API cannot close another node's transport. What it does give: a link event for every link
with the certificate's name (`auth_identifier`) and the addresses. So the edge keeps, per certificate,
its sessions in the order they opened; past `per_identity` it closes the newest one's links by shutting
down its own end of their TCP sockets (the descriptors are this process's; Zenoh then drops the
transport as if the peer had gone). The sessions that were there first stay: an honest vehicle is not
pushed out by a second session under its own name opened later. An evicted peer may dial again; each
try is one TLS handshake and is closed as soon as its link event arrives (milliseconds).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import socket
import threading
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from seod.counted_log import due
from seod.endpoints import parse_locator
from seod.offload.listen_backlog import own_sockets

log = logging.getLogger("seod.offload.session_cap")

DEFAULT_PER_IDENTITY = 2  # a vehicle's session, and its next one while the old one's lease runs out


@dataclass(frozen=True)
class _Link:
    zid: str
    identity: str | None
    src: str  # our end, e.g. tls/127.0.0.1:7447
    dst: str  # the peer's end


def _address(locator: str) -> tuple[str, int]:
    parsed = parse_locator(locator)
    return parsed.host.strip("[]"), parsed.port


def shutdown_socket(local: tuple[str, int], peer: tuple[str, int]) -> int:
    """Shut down this process's TCP sockets from `local` to `peer`; returns how many."""
    done = 0
    for sock in own_sockets():
        try:
            if (
                sock.type == socket.SOCK_STREAM
                and sock.getpeername()[:2] == peer
                and sock.getsockname()[1] == local[1]
            ):
                sock.shutdown(socket.SHUT_RDWR)  # Zenoh then drops the link and closes its descriptor
                done += 1
        except OSError:  # not connected, or another family
            pass
    return done


def sizing_problem(identities: int, per_identity: int, max_sessions: int) -> str | None:
    """Why `max_sessions` does not leave every roster identity its cap (None: it does)."""
    if identities * per_identity <= max_sessions:
        return None
    return (
        f"max_sessions {max_sessions} < {identities} roster ids × {per_identity} sessions each: "
        "the ids that come first can still fill the edge"
    )


class SessionCap:
    """At most `per_identity` sessions per certificate name on `session` (the edge's; None: no cap), and
    none for a certificate whose name is not `allowed`; see the module."""

    def __init__(
        self,
        session: Any,
        per_identity: int | None = DEFAULT_PER_IDENTITY,
        allowed: Iterable[str] | None = None,
        *,
        delete_kind: Any,
    ) -> None:
        if per_identity is not None and per_identity < 1:
            raise ValueError(f"per_identity must be at least 1, got {per_identity}")
        self.session = session
        self.delete_kind = delete_kind  # zenoh.SampleKind.DELETE: given, so that this module needs no Zenoh
        self.per_identity = per_identity
        # The roster's ids (revoked ones left out): any other certificate's link is closed at once, so a
        # revoked or unlisted certificate of the fleet CA gets no session, not only nothing through one.
        self.allowed = frozenset(allowed) if allowed is not None else None
        self.evicted: Counter[str] = Counter()
        self.refused: Counter[str] = Counter()
        self._events: queue.Queue[Any] = queue.Queue()
        self._links: dict[tuple[str, str], _Link] = {}  # (zid, dst) → link, in the order they appeared
        self._order: dict[str, int] = {}  # zid → when its first link appeared
        self._seq = 0
        self._closing: set[tuple[str, str]] = set()  # links shut down, until their DELETE event
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="seo-edge-session-cap", daemon=True)
        self._listener: Any = None

    def start(self) -> SessionCap:
        self._listener = self.session.info.declare_link_events_listener(self._events.put, history=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._events.put(None)
        self._thread.join(timeout=5.0)
        if self._listener is not None:
            with contextlib.suppress(Exception):  # the session may be closed already
                self._listener.undeclare()

    def sessions(self) -> dict[str, int]:
        """Sessions held per certificate name, those being closed left out (the edge's summary)."""
        with self._lock:
            return dict(Counter(identity for identity, _ in self._held()))

    def _held(self) -> set[tuple[str, str]]:
        """(certificate name, zid) of every session with a link not being closed (under the lock)."""
        return {(lk.identity or "?", lk.zid) for key, lk in self._links.items() if key not in self._closing}

    def counters(self) -> dict[str, Any]:
        with self._lock:
            evicted, refused = dict(self.evicted), dict(self.refused)
        return {
            "sessions_by_identity": self.sessions(),
            "sessions_evicted": evicted,
            "sessions_refused": refused,
        }

    def _run(self) -> None:
        while not self._stop.is_set():
            event = self._events.get()
            if event is None:
                continue
            try:
                self._on_event(event)
            except Exception:  # one odd event must not end the cap
                log.exception("session cap: could not handle a link event")

    def _on_event(self, event: Any) -> None:
        link = event.link
        item = _Link(str(link.zid), link.auth_identifier, str(link.src), str(link.dst))
        key = (item.zid, item.dst)
        with self._lock:
            if event.kind == self.delete_kind:
                self._links.pop(key, None)
                self._closing.discard(key)
                if not any(k[0] == item.zid for k in self._links):
                    self._order.pop(item.zid, None)
                return
            self._links[key] = item
            self._order.setdefault(item.zid, self._seq)
            self._seq += 1
            if self.allowed is not None and item.identity not in self.allowed:
                victims, why = [item], "not a roster id"
                self.refused[item.identity or "?"] += 1
                count = self.refused[item.identity or "?"]
            elif item.identity is None or self.per_identity is None:
                return
            else:
                held = sorted(
                    {zid for name, zid in self._held() if name == item.identity}, key=self._order.__getitem__
                )
                extra = set(held[self.per_identity :])
                victims = [lk for k, lk in self._links.items() if lk.zid in extra and k not in self._closing]
                why = f"{len(held)} open, cap {self.per_identity}"
                self.evicted[item.identity] += len(extra)
                count = self.evicted[item.identity]
            self._closing.update((v.zid, v.dst) for v in victims)
        for victim in victims:
            closed = shutdown_socket(_address(victim.src), _address(victim.dst))
            if due(count, first=5, every=100):  # a peer re-dials at once: the log must not flood
                log.warning(
                    "session cap: closed %s's session %s (%s; %d socket%s; #%d for this certificate)",
                    victim.identity, victim.zid, why, closed, "" if closed == 1 else "s", count,
                )  # fmt: skip
