"""Tabular temporal-difference agents: SARSA (Eq. 2) and Q-learning (Eq. 1) behind one interface.

The chapter picks SARSA because it is on-policy: its target Q(s', a') uses the action the
epsilon-greedy policy will really take, so it learns to keep away from states where exploration
is costly (the damage threshold, the cliff), while Q-learning's max over a' learns the shortest
path and pays for exploring next to the edge. Both agents share one training loop (appendix
lines 25-38); they differ only in `target`.

Everything here is pure logic over integer states and actions: any env with gymnasium-style
``reset(seed=...) -> (s, info)`` and ``step(a) -> (s', r, terminated, truncated, info)`` and
discrete spaces (``observation_space.n``/``action_space.n`` or ``n_states``/``n_actions``) works.
Randomness comes from one seeded ``numpy.random.Generator``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

ALGORITHMS = ("sarsa", "qlearning")


@dataclass(frozen=True)
class TDConfig:
    """Learning parameters of appendix lines 2-4 plus the loop bounds of lines 26 and 29.

    mu: step size (0, 1], multiplied by `mu_decay` after every episode and floored at `mu_min`
    (a decaying step lets the table settle where noisy or aliased states keep moving it);
    gamma: discount [0, 1]; epsilon: exploration rate [0, 1], multiplied by `epsilon_decay`
    after every episode and floored at `epsilon_min`; episodes: training
    scenarios m (line 26); max_steps: cap on one episode (the chapter loops until the goal,
    line 29, which an untrained policy may never reach); q_init: half-width of the "small random
    values" Q starts from (line 25).
    """

    mu: float = 0.5
    gamma: float = 0.95
    epsilon: float = 0.1
    epsilon_decay: float = 1.0
    epsilon_min: float = 0.0
    episodes: int = 500
    max_steps: int = 1000
    seed: int = 0
    q_init: float = 1e-3
    mu_decay: float = 1.0
    mu_min: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            "mu": 0.0 < self.mu <= 1.0,
            "gamma": 0.0 <= self.gamma <= 1.0,
            "epsilon": 0.0 <= self.epsilon <= 1.0,
            "epsilon_decay": 0.0 < self.epsilon_decay <= 1.0,
            "epsilon_min": 0.0 <= self.epsilon_min <= 1.0,
            "episodes": isinstance(self.episodes, int) and self.episodes >= 1,
            "max_steps": isinstance(self.max_steps, int) and self.max_steps >= 1,
            "seed": isinstance(self.seed, int) and self.seed >= 0,
            "q_init": self.q_init >= 0.0 and np.isfinite(self.q_init),
            "mu_decay": 0.0 < self.mu_decay <= 1.0,
            "mu_min": 0.0 <= self.mu_min <= 1.0,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not ok or (isinstance(value, float) and not np.isfinite(value)):
                raise ValueError(f"TDConfig.{name}={value!r} is out of range")

    def epsilon_at(self, episode: int | np.ndarray) -> float | np.ndarray:
        """Exploration rate for a 0-based episode index (decayed, floored)."""
        return np.maximum(self.epsilon_min, self.epsilon * self.epsilon_decay ** episode)

    def mu_at(self, episode: float) -> float:
        """Step size for a 0-based episode index (decayed, floored)."""
        return float(max(self.mu_min, self.mu * self.mu_decay ** episode))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class TabularAgent:
    """A Q table (n_states, n_actions) with epsilon-greedy selection and a TD update.

    Subclasses define `target(s', a')`, the bootstrap value the TD error is built from.
    Scalar methods serve the generic loop; the `*_batch` methods let a vectorised env (many
    episodes side by side, see grasp.py) update one table per step.
    """

    name = "td"

    def __init__(self, n_states: int, n_actions: int, config: TDConfig,
                 rng: np.random.Generator | None = None) -> None:
        if n_states < 1 or n_actions < 1:
            raise ValueError("need at least one state and one action")
        self.config = config
        self.n_states = int(n_states)
        self.n_actions = int(n_actions)
        self.rng = rng if rng is not None else np.random.default_rng(config.seed)
        # Appendix line 25: Q <- small random values (also breaks greedy ties at random).
        self.q = self.rng.uniform(-config.q_init, config.q_init, (self.n_states, self.n_actions))
        self.mu = config.mu  # the training loop lowers it as config.mu_at says
        self.updates = 0

    # -- action selection (appendix lines 28 and 32) -------------------------------------
    def greedy(self, s: int) -> int:
        return int(np.argmax(self.q[s]))

    def act(self, s: int, epsilon: float) -> int:
        """Epsilon-greedy: a random action with probability epsilon, else the greedy one."""
        if epsilon > 0.0 and self.rng.random() < epsilon:
            return int(self.rng.integers(self.n_actions))
        return int(np.argmax(self.q[s]))

    def act_batch(self, s: np.ndarray, epsilon: float | np.ndarray) -> np.ndarray:
        a = np.argmax(self.q[s], axis=-1)
        explore = self.rng.random(a.shape) < epsilon
        if explore.any():
            a[explore] = self.rng.integers(self.n_actions, size=int(explore.sum()))
        return a

    # -- the TD update (appendix line 33) ------------------------------------------------
    def target(self, s2, a2):
        raise NotImplementedError

    def update(self, s: int, a: int, r: float, s2: int, a2: int, terminal: bool) -> float:
        """One TD step; a terminal s' has value 0. Returns the TD error."""
        boot = 0.0 if terminal else self.config.gamma * float(self.target(s2, a2))
        delta = r + boot - self.q[s, a]
        self.q[s, a] += self.mu * delta
        self.updates += 1
        return float(delta)

    def update_batch(self, s: np.ndarray, a: np.ndarray, r: np.ndarray, s2: np.ndarray,
                     a2: np.ndarray, terminal: np.ndarray) -> None:
        """Simultaneous TD steps from one Q snapshot; cells hit twice get the mean error.

        Averaging (rather than summing) keeps the effective step size at mu when parallel
        episodes visit the same (s, a), so the batch update stays a proper Eq. 1/Eq. 2 step.
        """
        boot = np.where(terminal, 0.0, self.config.gamma * self.target(s2, a2))
        delta = r + boot - self.q[s, a]
        cell = s * self.n_actions + a
        size = self.q.size
        total = np.bincount(cell, weights=delta, minlength=size)
        count = np.bincount(cell, minlength=size)
        hit = count > 0
        flat = self.q.reshape(-1)
        flat[hit] += self.mu * total[hit] / count[hit]
        self.updates += len(cell)


class SarsaAgent(TabularAgent):
    """Eq. 2, on-policy: bootstraps on the action a' the epsilon-greedy policy chose."""

    name = "sarsa"

    def target(self, s2, a2):
        return self.q[s2, a2]


class QLearningAgent(TabularAgent):
    """Eq. 1, off-policy: bootstraps on max over a' of Q(s', a'), whatever is done next."""

    name = "qlearning"

    def target(self, s2, a2):
        return self.q[s2].max(axis=-1)


def make_agent(algorithm: str, n_states: int, n_actions: int, config: TDConfig,
               rng: np.random.Generator | None = None) -> TabularAgent:
    """'sarsa' (Eq. 2, the chapter's choice) or 'qlearning' (Eq. 1)."""
    classes = {"sarsa": SarsaAgent, "qlearning": QLearningAgent}
    if algorithm not in classes:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, not {algorithm!r}")
    return classes[algorithm](n_states, n_actions, config, rng)


@dataclass
class TrainingLog:
    """What a training run did: per-episode return and length, and totals.

    `counters` counts episode outcomes ("terminated", "truncated") and every info key an env
    flagged true during a step (e.g. "damage" for the grasp env, "cliff" where an env reports it).
    """

    algorithm: str
    returns: np.ndarray
    steps: np.ndarray
    td_updates: int
    episodes: int
    wall_time_s: float
    counters: dict[str, int] = field(default_factory=dict)
    extra: dict[str, float] = field(default_factory=dict)
    agent: TabularAgent | None = field(default=None, repr=False)

    @property
    def updates_per_s(self) -> float:
        return self.td_updates / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    def summary(self) -> dict[str, Any]:
        """Plain values for logs and benchmarks."""
        return {
            "algorithm": self.algorithm,
            "episodes": self.episodes,
            "td_updates": self.td_updates,
            "wall_time_s": self.wall_time_s,
            "updates_per_s": self.updates_per_s,
            "mean_return": float(np.mean(self.returns)) if len(self.returns) else 0.0,
            "mean_steps": float(np.mean(self.steps)) if len(self.steps) else 0.0,
            **{f"n_{k}": v for k, v in self.counters.items()},
            **self.extra,
        }


def _space_size(env: Any, attr: str, space: str) -> int:
    if hasattr(env, attr):
        return int(getattr(env, attr))
    return int(getattr(env, space).n)


def train(env: Any, config: TDConfig, algorithm: str = "sarsa",
          agent: TabularAgent | None = None) -> TrainingLog:
    """Appendix lines 25-38 on any discrete env: m episodes of epsilon-greedy TD control.

    Each episode starts where the env's reset puts it (the grasp env draws a random state,
    line 27); the first reset is seeded with config.seed so the whole run is reproducible.
    Pass `agent` to continue training an existing table.
    """
    n_s = _space_size(env, "n_states", "observation_space")
    n_a = _space_size(env, "n_actions", "action_space")
    if agent is None:
        agent = make_agent(algorithm, n_s, n_a, config)
    returns = np.zeros(config.episodes)
    steps = np.zeros(config.episodes, dtype=np.int64)
    counters: dict[str, int] = {"terminated": 0, "truncated": 0}
    start_updates = agent.updates
    t0 = time.perf_counter()
    for ep in range(config.episodes):
        eps = float(config.epsilon_at(ep))
        agent.mu = config.mu_at(ep)
        s, _ = env.reset(seed=config.seed if ep == 0 else None)
        a = agent.act(int(s), eps)  # line 28
        total, n = 0.0, 0
        while True:  # line 29: until the goal (or the step cap)
            s2, r, terminated, truncated, info = env.step(a)  # lines 30-31
            n += 1
            total += float(r)
            for k, v in info.items():
                if v is True:
                    counters[k] = counters.get(k, 0) + 1
            a2 = agent.act(int(s2), eps)  # line 32
            agent.update(int(s), a, float(r), int(s2), a2, bool(terminated))  # line 33
            s, a = s2, a2  # lines 34-35
            if terminated or truncated or n >= config.max_steps:
                counters["terminated" if terminated else "truncated"] += 1
                break
        returns[ep], steps[ep] = total, n
    wall = time.perf_counter() - t0
    return TrainingLog(agent.name, returns, steps, agent.updates - start_updates,
                       config.episodes, wall, counters, agent=agent)


@dataclass
class GreedyPath:
    """One greedy rollout: states visited (start included), actions, return, outcome."""

    states: list[int]
    actions: list[int]
    total_reward: float
    terminated: bool

    @property
    def length(self) -> int:
        return len(self.actions)


def greedy_path(env: Any, q: np.ndarray | TabularAgent, max_steps: int = 1000,
                seed: int | None = None) -> GreedyPath:
    """Follow argmax Q from the env's reset state (no exploration) until done or max_steps."""
    table = q.q if isinstance(q, TabularAgent) else np.asarray(q)
    s, _ = env.reset(seed=seed)
    states, actions, total, terminated = [int(s)], [], 0.0, False
    for _ in range(max_steps):
        a = int(np.argmax(table[int(s)]))
        s, r, terminated, truncated, _ = env.step(a)
        states.append(int(s))
        actions.append(a)
        total += float(r)
        if terminated or truncated:
            break
    return GreedyPath(states, actions, total, bool(terminated))
