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
from collections.abc import Iterable

# 1,500 connect+close: recovery 6 s (128 s at 1,024); honest SYNs dropped meanwhile retry (~1 s).
DEFAULT_BACKLOG = 4


def listening_sockets(ports: Iterable[int]) -> list[int]:
    """This process's file descriptors of TCP sockets that listen on one of `ports`."""
    wanted = set(ports)
    found = []
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        try:
            if not os.readlink(f"/proc/self/fd/{fd}").startswith("socket:"):
                continue
            sock = socket.socket(fileno=os.dup(fd))
        except OSError:  # closed meanwhile, or not a socket Python knows
            continue
        try:
            if (
                sock.type == socket.SOCK_STREAM
                and sock.getsockopt(socket.SOL_SOCKET, socket.SO_ACCEPTCONN)
                and sock.getsockname()[1] in wanted
            ):
                found.append(fd)
        except OSError:
            pass
        finally:
            sock.close()  # the duplicate only: the listener stays open
    return found


def shorten_accept_queue(ports: Iterable[int], backlog: int = DEFAULT_BACKLOG) -> int:
    """Set the backlog of this process's TCP listeners on `ports`; returns how many were changed."""
    if backlog < 1:
        raise ValueError(f"backlog must be at least 1, got {backlog}")
    changed = 0
    for fd in listening_sockets(ports):
        sock = socket.socket(fileno=os.dup(fd))
        try:
            sock.listen(backlog)
            changed += 1
        finally:
            sock.close()
    return changed
