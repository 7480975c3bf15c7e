"""Simulator test fixtures (the slow-test gate is in ``tests/conftest.py``)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def world():
    """One World per test module (its own pybullet client)."""
    from services.simulator.world import World

    w = World()
    yield w
    w.close()
