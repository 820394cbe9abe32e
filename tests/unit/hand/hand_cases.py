"""Postures and objects the hand tests share (a uniquely named module, not conftest)."""

from __future__ import annotations

import numpy as np

SHAPES = ("cube:0.05", "hexprism:0.028x0.05", "sphere:0.027", "cylinder:0.025x0.06")
DUCK = "mesh:duck_vhacd.obj@0.035"


def posture(angle: float, force: float) -> np.ndarray:
    """A uniform (5, 2) posture: every finger at `angle` degrees with force limit `force` N."""
    return np.column_stack([np.full(5, float(angle)), np.full(5, float(force))])


OPEN = posture(10, 3)  # fingers well short of the object
SHORT = posture(33, 4)  # 17 deg less flex than FIRM: touches, but too lightly to lift
FIRM = posture(50, 4)  # a firm power grasp, ~25 deg past contact, force-limited
CRUSH = posture(90, 20)  # fully closed, limits at the top of the range
