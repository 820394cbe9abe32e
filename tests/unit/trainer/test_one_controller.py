"""One controller: the closed loop the live hand runs (execute, then the squeeze) runs on the
model hand too, through the Hand protocol; the names other code imports stay importable."""

from __future__ import annotations

import inspect
from dataclasses import replace

import numpy as np
import pytest

import services.trainer.grasp as grasp_module
from services.trainer import execute as execute_module
from services.trainer.config import GraspConfig, ablate
from services.trainer.execute import Execution, Hand, SimHand, TrialHand, execute, grasp, squeeze
from services.trainer.handlink import HandLink
from services.trainer.handmodel import HandModel
from services.trainer.training import train_grasp_policy, train_on_repertoire
from shared.ranges import DAMAGE_FORCE_N

SOFT = HandModel([25, 28, 28, 28, 26], [0.17, 0.045, 0.04, 0.045, 0.05], 0.3)
GOAL = np.array([[60, 4.0], [55, 1.2], [55, 1.2], [55, 1.2], [55, 1.0]])
FAST = GraspConfig(td=replace(GraspConfig().td, episodes=1500))


@pytest.fixture(scope="module")
def policy():
    return train_grasp_policy(GOAL, SOFT, FAST, seed=3)[0]


def test_every_hand_implements_the_protocol():
    assert isinstance(SOFT, Hand) and not isinstance(SOFT, TrialHand)  # no scene on a model
    assert isinstance(SimHand(sim=None), TrialHand)
    for name in ("command", "scene"):
        assert callable(getattr(HandLink, name))
    assert list(inspect.signature(HandLink.command).parameters) == [
        "self", "angles", "force_limit"]
    assert list(inspect.signature(HandModel.command).parameters) == [
        "self", "angles", "force_limit"]


def test_the_model_hand_answers_a_command_and_honours_force_limits():
    hand = HandModel([40] * 5, 0.2, 0.1)  # noise-free
    free = hand.command(np.full(5, 60.0))
    np.testing.assert_allclose(free["fsr_n"], 4.0)  # 0.2 N/deg x 20 deg past contact
    limited = hand.command(np.full(5, 60.0), np.array([1.0, 2.0, np.nan, 10.0, 0.0]))
    np.testing.assert_allclose(limited["fsr_n"], [1.0, 2.0, 4.0, 4.0, 0.0])
    np.testing.assert_allclose(limited["flex_deg"], [40.5, 41.0, 42.0, 42.0, 40.0])


def test_the_second_runner_is_gone():
    assert not hasattr(grasp_module, "run_closed_loop")
    assert not hasattr(execute_module, "run_closed_loop")


class LightModelHand:
    """The model hand, except that the first time every finger is at its goal it reads the
    contact fingers at the low edge of their band, as the prism did on the pybullet hand."""

    def __init__(self, model: HandModel, policy) -> None:
        self.model, self.policy, self.calls = model, policy, []

    def command(self, angles, force_limit=None):
        self.calls.append(force_limit is not None)
        return self.model.command(angles, force_limit)


def _light_start(policy, model):
    t, k = policy.target, model.stiffness
    light = np.maximum(t[:, 1] - 0.45, 0.0)
    return np.where(policy.spec.contact, model.contact_deg + light / k, t[:, 0])


def test_the_model_loop_squeezes_as_the_live_one_does(policy):
    model = HandModel(SOFT.contact_deg, SOFT.stiffness, SOFT.compliance)  # noise-free
    hand = LightModelHand(model, policy)
    run = execute(policy, hand, start_cmd=_light_start(policy, model))
    assert run.reached and run.steps == 1  # at the low edge of the band: the loop is done
    squeeze(policy, hand, run)
    assert run.squeeze_steps > 0 and all(hand.calls[1:])  # under the hold's force limits
    t, below = policy.target[:, 1], policy.config.squeeze.below_n
    fsr = np.asarray(run.final_fsr_n)
    assert np.all(fsr[policy.spec.contact] >= t[policy.spec.contact] - below)
    # with the rule ablated the same loop holds where it stopped
    off = train_grasp_policy(GOAL, SOFT, ablate(FAST, ["squeeze"]), seed=3)[0]
    run_off = execute(off, LightModelHand(model, off), start_cmd=_light_start(off, model))
    squeeze(off, LightModelHand(model, off), run_off)
    assert run_off.squeeze_steps == 0


class Recorder:
    """A hand that records the commands it gets and answers from a script."""

    def __init__(self, readings):
        self.readings, self.sent = list(readings), []

    def command(self, angles, force_limit=None):
        self.sent.append(np.asarray(angles, float))
        flex, fsr = self.readings.pop(0) if len(self.readings) > 1 else self.readings[0]
        return {"flex_deg": np.asarray(flex, float), "fsr_n": np.asarray(fsr, float)}


def test_the_peak_force_covers_the_last_reading(policy):
    """A run that ends on its step limit: the reading that answers its last command counts
    (before, only readings the policy had acted on did)."""
    calm = (np.full(5, 10.0), np.zeros(5))
    last = (np.full(5, 10.0), np.array([0.0, 0.0, 0.0, 0.0, 7.0]))
    run = execute(policy, Recorder([calm, calm, last]), max_steps=2)
    assert run.steps == 2 and not run.reached
    assert run.peak_force_n[4] == 7.0 and run.crossed_damage == (7.0 > DAMAGE_FORCE_N[4])


def test_execute_clips_the_start_command(policy):
    hand = Recorder([(np.zeros(5), np.zeros(5))])
    execute(policy, hand, max_steps=1, start_cmd=np.array([-5.0, 0, 10, 95, 200]))
    np.testing.assert_array_equal(hand.sent[0], [0, 0, 10, 90, 90])


def test_the_benchmarks_imports_keep_their_signatures():
    # coda/bench_grasp.py: `from services.trainer.execute import SimHand, grasp` and
    # `from services.trainer.grasp import train_on_repertoire`
    assert grasp_module.train_on_repertoire is train_on_repertoire
    params = list(inspect.signature(train_on_repertoire).parameters)
    assert params[:7] == ["antibodies", "trials", "best_index", "expected_reward", "algorithm",
                          "seed", "task_reward"]
    assert list(inspect.signature(grasp).parameters) == ["policy", "hand", "obj", "seed",
                                                        "jitter_m"]
    assert list(inspect.signature(SimHand).parameters)[0] == "sim"
    assert isinstance(Execution(), Execution)


class SceneModelHand:
    """The model hand with a scene whose lift says what the test asks (as a hand would)."""

    hand = "scene-model"

    def __init__(self, lift: dict) -> None:
        self.model, self.lift = HandModel([40] * 5, 0.2, 0.1), lift

    def command(self, angles, force_limit=None):
        return self.model.command(angles, force_limit)

    def scene(self, action, **kw):
        return dict(self.lift) if action == "lift" else {}


@pytest.mark.parametrize("lift_says, trial_says", [
    ("broken", "broken"),  # crushed and the hand damaged: broken first, as FAILURES orders
    ("dropped in the hold", "hand damage"),  # damage in the closure outranks the drop
    (None, None),  # a hand that does not say (the serial bridge): nothing is made up
])
def test_the_grasp_reports_why_it_failed_in_the_order_of_failures(policy, lift_says, trial_says):
    lift = {"success": False, "lift_m": 0.0, "slip_m": 0.0, "broken": lift_says == "broken",
            "peak_force_n": [DAMAGE_FORCE_N + 5.0] * 5}
    if lift_says:
        lift["failure"] = lift_says
    trial, _ = grasp(policy, SceneModelHand(lift), "cube:0.05", 0, 0.005)
    assert trial["damage"] is True
    assert trial.get("failure") == trial_says
