"""The Gymnasium environment: registered, passes the checker, seeded rollouts repeat."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import services.hand  # noqa: F401  (registers coda/HandGrasp-v0)
from services.hand import ENV_ID
from services.hand.env import HandGraspEnv


def test_env_passes_the_gymnasium_checker():
    env = HandGraspEnv()
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


def _rollout(seed: int, steps: int = 12):
    env = gym.make(ENV_ID)
    try:
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        trace, rewards = [obs], []
        for _ in range(steps):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            trace.append(obs)
            rewards.append(reward)
            if terminated or truncated:
                break
        return np.array(trace), rewards
    finally:
        env.close()


def test_seeded_rollouts_match_and_seeds_differ():
    a, ra = _rollout(5)
    b, rb = _rollout(5)
    c, _ = _rollout(6)
    assert np.array_equal(a, b) and ra == rb
    assert not np.array_equal(a, c)


def test_closing_earns_grip_reward_and_crushing_terminates():
    env = HandGraspEnv(max_steps=30)
    try:
        env.reset(seed=0)
        close = np.ones(5, dtype=np.float32)
        rewards, terminated = [], False
        for _ in range(30):
            _, reward, terminated, truncated, info = env.step(close)
            rewards.append(reward)
            if terminated or truncated:
                break
        assert max(rewards) > 0.4  # the fingers found the object and pressed
        assert terminated and info["damage"]  # closing all the way crushes it
    finally:
        env.close()
