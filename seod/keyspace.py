"""The fleet's Zenoh key space: every key seod uses, built and parsed in one place, and the ACL patterns.

    <p>/<vehicle>/offload/<model>           a request to whichever edge serves the model (one edge)
    <p>/<vehicle>/offload/<model>/<edge>    a request addressed to one edge (a fleet)
    <p>/edge/<edge>/health                  an edge's counters and load (`?vehicle=ID`: as ID sees it)
    <p>/edge/<edge>/alive                   an edge's liveliness token
    <p>/<vehicle>/sensor/<sensor>           a plant's sensor frames for a vehicle
    <p>/<vehicle>/truth                     a plant's ground truth for a vehicle

Pure string work (no Zenoh import): the edge (seod.offload.server), the vehicle's client, the frame
drivers (seod_drivers.zenoh_frames) and the roster's access control (seod.roster) all use it, so an
ACL pattern is by construction the pattern of the keys its builders make (tests/test_offload_keys.py
checks it with Zenoh's own key-expression matching). Ids are single key chunks (seod.names).
"""

from __future__ import annotations

from dataclasses import dataclass

EDGE = "edge"  # the chunk that starts an edge's own keys (so "edge" is never a vehicle id's key space)
OFFLOAD = "offload"
SENSOR = "sensor"
TRUTH = "truth"
HEALTH = "health"
ALIVE = "alive"


@dataclass(frozen=True)
class OffloadKey:
    vehicle: str
    model: str
    edge: str | None = None  # None: the plain key (the single-edge setup)


@dataclass(frozen=True)
class KeySpace:
    """The keys under one prefix (`offload.key_prefix`, the roster's `key_prefix`)."""

    prefix: str = "seo"

    def __post_init__(self) -> None:
        object.__setattr__(self, "prefix", self.prefix.strip("/"))

    def _head(self) -> list[str]:
        return self.prefix.split("/")

    # --- builders (concrete keys) ------------------------------------------------------------------

    def offload(self, vehicle: str, model: str, edge: str | None = None) -> str:
        """The request key; with `edge`, addressed to that edge only (a fleet)."""
        key = f"{self.prefix}/{vehicle}/{OFFLOAD}/{model}"
        return key if edge is None else f"{key}/{edge}"

    def health(self, edge: str) -> str:
        return f"{self.prefix}/{EDGE}/{edge}/{HEALTH}"

    def alive(self, edge: str) -> str:
        return f"{self.prefix}/{EDGE}/{edge}/{ALIVE}"

    def sensor(self, vehicle: str, sensor: str) -> str:
        return f"{self.prefix}/{vehicle}/{SENSOR}/{sensor}"

    def truth(self, vehicle: str) -> str:
        return f"{self.prefix}/{vehicle}/{TRUTH}"

    # --- what an edge serves (queryable key expressions) ---------------------------------------------

    def served(self, model: str, edge: str) -> tuple[str, str]:
        """An edge's two queryables for `model`: any vehicle's plain key, and keys addressed to it."""
        return (f"{self.prefix}/*/{OFFLOAD}/{model}", f"{self.prefix}/*/{OFFLOAD}/{model}/{edge}")

    # --- parsers (None for anything else) ------------------------------------------------------------

    def parse_offload(self, key: str, edge: str | None = None) -> OffloadKey | None:
        """`<p>/<vehicle>/offload/<model>[/<edge>]`; with `edge`, only that edge's addressed form."""
        rest = self._rest(key)
        if rest is None or len(rest) not in (3, 4) or rest[1] != OFFLOAD or not rest[0] or not rest[2]:
            return None
        if len(rest) == 4:
            if not rest[3] or (edge is not None and rest[3] != edge):
                return None
            return OffloadKey(rest[0], rest[2], rest[3])
        return OffloadKey(rest[0], rest[2])

    def edge_of_alive(self, key: str) -> str | None:
        """The edge id in a liveliness key `<p>/edge/<id>/alive`."""
        return self._edge_key(key, ALIVE)

    def edge_of_health(self, key: str) -> str | None:
        return self._edge_key(key, HEALTH)

    def _edge_key(self, key: str, last: str) -> str | None:
        rest = self._rest(key)
        if rest is None or len(rest) != 3 or rest[0] != EDGE or rest[2] != last or not rest[1]:
            return None
        return rest[1]

    def _rest(self, key: str) -> list[str] | None:
        parts = key.split("/")
        head = self._head()
        if parts[: len(head)] != head:
            return None
        return parts[len(head) :]

    # --- ACL patterns (seod.roster) --------------------------------------------------------------------

    def offload_of(self, vehicle: str) -> str:
        """Every request key of `vehicle` (plain and addressed to any edge) — and not the bare
        `<p>/<vehicle>/offload`, which `…/offload/**` would also admit."""
        return f"{self.prefix}/{vehicle}/{OFFLOAD}/*/**"

    def offload_any(self) -> str:
        """Every vehicle's request keys (what an edge serves)."""
        return self.offload_of("*")

    def health_any(self) -> str:
        return self.health("*")

    def alive_any(self) -> str:
        return self.alive("*")

    def frames_of(self, vehicle: str) -> list[str]:
        """A vehicle's sensor frames and truth."""
        return [self.sensor(vehicle, "*"), self.truth(vehicle)]

    def frames_any(self) -> list[str]:
        return self.frames_of("*")

    def everything(self) -> str:
        return f"{self.prefix}/**"


# --- the same, as functions of a prefix (for callers holding only the prefix string) ----------------


def offload_key(prefix: str, vehicle: str, model: str, edge: str | None = None) -> str:
    return KeySpace(prefix).offload(vehicle, model, edge)


def health_key(prefix: str, edge: str) -> str:
    return KeySpace(prefix).health(edge)


def alive_key(prefix: str, edge: str) -> str:
    return KeySpace(prefix).alive(edge)


def edge_of_alive_key(prefix: str, key: str) -> str | None:
    return KeySpace(prefix).edge_of_alive(key)
