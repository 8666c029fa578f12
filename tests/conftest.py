"""Fixtures shared by several test modules."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import pytest
import yaml
from seod_drivers import secoc_keys
from seod_drivers.can_bus import open_bus
from seod_drivers.can_hub import CanHub

from seod import pki
from seod.config import CanConfig
from seod.offload.session import PKI_ENV, ROSTER_ENV, Security
from seod.roster import Roster, edge_acl, load_roster, plant_acl, vehicle_acl

#: Every id the tests use: certificates for all of them, and the roster the test processes load.
TEST_FLEET = {
    "key_prefix": "seo",
    "vehicles": ["ego1", "ego2", "ego3", "fz", "bench", "truck-7", "flood", "v0", "v1", "v2", "v3", "v4", "v5"],
    "edges": ["edge0", "edge1", "edge2", "e1", "e2"],
    "plants": ["plant"],
}


@dataclass(frozen=True)
class TestPki:
    """A session-wide test PKI (CA + one certificate per id of TEST_FLEET) and its roster."""

    dir: Path
    roster_path: Path
    roster: Roster

    def identity(self, name: str) -> pki.Identity:
        return pki.Identity.of(self.dir, name)

    def vehicle(self, name: str = "ego1", *, acl: bool = True) -> Security:
        return Security(self.identity(name), vehicle_acl(self.roster, name) if acl else None)

    def edge(self, name: str = "edge0", *, acl: bool = True) -> Security:
        return Security(self.identity(name), edge_acl(self.roster, name) if acl else None)

    def plant(self, name: str = "plant", *, acl: bool = True) -> Security:
        return Security(self.identity(name), plant_acl(self.roster, name) if acl else None)


@pytest.fixture(scope="session", autouse=True)
def test_pki(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestPki]:
    """Created once per test session in a temporary directory; every child process started by a
    test (seo-edge, seod, seo-plant, seo-run) finds it through $SEOD_PKI / $SEOD_ROSTER."""
    base = tmp_path_factory.mktemp("pki")
    directory = base / "pki"
    roster_path = base / "fleet.yaml"
    roster_path.write_text(yaml.safe_dump(TEST_FLEET))
    roster = load_roster(roster_path)
    pki.ensure(directory, roster.nodes())
    secoc_keys.provision(directory)  # the SecOC pair keys (can.secoc in default.yaml), as seo-run does
    patch = pytest.MonkeyPatch()
    patch.setenv(PKI_ENV, str(directory))
    patch.setenv(ROSTER_ENV, str(roster_path))
    try:
        yield TestPki(directory, roster_path, roster)
    finally:
        patch.undo()


@pytest.fixture
def hub() -> Iterator[CanHub]:
    """seod's CAN hub (`python -m seod_drivers.can_hub`) on an AF_UNIX socket in a private directory;
    `hub.bus(role)` opens a client, `hub.env(role)` hands a subprocess its credential file."""
    server = CanHub().start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two python-can virtual buses on one fresh channel: a frame sent on one arrives on the other."""
    channel = f"test-{uuid.uuid4().hex}"
    tx = open_bus(CanConfig(interface="virtual", channel=channel))
    rx = open_bus(CanConfig(interface="virtual", channel=channel))
    try:
        yield tx, rx
    finally:
        tx.shutdown()
        rx.shutdown()
