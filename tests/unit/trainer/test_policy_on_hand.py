"""SARSA on the real pybullet hand: fitted from grasp trials, run closed loop from seeded random
start states, it reaches the goal in at least 99 % of runs and never crosses the damage
threshold while executing (the trainer issue's acceptance test)."""

from __future__ import annotations

import numpy as np
import pytest

from services.hand.sim import HandSim
from services.trainer.execute import SimHand, execute, grasp
from services.trainer.config import GraspConfig
from services.trainer.handmodel import fit_hand_model
from services.trainer.policy import GraspPolicy
from services.trainer.training import train_grasp_policy
from shared.ranges import DAMAGE_FORCE_N
from shared.schemas import PLACEMENT_JITTER_M

GOAL = np.array([[45.0, 3.0], [45.0, 1.0], [45.0, 1.0], [45.0, 1.0], [45.0, 1.0]])


@pytest.fixture(scope="module")
def sim():
    s = HandSim()
    yield s
    s.close()


def _fitted_policy(sim: HandSim, obj: str) -> GraspPolicy:
    rng = np.random.default_rng(3)
    postures = np.repeat(GOAL[None], 16, axis=0)
    postures[:, :, 0] += rng.uniform(-8, 8, (16, 5))
    trials = [r.to_dict() for r in sim.trials(obj, postures, np.arange(16))]
    rows = [{"posture": np.asarray(postures[i]), "flex_deg": np.asarray(t["flex_deg"]),
             "fsr_n": np.asarray(t["fsr_n"])} for i, t in enumerate(trials)]
    policy, _ = train_grasp_policy(GOAL, fit_hand_model(rows), GraspConfig(), "sarsa", seed=0)
    return policy


@pytest.mark.parametrize("obj", ["cube:0.05", "cylinder:0.025x0.06"])
def test_policy_reaches_goal_from_random_starts_without_damage(sim, obj):
    policy = _fitted_policy(sim, obj)
    hand = SimHand(sim)
    rng = np.random.default_rng(11)
    runs = 100
    reached = 0
    for i in range(runs):
        sim.place(obj, seed=i, jitter_m=PLACEMENT_JITTER_M)
        start = rng.uniform(0.0, 25.0, 5)  # seeded random start, short of contact
        run = execute(policy, hand, start_cmd=start)
        reached += run.reached
        assert not run.crossed_damage, (i, run.peak_force_n)
        assert np.all(run.peak_force_n <= DAMAGE_FORCE_N)
    assert reached / runs >= 0.99


def test_the_executed_grasp_lifts_the_object(sim):
    policy = _fitted_policy(sim, "cube:0.05")
    trial, run = grasp(policy, SimHand(sim), "cube:0.05", seed=5, jitter_m=PLACEMENT_JITTER_M)
    assert run.reached and trial["success"] and not trial["damage"]
    # the squeeze leaves no contact finger pressing lighter than the inner half of its band
    cfg, spec = policy.config, policy.spec
    light = spec.contact & (np.asarray(trial["fsr_n"]) < spec.target[:, 1] - cfg.squeeze.below_n)
    assert not light.any() or run.squeeze_steps == cfg.squeeze.steps, trial["fsr_n"]
    assert run.squeeze_steps > 0 and run.to_dict()["squeeze_steps"] == run.squeeze_steps


def test_policy_survives_the_message_round_trip(sim):
    from shared import codec

    policy = _fitted_policy(sim, "cube:0.05")
    back = GraspPolicy.from_message(codec.decode(codec.encode(policy.to_message())))
    np.testing.assert_array_equal(back.q, policy.q)
    flex, fsr = np.full(5, 20.0), np.zeros(5)
    np.testing.assert_array_equal(back.act(flex, fsr, np.full(5, 20.0))[0],
                                  policy.act(flex, fsr, np.full(5, 20.0))[0])
