"""Who sent a query to the edge: the identity checks behind the roster's access control (seod.roster).

The roster's per-vehicle ingress rules already let vehicle V's certificate query only V's keys. Defence
in depth, where Zenoh exposes who sent a query — the querier's session id in its source info, matched
to a directly connected link's certificate CN — a request on another vehicle's key is refused
"identity_mismatch" before any work, and one whose sender cannot be matched is refused "no_identity"
unless a link's *certificate* is a roster router (issue 23: a peer's self-declared `whatami` is never
trusted: a vehicle that opened its session as "router" switched the check off). Behind a router the
router's access control is the check. A name that is not a roster vehicle is refused
"unknown_vehicle" before it gets any state or quota. Either way the ACL lets a reply go to vehicle V
only on V's own keys, so the refusal reaches nobody else.

Kept apart from the serving code (seod.offload.server) so that the identity rules change in one place.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

import zenoh

from seod.offload.codec import CodecError


def sender_of(session: Any, query: Any, routers: Collection[str]) -> tuple[str | None, bool]:
    """(the certificate CN of the direct link `query`'s sender is on, or None; whether any link's
    certificate is one of `routers`). Raises AttributeError/ZError on a Zenoh that exposes neither."""
    info = session.info
    links = {str(link.zid): link.auth_identifier for link in info.links()}
    routed = any(cn in routers for cn in links.values() if cn is not None)
    source = query.source_info
    sender = str(source.source_id.zid) if source is not None else None
    return (links.get(sender) if sender is not None else None), routed


def check_identity(
    session: Any,
    query: Any,
    vehicle: str,
    vehicles: Collection[str] | None = None,
    routers: Collection[str] = (),
) -> None:
    """Raise CodecError if `query`'s authenticated sender is not `vehicle`, or `vehicle` is not one of
    the roster's `vehicles` (None: no roster, no such check; see the module doc)."""
    if vehicles is not None and vehicle not in vehicles:
        raise CodecError("unknown_vehicle", f"{vehicle[:64]!r} is not a vehicle of the fleet roster")
    try:
        cn, routed = sender_of(session, query, routers)
    except (AttributeError, zenoh.ZError):  # an older Zenoh: nothing exposed, the ACL decides
        return
    if cn is not None:
        if cn != vehicle:
            raise CodecError(
                "identity_mismatch", f"sender authenticated as {cn!r} asked on vehicle {vehicle!r}'s key"
            )
    elif not routed:
        raise CodecError("no_identity", "the sender is not an authenticated, directly connected vehicle")


def asking_vehicle(query: Any) -> str | None:
    """The `?vehicle=ID` selector parameter of a health query (a hint only: the load as ID sees it)."""
    try:
        value = query.parameters.get("vehicle")
    except Exception:  # a zenoh version without parameters: no per-vehicle figure
        return None
    return str(value)[:128] if value else None
