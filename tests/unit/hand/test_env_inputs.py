"""The Gymnasium environment refuses what it cannot honour: actions outside the action space,
steps after the episode ended (terminated or truncated), use after close(), and bad arguments
and reset options, each with an error naming the fault. No test here runs a grasp trial.
"""

from __future__ import annotations

import math
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ClosedEnvironmentError

import services.hand  # noqa: F401  (registers coda/HandGrasp-v0)
from services.hand import ENV_ID
from services.hand.env import HandGraspEnv
from shared.objects import ObjectSpecError

OPEN = np.array([-1, -1, -1, -1, -1, -1], dtype=np.float32)  # stay open, do not lift
LIFT = np.array([0, 0, 0, 0, 0, 1], dtype=np.float32)


@pytest.fixture(scope="module")
def env():
    hand = HandGraspEnv()
    yield hand
    hand.close()


@pytest.mark.parametrize(
    ("action", "named"),
    [
        ([5, 5, 5, 5, 5, -1], r"action\[0\] \(thumb move\) = 5\.0, .*action\[4\] \(little"),
        ([0, 0, -1.5, 0, 0, -1], r"action\[2\] \(middle move\) = -1\.5 "),
        ([0, 0, 0, 0, 0, 1e9], r"action\[5\] \(lift\) = 1000000000\.0 "),
        ([0, 0, 0, 0, 1.001, -1], r"action\[4\] \(little move\) = 1\.001 "),
    ],
)
def test_an_action_outside_the_bounds_is_refused_not_clamped(env, action, named):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"outside the action space's bounds -1\.\.1: " + named):
        env.step(np.array(action))
    obs, *_ = env.step(OPEN)  # refused before anything moved: the episode goes on
    assert np.array_equal(obs[10:15], np.zeros(5))


def test_float32_round_off_at_the_bounds_is_accepted(env):
    env.reset(seed=0)
    obs, *_ = env.step(np.array([1 + 5e-7, 1, 1, 1, 1, -1 - 5e-7]))
    assert np.allclose(obs[10:15], 10.0)  # one full move, not more


def test_wrong_shapes_and_non_finite_actions_are_still_refused(env):
    env.reset(seed=0)
    for bad in ([0, 0, 0, 0, 0], [0, 0, 0, 0, 0, math.nan], [0, 0, 0, 0, math.inf, -1]):
        with pytest.raises(ValueError, match="6 finite values"):
            env.step(bad)


def test_using_a_closed_env_is_a_clear_error_and_closing_twice_is_fine():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    env.close()
    env.close()
    for call in (lambda: env.step(OPEN), lambda: env.reset(seed=0), env.unwrapped.render):
        with pytest.raises(ClosedEnvironmentError, match="closed; make a new one"):
            call()


@pytest.mark.parametrize("obj", [None, 42, 0.05, ["cube:0.05"]])
def test_an_object_that_is_not_a_spec_is_refused_naming_it(obj):
    with pytest.raises(ObjectSpecError, match=r"obj must be .*got " + re.escape(repr(obj))):
        gym.make(ENV_ID, obj=obj)


def test_a_reset_object_that_is_not_a_spec_is_refused_naming_it(env):
    for obj in (None, 42):
        with pytest.raises(ObjectSpecError, match=rf"options\['object'\] must be .*got {obj!r}"):
            env.reset(options={"object": obj})
    with pytest.raises(ObjectSpecError, match="nosuch"):
        env.reset(options={"object": "nosuch"})


@pytest.mark.parametrize(
    "name",
    ["success_reward", "broken_penalty", "damage_penalty", "contact_weight", "force_weight"],
)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, "ten", None])
def test_reward_weights_must_be_finite_numbers(name, value):
    with pytest.raises(ValueError, match=rf"{name} must be a finite number, got {value!r}"):
        HandGraspEnv(**{name: value})


def test_unknown_reset_options_are_refused_naming_the_key_and_the_accepted_ones(env):
    with pytest.raises(ValueError, match=r"'colour'.*accepted: 'object', 'placement_seed'"):
        env.reset(seed=0, options={"colour": "red"})
    with pytest.raises(ValueError, match="options must be a dict"):
        env.reset(seed=0, options=["placement_seed"])
    _, info = env.reset(seed=0, options={"placement_seed": 7})  # the accepted ones still work
    assert info["placement_seed"] == 7


def test_a_refused_reset_leaves_the_generator_as_it_was(env):
    env.reset(seed=3)
    _, want = env.reset()  # the second placement of seed 3's generator
    env.reset(seed=3)
    for bad in ({"colour": "red"}, {"placement_seed": -1}, {"object": "mesh:no_such.obj@0.03"}):
        with pytest.raises(ValueError):  # ObjectSpecError is a ValueError
            env.reset(seed=4, options=bad)
    _, got = env.reset()
    assert got["placement_seed"] == want["placement_seed"]
    assert env.obj.text == "cube:0.05"  # the object a refused reset named was not taken
