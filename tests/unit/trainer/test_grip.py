"""Rule `grip`: the grip table's state, moves and reward, its start from the evaluator's trials,
SARSA and Q-learning from episodes on a hand, and the policy message that carries it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.trainer.config import GraspConfig, GripRule
from services.trainer.execute import SimHand, grasp
from services.trainer.grip import (
    GRIP_ACTIONS,
    HOLD,
    LOOSEN,
    THUMB_DOWN,
    THUMB_UP,
    TIGHTEN,
    GripTable,
    _initial_q,
    adjust,
    beats,
    check_returns,
    compare_antibodies,
    episodes_needed,
    grip_state,
    hand_written_grip,
    hand_written_moves,
    keep_baseline,
    learn_grip,
    n_grip_states,
    outcome_reward,
    train_grip,
)
from services.trainer.handmodel import HandModel
from services.trainer.policy import GraspPolicy
from services.trainer.training import hand_written_policy
from shared import schemas
from shared.ranges import DAMAGE_FORCE_N

CFG = GraspConfig()  # the rule is on by default
RULE = CFG.grip
ANTIBODY = np.array([[60.0, 2.0], [60, 1.0], [60, 1.0], [60, 1.0], [60, 1.0]])
SAFE = CFG.safe_fraction * DAMAGE_FORCE_N


def _decode(s: int, rule: GripRule = RULE) -> tuple[int, int, int, int]:
    n_level, n_bal = len(rule.level_edges) + 1, len(rule.balance_edges) + 1
    return s // 2 // n_bal // n_level, (s // 2 // n_bal) % n_level, (s // 2) % n_bal, s % 2


def test_the_grip_state_reads_touches_level_balance_and_slip():
    assert n_grip_states(RULE) == 90
    as_antibody = ANTIBODY[:, 1]
    assert _decode(grip_state(as_antibody, None, ANTIBODY, RULE, 0.3)) == (2, 2, 1, 0)
    light = as_antibody * 0.7  # 70 % of the antibody's force: the second level bin
    assert _decode(grip_state(light, None, ANTIBODY, RULE, 0.3))[1] == 1
    heavy_thumb = as_antibody * np.array([3.0, 1, 1, 1, 1])
    assert _decode(grip_state(heavy_thumb, None, ANTIBODY, RULE, 0.3))[2] == 2
    thumb_off = as_antibody * np.array([0.0, 1, 1, 1, 1])
    assert _decode(grip_state(thumb_off, None, ANTIBODY, RULE, 0.3))[2] == 0
    one = np.array([2.0, 0, 0, 0, 0])
    assert _decode(grip_state(one, None, ANTIBODY, RULE, 0.3))[0] == 0
    falling = as_antibody - np.array([0, 0.5, 0, 0, 0])
    assert _decode(grip_state(falling, as_antibody, ANTIBODY, RULE, 0.3))[3] == 1
    assert _decode(grip_state(as_antibody, falling, ANTIBODY, RULE, 0.3))[3] == 0  # rising


def test_moves_scale_the_force_limits_within_touch_and_the_shield():
    angles, limits = ANTIBODY[:, 0].copy(), ANTIBODY[:, 1].copy()
    a, lim = adjust(TIGHTEN, angles, limits, RULE, SAFE, 0.3)
    np.testing.assert_allclose(lim, limits * 1.3)
    np.testing.assert_allclose(a, angles + RULE.close_deg)
    _, lim = adjust(LOOSEN, angles, limits, RULE, SAFE, 0.3)
    np.testing.assert_allclose(lim, limits * 0.7)
    _, lim = adjust(THUMB_UP, angles, limits, RULE, SAFE, 0.3)
    assert lim[0] == pytest.approx(2.6) and np.all(lim[1:] == limits[1:])
    _, lim = adjust(THUMB_DOWN, angles, limits, RULE, SAFE, 0.3)
    assert lim[0] == pytest.approx(1.4) and np.all(lim[1:] == limits[1:])
    _, lim = adjust(TIGHTEN, angles, SAFE.copy(), RULE, SAFE, 0.3)
    np.testing.assert_allclose(lim, SAFE)  # never past the shield's safe force
    _, lim = adjust(LOOSEN, angles, np.full(5, 0.35), RULE, SAFE, 0.3)
    np.testing.assert_allclose(lim, 0.3)  # never below touch
    _, lim = adjust(HOLD, angles, limits, RULE, SAFE, 0.3)
    np.testing.assert_array_equal(lim, limits)


def test_the_reward_ranks_held_over_dropped_over_broken():
    lim = ANTIBODY[:, 1]
    held = outcome_reward({"held": True, "slip_m": 0.0}, lim, ANTIBODY, RULE, 0.3)
    slipped = outcome_reward({"held": True, "slip_m": 0.01}, lim, ANTIBODY, RULE, 0.3)
    dropped = outcome_reward({"held": False}, lim, ANTIBODY, RULE, 0.3)
    broken = outcome_reward({"held": True, "broken": True}, lim, ANTIBODY, RULE, 0.3)
    assert held == pytest.approx(RULE.w_hold) and held > slipped > dropped > broken
    far = outcome_reward({"held": True}, lim * 3, ANTIBODY, RULE, 0.3)
    assert far < held  # the chapter's pull toward the antibody's forces


def test_q_starts_from_the_evaluators_trials():
    rng = np.random.default_rng(0)
    failed = {"fsr_n": ANTIBODY[:, 1].tolist(), "success": False, "held": False}
    rule = replace(RULE, own_prior=False)  # every trial of the repertoire
    q, n = _initial_q(ANTIBODY, [failed, failed, {"fsr_n": [np.nan] * 5}], rule, 0.3, rng)
    s = grip_state(ANTIBODY[:, 1], None, ANTIBODY, RULE, 0.3)
    assert n[s, HOLD] == 3 and q[s, HOLD] < 0  # prior 0.2 once, two drops
    others = np.arange(len(q)) != s
    np.testing.assert_allclose(q[others, HOLD], RULE.prior_hold)
    assert np.abs(q[:, 1:]).max() <= 1e-3


def test_with_own_prior_hold_starts_from_the_chosen_antibodys_placements_alone():
    rng = np.random.default_rng(0)
    reading = (ANTIBODY[:, 1] * 1.4).tolist()  # another level bin: another state
    own = {"fsr_n": ANTIBODY[:, 1].tolist(), "success": True, "held": True, "slip_m": 0.0,
           "confirm_trials": 4, "confirm_passed": 3, "confirm_readings": [{"fsr_n": reading}]}
    other = {"fsr_n": ANTIBODY[:, 1].tolist(), "success": False, "held": False}
    rule = replace(RULE, own_prior=True)
    q, n = _initial_q(ANTIBODY, [other] * 5, rule, 0.3, rng, own)
    held = outcome_reward(own, ANTIBODY[:, 1], ANTIBODY, rule, 0.3)
    mean = (4 * held - RULE.w_drop) / 5  # 4 of its 5 placements held, one dropped
    s = grip_state(ANTIBODY[:, 1], None, ANTIBODY, rule, 0.3)
    s2 = grip_state(reading, None, ANTIBODY, rule, 0.3)
    others = np.ones(len(q), bool)
    others[[s, s2]] = False
    np.testing.assert_allclose(q[others, HOLD], mean)  # its record, everywhere
    assert s != s2 and n[s, HOLD] == n[s2, HOLD] == 2  # the others' drops are not in
    assert q[s, HOLD] > mean and q[s2, HOLD] > mean
    assert (q[:, HOLD] > np.abs(q[:, 1:]).max(axis=1)).all()  # hold over an untried move
    bare, _ = _initial_q(ANTIBODY, [other] * 5, rule, 0.3, np.random.default_rng(0), None)
    np.testing.assert_allclose(bare[:, HOLD], RULE.prior_hold)  # no record: the prior


class LightGripHand:
    """A scripted TrialHand for the learning logic alone: each finger senses its force limit,
    and the object is held only if the total force limit reaches `needs_n`."""

    hand = "scripted"

    def __init__(self, needs_n: float):
        self.needs_n, self.limits, self.lifts = needs_n, np.zeros(5), []

    def scene(self, action, **fields):
        if action == "lift":
            held = bool(self.limits.sum() >= self.needs_n)
            self.lifts.append(held)
            return {"success": held, "held": held, "lift_m": 0.1 * held, "slip_m": 0.0,
                    "broken": False, "peak_force_n": self.limits.tolist()}
        return {}

    def command(self, angles, force_limit=None):
        self.limits = np.asarray(force_limit, float)
        return {"flex_deg": np.asarray(angles, float), "fsr_n": self.limits.copy()}


@pytest.mark.parametrize("check", [False, True])
@pytest.mark.parametrize("algorithm", ["sarsa", "qlearning"])
def test_episodes_on_the_hand_teach_it_to_tighten_a_grip_that_drops(algorithm, check):
    cfg = replace(CFG, grip=replace(RULE, episodes=30, check_returns=check))
    hand = LightGripHand(needs_n=ANTIBODY[:, 1].sum() * 1.2)  # the antibody's grip drops it
    table, log = train_grip(ANTIBODY, [], hand, "cube:0.05", range(30), 0.0, cfg, algorithm, 0)
    assert len(log.held) == 30 and not log.held[0]
    run, path = table.run(hand, table.greedy)
    assert run.moves and run.moves[0] in ("tighten", "thumb_up")
    hand.command(run.angles, run.limits)
    assert hand.scene("lift")["held"]  # the learnt grip holds
    assert [a for _, a, _ in path][-1] == HOLD


def test_other_antibodies_failures_do_not_move_a_grip_its_own_record_holds():
    hand = LightGripHand(needs_n=0.0)
    others = [{"fsr_n": ANTIBODY[:, 1].tolist(), "success": False, "held": False}] * 5
    own = {"fsr_n": ANTIBODY[:, 1].tolist(), "success": True, "held": True,
           "confirm_trials": 6, "confirm_passed": 6}
    before = replace(CFG, grip=replace(RULE, own_prior=False, min_visits=0, check_returns=False))
    table, _ = train_grip(ANTIBODY, others, hand, "cube:0.05", [], 0.0, before, "sarsa", 0, own)
    assert table.run(hand, table.greedy)[0].moves  # "hold" looked worse than an untried move
    table, _ = train_grip(ANTIBODY, others, hand, "cube:0.05", [], 0.0, CFG, "sarsa", 0, own)
    assert table.run(hand, table.greedy)[0].moves == []


def test_a_grip_that_holds_is_kept():
    hand = LightGripHand(needs_n=0.0)
    table, log = train_grip(ANTIBODY, [], hand, "cube:0.05", range(12), 0.0, CFG, "sarsa", 0)
    run, _ = table.run(hand, table.greedy)
    assert run.moves == [] and all(log.held)
    np.testing.assert_allclose(run.limits, ANTIBODY[:, 1])


def test_the_policy_message_carries_the_grip_table_and_grasp_uses_it():
    model = HandModel([35, 45, 48, 47, 44], [0.3, 0.25, 0.22, 0.25, 0.2], 0.05)
    policy = hand_written_policy(ANTIBODY, model, CFG)
    q = np.zeros((n_grip_states(RULE), len(GRIP_ACTIONS)))
    q[:, TIGHTEN] = 1.0
    policy.grip = GripTable(q, ANTIBODY, CFG)
    msg = schemas.validate_record(policy.to_message(), "policy")
    back = GraspPolicy.from_message(msg)
    np.testing.assert_allclose(back.grip.q, q)
    np.testing.assert_allclose(back.grip.antibody, ANTIBODY)
    hand = LightGripHand(needs_n=0.0)
    trial, run = grasp(back, hand, "cube:0.05", 0, 0.0)
    assert run.moves == ["tighten"] * RULE.max_adjust  # the table's moves, then hold
    np.testing.assert_allclose(hand.limits, ANTIBODY[:, 1] * 1.3 ** RULE.max_adjust)
    assert trial["success"]
    with pytest.raises(ValueError, match="grip Q must be finite with shape"):
        GripTable(q[:3], ANTIBODY, CFG)


def test_the_hand_written_grip_tightens_a_light_or_slipping_grip_and_holds_otherwise():
    table = hand_written_grip(ANTIBODY, CFG)
    at = grip_state(ANTIBODY[:, 1], None, ANTIBODY, RULE, 0.3)
    light = grip_state(ANTIBODY[:, 1] * 0.5, None, ANTIBODY, RULE, 0.3)
    slipping = grip_state(ANTIBODY[:, 1], ANTIBODY[:, 1] + 1, ANTIBODY, RULE, 0.3)
    assert table.greedy(at) == HOLD
    assert table.greedy(light) == TIGHTEN and table.greedy(slipping) == TIGHTEN


class PlacedGripHand(LightGripHand):
    """As LightGripHand, but how much force holds depends on the placement seed, so the
    episodes' order and their updates matter; it records which placements it ran."""

    def __init__(self, base_n: float):
        super().__init__(base_n)
        self.base_n, self.placed = base_n, []

    def scene(self, action, **fields):
        if action == "place":
            self.placed.append(fields["seed"])
            self.needs_n = self.base_n * (1.0 + 0.2 * np.sin(fields["seed"]))
        return super().scene(action, **fields)


def test_a_batch_runs_on_several_hands_and_learns_the_same_table_as_on_one():
    cfg = replace(CFG, grip=replace(RULE, episodes=10, batch=2))
    need = ANTIBODY[:, 1].sum() * 1.1
    one = PlacedGripHand(need)
    t1, log1 = train_grip(ANTIBODY, [], one, "cube:0.05", range(10), 0.0, cfg, "sarsa", 3)
    a, b = PlacedGripHand(need), PlacedGripHand(need)
    t2, log2 = train_grip(ANTIBODY, [], [a, b], "cube:0.05", range(10), 0.0, cfg, "sarsa", 3)
    assert a.placed == [0, 2, 4, 6, 8] and b.placed == [1, 3, 5, 7, 9]  # one episode per hand
    np.testing.assert_array_equal(t1.q, t2.q)
    assert log1.held == log2.held and log1.moves == log2.moves
    # the second episode of a batch acts on the Q the first saw: after a drop at "hold",
    # batch 1 moves the grip in episode 2, batch 2 holds it as episode 1 did
    greedy = replace(RULE, episodes=2, epsilon=0.0)
    for batch, second in ((1, True), (2, False)):
        _, log = train_grip(ANTIBODY, [], LightGripHand(need), "cube:0.05", range(2), 0.0,
                            replace(cfg, grip=replace(greedy, batch=batch)), "sarsa", 3)
        assert log.moves[0] == [] and bool(log.moves[1]) is second
    with pytest.raises(ValueError, match="grip.batch must be a whole number >= 1"):
        GripRule(batch=0)


def test_episodes_are_skipped_only_for_an_antibody_that_held_everywhere_it_was_tried():
    rule = replace(RULE, skip_if_held=7)
    sure = {"success": True, "damage": False, "confirm_trials": 6, "confirm_passed": 6}
    assert episodes_needed(sure, rule) == 0
    assert episodes_needed(sure, replace(rule, skip_if_held=0)) == RULE.episodes  # off
    assert episodes_needed(dict(sure, confirm_passed=5), rule) == RULE.episodes  # one drop
    assert episodes_needed(dict(sure, confirm_trials=3, confirm_passed=3), rule) == RULE.episodes
    assert episodes_needed(dict(sure, success=False), rule) == RULE.episodes
    assert episodes_needed(dict(sure, broken=True), rule) == RULE.episodes
    assert episodes_needed(None, rule) == RULE.episodes
    # no episodes: the table is the one the trials taught, and no hand is needed
    table, log = train_grip(ANTIBODY, [], [], "cube:0.05", [], 0.0, CFG)
    assert log.held == [] and table.greedy(0) == HOLD
    with pytest.raises(ValueError, match="at least one hand"):
        train_grip(ANTIBODY, [], [], "cube:0.05", [1], 0.0, CFG)


def test_a_move_tried_too_few_times_gives_way_to_hold():
    q = np.zeros((3, len(GRIP_ACTIONS)))
    q[:, HOLD] = 0.2
    q[0, TIGHTEN], q[1, LOOSEN], q[2, THUMB_UP] = 0.5, 0.6, -0.4
    visits = np.zeros_like(q)
    visits[:, HOLD] = 1.0
    visits[0, TIGHTEN], visits[1, LOOSEN], visits[2, THUMB_UP] = 1, 3, 1
    unchanged = q.copy()
    keep_baseline(unchanged, visits, 0)  # 0: the greedy moves as learnt
    assert [int(np.argmax(r)) for r in unchanged] == [TIGHTEN, LOOSEN, HOLD]
    keep_baseline(q, visits, 2)
    # tried once: hold wins; tried three times: kept; already below hold: left as it was
    assert [int(np.argmax(r)) for r in q] == [HOLD, LOOSEN, HOLD]
    assert q[0, TIGHTEN] < 0.2 and q[1, LOOSEN] == 0.6 and q[2, THUMB_UP] == -0.4
    np.testing.assert_array_equal(q[:, HOLD], 0.2)


def test_a_move_whose_returns_do_not_beat_holding_gives_way_to_hold():
    q = np.zeros((4, len(GRIP_ACTIONS)))
    q[:, HOLD] = 0.6
    q[:, TIGHTEN] = 0.7  # greedy everywhere, as a bootstrap from an optimistic prior makes it
    q[3, LOOSEN] = 0.65
    returns = {
        (0, TIGHTEN): [-1.0, -1.0, -1.0, -1.0, 0.8],  # mostly dropped after tightening
        (0, HOLD): [0.8, 0.8, 0.8, -1.0],  # mostly held when holding
        (1, TIGHTEN): [0.8, 0.8, 0.8],  # tightening held, holding dropped: the move stays
        (1, HOLD): [-1.0, -1.0],
        (2, TIGHTEN): [0.5],  # hold never seen here: measured against hold's start (0.4)
        (3, TIGHTEN): [-1.0],  # the next best move is checked too, and fails as well
        (3, LOOSEN): [0.1],
        (3, HOLD): [0.3],
    }
    check_returns(q, returns, 0.4)
    assert [int(np.argmax(r)) for r in q] == [HOLD, TIGHTEN, TIGHTEN, HOLD]
    np.testing.assert_array_equal(q[:, HOLD], 0.6)
    never = np.full((1, len(GRIP_ACTIONS)), 0.0)
    never[0, THUMB_UP] = 1.0  # a move never taken is never kept over hold
    check_returns(never, {}, -5.0)
    assert int(np.argmax(never[0])) == HOLD


class TightDropHand(LightGripHand):
    """Held only while the total force limit stays at or under `cap_n`: squeezing harder
    pops the object out (as a slippery one does)."""

    def scene(self, action, **fields):
        if action == "lift":
            held = bool(self.limits.sum() <= self.cap_n)
            return {"success": held, "held": held, "lift_m": 0.1 * held, "slip_m": 0.0,
                    "broken": False, "peak_force_n": self.limits.tolist()}
        return {}


def test_with_check_returns_a_grip_whose_moves_dropped_the_object_holds():
    own = {"fsr_n": ANTIBODY[:, 1].tolist(), "success": True, "held": True,
           "confirm_trials": 4, "confirm_passed": 4}
    hand = TightDropHand(0.0)
    hand.cap_n = ANTIBODY[:, 1].sum() * 1.05
    grips = {}
    for on in (False, True):
        cfg = replace(CFG, grip=replace(RULE, check_returns=on, min_visits=0, epsilon=1.0,
                                        epsilon_decay=1.0, episodes=16))
        table, log = train_grip(ANTIBODY, [own], hand, "cube:0.05", range(16), 0.0, cfg,
                                "sarsa", 0, own)
        assert not all(log.held)  # the episodes' moves dropped it
        run, _ = table.run(hand, table.greedy)
        hand.command(run.angles, run.limits)
        grips[on] = (run.moves, hand.scene("lift")["held"])
    assert grips[True][1] and grips[False][1]  # either way the grip sent holds


def test_with_the_hand_written_baseline_a_thin_record_falls_back_to_its_move():
    q = np.zeros((3, len(GRIP_ACTIONS)))
    q[:, HOLD] = [-0.8, 0.9, 0.2]  # hold dropped at state 0, held at 1; state 2 untried
    q[2, LOOSEN] = 0.5
    visits = np.zeros_like(q)
    visits[:, HOLD] = [5, 5, 1]
    visits[2, LOOSEN] = 1
    baseline = np.array([TIGHTEN, TIGHTEN, THUMB_UP])
    keep_baseline(q, visits, 3, baseline)
    # state 0: hold's record (5 tries, dropped) is trusted but below the untried tighten's
    # start; state 1: hold is trusted and held, so it stays; state 2: nothing is trusted,
    # so the baseline's move is taken, not the once-lucky loosen
    assert [int(np.argmax(r)) for r in q] == [TIGHTEN, HOLD, THUMB_UP]
    moves = hand_written_moves(RULE)
    table = hand_written_grip(ANTIBODY, CFG)
    assert [table.greedy(s) for s in range(n_grip_states(RULE))] == moves.tolist()
    # in train_grip: no episodes and no trials, so every state falls back to the baseline
    cfg = replace(CFG, grip=replace(RULE, hand_written_baseline=True))
    learnt, _ = train_grip(ANTIBODY, [], [], "cube:0.05", [], 0.0, cfg)
    assert [learnt.greedy(s) for s in range(n_grip_states(RULE))] == moves.tolist()
    with pytest.raises(ValueError, match="grip.hand_written_baseline must be true or false"):
        GripRule(hand_written_baseline="yes")


def test_grip_settings_are_checked_by_name():
    with pytest.raises(ValueError, match="grip.episodes must be a whole number >= 0"):
        GripRule(episodes=-1)
    with pytest.raises(ValueError, match="grip.step_fraction must be in"):
        GripRule(step_fraction=1.5)
    with pytest.raises(ValueError, match="grip.own_prior must be true or false"):
        GripRule(own_prior="yes")
    with pytest.raises(ValueError, match="grip.min_visits must be a whole number >= 0"):
        GripRule(min_visits=-1)
    with pytest.raises(ValueError, match="grip.level_edges must be positive"):
        GripRule(level_edges=(1.0, 0.5))
    assert GraspConfig.from_dict(CFG.to_dict()) == CFG


def test_grip_learns_on_the_simulated_hand():
    """A real pybullet episode loop: a heavy bottle commanded at light force limits drops;
    the episodes teach the table to move the grip."""
    from services.hand.sim import HandSim

    sim = HandSim()
    try:
        light = np.column_stack([np.full(5, 75.0), np.full(5, 0.4)])
        cfg = replace(CFG, grip=replace(RULE, episodes=8))
        table, log = train_grip(light, [], SimHand(sim), "bottle", range(8), 0.003, cfg,
                                "sarsa", 0)
        assert not log.held[0] and len(log.moves) == 8
        assert not any(log.held)  # 0.4 N cannot lift it, whatever the moves
        hand = SimHand(sim)
        hand.scene("place", object="bottle", seed=100, jitter_m=0.003)
        run, _ = table.run(hand, table.greedy)
        assert run.moves  # a grip that dropped in every episode is not held as it is
        assert np.max(run.limits) <= np.max(cfg.safe_fraction * DAMAGE_FORCE_N)
    finally:
        sim.close()


def test_two_simulated_hands_learn_the_grip_one_hand_learns():
    """The live trainer runs a batch on every live hand at once: two pybullet hands give the
    table that one gives, episode for episode (each placement is the same world)."""
    from services.hand.sim import HandSim

    sims = [HandSim() for _ in range(3)]
    try:
        light = np.column_stack([np.full(5, 75.0), np.full(5, 0.6)])
        cfg = replace(CFG, grip=replace(RULE, episodes=4, batch=2))
        t1, log1 = train_grip(light, [], SimHand(sims[0]), "bottle", range(4), 0.003, cfg)
        t2, log2 = train_grip(light, [], [SimHand(sims[1]), SimHand(sims[2])], "bottle",
                              range(4), 0.003, cfg)
        np.testing.assert_array_equal(t1.q, t2.q)
        assert log1.moves == log2.moves and log1.held == log2.held
    finally:
        for sim in sims:
            sim.close()


def test_beats_is_the_posterior_chance_that_one_hold_rate_is_higher():
    assert beats(5, 5, 2, 5) > 0.95
    assert abs(beats(3, 4, 3, 4) - 0.5) < 0.01
    assert beats(1, 1, 5, 7) < 0.9  # one lucky placement is not enough against 5 of 7


STRONG = ANTIBODY * np.array([1.0, 2.0])  # twice the force limits: holds where ANTIBODY drops
PASSED_ONCE = {"success": True}


def test_compare_keeps_a_challenger_only_where_the_hand_shows_it_holds_more():
    cfg = replace(CFG, grip=replace(RULE, compare=6))
    hand = LightGripHand(needs_n=ANTIBODY[:, 1].sum() * 1.2)  # the chosen one drops it
    trials = [{"success": True, "confirm_trials": 2, "confirm_passed": 1}, PASSED_ONCE,
              {"success": False}]
    antibodies = [ANTIBODY, STRONG, STRONG]
    seeds = list(range(100, 112))
    comparison, left = compare_antibodies(0, antibodies, trials, hand, "cube:0.05", seeds, 0.0,
                                          cfg)
    assert comparison.kept == 1 and comparison.chosen == 0
    assert comparison.records == {0: (2, 6), 1: (4, 4)}  # 3 placements each; 2 never passed
    assert comparison.episodes == 6 and left == seeds[3:9]  # the budget is the same 12
    table, log, again = learn_grip(0, antibodies, trials, hand, "cube:0.05", seeds, 0.0, cfg)
    assert again.kept == 1 and np.allclose(table.antibody, STRONG) and len(log.held) == 6


def test_compare_keeps_the_chosen_antibody_where_both_hold_or_it_is_off():
    hand = LightGripHand(needs_n=0.0)  # everything holds
    trials = [{"success": True, "confirm_trials": 2, "confirm_passed": 1}, PASSED_ONCE]
    on = replace(CFG, grip=replace(RULE, compare=6))
    comparison, left = compare_antibodies(0, [ANTIBODY, STRONG], trials, hand, "cube:0.05",
                                          range(12), 0.0, on)
    assert comparison.kept == 0 and comparison.records[1] == (4, 4) and len(left) == 6
    off = replace(CFG, grip=replace(RULE, compare=0))
    comparison, left = compare_antibodies(0, [ANTIBODY, STRONG], trials, hand, "cube:0.05",
                                          range(12), 0.0, off)
    assert comparison.kept == 0 and comparison.episodes == 0 and left == list(range(12))
    alone = compare_antibodies(0, [ANTIBODY, STRONG], [trials[0], {"success": False}], hand,
                               "cube:0.05", range(12), 0.0, on)[0]
    assert alone.episodes == 0  # no other antibody passed: nothing to compare
