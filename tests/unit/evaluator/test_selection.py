"""Selection (appendix lines 16-24): affinity filter, ranking, suppression, trials, generations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.cloner.cloning import CloneConfig, clone, expand
from services.evaluator.selection import (
    SELECTION_RULES,
    AffinityGrowth,
    ClosureDrift,
    Confirmation,
    Repertoire,
    SelectionConfig,
    StopWhenAllPass,
    SuppressionGrowth,
    best_pair_index,
    closure_drift,
    filter_by_affinity,
    rank,
    select,
    sensed_postures,
    sensed_reward,
    suppress,
    switch_rules,
)
from shared.affinity import ANGLE_UNIT_DEG, FORCE_UNIT_N, affinity, pairwise_affinity
from shared.reward import RewardConfig, damaged, reward

CONTACT_DEG = 35.0
# The raw demonstration fails: every finger stops 10 deg short of contact.
ANTIGEN = np.array([[30.0, 2.5], [25.0, 1.5], [25.0, 1.5], [25.0, 1.5], [25.0, 1.5]])


class FakeHand:
    """Synthetic grasp trial: success iff every finger reaches contact and nothing is crushed."""

    def __init__(self) -> None:
        self.calls: list[int] = []

    def __call__(self, postures: np.ndarray) -> list[dict]:
        self.calls.append(len(postures))
        reach = (postures[:, :, 0] >= CONTACT_DEG).all(axis=1)
        crush = damaged(postures)
        return [
            {"success": bool(r and not c), "damage": bool(c), "lifted": bool(r)}
            for r, c in zip(reach, crush, strict=True)
        ]


def test_filter_keeps_exactly_the_antibodies_within_the_threshold():
    batch = np.repeat(ANTIGEN[None], 5, axis=0)
    batch[1, 2, 0] += 1.0 * ANGLE_UNIT_DEG  # affinity 1
    batch[2, 3, 0] += 2.0 * ANGLE_UNIT_DEG  # affinity 2, on the threshold
    batch[3, 0, 1] += 2.5 * FORCE_UNIT_N  # affinity 2.5
    batch[4, 1, 0] += 3.0 * ANGLE_UNIT_DEG  # affinity 3
    kept, aff, mask = filter_by_affinity(batch, ANTIGEN, 2.0)
    np.testing.assert_array_equal(mask, [True, True, True, False, False])
    np.testing.assert_allclose(aff, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(kept, batch[:3])


def test_rank_orders_by_reward_then_affinity():
    base = ANTIGEN.copy()
    closer = base.copy()
    closer[:, 0] += 10.0  # more closure: more reward
    crushing = closer.copy()
    crushing[1, 1] = 8.0  # past the index threshold
    same_reward_far = base.copy()
    same_reward_far[0, 1] = 2.6  # within the band: same reward, slightly farther
    batch = np.stack([base, closer, crushing, same_reward_far])
    order = rank(batch, ANTIGEN, ANTIGEN, RewardConfig())
    assert list(order) == [1, 0, 3, 2]


def test_suppress_drops_near_duplicates_greedily():
    a = ANTIGEN
    b = ANTIGEN + np.array([0.0, 3.0])
    batch = np.stack([a, a + 0.01, b, b - 0.01, a + np.array([5.0, 0.0])])
    assert list(suppress(batch, 0.5)) == [0, 2, 4]
    assert list(suppress(batch, 0.5, limit=2)) == [0, 2]
    assert list(suppress(batch, 0.0)) == [0, 1, 2, 3, 4]
    assert list(suppress(batch, 0.5, taken=b[None])) == [0, 4]


def test_best_pair_prefers_passing_antibodies():
    r = np.array([0.9, 0.8, 0.7, 0.6])
    assert best_pair_index(r, [False, True, True, True], [False, True, False, False]) == 2
    assert best_pair_index(r, [False] * 4, [False] * 4) == 0
    assert best_pair_index(np.empty(0), [], []) == -1


def test_repertoire_success_rate_and_best():
    antibodies = np.repeat(ANTIGEN[None], 4, axis=0) + np.arange(4)[:, None, None]
    rep = Repertoire(
        antigen=ANTIGEN,
        antibodies=antibodies,
        affinity=np.arange(4.0),
        expected_reward=np.array([0.9, 0.8, 0.7, 0.6]),
        trial_success=np.array([True, True, False, True]),
        trial_damage=np.array([True, False, False, False]),
    )
    assert rep.success_rate == pytest.approx(0.5)
    assert rep.best_index == 1
    np.testing.assert_array_equal(rep.best, antibodies[1])
    assert rep.best_reward == pytest.approx(0.8) and rep.best_affinity == 1.0
    assert rep.trial_results == [{}, {}, {}, {}]
    empty = Repertoire(ANTIGEN, np.empty((0, 5, 2)), [], [], [], [])
    assert empty.success_rate == 0.0 and empty.best is None
    with pytest.raises(ValueError, match="affinity"):
        Repertoire(ANTIGEN, antibodies, [0.0], [0.0] * 4, [True] * 4, [False] * 4)


def test_selection_finds_passing_postures_from_a_failing_demonstration():
    hand = FakeHand()
    assert not hand(ANTIGEN[None])[0]["success"]
    hand.calls.clear()
    cfg = SelectionConfig(top_k=16, max_generations=12, trial_budget=160, patience=5)
    rng = np.random.default_rng(0)
    first = clone(ANTIGEN, CloneConfig(), rng)
    rep = select(ANTIGEN, first, hand, cfg, RewardConfig(), rng)

    assert rep.trials_used == sum(hand.calls) <= cfg.trial_budget
    assert all(k <= cfg.top_k for k in hand.calls)
    assert rep.generations == len(rep.history) <= cfg.max_generations
    # one call per generation, then one per confirmation round (the best is among them)
    generation_calls = hand.calls[: rep.generations]
    assert generation_calls == [h["trialled"] for h in rep.history]
    assert sum(hand.calls[rep.generations :]) >= rep.confirm_trials.sum() > 0
    assert 0 < len(hand.calls) - rep.generations <= len(cfg.confirmation.rounds)
    assert len(rep) == cfg.m
    assert rep.passed.any() and rep.success_rate > 0
    assert rep.passed[rep.best_index]
    assert rep.confirm_passed[rep.best_index] == rep.confirm_trials[rep.best_index] > 0
    assert np.all(rep.best[:, 0] >= CONTACT_DEG)
    assert rep.trial_results[rep.best_index]["success"]
    np.testing.assert_array_equal(rep.trial_success, [r["success"] for r in rep.trial_results])
    # within the threshold the run reached (it grows while nothing has passed)
    reached = max(h["affinity_threshold"] for h in rep.history)
    assert reached >= cfg.affinity_threshold
    assert np.all(affinity(rep.antibodies, ANTIGEN) <= reached + 1e-12)
    np.testing.assert_allclose(rep.affinity, affinity(rep.antibodies, ANTIGEN))
    # the fake hand senses nothing: the ranking is the expected reward's
    assert np.all(np.isnan(rep.sensed_reward))
    scores = rep.expected_reward - cfg.affinity_weight * rep.affinity
    assert np.all(np.diff(scores) <= 1e-12)
    assert rep.history[-1]["repertoire_success_rate"] == pytest.approx(rep.success_rate)


def test_a_trial_that_broke_the_object_never_passes():
    class CrushingHand(FakeHand):
        """Reports success as a hand that cannot sense a break would, and the break apart."""

        def __call__(self, postures):
            held = super().__call__(postures)
            return [r | {"success": r["lifted"], "broken": True} for r in held]

    easy = ANTIGEN.copy()
    easy[:, 0] = 60.0
    rng = np.random.default_rng(1)
    rep = select(easy, clone(easy, CloneConfig(n=200), rng), CrushingHand(), SelectionConfig(),
                 rng=rng)
    assert len(rep) and not rep.trial_success.any() and not rep.confirm_passed.any()
    rng = np.random.default_rng(1)
    whole = select(easy, clone(easy, CloneConfig(n=200), rng), FakeHand(), SelectionConfig(),
                   rng=rng)
    assert whole.trial_success.any()  # the same grasps pass when nothing breaks


def test_selection_respects_a_small_budget():
    hand = FakeHand()
    cfg = SelectionConfig(
        top_k=8, trial_budget=20, max_generations=10, patience=10,
        confirmation=Confirmation(enabled=False),
    )
    rng = np.random.default_rng(1)
    rep = select(ANTIGEN, clone(ANTIGEN, CloneConfig(n=200), rng), hand, cfg, rng=rng)
    assert hand.calls == [8, 8, 4]
    assert rep.trials_used == 20


def test_confirmation_is_reserved_out_of_the_budget():
    hand = FakeHand()
    easy = ANTIGEN.copy()
    easy[:, 0] = 60.0
    cfg = SelectionConfig(
        top_k=8, trial_budget=20, max_generations=10, patience=10,
        confirmation=Confirmation(rounds=((2, 2),)),
    )
    rng = np.random.default_rng(1)
    rep = select(easy, clone(easy, CloneConfig(n=200), rng), hand, cfg, rng=rng)
    # once something passed, 2 x 2 trials are kept back for the confirmation
    assert hand.calls == [8, 8, 4]
    assert rep.trials_used == 20 and rep.generations == 2
    confirmed = [r.get("confirm_trials", 0) for r in rep.trial_results]
    assert rep.confirm_trials[rep.best_index] == 2 and sum(confirmed) <= 4


def test_selection_can_stop_at_once_when_every_repertoire_antibody_passes():
    hand = FakeHand()
    easy = ANTIGEN.copy()
    easy[:, 0] = 60.0
    rng = np.random.default_rng(2)
    cfg = SelectionConfig(stop_when_all_pass=StopWhenAllPass(enabled=True))
    rep = select(easy, clone(easy, CloneConfig(n=300), rng), hand, cfg, rng=rng)
    assert rep.generations == 1 and rep.success_rate == 1.0
    assert rep.trials_used == cfg.top_k + rep.confirm_trials.sum() <= cfg.trial_budget


def test_selection_gives_up_after_patience_generations_without_progress():
    def never(postures):
        return [{"success": False, "damage": False}] * len(postures)

    cfg = SelectionConfig(patience=2, max_generations=10, trial_budget=1000)
    rng = np.random.default_rng(3)
    rep = select(ANTIGEN, clone(ANTIGEN, CloneConfig(n=200), rng), never, cfg, rng=rng)
    assert rep.generations == 3
    assert rep.success_rate == 0.0
    assert rep.best_index == int(np.argmax(rep.expected_reward))


def test_selection_is_seeded():
    def run():
        rng = np.random.default_rng(5)
        cfg = SelectionConfig(max_generations=4, trial_budget=64)
        return select(ANTIGEN, clone(ANTIGEN, CloneConfig(n=200), rng), FakeHand(), cfg, rng=rng)

    a, b = run(), run()
    np.testing.assert_array_equal(a.antibodies, b.antibodies)
    assert a.best_index == b.best_index and a.trials_used == b.trials_used


def test_custom_mutate_fn_is_used_for_later_generations():
    seen = []

    def mutate_fn(parents, fitness, rng):
        seen.append((parents.shape, fitness.shape))
        return clone(parents[0], CloneConfig(n=50), rng)

    cfg = SelectionConfig(max_generations=3, patience=5, n_parents=3)
    rng = np.random.default_rng(4)
    select(
        ANTIGEN,
        clone(ANTIGEN, CloneConfig(n=100), rng),
        FakeHand(),
        cfg,
        rng=rng,
        mutate_fn=mutate_fn,
    )
    assert seen and all(p[0] <= 3 and p[1:] == (5, 2) and f == (p[0],) for p, f in seen)


def test_short_or_malformed_trial_results_are_errors():
    rng = np.random.default_rng(0)
    batch = clone(ANTIGEN, CloneConfig(n=100), rng)
    with pytest.raises(RuntimeError, match="returned 1 results for"):
        select(ANTIGEN, batch, lambda p: [{"success": True, "damage": False}], rng=rng)
    with pytest.raises(ValueError, match="'damage'"):
        select(ANTIGEN, batch, lambda p: [{"success": True}] * len(p), rng=rng)


def test_nothing_within_the_threshold_gives_an_empty_repertoire():
    far = np.repeat(ANTIGEN[None], 10, axis=0)
    far[:, :, 0] += 60.0
    hand = FakeHand()
    rep = select(
        ANTIGEN, far, hand, SelectionConfig(max_generations=1), rng=np.random.default_rng(0)
    )
    assert len(rep) == 0 and rep.best is None and hand.calls == []


class FarHand(FakeHand):
    """Success iff the thumb is closed past 60 deg: far from ANTIGEN's 30 (a glove that reads
    the thumb low), beyond a tight affinity threshold; senses nothing."""

    def __call__(self, postures: np.ndarray) -> list[dict]:
        self.calls.append(len(postures))
        return [{"success": bool(p[0, 0] >= 60.0), "damage": False} for p in postures]


def test_when_nothing_near_the_demonstration_holds_the_threshold_grows():
    def run(growth: float | None):  # None: the rule off
        cfg = SelectionConfig(affinity_threshold=2.0, patience=4, affinity_growth=AffinityGrowth(
            enabled=growth is not None, factor=growth or 1.5))
        batch = clone(ANTIGEN, CloneConfig(n=200), np.random.default_rng(0))
        return select(ANTIGEN, batch, FarHand(), cfg, rng=np.random.default_rng(0))

    fixed, grown = run(None), run(1.8)
    assert fixed.success_rate == 0.0 and fixed.best_affinity <= 2.0
    assert [h["affinity_threshold"] for h in fixed.history] == [2.0] * fixed.generations
    assert grown.success_rate > 0 and grown.best_affinity > 2.0
    thresholds = [h["affinity_threshold"] for h in grown.history]
    assert thresholds[:2] == [2.0, 3.6]  # grown after the generation that held nothing ...
    first = next(i for i, h in enumerate(grown.history) if h["passed"])
    assert len(set(thresholds[first:])) == 1  # ... and no further once something held
    assert run(1.0).history == fixed.history  # a factor of 1 grows nothing either
    with pytest.raises(ValueError, match="affinity_growth.factor"):
        AffinityGrowth(factor=0.5)


class SensingHand(FakeHand):
    """A fake hand that also senses: a finger stops at CONTACT_DEG and presses 0.1 N per degree
    commanded past it (capped at its force limit); short of contact it reads its command and
    no force. Success iff every finger presses at least 0.5 N and nothing is crushed."""

    def __call__(self, postures: np.ndarray) -> list[dict]:
        self.calls.append(len(postures))
        out = []
        for p in postures:
            past = p[:, 0] - CONTACT_DEG
            fsr = np.where(past > 0, np.minimum(0.1 * past, np.maximum(p[:, 1], 0.1)), 0.0)
            flex = np.minimum(p[:, 0], CONTACT_DEG)
            crush = bool(damaged(p))
            ok = bool(np.all(fsr >= 0.5)) and not crush
            out.append({"success": ok, "damage": crush, "flex_deg": flex, "fsr_n": fsr})
        return out


def test_sensed_postures_read_flex_and_force_and_mark_the_unsensed():
    results = [
        {"flex_deg": [1, 2, 3, 4, 5], "fsr_n": [0.1, 0.2, 0.3, 0.4, 0.5]},
        {"success": True},
        {"flex_deg": [1, 2, 3], "fsr_n": [0, 0, 0]},
        {"flex_deg": [1, 2, 3, 4, float("nan")], "fsr_n": [0] * 5},
    ]
    sensed = sensed_postures(results)
    np.testing.assert_array_equal(sensed[0, :, 0], [1, 2, 3, 4, 5])
    np.testing.assert_allclose(sensed[0, :, 1], [0.1, 0.2, 0.3, 0.4, 0.5])
    assert np.all(np.isnan(sensed[1:]))


def test_sensed_reward_is_the_task_reward_of_what_was_measured_less_damage():
    measured = np.stack([ANTIGEN, ANTIGEN * [1.0, 0.0], np.full((5, 2), np.nan)])
    r = sensed_reward(measured, [False, True, False], ANTIGEN, RewardConfig())
    assert r[0] == pytest.approx(reward(ANTIGEN, ANTIGEN))
    no_force = reward(ANTIGEN * [1.0, 0.0], ANTIGEN)
    assert r[1] == pytest.approx(no_force - RewardConfig().damage_penalty)
    assert np.isnan(r[2])


def test_closure_drift_closes_fingers_short_of_the_band_and_opens_those_past_it():
    cfg = RewardConfig()
    lo, hi = cfg.band(ANTIGEN)
    dmg = np.asarray(cfg.damage_force_n)
    sensed = np.zeros((1, 5, 2))
    sensed[0, :, 0] = [30.0, 30.0, 30.0, 30.0, 75.0]
    sensed[0, :, 1] = [0.0, lo[1] / 2, (lo[2] + hi[2]) / 2, (hi[3] + dmg[3]) / 2, 0.0]
    drift = closure_drift(sensed, ANTIGEN, 10.0, cfg)[0]
    np.testing.assert_allclose(drift[:, 0], [10.0, 5.0, 0.0, -5.0, -10.0])
    assert np.all(drift[:, 1] == 0)
    unsensed = closure_drift(np.full((1, 5, 2), np.nan), ANTIGEN, 10.0, cfg)
    assert np.all(unsensed == 0)


def test_a_trial_that_broke_the_object_releases_the_fingers_on_it():
    cfg = RewardConfig()
    lo, _ = cfg.band(ANTIGEN)
    command = np.zeros((2, 5, 2))
    command[:, :, 0] = [50.0, 60.0, 60.0, 60.0, 30.0]
    sensed = np.zeros((2, 5, 2))
    # the thumb and two fingers stopped on the object; the middle one pressed at its command;
    # the little one swung free (no force, at its command)
    sensed[:, :, 0] = [42.0, 40.0, 60.0, 45.0, 29.0]
    sensed[:, :, 1] = [3.0, lo[1] / 2, 1.0, 0.0, 0.0]
    plain = closure_drift(sensed, ANTIGEN, 10.0, cfg)
    drift = closure_drift(sensed, ANTIGEN, 10.0, cfg, np.array([True, False]), command)
    np.testing.assert_allclose(drift[1], plain[1])  # a whole object: the closure drift only
    # the stopped ones back to where they stopped, the thumb a step further; the pressing
    # middle finger does not close; the free little finger keeps its (opening-only) drift
    np.testing.assert_allclose(drift[0, :, 0], [-8.0 - 10.0, -20.0, min(plain[0, 2, 0], 0.0),
                                               -15.0, min(plain[0, 4, 0], 0.0)])
    assert plain[0, 1, 0] > 0 and np.all(drift[0, :, 0] <= 0)  # nothing closes on a crush
    assert np.all(drift[..., 1] == 0)
    # without the commands (release off) a broken trial drifts as any other
    np.testing.assert_allclose(closure_drift(sensed, ANTIGEN, 10.0, cfg, np.array([True, True])),
                               plain)


def test_a_trial_that_let_the_object_fall_squeezes_the_fingers_on_it():
    cfg = RewardConfig()
    lo, hi = cfg.band(ANTIGEN)
    dmg = np.asarray(cfg.damage_force_n)
    sensed = np.zeros((2, 5, 2))
    # thumb in its band, index a little short of it, middle past it, ring and little free
    sensed[:, :, 0] = [40.0, 40.0, 40.0, 20.0, 75.0]
    sensed[:, :, 1] = [(lo[0] + hi[0]) / 2, lo[1] * 0.9, (hi[2] + dmg[2]) / 2, 0.0, 0.0]
    plain = closure_drift(sensed, ANTIGEN, 10.0, cfg)
    drift = closure_drift(sensed, ANTIGEN, 10.0, cfg, dropped=np.array([True, False]))
    np.testing.assert_allclose(drift[1], plain[1])  # a trial that held: the closure drift only
    # on the object: the full step, unless it pressed past its band (it still opens); a free
    # finger keeps its drift (the ring closes short of contact, the little one closed on air)
    np.testing.assert_allclose(drift[0, :, 0], [10.0, 10.0, plain[0, 2, 0], 10.0, -10.0])
    assert plain[0, 0, 0] == 0 and 0 < plain[0, 1, 0] < 10 and plain[0, 2, 0] < 0
    assert np.all(drift[..., 1] == 0)
    # short_only: the thumb pressed more than the person (in its band, above the demonstrated
    # force) and stays; the index pressed less and still closes by the full step
    sensed[:, 0, 1] = ANTIGEN[0, 1] * 1.1
    short = closure_drift(sensed, ANTIGEN, 10.0, cfg, dropped=np.array([True, False]),
                          short_only=True)
    np.testing.assert_allclose(short[0, :2, 0], [0.0, 10.0])


def _passes_off_and_on(antigen, hand, rule: str) -> dict[bool, bool]:
    """Whether any trial passed, with the selection rule `rule` off and on, from clones close
    to the demonstration (none of them far enough to escape what the hand does near it)."""
    outcomes = {}
    for on in (False, True):
        rng = np.random.default_rng(3)
        near = CloneConfig(n=200, angle_sigma_deg=2.0, p_substring=0.0, p_substitution=0.0)
        cfg = switch_rules(SelectionConfig(), [rule], enabled=on)
        rep = select(antigen, clone(antigen, near, rng), hand, cfg, rng=rng,
                     mutate_fn=lambda parents, fitness, r: expand(parents, near, r, fitness))
        outcomes[on] = bool(rep.trial_success.any())
    return outcomes


class SlippingSensingHand:
    """Holds the object only with every finger commanded to 66 deg or more: a finger presses
    0.05 N per degree past contact (35 deg), and below that the object slides out."""

    def __call__(self, postures):
        out = []
        for p in postures:
            past = np.maximum(p[:, 0] - CONTACT_DEG, 0.0)
            out.append({"success": bool(np.all(p[:, 0] >= 66.0)), "damage": False,
                        "flex_deg": np.minimum(p[:, 0], CONTACT_DEG).tolist(),
                        "fsr_n": (0.05 * past).tolist()})
        return out


def test_the_squeeze_finds_a_grasp_that_holds_where_the_search_did_not():
    # a demonstration whose forces the robot already presses at 55-60 deg: in its band, so
    # the closure drift alone stays where the object slides out
    band = ANTIGEN.copy()
    band[:, 0] = 58.0
    band[:, 1] = 0.05 * (58.0 - CONTACT_DEG)
    assert _passes_off_and_on(band, SlippingSensingHand(), "squeeze_on_drop") == {
        False: False, True: True}


class CrushingSensingHand:
    """Crushes the object when the thumb is commanded past 40 deg: the fingers then press it
    against the thumb (sensed force 3 N, thumb stopped at 40 deg); below that it holds."""

    def __call__(self, postures):
        out = []
        for p in postures:
            flex = np.minimum(p[:, 0], 40.0)
            crush = p[0, 0] > 40.0
            out.append({"success": not crush, "damage": False, "broken": bool(crush),
                        "flex_deg": flex.tolist(), "fsr_n": [3.0 if crush else 1.0] * 5})
        return out


def test_the_release_finds_a_grasp_that_does_not_crush_where_the_search_did_not():
    crushing = ANTIGEN.copy()
    crushing[:, 0] = [60.0, 60.0, 60.0, 60.0, 60.0]
    assert _passes_off_and_on(crushing, CrushingSensingHand(), "release_on_break") == {
        False: False, True: True}


def test_sensing_ranks_the_repertoire_and_drives_closure():
    hand = SensingHand()
    cfg = SelectionConfig(top_k=8, trial_budget=40, max_generations=6, patience=6)
    rng = np.random.default_rng(7)
    first = clone(ANTIGEN, CloneConfig(n=300), rng)
    rep = select(ANTIGEN, first, hand, cfg, RewardConfig(), rng)
    assert rep.passed.any() and rep.passed[rep.best_index]
    assert np.all(np.isfinite(rep.sensed_reward))
    # the repertoire is ordered by what the hand measured, not by what was expected
    scores = rep.sensed_reward - cfg.affinity_weight * rep.affinity
    assert np.all(np.diff(scores) <= 1e-12)
    assert [r["sensed_reward"] for r in rep.trial_results] == pytest.approx(rep.sensed_reward)
    # the first generation never touched (every finger short of contact); later ones closed in
    assert rep.history[0]["passed"] == 0 and rep.history[-1]["passed"] > 0
    assert np.all(rep.best[:, 0] > CONTACT_DEG)


def test_without_sensing_feedback_no_posture_reaches_contact():
    hand = SensingHand()
    cfg = SelectionConfig(
        top_k=8, trial_budget=40, max_generations=6, patience=6,
        closure_drift=ClosureDrift(enabled=False),
    )
    rng = np.random.default_rng(7)
    rep = select(ANTIGEN, clone(ANTIGEN, CloneConfig(n=300), rng), hand, cfg, RewardConfig(), rng)
    with_drift = select(
        ANTIGEN,
        clone(ANTIGEN, CloneConfig(n=300), np.random.default_rng(7)),
        SensingHand(),
        SelectionConfig(top_k=8, trial_budget=40, max_generations=6, patience=6),
        RewardConfig(),
        np.random.default_rng(7),
    )
    assert with_drift.passed.sum() > rep.passed.sum()


class FlakyHand(FakeHand):
    """Postures whose middle finger's force limit is past FLAKY_N pass only the first time they
    are tried (the band around the demonstrated 1.5 N makes the reward indifferent to it)."""

    FLAKY_N = 1.5

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[tuple] = set()

    def __call__(self, postures: np.ndarray) -> list[dict]:
        results = super().__call__(postures)
        for p, res in zip(postures, results):
            key = tuple(np.round(p, 9).ravel())
            if p[2, 1] > self.FLAKY_N and key in self.seen:
                res["success"] = False
            self.seen.add(key)
        return results


def test_confirmation_picks_a_best_that_holds_on_more_placements():
    easy = ANTIGEN.copy()
    easy[:, 0] = 44.0
    cfg = SelectionConfig(top_k=12, trial_budget=40, max_generations=2, robust_radius=0.0)
    rng = np.random.default_rng(11)
    batch = clone(easy, CloneConfig(n=300), rng)
    rep = select(easy, batch, FlakyHand(), cfg, RewardConfig(), rng)
    flaky = rep.antibodies[:, 2, 1] > FlakyHand.FLAKY_N
    # the first trial cannot tell them apart: flaky and reliable ones both passed it
    assert (flaky & rep.passed).any() and (~flaky & rep.passed).any()
    assert not flaky[rep.best_index]
    assert rep.confirm_passed[rep.best_index] == rep.confirm_trials[rep.best_index] > 0
    assert np.all(rep.confirm_passed[flaky] == 0)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"affinity_threshold": -1.0}, "affinity_threshold"),
        ({"sensed_weight": 1.5}, "sensed_weight"),
        ({"robust_radius": -0.5}, "robust_radius"),
        ({"min_gain": float("inf")}, "min_gain"),
        ({"top_k": 0}, "top_k"),
        ({"trial_budget": 1.5}, "trial_budget"),
        ({"patience": 0}, "patience"),
        ({"suppression_radius": float("nan")}, "suppression_radius"),
        ({"repertoire_size": 0}, "repertoire_size"),
        ({"seed": -1}, "seed"),
    ],
)
def test_config_rejects_bad_values(kwargs, word):
    with pytest.raises(ValueError, match=word):
        SelectionConfig(**kwargs)


@pytest.mark.parametrize(
    "group, kwargs, word",
    [
        (ClosureDrift, {"step_deg": -1.0}, "closure_drift.step_deg"),
        (ClosureDrift, {"levels": ()}, "closure_drift.levels"),
        (ClosureDrift, {"levels": (0.0, -1.0)}, "closure_drift.levels"),
        (Confirmation, {"rounds": ((2,),)}, "confirmation.rounds"),
        (Confirmation, {"rounds": ((0, 1),)}, "confirmation.rounds"),
        (AffinityGrowth, {"factor": float("inf")}, "affinity_growth.factor"),
    ],
)
def test_a_rule_group_rejects_bad_values(group, kwargs, word):
    with pytest.raises(ValueError, match=word):
        group(**kwargs)


def test_a_rule_is_its_group_not_a_bare_value():
    """The flat settings of before the groups (release_on_break=False) are refused by name,
    not taken as a truthy object that leaves the rule on."""
    with pytest.raises(ValueError, match="selection.release_on_break must be a ReleaseOnBreak"):
        SelectionConfig(release_on_break=False)


def test_switching_rules_off_and_on_by_name():
    cfg = switch_rules(SelectionConfig(), ["release-on-break", "affinity_growth"])
    assert not cfg.release_on_break.enabled and cfg.affinity_growth.applied == 1.0
    assert cfg.affinity_growth.factor == 1.5  # its other fields are kept
    on = switch_rules(cfg, ["suppression_growth", "squeeze_on_drop"], enabled=True)
    assert on.suppression_growth.applied == 2.0 and on.squeeze_on_drop.enabled
    groups = [f.name for f in dataclasses.fields(SelectionConfig)
              if dataclasses.is_dataclass(getattr(SelectionConfig(), f.name))]
    assert groups == list(SELECTION_RULES)  # every group can be switched by name
    with pytest.raises(ValueError, match="unknown evaluator rule group 'relese'.*release_on_break"):
        switch_rules(cfg, ["relese"])


def test_default_budget_fits_the_primary_response():
    cfg = SelectionConfig()
    reserve = sum(k * n for k, n in cfg.confirmation.rounds)
    assert cfg.trial_budget <= 48 and reserve < cfg.trial_budget


class _Recording(FarHand):
    """FarHand that keeps every posture it was sent, in order."""

    def __init__(self):
        super().__init__()
        self.sent: list[np.ndarray] = []

    def __call__(self, postures: np.ndarray) -> list[dict]:
        self.sent.append(np.array(postures))
        return super().__call__(postures)


def test_when_nothing_holds_the_next_trials_keep_further_from_every_failed_one():
    def run(growth: float | None):  # None: the rule off, as by default
        hand = _Recording()
        cfg = SelectionConfig(affinity_threshold=2.0, affinity_growth=AffinityGrowth(factor=1.8),
                              patience=4, confirmation=Confirmation(enabled=False),
                              suppression_growth=SuppressionGrowth(enabled=growth is not None,
                                                                   factor=growth or 2.0))
        batch = clone(ANTIGEN, CloneConfig(n=200), np.random.default_rng(0))
        return select(ANTIGEN, batch, hand, cfg, rng=np.random.default_rng(0)), hand.sent

    (fixed, _), (grown, sent) = run(None), run(2.0)
    assert [h["suppression_radius"] for h in fixed.history] == [0.5] * fixed.generations
    radii = [h["suppression_radius"] for h in grown.history]
    assert radii[:2] == [0.5, 1.0]  # grown after the generation that held nothing ...
    first = next(i for i, h in enumerate(grown.history) if h["passed"])
    assert len(set(radii[first:])) == 1  # ... and no further once something held
    failed = sent[0]  # generation 1 held nothing: generation 2 keeps 1.0 from all of it
    assert pairwise_affinity(sent[1], failed).min() > 1.0
    with pytest.raises(ValueError, match="suppression_growth.factor"):
        SuppressionGrowth(factor=0.9)


class _Crushing(FarHand):
    """FarHand whose grasps that fail crush the object (as a fragile one under a hard grip)."""

    def __call__(self, postures: np.ndarray) -> list[dict]:
        return [r | {"broken": not r["success"]} for r in super().__call__(postures)]


def test_a_crush_keeps_the_radius_so_the_release_can_correct_it_nearby():
    cfg = SelectionConfig(affinity_threshold=2.0, affinity_growth=AffinityGrowth(factor=1.8),
                          patience=4, suppression_growth=SuppressionGrowth(enabled=True),
                          confirmation=Confirmation(enabled=False))
    batch = clone(ANTIGEN, CloneConfig(n=200), np.random.default_rng(0))
    rep = select(ANTIGEN, batch, _Crushing(), cfg, rng=np.random.default_rng(0))
    assert [h["suppression_radius"] for h in rep.history] == [0.5] * rep.generations
    assert [h["affinity_threshold"] for h in rep.history][:2] == [2.0, 3.6]  # this still grows


class _CrushingLater(FarHand):
    """FarHand whose failed grasps crush the object from its second batch on."""

    def __init__(self):
        super().__init__()
        self.batches = 0

    def __call__(self, postures: np.ndarray) -> list[dict]:
        self.batches += 1
        crush = self.batches > 1
        return [r | {"broken": crush and not r["success"]} for r in super().__call__(postures)]


def test_a_crush_after_the_radius_grew_takes_it_back_to_the_start():
    cfg = SelectionConfig(affinity_threshold=2.0, affinity_growth=AffinityGrowth(factor=1.8),
                          patience=4, suppression_growth=SuppressionGrowth(enabled=True),
                          confirmation=Confirmation(enabled=False))
    batch = clone(ANTIGEN, CloneConfig(n=200), np.random.default_rng(0))
    rep = select(ANTIGEN, batch, _CrushingLater(), cfg, rng=np.random.default_rng(0))
    radii = [h["suppression_radius"] for h in rep.history]
    assert radii[:2] == [0.5, 1.0]  # generation 1 failed without a crush: grown
    assert rep.generations >= 3 and radii[2] == 0.5, radii  # generation 2 crushed: back


def test_every_rule_group_has_a_row_in_the_docs():
    """docs/immune.md, *Rule groups*: one table row per group, as `NAME` (default)."""
    import re
    from pathlib import Path

    text = (Path(__file__).parents[3] / "docs" / "immune.md").read_text()
    rows = re.findall(r"^\| `([a-z_]+)` \((on|off)\)", text, re.M)
    defaults = SelectionConfig()
    assert rows == [(n, "on" if getattr(defaults, n).enabled else "off") for n in SELECTION_RULES]
