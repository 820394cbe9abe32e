"""Physical ranges shared by every stage: what a posture may be, what the sensors can read.

A posture (antigen or antibody) is a (5, 2) float array: one row per finger in FINGERS order,
column 0 the flex angle in degrees (mean of the finger's coupled joints), column 1 the
fingertip force in newtons. A batch of postures is (N, 5, 2).
"""

from __future__ import annotations

import numpy as np

FINGERS = ("thumb", "index", "middle", "ring", "little")
N_FINGERS = 5
ANGLE = 0
FORCE = 1

ANGLE_MIN_DEG = 0.0
ANGLE_MAX_DEG = 90.0
FORCE_MIN_N = 0.0
FORCE_MAX_N = 20.0

# Per-finger force past which the object counts as damaged (chapter section 7); the thumb
# opposes four fingers and is allowed more.
DAMAGE_FORCE_N = np.array([9.0, 6.0, 6.0, 6.0, 6.0])

POSTURE_SHAPE = (N_FINGERS, 2)


def is_number(text: str) -> bool:
    """Whether `text` reads as a number (a header cell, a size written where an option goes)."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def int_at_least(name: str, value: object, low: int) -> int:
    """`value` as an int, or a ValueError naming `name` (a bool or a float is no count or seed)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)

LOWER = np.array([[ANGLE_MIN_DEG, FORCE_MIN_N]] * N_FINGERS)
UPPER = np.array([[ANGLE_MAX_DEG, FORCE_MAX_N]] * N_FINGERS)


def clamp(postures: np.ndarray) -> np.ndarray:
    """Clamp postures of shape (..., 5, 2) to the servo and force ranges."""
    return np.clip(postures, LOWER, UPPER)


def check_postures(batch: np.ndarray, name: str = "batch") -> np.ndarray:
    """A finite (N, 5, 2) float array, or ValueError naming `name`."""
    arr = np.asarray(batch, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != POSTURE_SHAPE:
        raise ValueError(f"{name} must have shape (N, 5, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def check_posture(posture: np.ndarray, name: str = "antigen") -> np.ndarray:
    """A finite (5, 2) float array, or ValueError naming `name`."""
    arr = np.asarray(posture, dtype=np.float64)
    if arr.shape != POSTURE_SHAPE:
        raise ValueError(f"{name} must have shape (5, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def damaged(force_n, threshold_n=None, per_finger: bool = False):
    """The chapter's hand damage (section 7): a fingertip force strictly past its threshold.

    The one damage check: the hand simulator, the trainer (its training lanes and its closed
    loop) and the benchmark all use it, so a force exactly at the threshold is safe everywhere.
    `force_n` is (5,) or (..., 5) against DAMAGE_FORCE_N, or any shape against `threshold_n`
    (broadcast: the trainer's lanes pass each lane's finger threshold). Returns whether any
    value is past its threshold, or with `per_finger` the element-wise bools.
    """
    limit = DAMAGE_FORCE_N if threshold_n is None else threshold_n
    over = np.asarray(force_n, dtype=np.float64) > limit
    return over if per_finger else bool(np.any(over))


def held_cleanly(result) -> bool:
    """A trial, or an episode's lift, held the object, broke nothing and did the hand no damage.

    The one pass check: the evaluator's selection, the trainer's goal and grip rules and the
    benchmarks all count a pass with it. The simulator's `success` already excludes a break,
    but a hand that reports `broken` beside its own `success` (a real hand whose operator saw
    the object crack) is failed by it too. `result` is a trial mapping, or None (no trial).
    """
    t = result or {}
    return bool(t.get("success")) and not t.get("damage") and not t.get("broken")


# Why a grasp trial failed, the first that applies (the simulator's `failure`, the benchmark's
# counts): a user whose object scores 0 % learns whether the hand never reached it, could not
# raise it, or let it go in the hold or a shake
DROP_PHASES = ("hold", "sideways shake", "vertical shake", "pause after the shakes")
FAILURES = (
    "broken",
    "hand damage",
    "not touched",
    "not lifted",
    *(f"dropped in the {phase}" for phase in DROP_PHASES),
    "dropped",
    "slipped in the hand",
)
TOUCH_N = 0.05  # a contact force on the object above this is a touch (as the FSRs' contact)


def trial_failure(
    success: bool,
    damage: bool,
    broken: bool,
    object_force_n,
    rose: bool,
    in_hand: bool,
    dropped_in: str | None = None,
) -> str:
    """The first of FAILURES that applies, or "" when the trial succeeded. `rose`: the object
    came up with the hand by the end of the lift; `in_hand`: it touches the hand at the end;
    `dropped_in`: the first phase of DROP_PHASES that ended with nothing of the hand touching
    it (None when the caller cannot say: a drop is then only "dropped")."""
    if success:
        return ""
    if broken:  # first: in the object-physics world what matters is the object
        return "broken"
    if damage:
        return "hand damage"
    if float(np.max(np.asarray(object_force_n, float), initial=0.0)) <= TOUCH_N:
        return "not touched"
    if not rose:
        return "not lifted"
    if dropped_in:
        return f"dropped in the {dropped_in}"
    if not in_hand:
        return "dropped"
    return "slipped in the hand"
