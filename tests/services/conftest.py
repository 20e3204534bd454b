"""Fixtures shared by the service tests."""

from __future__ import annotations

import pytest

from tests.services.recorder.helpers import new_network, router


@pytest.fixture
def net():
    """A router on a fresh loopback port with a unique root: (endpoint, root, router bus)."""
    endpoint, root = new_network()
    with router(endpoint, root) as hub:
        yield endpoint, root, hub
