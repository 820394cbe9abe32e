"""The Gymnasium environment: checker, trial-based reward and termination, the servo command in
the observation, the registration's time limit, registration paths, seeding, refusals at make.

A lift (a grasp trial) costs about 0.2 s of CPU, so each test runs as few as it needs.
"""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import services.hand  # noqa: F401  (registers coda/HandGrasp-v0)
from services.hand import ENV_ID, MAX_EPISODE_STEPS
from services.hand.env import HandGraspEnv
from shared.objects import ObjectSpecError

OPEN = np.array([-1, -1, -1, -1, -1, -1], dtype=np.float32)  # stay open, do not lift


def _close_and_lift(env, target_deg: float, hold_steps: int = 3, seed: int = 0):
    """Scripted policy: move every command to target_deg, hold it a few steps, then lift."""
    obs, _ = env.reset(seed=seed)
    rewards, info, terminated, truncated = [], {}, False, False
    while not (terminated or truncated):
        cmd = obs[10:15]
        move = np.clip((target_deg - cmd) / env.unwrapped.move_deg, -1.0, 1.0)
        there = bool(np.allclose(cmd, target_deg))
        lift = 1.0 if there and hold_steps <= 0 else -1.0
        hold_steps -= there
        action = np.append(move, lift).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
    return rewards, terminated, info


def test_env_passes_the_gymnasium_checker_with_its_render_mode():
    env = gym.make(ENV_ID).unwrapped  # with its spec, so the checker makes the rgb_array env too
    try:
        check_env(env)
    finally:
        env.close()


def test_spaces_and_the_servo_command_is_observed():
    env = HandGraspEnv()
    try:
        assert env.action_space.shape == (6,) and env.observation_space.shape == (15,)
        obs, info = env.reset(seed=0)
        assert np.array_equal(obs[10:15], np.zeros(5))
        for _ in range(6):  # command 60 deg on every finger; the fingers stall on the cube
            obs, _, terminated, _, info = env.step(np.array([1, 1, 1, 1, 1, -1], np.float32))
        assert not terminated
        assert np.allclose(obs[10:15], 60.0) and np.allclose(info["command_deg"], 60.0)
        assert np.allclose(obs[:5], np.clip(info["flex_deg"], 0, 90), atol=1e-4)
        assert np.allclose(obs[5:10], np.clip(info["fsr_n"], 0, 20), atol=1e-4)
        assert np.all(obs[:5] < obs[10:15])  # the flex lags the command: the state it hides
    finally:
        env.close()


def test_a_closing_policy_succeeds_and_an_open_one_fails():
    env = gym.make(ENV_ID, obj="cube:0.05")
    try:
        rewards, terminated, info = _close_and_lift(env, 55.0)
        assert terminated and info["lifted"]
        assert info["success"] and info["is_success"] and info["held"]
        assert not info["broken"] and not info["damage"]
        assert info["lift_m"] > 0.06
        assert max(rewards[:-1]) > 0  # shaping: contact paid while closing ...
        assert sum(rewards) == pytest.approx(10.0)  # ... and telescoped away: the trial decides

        rewards, terminated, info = _close_and_lift(env, 0.0, hold_steps=0)
        assert terminated and info["lifted"] and len(rewards) == 1
        assert not info["success"] and not info["held"] and info["lift_m"] < 0.01
        assert info["failure"] == "not touched"  # the open hand, lifted
        assert sum(rewards) == pytest.approx(0.0)
        with pytest.raises(ResetNeeded):
            env.step(OPEN)
    finally:
        env.close()


def test_crushing_a_fragile_object_is_broken_and_crushing_the_hand_is_damage():
    env = gym.make(ENV_ID, obj="strawberry")  # catalogue: sphere 16 mm, break 5 N
    try:
        rewards, terminated, info = _close_and_lift(env, 90.0, hold_steps=10)
        assert terminated and info["broken"] and not info["success"] and not info["lifted"]
        assert info["failure"] == "broken"
        assert sum(rewards) == pytest.approx(-5.0)
        assert max(info["object_force_n"]) > 5.0
    finally:
        env.close()
    env = gym.make(ENV_ID, obj="cube:0.05")
    try:
        rewards, terminated, info = _close_and_lift(env, 90.0, hold_steps=10)
        assert terminated and info["damage"] and not info["broken"] and not info["success"]
        assert info["failure"] == "hand damage"
        assert sum(rewards) == pytest.approx(-5.0)
    finally:
        env.close()


def test_max_episode_steps_comes_from_the_registration_and_make_overrides_it():
    assert gym.spec(ENV_ID).max_episode_steps == MAX_EPISODE_STEPS == 40
    env = gym.make(ENV_ID, max_episode_steps=100)
    try:
        assert env.spec.max_episode_steps == 100
        env.reset(seed=0)
        for step in range(1, 101):
            _, _, terminated, truncated, info = env.step(OPEN)
            assert not terminated and truncated == (step == 100)
        assert "success" not in info  # cut by the limit before lifting: no trial ran
    finally:
        env.close()
    env = HandGraspEnv()  # no TimeLimit around it: no limit, the env never truncates
    try:
        env.reset(seed=0)
        assert not any(env.step(OPEN)[3] for _ in range(MAX_EPISODE_STEPS + 5))
    finally:
        env.close()


def _fresh_python(code: str, cwd) -> str:
    # cwd outside the checkout: as an installed package is used (the editable install's finder)
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_import_coda_registers_the_env_in_a_fresh_process(tmp_path):
    out = _fresh_python(
        "import sys, importlib.util, coda\n"
        "assert 'gymnasium' not in sys.modules  # coda stays quick to import\n"
        "importlib.util.find_spec('gymnasium')  # an availability check does not spend the hook\n"
        "import gymnasium as gym\n"
        "env = gym.make('coda/HandGrasp-v0')\n"
        "print(env.spec.max_episode_steps, env.observation_space.shape)\n",
        tmp_path,
    )
    assert out.split() == ["40", "(15,)"]


def test_the_entry_point_registers_the_env_without_importing_coda(tmp_path):
    out = _fresh_python(
        "import sys, importlib.metadata as md\n"
        "import gymnasium as gym\n"
        "eps = [e for e in md.entry_points(group='gymnasium.envs') if e.name == 'coda']\n"
        "assert eps, 'no gymnasium.envs entry point: reinstall the project (pip install -e .)'\n"
        "eps[0].load()()  # what gymnasium's plugin loader does with it\n"
        "env = gym.make('coda/HandGrasp-v0')\n"
        "assert 'coda' not in sys.modules\n"
        "print(env.spec.max_episode_steps)\n",
        tmp_path,
    )
    assert out.split() == ["40"]
    out = _fresh_python(  # gymnasium 1.x's own way: import the module named before the ':'
        "import gymnasium as gym\nprint(gym.make('coda:coda/HandGrasp-v0').spec.id)\n", tmp_path
    )
    assert out.split() == [ENV_ID]


def _rollout(seed: int, closing_steps: int = 8):
    env = gym.make(ENV_ID)
    try:
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        trace, rewards = [obs], []
        for step in range(closing_steps + 1):
            action = env.action_space.sample()
            action[5] = 1.0 if step == closing_steps else -1.0  # lift at the end
            action[:5] = np.abs(action[:5])  # random closing moves
            obs, reward, terminated, _, info = env.step(action)
            trace.append(obs)
            rewards.append(reward)
            if terminated:
                break
        outcome = {k: info.get(k) for k in ("success", "held", "lift_m", "slip_m")}
        return np.array(trace), rewards, outcome
    finally:
        env.close()


def test_seeded_rollouts_repeat_exactly_and_seeds_differ():
    a, ra, oa = _rollout(5)
    b, rb, ob = _rollout(5)
    c, _, _ = _rollout(6)
    assert np.array_equal(a, b) and ra == rb and oa == ob
    assert not np.array_equal(a, c)


def test_bad_object_specs_and_human_rendering_are_refused_at_make():
    with pytest.raises(ObjectSpecError, match="no_such_mesh.obj"):
        gym.make(ENV_ID, obj="mesh:no_such_mesh.obj@0.03")
    with pytest.raises(ObjectSpecError, match="cube:-1"):
        gym.make(ENV_ID, obj="cube:-1")
    with pytest.raises(ValueError, match="'human'.*rgb_array"):
        gym.make(ENV_ID, render_mode="human")
    env = gym.make(ENV_ID, render_mode="rgb_array_list")
    env.close()


def test_a_placement_seed_places_the_object_as_the_grasp_trial_does():
    from services.hand.sim import HandSim

    env = gym.make(ENV_ID)
    sim = HandSim()
    try:
        _, info = env.reset(seed=1, options={"placement_seed": 10_003})
        assert info["placement_seed"] == 10_003
        assert np.allclose(info["jitter"], sim.place("cube:0.05", seed=10_003, jitter_m=0.005))
        _, other = env.reset(seed=1)  # without the option: drawn from the env's generator
        assert not np.allclose(other["jitter"], info["jitter"])
        with pytest.raises(ValueError, match="placement_seed"):
            env.reset(options={"placement_seed": -1})
    finally:
        env.close()
        sim.close()
