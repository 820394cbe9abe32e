"""Affinity between postures: Eq. 4 (Euclidean distance) on normalised units.

Degrees and newtons are divided by ANGLE_UNIT_DEG and FORCE_UNIT_N before the distance so that
a glove's natural variation weighs about the same in both columns: one unit is roughly what a
careful repeat of the same grasp varies by per finger (a few degrees; a few tenths of a newton,
scaled up to one newton because fingertip forces span a smaller range than angles).
Smaller is closer: affinity 0 is identity. Shared by the evaluator (selection, appendix lines
16-20) and the memory store (recall, appendix line 6), which must agree.
"""

from __future__ import annotations

import numpy as np

ANGLE_UNIT_DEG = 10.0
FORCE_UNIT_N = 1.0
UNITS = np.array([ANGLE_UNIT_DEG, FORCE_UNIT_N])


def normalise(postures: np.ndarray) -> np.ndarray:
    """Postures (..., 5, 2) in degrees and newtons to unitless (..., 5, 2)."""
    return np.asarray(postures, dtype=np.float64) / UNITS


def affinity(antibodies: np.ndarray, antigen: np.ndarray) -> np.ndarray:
    """Eq. 4 between each posture in `antibodies` (..., 5, 2) and `antigen` (5, 2)."""
    diff = normalise(antibodies) - normalise(antigen)
    return np.sqrt(np.sum(diff * diff, axis=(-2, -1)))


def pairwise_affinity(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Eq. 4 between every posture of a (N, 5, 2) and of b (M, 5, 2): (N, M)."""
    fa = normalise(a).reshape(len(a), -1)
    fb = normalise(b).reshape(len(b), -1)
    d2 = (fa * fa).sum(1)[:, None] + (fb * fb).sum(1)[None, :] - 2 * fa @ fb.T
    return np.sqrt(np.maximum(d2, 0.0))
