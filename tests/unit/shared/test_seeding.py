"""Seeds come from what was demonstrated: equal demonstrations, equal seeds; any difference
in posture, object, base or purpose, another seed."""

from __future__ import annotations

import numpy as np

from shared.seeding import demonstration_seed

POSTURE = np.array([[20.0, 2.5], [45, 1.4], [35, 1.1], [35, 1.0], [50, 0.4]])


def test_the_same_demonstration_gives_the_same_seed_whatever_its_array_layout():
    a = demonstration_seed(POSTURE, "cube:0.05")
    assert a == demonstration_seed(POSTURE.copy(), "cube:0.05")
    assert a == demonstration_seed(np.asfortranarray(POSTURE), "cube:0.05")
    assert a == demonstration_seed(POSTURE.tolist(), "cube:0.05")
    assert 0 <= a < 2**31


def test_anything_different_gives_another_seed():
    a = demonstration_seed(POSTURE, "cube:0.05")
    moved = POSTURE.copy()
    moved[2, 0] += 1e-9
    assert demonstration_seed(moved, "cube:0.05") != a
    assert demonstration_seed(POSTURE, "cube:0.04") != a
    assert demonstration_seed(POSTURE, None) != a
    assert demonstration_seed(POSTURE, "cube:0.05", base=1) != a
    assert demonstration_seed(POSTURE, "cube:0.05", purpose="grasp") != a
