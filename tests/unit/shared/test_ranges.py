"""shared.ranges.held_cleanly: the one pass check of a trial or an episode's lift."""

from __future__ import annotations

import pytest

from shared.ranges import FAILURES, held_cleanly, trial_failure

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


def test_a_failure_is_the_first_reason_that_applies():
    touched, untouched = [0.0, 1.2, 0.0, 0.0, 0.0], [0.0, 0.03, 0.0, 0.0, 0.0]
    args = dict(success=False, damage=False, broken=False, object_force_n=touched, rose=True,
                in_hand=True, dropped_in=None)
    assert trial_failure(**(args | {"success": True})) == ""
    assert trial_failure(**(args | {"damage": True, "broken": True})) == "broken"
    assert trial_failure(**(args | {"damage": True, "object_force_n": untouched})) == (
        "hand damage")
    assert trial_failure(**(args | {"object_force_n": untouched, "rose": False})) == "not touched"
    assert trial_failure(**(args | {"rose": False, "in_hand": False})) == "not lifted"
    assert trial_failure(**(args | {"dropped_in": "hold", "in_hand": False})) == (
        "dropped in the hold")
    assert trial_failure(**(args | {"in_hand": False})) == "dropped"  # a drop not watched for
    assert trial_failure(**args) == "slipped in the hand"
    reasons = [trial_failure(**(args | {"dropped_in": p, "in_hand": False}))
               for p in ("hold", "sideways shake", "vertical shake", "pause after the shakes")]
    assert set(reasons) <= set(FAILURES) and len(set(reasons)) == 4
