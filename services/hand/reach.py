"""What the simulated hand can hold at all: a fixed grid of closures commanded on one object.

A method that fails on an object may have missed a grasp the hand has, or the hand may have
none: the InMoov fingers are soft series-elastic servos that press about 2 N each however
high their force limits (docs/hand.md, *Strength*), so a heavy or slippery object of a user's
can be beyond every posture. `coda sim reach` runs this grid so the two can be told apart.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from shared.ranges import N_FINGERS

# Which fingers close with the thumb (the others stay open): the teacher's grasp types.
SHAPES = {"power": (1, 2, 3, 4), "tripod": (1, 2), "pinch": (1,)}
FLEX_DEG = (45.0, 60.0, 75.0, 90.0)
THUMB_DEG = (30.0, 50.0, 70.0, 90.0)
# (finger, thumb) force limits: soft, at the hand's damage thresholds, and none to speak of
LIMITS_N = ((2.0, 4.0), (6.0, 9.0), (20.0, 20.0))


def closures(
    shapes: Sequence[str] = tuple(SHAPES),
    flex_deg: Sequence[float] = FLEX_DEG,
    thumb_deg: Sequence[float] = THUMB_DEG,
    limits_n: Sequence[tuple[float, float]] = LIMITS_N,
) -> list[tuple[str, np.ndarray]]:
    """(shape, (5, 2) posture) for every point of the grid."""
    for shape in shapes:
        if shape not in SHAPES:
            raise ValueError(f"unknown grasp shape {shape!r}; choose from {', '.join(SHAPES)}")
    out = []
    for shape, flex, thumb, (f_n, t_n) in itertools.product(shapes, flex_deg, thumb_deg,
                                                             limits_n):
        posture = np.zeros((N_FINGERS, 2))
        posture[:, 1] = f_n
        posture[0] = (thumb, t_n)
        posture[list(SHAPES[shape]), 0] = flex
        out.append((shape, posture))
    return out


def reach(sim, obj, seeds: int = 2, grid: list[tuple[str, np.ndarray]] | None = None,
          base_seed: int = 10_000) -> dict:
    """Command every closure of `grid` on `seeds` placements (the benchmark's, from
    `base_seed`). Returns the per-closure counts, the share of closures that held cleanly on
    every placement, and the best closure (`best_closure`)."""
    if seeds < 1:
        raise ValueError(f"seeds must be 1 or more, got {seeds}")
    rows = []
    for shape, posture in grid if grid is not None else closures():
        results = [sim.trial(obj, posture, seed=base_seed + s) for s in range(seeds)]
        rows.append({
            "shape": shape,
            "posture": posture.tolist(),
            "held": sum(r.held for r in results),
            "success": sum(r.success for r in results),
            "broken": sum(r.broken for r in results),
            "damage": sum(r.damage for r in results),
        })
    best = best_closure(rows)
    return {
        "object": str(obj),
        "seeds": seeds,
        "closures": len(rows),
        "held_cleanly_everywhere": sum(r["success"] == seeds for r in rows) / len(rows),
        "held_cleanly_somewhere": sum(r["success"] > 0 for r in rows) / len(rows),
        "held_at_all": sum(r["held"] > 0 for r in rows) / len(rows),
        "best": best,
        "rows": rows,
    }


def best_closure(rows: list[dict]) -> dict:
    """Most clean holds; then, where none holds cleanly, the closure that held most (crushing
    or damaging is still nearer a grasp than lifting nothing); then the fewest with damage,
    then with breaks."""
    return max(rows, key=lambda r: (r["success"], r["held"], -r["damage"], -r["broken"]))
