"""Fixtures shared by several test modules."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from seod_drivers.can_hub import CanHub


@pytest.fixture
def hub() -> Iterator[CanHub]:
    """`python -m can_remote -i virtual -c vbus -H 127.0.0.1 -p PORT` on a free port."""
    server = CanHub().start()
    try:
        yield server
    finally:
        server.stop()
