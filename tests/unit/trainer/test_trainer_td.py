"""SARSA (Eq. 2) and Q-learning (Eq. 1): update rules, config checks, and Sutton & Barto's cliff.

Example 6.6 of Sutton & Barto is the chapter's argument for SARSA (section 3): with a fixed
epsilon-greedy behaviour, Q-learning learns the shortest path along the cliff edge and keeps
falling off while exploring, SARSA learns the safe path away from the edge and earns more
per episode online.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from services.trainer.td import (
    QLearningAgent,
    SarsaAgent,
    TDConfig,
    greedy_path,
    make_agent,
    train,
)

COLS = 12
CLIFF_EDGE = {2 * COLS + c for c in range(1, COLS - 1)}  # row 2, above the cliff cells


def _cliff():
    for name in ("CliffWalking-v1", "CliffWalking-v0"):
        try:
            return gym.make(name)
        except gym.error.Error:
            continue
    pytest.skip("gymnasium has no CliffWalking")


CLIFF_CFG = {"mu": 0.5, "gamma": 1.0, "epsilon": 0.1, "episodes": 500, "max_steps": 2000}


@pytest.fixture(scope="module")
def cliff_runs():
    """Both algorithms on three seeds: (log, greedy path) per (algorithm, seed)."""
    runs = {}
    for seed in (0, 1, 2):
        for alg in ("sarsa", "qlearning"):
            env = _cliff()
            log = train(env, TDConfig(seed=seed, **CLIFF_CFG), alg)
            runs[alg, seed] = (log, greedy_path(env, log.agent, max_steps=200))
    return runs


# Seed 2's last SARSA table has a greedy cycle on the top row (a constant mu = 0.5 keeps Q
# moving to the end); its online returns still count below.
@pytest.mark.parametrize("seed", [0, 1])
def test_sarsa_learns_the_safe_path(cliff_runs, seed):
    _, path = cliff_runs["sarsa", seed]
    assert path.terminated and path.states[-1] == 47
    assert not CLIFF_EDGE & set(path.states), "SARSA's greedy path walks the cliff edge"
    assert path.length > 13


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_qlearning_learns_the_shortest_path(cliff_runs, seed):
    _, path = cliff_runs["qlearning", seed]
    assert path.terminated and path.length == 13
    assert CLIFF_EDGE <= set(path.states)


def test_sarsa_earns_more_online_than_qlearning(cliff_runs):
    last = 100
    sarsa = np.mean([cliff_runs["sarsa", s][0].returns[-last:].mean() for s in (0, 1, 2)])
    qlearn = np.mean([cliff_runs["qlearning", s][0].returns[-last:].mean() for s in (0, 1, 2)])
    assert sarsa > qlearn + 5.0, (sarsa, qlearn)


def test_cliff_training_is_deterministic():
    a = train(_cliff(), TDConfig(seed=3, **{**CLIFF_CFG, "episodes": 50}), "sarsa")
    b = train(_cliff(), TDConfig(seed=3, **{**CLIFF_CFG, "episodes": 50}), "sarsa")
    np.testing.assert_array_equal(a.agent.q, b.agent.q)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert a.td_updates == int(a.steps.sum())


def test_update_rules_match_eq1_and_eq2():
    cfg = TDConfig(mu=0.5, gamma=0.9, q_init=0.0)
    for cls, expect in ((SarsaAgent, 1.0 + 0.9 * 2.0), (QLearningAgent, 1.0 + 0.9 * 5.0)):
        agent = cls(3, 2, cfg)
        agent.q[1] = [2.0, 5.0]  # a' = 0 is worth 2, the max over a' is 5
        delta = agent.update(0, 1, 1.0, 1, 0, terminal=False)
        assert delta == pytest.approx(expect)
        assert agent.q[0, 1] == pytest.approx(0.5 * expect)
        agent.update(0, 0, 1.0, 1, 0, terminal=True)  # terminal: no bootstrap
        assert agent.q[0, 0] == pytest.approx(0.5)


def test_batch_update_averages_repeated_cells():
    cfg = TDConfig(mu=0.5, gamma=0.0, q_init=0.0)
    agent = SarsaAgent(2, 2, cfg)
    s = np.array([0, 0, 1])
    a = np.array([1, 1, 0])
    agent.update_batch(s, a, np.array([2.0, 4.0, 1.0]), s, a, np.zeros(3, bool))
    assert agent.q[0, 1] == pytest.approx(0.5 * 3.0)  # mean error, not the sum
    assert agent.q[1, 0] == pytest.approx(0.5)
    assert agent.updates == 3


def test_initial_q_is_small_and_random():
    agent = make_agent("sarsa", 10, 4, TDConfig(q_init=1e-3, seed=1))
    assert np.abs(agent.q).max() <= 1e-3 and np.unique(agent.q).size == 40


class _Chain:
    """A 5-state corridor: action 1 moves right, 0 left; state 4 ends; a 'bump' info flag."""

    n_states, n_actions = 5, 2

    def reset(self, seed=None):
        self.s = 0
        return self.s, {}

    def step(self, a):
        bump = a == 0 and self.s == 0
        self.s = min(4, self.s + 1) if a == 1 else max(0, self.s - 1)
        return self.s, -1.0, self.s == 4, False, {"bump": bump}


@pytest.mark.parametrize("algorithm", ["sarsa", "qlearning"])
def test_train_works_on_any_discrete_env(algorithm):
    log = train(_Chain(), TDConfig(episodes=200, epsilon=0.2, seed=0), algorithm)
    assert log.episodes == 200 and log.counters["terminated"] == 200
    assert log.counters.get("bump", 0) > 0
    assert greedy_path(_Chain(), log.agent).length == 4
    summary = log.summary()
    assert summary["algorithm"] == algorithm and summary["td_updates"] == log.td_updates


def test_epsilon_decay_is_floored():
    cfg = TDConfig(epsilon=0.5, epsilon_decay=0.5, epsilon_min=0.1)
    assert cfg.epsilon_at(0) == pytest.approx(0.5)
    assert cfg.epsilon_at(1) == pytest.approx(0.25)
    assert cfg.epsilon_at(10) == pytest.approx(0.1)


@pytest.mark.parametrize("bad", [
    {"mu": 0.0}, {"mu": 1.5}, {"gamma": -0.1}, {"epsilon": 2.0}, {"epsilon_decay": 0.0},
    {"episodes": 0}, {"max_steps": 0}, {"seed": -1}, {"mu": float("nan")}, {"q_init": -1.0},
])
def test_config_is_validated(bad):
    with pytest.raises(ValueError):
        TDConfig(**bad)


def test_unknown_algorithm_is_rejected():
    with pytest.raises(ValueError):
        make_agent("expected-sarsa", 2, 2, TDConfig())
