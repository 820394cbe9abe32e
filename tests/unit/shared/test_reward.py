"""The task reward (chapter section 7): closure, force toward the target, damage, empty closing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.ranges import DAMAGE_FORCE_N
from shared.reward import RewardConfig, damaged, reward

CFG = RewardConfig()
DEMO = np.array([[50.0, 3.0], [45.0, 2.0], [45.0, 2.0], [45.0, 2.0], [45.0, 2.0]])


def posture(angle, force) -> np.ndarray:
    a, f = (np.broadcast_to(np.asarray(v, float), (5,)) for v in (angle, force))
    return np.stack([a, f], -1)


def test_damage_thresholds_default_to_the_shared_ranges():
    np.testing.assert_array_equal(CFG.damage_force_n, DAMAGE_FORCE_N)


def test_reward_rises_as_the_fingers_close_until_closure_saturates():
    angles = np.linspace(0.0, 90.0, 31)
    batch = np.stack([posture(a, DEMO[:, 1]) for a in angles])
    r = reward(batch, DEMO, CFG)
    closing = angles <= CFG.closure_full_deg
    assert np.all(np.diff(r[closing]) > 0)
    # section 7: closing further is not rewarded ("they may not ... completely close the hand")
    np.testing.assert_allclose(r[~closing], r[~closing][0])
    assert r[~closing][0] > r[closing][-1]
    full = RewardConfig(closure_full_deg=90.0)
    assert np.all(np.diff(reward(batch, DEMO, full)) > 0)


def test_reward_rises_as_force_builds_toward_the_demonstration_and_peaks_there():
    forces = np.linspace(0.0, 2.0, 41)  # up to the demonstrated finger force
    batch = np.stack([posture(DEMO[:, 0], np.r_[3.0, [f] * 4]) for f in forces])
    r = reward(batch, DEMO, CFG)
    assert np.all(np.diff(r[: forces.searchsorted(2.0 * 0.75)]) > 0)
    assert r.argmax() >= forces.searchsorted(2.0 * 0.75)
    assert r[-1] == pytest.approx(r.max())


def test_reward_stays_high_until_the_damage_threshold_then_falls_sharply():
    dmg = DAMAGE_FORCE_N[1]
    forces = np.linspace(2.0, dmg, 30)
    batch = np.stack([posture(DEMO[:, 0], np.r_[3.0, [f] * 4]) for f in forces])
    r = reward(batch, DEMO, CFG)
    assert np.all(np.diff(r) <= 1e-12)
    assert r[-1] > r[0] - CFG.force_weight * (1 - CFG.over_target_value) - 1e-9
    over = reward(posture(DEMO[:, 0], np.r_[3.0, [dmg + 0.01] * 4]), DEMO, CFG)
    assert r[-1] - over >= 4 * CFG.damage_penalty


@pytest.mark.parametrize("finger", range(5))
def test_each_finger_is_penalised_past_its_own_threshold(finger):
    d = DAMAGE_FORCE_N[finger]
    at, past = DEMO.copy(), DEMO.copy()
    at[finger, 1], past[finger, 1] = d, d + 0.05
    drop = reward(at, DEMO, CFG) - reward(past, DEMO, CFG)
    assert drop >= CFG.damage_penalty
    assert not damaged(at) and damaged(past)


def test_thumb_threshold_is_separate_from_the_fingers():
    seven = DEMO.copy()
    seven[0, 1] = 7.0  # between the fingers' 6 N and the thumb's 9 N
    assert not damaged(seven)
    index_seven = DEMO.copy()
    index_seven[1, 1] = 7.0
    assert damaged(index_seven)
    assert reward(seven, DEMO) > reward(index_seven, DEMO) + CFG.damage_penalty


@settings(max_examples=60, deadline=None)
@given(
    angles=st.lists(st.floats(0.0, 90.0), min_size=5, max_size=5),
    forces=st.lists(st.floats(0.0, 5.9), min_size=5, max_size=5),
    finger=st.integers(0, 4),
    excess=st.floats(0.001, 10.0),
)
def test_crossing_a_threshold_always_costs_at_least_the_penalty(angles, forces, finger, excess):
    p = posture(angles, forces)
    q = p.copy()
    q[finger, 1] = DAMAGE_FORCE_N[finger] + excess
    r_p, r_q = reward(p, DEMO), reward(q, DEMO)
    gain = (CFG.force_weight + CFG.empty_penalty) / 5  # at most what touching can add
    assert r_q <= r_p - CFG.damage_penalty + gain + 1e-9
    assert r_q <= 1.0 - CFG.damage_penalty + 1e-9


def test_closing_fully_on_nothing_is_penalised():
    open_empty = reward(posture(60.0, 0.0), None)
    fist_empty = reward(posture(90.0, 0.0), None)
    fist_touching = reward(posture(90.0, 2.0), None)
    assert fist_empty < open_empty
    assert fist_touching > open_empty


def test_target_band_follows_the_demonstration_and_stays_below_damage():
    lo, hi = CFG.band(DEMO)
    np.testing.assert_allclose(lo, DEMO[:, 1] * 0.75)
    np.testing.assert_allclose(hi, DEMO[:, 1] * 1.25)
    crushing = DEMO.copy()
    crushing[:, 1] = 15.0
    lo, hi = CFG.band(crushing)
    assert np.all(hi <= CFG.damage_margin * DAMAGE_FORCE_N + 1e-12)
    no_force = DEMO.copy()
    no_force[:, 1] = 0.0
    assert np.all(CFG.band(no_force)[0] == CFG.min_target_n)
    lo, hi = CFG.band(None)
    np.testing.assert_array_equal(lo, CFG.target_low_n)


def test_soft_demonstration_prefers_soft_forces():
    soft = DEMO.copy()
    soft[:, 1] = 1.0
    assert reward(posture(45.0, 1.0), soft) > reward(posture(45.0, 3.0), soft)
    hard = DEMO.copy()
    hard[:, 1] = 4.0
    assert reward(posture(45.0, 4.0), hard) > reward(posture(45.0, 1.0), hard)


def test_best_possible_reward_is_one_with_defaults():
    best = posture(90.0, DEMO[:, 1])
    assert reward(best, DEMO) == pytest.approx(1.0)


def test_batches_of_any_leading_shape():
    rng = np.random.default_rng(0)
    batch = np.stack([rng.uniform(0, 90, (3, 4, 5)), rng.uniform(0, 12, (3, 4, 5))], -1)
    r = reward(batch, DEMO)
    assert r.shape == (3, 4)
    np.testing.assert_allclose(r[1, 2], reward(batch[1, 2], DEMO))
    assert reward(DEMO, DEMO).shape == ()
    assert damaged(batch).shape == (3, 4)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"angle_weight": -1.0}, "angle_weight"),
        ({"target_low_n": 5.0, "target_high_n": 4.0}, "target_low_n"),
        ({"target_high_n": 7.0}, "target_high_n"),
        ({"damage_force_n": (9.0, 6.0)}, "damage_force_n"),
        ({"damage_margin": 1.0}, "damage_margin"),
        ({"empty_angle_deg": 90.0}, "empty_angle_deg"),
        ({"finger_weights": 0.0}, "finger_weights"),
        ({"contact_force_n": float("inf")}, "contact_force_n"),
    ],
)
def test_config_rejects_bad_values(kwargs, word):
    with pytest.raises(ValueError, match=word):
        RewardConfig(**kwargs)


def test_bad_postures_are_rejected():
    with pytest.raises(ValueError, match="shape"):
        reward(np.zeros((4, 5)))
    with pytest.raises(ValueError, match="non-finite"):
        reward(np.full((5, 2), np.nan))
    with pytest.raises(ValueError, match="demonstrated"):
        reward(DEMO, np.zeros(3))
