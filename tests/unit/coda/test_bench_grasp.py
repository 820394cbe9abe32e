"""The grasp benchmark judges CODA's executions as it judges the direct command's: by the trial,
which ends with the lift and shakes, not by what happens once the hand opens."""

from __future__ import annotations

import numpy as np

from coda.bench_grasp import EXEC_BASE_SEED, JITTER_M, _grasp_with
from services.hand.sim import HandSim
from services.trainer.config import GraspConfig
from services.trainer.grip import GRIP_ACTIONS, GripTable, n_grip_states

# The dev sponge (5 N) and an antibody the evaluator found for person 3 at a 12-trial budget:
# its thumb presses about 4.4 N. At the second execution placement the lift holds it
# unbroken, and opening the hand afterwards lets it press a finger past 5 N.
SPONGE = "sponge"
ANTIBODY = np.array([[54.79, 2.87], [51.27, 0.65], [40.73, 1.08], [38.68, 1.15], [59.22, 0.49]])


def test_a_crush_after_the_hand_opens_is_not_the_grasp_s():
    cfg = GraspConfig()
    hold = GripTable(np.zeros((n_grip_states(cfg.grip), len(GRIP_ACTIONS))), ANTIBODY, cfg)
    with HandSim() as sim:
        row = _grasp_with(hold, sim, SPONGE, 2)
        assert sim.broken, "the setup no longer crushes the sponge as the hand opens"
        trial = sim.trial(SPONGE, ANTIBODY, EXEC_BASE_SEED + 1, JITTER_M)
    # placement 0 is crushed in the lift, placement 1 only after it (so not counted), as
    # the direct command's trial at that placement does not count it either
    assert row["broken"] == 0.5 and row["failures"].get("broken") == 1, row
    assert not trial.broken
