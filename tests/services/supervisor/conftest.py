"""Fixtures of the supervisor's process tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.services.supervisor.test_runner import Up


@pytest.fixture
def up(tmp_path: Path):
    """``up(services, **kwargs)`` -> a started-on-demand ``raspectloc up`` (``Up``); every one
    made is cleaned up (processes killed) after the test."""
    made: list[Up] = []

    def make(services: dict, **kwargs) -> Up:
        made.append(Up(tmp_path, services, **kwargs))
        return made[-1]

    yield make
    for u in made:
        u.cleanup()
