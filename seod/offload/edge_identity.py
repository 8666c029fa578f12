"""Who sent a query to the edge: the identity checks behind the roster's access control (seod.roster).

Defence in depth: where Zenoh exposes who sent a query — the querier's session id in its source info,
matched to a directly connected link's certificate CN — a request on another vehicle's key is refused
"identity_mismatch" before any work, and one whose sender cannot be matched while every link is direct
(no router) is refused "no_identity". Behind a router the router's access control is the check.
Either way the ACL lets a reply go to vehicle V only on V's own keys, so the refusal reaches nobody else.

Kept apart from the serving code (seod.offload.server) so that the identity rules change in one place.
"""

from __future__ import annotations

from typing import Any

import zenoh

from seod.offload.codec import CodecError


def check_identity(session: Any, query: Any, vehicle: str) -> None:
    """Raise CodecError if `query`'s authenticated sender is not `vehicle` (see the module doc)."""
    try:
        info = session.info
        links = {str(link.zid): link.auth_identifier for link in info.links()}
        routed = any(str(t.whatami).lower().endswith("router") for t in info.transports())
        source = query.source_info
        sender = str(source.source_id.zid) if source is not None else None
    except (AttributeError, zenoh.ZError):  # an older Zenoh: nothing exposed, the ACL decides
        return
    if sender is not None and sender in links and links[sender] is not None:
        if links[sender] != vehicle:
            raise CodecError(
                "identity_mismatch",
                f"sender authenticated as {links[sender]!r} asked on vehicle {vehicle!r}'s key",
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
