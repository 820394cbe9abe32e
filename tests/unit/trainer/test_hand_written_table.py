"""The hand-written table: the comparison the learnt tables must beat (issue 16), in the same
state and action space and through the same controller."""

from __future__ import annotations

import numpy as np
import pytest

from services.trainer.config import GraspConfig
from services.trainer.execute import execute
from services.trainer.handmodel import HandModel
from services.trainer.policy import ACTION_NAMES, GraspPolicy
from services.trainer.training import hand_written_policy

STIFF = HandModel([35, 45, 48, 47, 44], [0.3, 0.25, 0.22, 0.25, 0.2], 0.05, 0.5, 0.05, seed=1)
GOAL = np.array([[40, 3.0], [55, 2.0], [58, 2.5], [50, 1.5], [30, 0.0]])  # little finger free


def _move(policy: GraspPolicy, finger: int, flex_bin: int, force_bin: int, touched: int) -> str:
    n_tb = policy.config.n_force_bins
    s = (flex_bin * n_tb + force_bin) * 2 + touched
    return ACTION_NAMES[int(np.argmax(policy.q[finger, s]))]


def test_force_goal_fingers_close_under_the_band_and_open_over_it():
    policy = hand_written_policy(GOAL, STIFF)
    assert policy.algorithm == "table" and policy.spec.contact.tolist()[:4] == [True] * 4
    assert _move(policy, 1, 0, 0, 0) == "close_big"  # free, far short of the object
    assert _move(policy, 1, 6, 0, 0) == "close_fine"  # free, where the object should be
    assert _move(policy, 1, 5, 1, 1) == "close_mid"  # touching, far under the goal force
    assert _move(policy, 1, 5, 4, 1) == "close_fine"  # just under the band
    assert _move(policy, 1, 5, 6, 1) == "open_fine"  # just over
    assert _move(policy, 1, 5, 9, 1) == "open_big"  # near damage


def test_angle_goal_fingers_close_short_of_the_flex_and_open_past_it():
    policy = hand_written_policy(GOAL, STIFF)
    assert not policy.spec.contact[4]
    assert _move(policy, 4, 0, 0, 0) == "close_big"
    assert _move(policy, 4, 4, 0, 0) == "close_fine"
    assert _move(policy, 4, 7, 0, 0) == "open_mid"
    assert _move(policy, 4, 2, 3, 1) == "open_fine"  # touching with an angle goal: back off


def test_the_table_drives_model_hands_to_the_goal_through_the_one_controller():
    policy = hand_written_policy(GOAL, STIFF)
    rng = np.random.default_rng(3)
    runs = [execute(policy, STIFF.perturbed(rng, contact_jitter_deg=5.0, stiffness_jitter=0.3),
                    start_cmd=rng.uniform(0.0, 25.0, 5)) for _ in range(50)]
    assert np.mean([r.reached for r in runs]) >= 0.9
    assert not any(r.crossed_damage for r in runs)
    back = GraspPolicy.from_message(policy.to_message())  # it travels like a learnt policy
    np.testing.assert_array_equal(back.q, policy.q)


def test_the_table_is_written_for_the_default_bins():
    cfg = GraspConfig(force_edges_n=(-1.0, 1.0))
    with pytest.raises(ValueError, match="written for 10 flex and 10 force bins"):
        hand_written_policy(GOAL, STIFF, cfg)
