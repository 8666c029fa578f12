"""A short accept queue for Zenoh's TLS listener: what bounds the connect+close churn attack (issue 23).

Zenoh 1.10's TLS acceptor sleeps 100 ms after every failed handshake (upstream eclipse-zenoh/zenoh#2685),
and a connection closed before its ClientHello is a failed handshake. Its listener is created with a
backlog of 1,024, so a burst of 1,500 connect+close from anyone on the host queues ~1,100 dead
connections (1,024 in the kernel, 64 in the acceptor's handshake set) ahead of the next vehicle: no new
session for ~150 s. Neither the backlog nor the sleep is a Zenoh setting (both are compiled in).

`listen()` again on a socket that already listens changes only its backlog (Linux: inet_listen), so the
edge shortens the queue of its own listening sockets after Zenoh opened them: with a backlog of 4 a
burst leaves at most ~70 dead connections queued (~7 s), the kernel drops the SYNs beyond it (their
senders retry), and the edge holds few of the attacker's descriptors (bench/churn.py). The file
descriptors are this process's own; nothing outside it is touched.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterable, Iterator

# 1,500 connect+close: recovery 6 s (128 s at 1,024); honest SYNs dropped meanwhile retry (~1 s).
DEFAULT_BACKLOG = 4


def own_sockets() -> Iterator[socket.socket]:
    """A duplicate of each of this process's sockets, closed once the caller moves on (the original
    descriptor, Zenoh's, stays open; socket options and shutdown() act on the socket both share)."""
    for name in os.listdir("/proc/self/fd"):
        try:
            if not os.readlink(f"/proc/self/fd/{name}").startswith("socket:"):
                continue
            sock = socket.socket(fileno=os.dup(int(name)))
        except OSError:  # closed meanwhile, or not a socket Python knows
            continue
        try:
            yield sock
        finally:
            sock.close()


def shorten_accept_queue(ports: Iterable[int], backlog: int = DEFAULT_BACKLOG) -> int:
    """Set the backlog of this process's TCP listeners on `ports`; returns how many were changed."""
    if backlog < 1:
        raise ValueError(f"backlog must be at least 1, got {backlog}")
    wanted, changed = set(ports), 0
    for sock in own_sockets():
        try:
            if (
                sock.type == socket.SOCK_STREAM
                and sock.getsockopt(socket.SOL_SOCKET, socket.SO_ACCEPTCONN)
                and sock.getsockname()[1] in wanted
            ):
                sock.listen(backlog)
                changed += 1
        except OSError:
            pass
    return changed
