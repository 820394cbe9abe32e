"""The grasp MDP: hand-model fit, SARSA on the model, closed-loop execution, policy messages.

Closed-loop runs go through the one controller the live hand runs (services.trainer.execute:
execute, over the Hand protocol that HandModel implements) on hands that differ from the model
the policy was trained on (contact angles +-5 deg, stiffness +-30 %) and start from random
commands, as the appendix's random start states (line 27) do. Goal tolerance: force within
+-0.5 N for a finger that touches, flex within +-3 deg for a free finger
(GraspConfig.tol_force_n, tol_angle_deg).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.trainer.config import (
    BalanceRule,
    GraspConfig,
    PushFloorRule,
    SqueezeRule,
    WrapRule,
    ablate,
)
from services.trainer.execute import execute
from services.trainer.goals import choose_goal, make_goal_spec, sensed_goal, wrapped_fingers
from services.trainer.handmodel import (
    DEFAULT_STIFFNESS_N_PER_DEG,
    HandModel,
    fit_hand_model,
    trial_rows,
)
from services.trainer.policy import GraspPolicy, _pushed_floor, _remember, _shield
from services.trainer.training import train_grasp_policy, train_on_repertoire
from shared.ranges import DAMAGE_FORCE_N

# A stiff hand (N/deg a few tenths) and one like services/hand's simulator (fingers ~0.045).
STIFF = HandModel([35, 45, 48, 47, 44], [0.3, 0.25, 0.22, 0.25, 0.2], 0.05, 0.5, 0.05, seed=1)
SOFT = HandModel([25, 28, 28, 28, 26], [0.17, 0.045, 0.04, 0.045, 0.05], 0.3, 0.5, 0.05, seed=2)
GOALS = {
    # every finger pressing; the little finger left free (force 0) in the second
    "stiff-power": (STIFF, np.array([[40, 3.0], [55, 2.0], [58, 2.5], [50, 1.5], [30, 1.0]])),
    "stiff-free-little": (STIFF, np.array([[40, 5.0], [70, 3.5], [60, 1.0], [65, 1.0],
                                           [20, 0.0]])),
    "soft-power": (SOFT, np.array([[60, 4.0], [55, 1.2], [55, 1.2], [55, 1.2], [55, 1.0]])),
}
RUNS = 200


@pytest.fixture(scope="module")
def policies():
    return {name: train_grasp_policy(goal, model, seed=7) for name, (model, goal) in
            GOALS.items()}


def _closed_loop(policy, model, runs=RUNS, seed=11, from_open=False):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(runs):
        hand = model.perturbed(rng, contact_jitter_deg=5.0, stiffness_jitter=0.3)
        limit = np.minimum(90.0, hand.contact_deg + 0.8 * DAMAGE_FORCE_N / hand.stiffness)
        start = np.zeros(5) if from_open else rng.uniform(0.0, limit)
        out.append((hand, execute(policy, hand, start_cmd=start)))
    return out


def _reachable(policy, hand):
    """The goal is physically there on this hand: the servo range can make the force."""
    t = policy.target
    force_ok = hand.stiffness * (90.0 - hand.contact_deg) >= t[:, 1]
    angle_ok = hand.contact_deg > t[:, 0] + 1.0
    return bool(np.all(np.where(policy.spec.contact, force_ok, angle_ok)))


@pytest.mark.parametrize("name", sorted(GOALS))
def test_policy_reaches_goal_on_varied_hands_without_damage(policies, name):
    model, _ = GOALS[name]
    policy, _ = policies[name]
    runs = _closed_loop(policy, model)
    assert all(_reachable(policy, hand) for hand, _ in runs)
    reached = np.mean([r.reached for _, r in runs])
    assert reached >= 0.99, f"{name}: reached goal in {reached:.1%} of runs"
    assert not any(r.crossed_damage for _, r in runs)
    peak = np.max([r.peak_force_n / DAMAGE_FORCE_N for _, r in runs])
    assert peak < 1.0
    assert np.median([r.steps for _, r in runs if r.reached]) <= 15


def test_policy_reaches_goal_from_the_open_hand(policies):
    policy, _ = policies["soft-power"]
    runs = _closed_loop(policy, SOFT, runs=50, from_open=True)
    assert all(r.reached and not r.crossed_damage for _, r in runs)


@pytest.mark.parametrize("late", [8.0, 14.0])
def test_policy_copes_with_contact_far_from_the_fit(late):
    """The object lies well beyond (or short of) the fitted contact angle, further than the
    training jitter (+-6 deg): a finger that has not touched keeps closing in full steps
    until it does, whatever the fit said, and the force goal is still reached."""
    model = HandModel([24, 22, 27, 27, 25], [0.135, 0.03, 0.034, 0.034, 0.03], 0.25, 0.5,
                      0.05, seed=4)  # what 16 trials around a cube grasp fit on the simulator
    goal = np.array([[45, 3.0], [45, 1.0], [45, 1.0], [45, 1.0], [45, 1.0]])
    policy, _ = train_grasp_policy(goal, model, seed=7)
    rng = np.random.default_rng(5)
    steps = []
    for i in range(60):
        sign = 1.0 if i % 3 else -1.0  # two thirds later than the fit, one third earlier
        c = model.contact_deg + sign * late * rng.uniform(0.7, 1.0, 5)
        hand = HandModel(c, model.stiffness * rng.uniform(0.8, 1.2, 5), model.compliance,
                         0.5, 0.05, seed=i)
        r = execute(policy, hand, start_cmd=rng.uniform(0.0, np.minimum(25.0, c - 2.0)))
        assert r.reached and not r.crossed_damage, (i, c.round(1), r.final_fsr_n)
        steps.append(r.steps)
    assert np.median(steps) <= 10


def test_contact_estimate_follows_the_sensors():
    c_model, fpn = np.full(5, 25.0), np.full(5, 6.0)
    contact = np.array([True, True, True, True, False])
    touched, shift = np.zeros(5, bool), np.zeros(5)
    # free, past the fitted contact angle (fingers 0 and 4): the object is further on
    flex = np.array([30.0, 20.0, 26.0, 25.0, 40.0])
    force = np.array([0.0, 0.0, 0.5, 0.0, 0.0])
    touched, shift = _remember(touched, shift, flex, force, contact, c_model, fpn, 0.3)
    assert touched.tolist() == [False, False, True, False, False]
    np.testing.assert_allclose(shift, [5.0, 0.0, 26.0 - 3.0 - 25.0, 0.0, 0.0])
    # the touching finger is pushed back by the object: the estimate follows it; the one
    # that backed off keeps the estimate where the object was
    touched, shift = _remember(touched, shift, np.array([33.0, 20.0, 22.0, 25.0, 40.0]),
                               np.array([0.5, 0.0, 1.0, 0.0, 0.0]), contact, c_model, fpn, 0.3)
    np.testing.assert_allclose(shift, [33.0 - 3.0 - 25.0, 0.0, 22.0 - 6.0 - 25.0, 0.0, 0.0])
    touched, shift = _remember(touched, shift, np.array([20.0, 20.0, 10.0, 25.0, 40.0]),
                               np.zeros(5), contact, c_model, fpn, 0.3)
    np.testing.assert_allclose(shift, [5.0, 0.0, -9.0, 0.0, 0.0])
    assert touched.tolist() == [True, False, True, False, False]


def test_final_state_is_within_tolerance(policies):
    policy, _ = policies["stiff-free-little"]
    cfg = policy.config
    for _, r in _closed_loop(policy, STIFF, runs=50, seed=3):
        assert r.reached
        t = policy.target
        contact = policy.spec.contact
        fsr, flex = np.asarray(r.final_fsr_n), np.asarray(r.final_flex_deg)
        force_err = np.abs(fsr - t[:, 1])
        angle_err = np.abs(flex - t[:, 0])
        assert np.all(force_err[contact] <= cfg.tol_force_n)
        assert np.all(angle_err[~contact] <= cfg.tol_angle_deg)
        assert np.all(fsr[~contact] < cfg.touch_force_n)


def test_training_log_counts(policies):
    _, log = policies["stiff-power"]
    cfg = GraspConfig()
    assert log.algorithm == "sarsa"
    assert log.episodes >= 5 * cfg.td.episodes
    assert log.td_updates >= int(log.steps.sum())  # + episodes still running at the end
    assert log.counters["goal"] + log.counters["damage"] + log.counters["truncated"] \
        == log.episodes
    assert log.counters["damage"] == 0  # the shield is on during training by default
    assert log.extra["table_entries"] == 5 * cfg.n_states * cfg.n_actions
    assert 0 < log.extra["mean_steps_to_goal"] < cfg.td.max_steps
    assert log.wall_time_s > 0


def test_unshielded_training_counts_damage_and_still_learns():
    model, goal = GOALS["stiff-power"]
    cfg = GraspConfig(shield=replace(GraspConfig().shield, in_training=False))
    for algorithm in ("sarsa", "qlearning"):
        policy, log = train_grasp_policy(goal, model, cfg, algorithm=algorithm, seed=1)
        assert policy.algorithm == algorithm
        assert log.counters["damage"] > 0  # exploration meets the threshold and learns from it
        runs = _closed_loop(policy, model, runs=100)
        assert np.mean([r.reached for _, r in runs]) >= 0.95
        assert not any(r.crossed_damage for _, r in runs)


def test_training_is_deterministic():
    model, goal = GOALS["soft-power"]
    a, _ = train_grasp_policy(goal, model, seed=5)
    b, _ = train_grasp_policy(goal, model, seed=5)
    c, _ = train_grasp_policy(goal, model, seed=6)
    np.testing.assert_array_equal(a.q, b.q)
    assert not np.array_equal(a.q, c.q)


def test_custom_task_reward_is_used():
    model, goal = GOALS["stiff-power"]
    seen = []

    def task(postures):
        seen.append(postures.shape)
        return postures[..., 1].sum(-1) * 0.0

    train_grasp_policy(goal, model, task_reward=task, seed=0)
    assert seen[0] == (1, 5, 2) and len(seen[1]) == 3 and seen[1][1:] == (5, 2)


# -- messages ------------------------------------------------------------------------------


def test_message_round_trip_is_exact(policies):
    policy, _ = policies["stiff-free-little"]
    msg = policy.to_message()
    assert msg["q"].dtype == np.float32 and msg["q"].shape == (5, 200, 6)
    for key, value in msg.items():
        assert isinstance(value, (np.ndarray, str, int, float, bool, list, dict)), key
    back = GraspPolicy.from_message(msg)
    np.testing.assert_array_equal(back.q, policy.q)
    for field in ("goal", "target", "contact", "flex_edges", "force_edges", "deltas",
                  "shield_k", "safe_n", "contact_deg"):
        np.testing.assert_array_equal(getattr(back.spec, field), getattr(policy.spec, field))
    assert back.config == policy.config and back.algorithm == policy.algorithm
    again = back.to_message()
    assert again.keys() == msg.keys()
    # the same closed loop, step for step
    rng = np.random.default_rng(0)
    hand = STIFF.perturbed(rng, seed=9)
    twin = STIFF.perturbed(np.random.default_rng(0), seed=9)
    a = execute(policy, hand, start_cmd=np.full(5, 10.0))
    b = execute(back, twin, start_cmd=np.full(5, 10.0))
    np.testing.assert_array_equal(a.final_cmd, b.final_cmd)
    assert a.steps == b.steps


def test_message_survives_plain_lists(policies):
    """What a codec that turned arrays into lists would hand back still parses."""
    policy, _ = policies["stiff-power"]
    msg = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
           for k, v in policy.to_message().items()}
    back = GraspPolicy.from_message(msg)
    np.testing.assert_array_equal(back.q, policy.q)


@pytest.mark.parametrize("change", [
    {"schema": "other"}, {"v": 99}, {"q": np.zeros((5, 3, 6), np.float32)},
    {"goal": np.zeros((4, 2))}, {"q": np.full((5, 200, 6), np.nan, np.float32)},
])
def test_bad_message_is_rejected(policies, change):
    policy, _ = policies["stiff-power"]
    with pytest.raises(ValueError):
        GraspPolicy.from_message(policy.to_message() | change)


# -- hand model ----------------------------------------------------------------------------


def _trials(truth: HandModel, n: int, rng, limits: bool = False):
    out = []
    for _ in range(n):
        cmd = np.clip(np.array([45, 55, 58, 55, 40]) + rng.normal(0, 8, 5), 0, 90)
        flex, force = truth.step(cmd)
        limit = np.full(5, 0.8) if limits else np.full(5, np.nan)
        out.append({"posture": np.stack([cmd, limit], 1), "flex_deg": flex, "fsr_n": force})
    return out


def test_fit_recovers_contact_and_stiffness():
    truth = HandModel([35, 45, 48, 47, 90], [0.3, 0.25, 0.22, 0.25, 0.2], 0.04, 0.3, 0.05,
                      seed=1)
    model = fit_hand_model(_trials(truth, 20, np.random.default_rng(0)))
    np.testing.assert_allclose(model.contact_deg[:4], truth.contact_deg[:4], atol=1.5)
    np.testing.assert_allclose(model.stiffness[:4], truth.stiffness[:4], rtol=0.1)
    assert model.contact_deg[4] == 90.0  # the little finger never touched: closes freely
    assert model.n_trials == 20 and model.fit_rms[1] < 0.3


def test_fit_with_few_or_no_trials_gives_defaults():
    empty = fit_hand_model([])
    np.testing.assert_array_equal(empty.contact_deg, np.full(5, 90.0))
    np.testing.assert_array_equal(empty.stiffness, DEFAULT_STIFFNESS_N_PER_DEG)
    truth = HandModel([35, 45, 48, 47, 44], 0.25, 0.3, 0.0, 0.0)
    trial = _trials(truth, 1, np.random.default_rng(1))
    one = fit_hand_model(trial)
    assert np.all(np.isfinite(one.contact_deg)) and np.all(one.stiffness > 0)
    touched = trial[0]["fsr_n"] >= 0.3
    assert touched.sum() >= 2
    assert np.all(np.abs(one.contact_deg - truth.contact_deg)[touched] < 5.0)
    assert np.all(one.contact_deg[~touched] == 90.0)


def test_fit_skips_malformed_trials_and_censors_force_limits():
    truth = HandModel([35, 45, 48, 47, 44], 0.25, 0.05, 0.0, 0.0)
    rng = np.random.default_rng(2)
    good = _trials(truth, 12, rng)
    bad = [{"posture": np.zeros((4, 2)), "flex_deg": np.zeros(5), "fsr_n": np.zeros(5)},
           {"posture": np.full((5, 2), np.nan), "flex_deg": np.zeros(5), "fsr_n": np.zeros(5)},
           {"flex_deg": np.zeros(5)}]
    model = fit_hand_model(good + bad)
    assert model.n_trials == 12
    # Trials stopped by a 0.8 N force limit read about the limit whatever was commanded; they
    # must not drag the stiffness down (the hand stopped advancing, the command overstates).
    limited = []
    for t in _trials(truth, 12, rng, limits=True):
        t["fsr_n"] = np.minimum(t["fsr_n"], 0.8)
        limited.append(t)
    mixed = fit_hand_model(good + limited)
    np.testing.assert_allclose(mixed.stiffness[:4], 0.25, rtol=0.15)


def test_hand_model_physics_and_noise():
    model = HandModel([40, 40, 40, 40, 40], 0.2, 0.1, 0.0, 0.0)
    flex, force = model.predict(np.array([30, 40, 50, 60, 90]))
    np.testing.assert_allclose(flex, [30, 40, 41, 42, 45])
    np.testing.assert_allclose(force, [0, 0, 2, 4, 10])
    noisy_a = HandModel([40] * 5, 0.2, 0.1, 0.5, 0.05, seed=3)
    noisy_b = HandModel([40] * 5, 0.2, 0.1, 0.5, 0.05, seed=3)
    np.testing.assert_array_equal(noisy_a.step(np.full(5, 50.0))[1],
                                  noisy_b.step(np.full(5, 50.0))[1])
    assert np.all(model.step(np.full(5, 10.0))[1] >= 0)
    assert HandModel.from_dict(STIFF.to_dict()).to_dict().keys() == STIFF.to_dict().keys()


# -- goal and shield -----------------------------------------------------------------------


def test_goal_spec_reconciles_goal_with_model():
    cfg = GraspConfig(balance=BalanceRule(enabled=True))  # off by default
    goal = np.array([[40, 12.0], [55, 2.0], [30, 0.0], [80, 0.1], [60, 1.0]])
    spec = make_goal_spec(goal, STIFF, cfg)
    assert spec.contact.tolist() == [True, True, False, False, True]
    # the thumb is held to what the touching fingers push back (2 N + 1 N)
    assert spec.target[0, 1] == pytest.approx(cfg.balance.fraction * 3.0)
    unbalanced = make_goal_spec(goal, STIFF, ablate(cfg, ["balance"]))
    assert unbalanced.target[0, 1] == pytest.approx(0.9 * DAMAGE_FORCE_N[0] - 1.0)  # capped
    assert spec.target[2, 0] == 30.0  # free and short of contact: as asked
    assert spec.target[3, 0] == STIFF.contact_deg[3] - cfg.free_margin_deg  # kept off it
    assert np.all(np.diff(spec.force_edges, axis=1) >= 0)
    with pytest.raises(ValueError):
        make_goal_spec(np.zeros((5, 3)), STIFF, cfg)


def test_shield_caps_closing_moves():
    k = np.full(5, 0.5)
    safe = np.full(5, 5.0)
    flex = np.full(5, 40.0)
    force = np.array([0.0, 2.0, 4.9, 6.0, 0.0])
    cmd = np.array([40.0, 46.0, 50.0, 52.0, 45.0])
    capped = _shield(np.full(5, 8.0), flex, force, cmd, k, safe, 0.3)
    assert capped[0] == 8.0  # free and settled: a big step cannot reach 5 N at 0.5 N/deg
    assert capped[1] == pytest.approx(6.0)  # (5 - 2) / 0.5
    assert capped[2] == pytest.approx(0.2)
    assert capped[3] < 0  # past the safe force: open
    assert capped[4] == pytest.approx(5.0)  # free but 5 deg behind its command already
    assert np.all(_shield(np.full(5, -2.0), flex, force, cmd, k, safe, 0.3) <= -2.0)


@pytest.mark.parametrize("bad, says", [
    ({"tol_force_n": 0.0}, "grasp.tol_force_n"), ({"safe_fraction": 1.5}, "safe_fraction"),
    ({"flex_edges_deg": (1.0, 0.0)}, "flex_edges_deg"),
    ({"fine_step_bounds_deg": (3.0, 1.0)}, "fine_step_bounds_deg"),
    ({"stiffness_jitter": 1.0}, "stiffness_jitter"), ({"parallel": 0}, "grasp.parallel"),
])
def test_grasp_config_is_validated(bad, says):
    with pytest.raises(ValueError, match=says):
        GraspConfig(**bad)


@pytest.mark.parametrize("rule, bad, says", [
    (SqueezeRule, {"steps": -1}, "squeeze.steps"), (SqueezeRule, {"steps": 2.5}, "squeeze.steps"),
    (SqueezeRule, {"give_way_deg": -0.1}, "squeeze.give_way_deg"),
    (BalanceRule, {"fraction": 0.0}, "balance.fraction"),
    (WrapRule, {"allowed_fingers": 6}, "wrap.allowed_fingers"),
    (PushFloorRule, {"enabled": "no"}, "push_floor.enabled"),
])
def test_rule_groups_are_validated(rule, bad, says):
    with pytest.raises(ValueError, match=says):
        rule(**bad)


def test_config_round_trips():
    cfg = GraspConfig(contact_jitter_deg=3.0)
    assert GraspConfig.from_dict(cfg.to_dict()) == cfg


def test_sensed_goal_is_the_median_of_the_passed_readings():
    goal = np.column_stack([np.full(5, 60.0), np.full(5, 1.0)])
    first = {"success": True, "damage": False, "flex_deg": [30.0] * 5, "fsr_n": [2.0] * 5}
    trial = first | {
        "confirm_readings": [
            {"flex_deg": [32.0] * 5, "fsr_n": [1.0] * 5},
            {"flex_deg": [34.0] * 5, "fsr_n": [1.5] * 5},
        ]
    }
    got = sensed_goal(goal, trial)
    np.testing.assert_allclose(got, np.column_stack([np.full(5, 32.0), np.full(5, 1.5)]))
    # a failed or damaging first trial does not vote; its passed confirmations still do
    failed = trial | {"success": False}
    np.testing.assert_allclose(sensed_goal(goal, failed)[:, 0], 33.0)
    assert sensed_goal(goal, first | {"damage": True}).tolist() == goal.tolist()
    # nor does one that crushed the object, whatever the hand called a success
    assert sensed_goal(goal, first | {"broken": True}).tolist() == goal.tolist()


def test_sensed_goal_falls_back_to_the_antibody():
    goal = np.column_stack([np.full(5, 60.0), np.full(5, 1.0)])
    for trial in (None, {}, {"success": False, "damage": False, "flex_deg": [1] * 5,
                              "fsr_n": [0] * 5}):
        assert sensed_goal(goal, trial).tolist() == goal.tolist()
    nan = {"success": True, "damage": False, "flex_deg": [np.nan] * 5, "fsr_n": [0.0] * 5}
    assert sensed_goal(goal, nan).tolist() == goal.tolist()
    wild = {"success": True, "damage": False, "flex_deg": [120.0] * 5, "fsr_n": [-1.0] * 5}
    assert sensed_goal(goal, wild).tolist() == [[90.0, 0.0]] * 5  # clamped to the ranges


def test_a_finger_pushed_open_by_the_object_does_not_open_further():
    cfg = GraspConfig()
    safe = 0.9 * DAMAGE_FORCE_N
    cmd = np.array([30.0, 30.0, 30.0, 38.0, 30.0])
    flex = np.array([36.0, 36.0, 20.0, 36.0, 36.0])
    force = np.array([2.0, 0.0, 0.0, 2.0, safe[4] + 0.1])
    wanted = cmd - 8.0
    got = _pushed_floor(wanted, cmd, flex, force, safe, cfg)
    # finger 0 touches with its command below its flex: held where it is (30 < 36 - 4)
    assert got[0] == 30.0
    # free fingers open as asked; a finger above its flex opens down to flex - margin at most
    assert got[1] == got[2] == 22.0
    assert got[3] == 36.0 - cfg.push_floor.margin_deg
    # at the safe force the shield's opening wins
    assert got[4] == 22.0


def _light_grasp(policy, model):
    """Commands that put every contact finger at the low edge of its band on `model`."""
    t, k = policy.target, model.stiffness
    light = np.maximum(t[:, 1] - 0.45, 0.0)
    return np.where(policy.spec.contact, model.contact_deg + light / k, t[:, 0])


def test_squeeze_closes_light_fingers_into_the_inner_band(policies):
    policy = policies["soft-power"][0]
    model = HandModel(SOFT.contact_deg, SOFT.stiffness, SOFT.compliance)  # noise-free
    cmd = _light_grasp(policy, model)
    flex, force = model.step(cmd)
    policy.reset()
    assert policy.act(flex, force, cmd)[1]  # the loop counts this as reached
    sent = 0
    for _ in range(policy.config.squeeze.steps):
        cmd, done = policy.squeeze(flex, force, cmd)
        if done:
            break
        flex, force = model.step(cmd)
        sent += 1
    assert done and sent > 0
    t = policy.target[:, 1]
    below = policy.config.squeeze.below_n
    assert np.all(force >= t - below) and np.all(force <= t + policy.config.tol_force_n)


def test_squeeze_lets_go_of_a_finger_that_slides(policies):
    policy = policies["soft-power"][0]
    t = policy.target[:, 1]
    cmd = np.full(5, 40.0)
    force = t - 0.45
    policy.reset()
    first, done = policy.squeeze(np.full(5, 30.0), force, cmd)
    assert not done and np.all(first > cmd)
    slid = force + 0.1
    slid[2] = force[2] - 0.2  # finger 2 lost force while pressing: it slid along the object
    second, _ = policy.squeeze(np.full(5, 30.0), slid, first)
    assert second[2] == first[2] and np.all(np.delete(second > first, 2))
    policy.reset()  # a new grasp presses with every contact finger again
    assert policy.squeeze(np.full(5, 30.0), force, cmd)[0][2] > cmd[2]


def test_squeeze_lets_go_of_a_finger_that_moves_the_object(policies):
    policy = policies["soft-power"][0]
    t = policy.target[:, 1]
    cmd, flex, force = np.full(5, 40.0), np.full(5, 30.0), t - 0.45
    policy.reset()
    first, _ = policy.squeeze(flex, force, cmd)
    moved = first - cmd
    assert np.all(moved > 0)
    # fingers 0-3 flex by a third of their move (pressing); finger 4 by more than its servo moved
    flex2 = flex + moved / 3
    flex2[4] = flex[4] + moved[4] + 2 * policy.config.squeeze.give_way_deg
    second, _ = policy.squeeze(flex2, force + 0.05, first)
    assert second[4] == first[4] and np.all(second[:4] > first[:4])


def test_squeeze_leaves_free_fingers_and_fingers_in_the_band(policies):
    policy = policies["stiff-free-little"][0]
    assert not policy.spec.contact[4]
    t = policy.target[:, 1]
    cmd = np.full(5, 40.0)
    policy.reset()
    nxt, done = policy.squeeze(np.full(5, 30.0), np.where(policy.spec.contact, t, 0.0), cmd)
    assert done and nxt.tolist() == cmd.tolist()
    light = np.where(policy.spec.contact, t - 0.45, 0.0)
    policy.reset()  # without it, the drop from t would read as every finger sliding
    nxt, done = policy.squeeze(np.full(5, 30.0), light, cmd)
    assert not done and nxt[4] == cmd[4] and np.all(nxt[:4] > cmd[:4])


def _trial_at(flex, force, success=True):
    return {"success": success, "damage": False, "flex_deg": list(flex), "fsr_n": list(force)}


def _pressing_flex(model, force):
    """Where the hinge says a finger pressing with `force` settles."""
    return model.contact_deg + model.compliance * force / model.stiffness


def test_a_grasp_that_wraps_more_than_one_finger_is_not_trained_on():
    model, cfg = SOFT, GraspConfig()
    cfg = replace(cfg, wrap=replace(cfg.wrap, with_grip=True))  # as with grip off
    force = np.array([2.0, 1.0, 1.0, 1.0, 1.0])
    held = _pressing_flex(model, force)
    wrap = held + np.array([0.0, 0.0, 15.0, 20.0, 0.0])  # two fingers wrapped round the object
    one = held + np.array([0.0, 0.0, 0.0, 20.0, 0.0])
    antibodies = [np.column_stack([np.full(5, 60.0), force])] * 4
    assert wrapped_fingers(np.column_stack([wrap, force]), model, cfg).tolist() == [
        False, False, True, True, False]
    trials = [_trial_at(wrap, force), _trial_at(held, force, success=False),
              _trial_at(held, force), _trial_at(one, force)]
    # best wraps; 1 failed its trial; 3 has one wrapped finger (allowed) and beats 2's reward
    assert choose_goal(antibodies, trials, 0, [0.9, 0.95, 0.7, 0.8], model, cfg) == 3
    assert choose_goal(antibodies, trials, 0, [0.9, 0.95, 0.8, 0.7], model, cfg) == 2
    # a best that does not wrap is kept, and so is a wrapped best with nothing better
    assert choose_goal(antibodies, trials, 2, [0.9, 0.95, 0.7, 0.8], model, cfg) == 2
    assert choose_goal(antibodies[:2], trials[:2], 0, [0.9, 0.95], model, cfg) == 0
    assert choose_goal(antibodies, trials, -1, [0.9] * 4, model, cfg) == -1


def test_training_on_a_repertoire_fits_its_trials_and_trains_on_the_chosen_antibody():
    force = np.array([2.0, 1.0, 1.0, 1.0, 1.0])
    posture = [[60.0, None]] * 5  # a force limit of None reads as NaN
    flexes = [_pressing_flex(SOFT, force) + d for d in (0.0, 2.0, 4.0)]
    trials = [_trial_at(f, force) | {"posture": posture} for f in flexes] + [{}]
    rows = trial_rows(trials)
    assert len(rows) == 3 and np.isnan(rows[0]["posture"][:, 1]).all()
    antibodies = [np.column_stack([np.full(5, 60.0), force])] * 4
    rewards = [0.9, 0.8, 0.7, 0.6]
    cfg = GraspConfig(td=replace(GraspConfig().td, episodes=300))
    policy, log, pick, model = train_on_repertoire(antibodies, trials, 1, rewards, seed=3,
                                                   config=cfg)
    fitted = fit_hand_model(rows, seed=3)
    np.testing.assert_array_equal(model.contact_deg, fitted.contact_deg)
    assert pick == choose_goal(antibodies, trials, 1, rewards, fitted, cfg)
    assert 300 * 5 <= log.episodes < 400 * 5 and model.n_trials == 3  # the config went through
    np.testing.assert_allclose(policy.goal, sensed_goal(antibodies[pick], trials[pick]))
    np.testing.assert_array_equal(policy.preshape, antibodies[pick])  # for rule `preshape`
