"""Hand-simulator fixtures: one HandSim per test module (its caches make trials cheap)."""

from __future__ import annotations

import pytest

from services.hand.sim import HandSim


@pytest.fixture(scope="module")
def sim():
    hand = HandSim()
    yield hand
    hand.close()
