"""shared.ranges.held_cleanly: the one pass check of a trial or an episode's lift."""

from __future__ import annotations

import pytest

from shared.ranges import held_cleanly

HELD = {"success": True, "damage": False, "broken": False}


@pytest.mark.parametrize(
    "result, expected",
    [
        (HELD, True),
        ({"success": True, "damage": False}, True),  # a hand that reports no break field
        (HELD | {"success": False}, False),
        (HELD | {"damage": True}, False),
        (HELD | {"broken": True}, False),  # a success the operator saw crack the object
        ({}, False),
        (None, False),
    ],
)
def test_a_pass_is_a_hold_with_nothing_broken_and_no_damage(result, expected):
    assert held_cleanly(result) is expected
