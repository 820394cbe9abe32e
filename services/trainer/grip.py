"""The grip table: SARSA learnt from grasp episodes on the hand itself (rule `grip`, issue 16).

The per-finger tables learn on the fitted one-finger hinge model, where the best policy is
"close if under, open if over"; the drops and crushes of the object-physics world happen
after that, and depend on what one finger cannot see. Here an episode is one whole grasp on
the hand (a `TrialHand`: place, close, adjust, lift and shake, open): the hand closes to the
chosen antibody under its own force limits, then the table moves the grip, and the lift's
outcome is the reward. The state is the grip's, from the sensors only (so it works on a real
hand): fingers touching (<= 1, 2-3, >= 4), the total contact force against the antibody's
force limits (`level_edges`), the thumb's force against the other fingers' mean, relative to
the same ratio in the antibody (`balance_edges`), and slip (a contact force fell by more than
slip_drop_n since the last reading): 3 x 5 x 3 x 2 = 90 states by default, 5 actions. Q
starts with "hold" at the chosen antibody's own record in the evaluator's trials (rule
`own_prior`; or every trial of the repertoire, and prior_hold elsewhere), so an untried
state keeps the antibody's own grip; the table sent keeps "hold" where a move was tried
fewer than `min_visits` times (SPIBB). SARSA (Eq. 2) or Q-learning (Eq. 1),
`services.trainer.td`. Pure logic over the `TrialHand` protocol: no bus import.
docs/sarsa.md, *The grip table*.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from shared.ranges import (
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    DAMAGE_FORCE_N,
    N_FINGERS,
    damaged,
    held_cleanly,
)

from .config import GraspConfig, GripRule
from .td import TDConfig, make_agent

GRIP_ACTIONS = ("hold", "tighten", "loosen", "thumb_up", "thumb_down")
HOLD, TIGHTEN, LOOSEN, THUMB_UP, THUMB_DOWN = range(len(GRIP_ACTIONS))
_THUMB = 0
_EPS_N = 0.05


def n_grip_states(rule: GripRule) -> int:
    return 3 * (len(rule.level_edges) + 1) * (len(rule.balance_edges) + 1) * 2


def _finite_limits(antibody: np.ndarray, touch_n: float) -> np.ndarray:
    return np.clip(np.nan_to_num(antibody[:, 1], nan=touch_n), touch_n, None)


def grip_state(fsr_n, last_fsr_n, antibody: np.ndarray, rule: GripRule,
               touch_n: float) -> int:
    """The grip's state index from one reading (and the one before it, for slip)."""
    force = np.asarray(fsr_n, dtype=np.float64)
    touching = force >= touch_n
    n = int(touching.sum())
    touch_bin = 0 if n <= 1 else (1 if n <= 3 else 2)
    limits = _finite_limits(antibody, touch_n)  # each >= touch_n
    wanted = float(limits.sum())
    level = float(force[touching].sum()) / max(wanted, _EPS_N)
    level_bin = int(np.searchsorted(rule.level_edges, level, side="right"))
    others = touching.copy()
    others[_THUMB] = False
    if touching[_THUMB] and others.any():
        ratio = (force[_THUMB] + _EPS_N) / (force[others].mean() + _EPS_N)
        ref = (limits[_THUMB] + _EPS_N) / (limits[1:].mean() + _EPS_N)
        balance_bin = int(np.searchsorted(rule.balance_edges, ratio / ref, side="right"))
    else:
        balance_bin = 0 if others.any() else len(rule.balance_edges)  # thumb off / thumb only
    slip = 0
    if last_fsr_n is not None:
        last = np.asarray(last_fsr_n, dtype=np.float64)
        slip = int(np.any((last >= touch_n) & (force < last - rule.slip_drop_n)))
    n_level, n_bal = len(rule.level_edges) + 1, len(rule.balance_edges) + 1
    return ((touch_bin * n_level + level_bin) * n_bal + balance_bin) * 2 + slip


def adjust(action: int, angles: np.ndarray, limits: np.ndarray, rule: GripRule,
           safe_n: np.ndarray, touch_n: float) -> tuple[np.ndarray, np.ndarray]:
    """The command after a grip move: force limits scaled by 1 +- step_fraction (every
    finger, or the thumb alone), kept between touch_n and the shield's safe force; tightening
    also closes by close_deg, so a finger short of the object reaches it."""
    angles, limits = angles.copy(), limits.copy()
    up, down = 1.0 + rule.step_fraction, 1.0 - rule.step_fraction
    if action == TIGHTEN:
        limits *= up
        angles += rule.close_deg
    elif action == LOOSEN:
        limits *= down
    elif action == THUMB_UP:
        limits[_THUMB] *= up
        angles[_THUMB] += rule.close_deg
    elif action == THUMB_DOWN:
        limits[_THUMB] *= down
    return (np.clip(angles, ANGLE_MIN_DEG, ANGLE_MAX_DEG),
            np.clip(limits, touch_n, np.maximum(safe_n, touch_n)))


def outcome_reward(lifted: dict, limits: np.ndarray, antibody: np.ndarray, rule: GripRule,
                   touch_n: float, max_slip_m: float = 0.015) -> float:
    """The reward of "hold": the lift and shake's outcome, and the chapter's pull toward the
    antibody (similarity of the final force limits to its own)."""
    held = bool(lifted.get("held", lifted.get("success", False)))
    slip = float(lifted.get("slip_m", 0.0) or 0.0)
    e = (limits - _finite_limits(antibody, touch_n)) / rule.sigma_force_n
    similarity = float(np.exp(-0.5 * np.mean(e * e)))
    return (rule.w_hold * held - rule.w_drop * (not held)
            - rule.w_slip * min(1.0, slip / max_slip_m)
            - rule.w_break * bool(lifted.get("broken", False))
            - rule.w_damage * bool(lifted.get("damage", False))
            + rule.w_sim * (similarity - 1.0))


@dataclass
class GripRun:
    """Where one grip left the hand: the command held, the moves made, the peak force."""

    angles: np.ndarray
    limits: np.ndarray
    moves: list = field(default_factory=list)
    peak_force_n: np.ndarray = field(default_factory=lambda: np.zeros(N_FINGERS))
    flex_deg: list = field(default_factory=list)
    fsr_n: list = field(default_factory=list)
    damaged: bool = False


class GripTable:
    """Q over the grip's states and moves, with the antibody it adjusts."""

    def __init__(self, q: np.ndarray, antibody: np.ndarray, config: GraspConfig) -> None:
        rule = config.grip
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (n_grip_states(rule), len(GRIP_ACTIONS)) or not np.all(np.isfinite(q)):
            raise ValueError(f"grip Q must be finite with shape "
                             f"{(n_grip_states(rule), len(GRIP_ACTIONS))}, got {q.shape}")
        a = np.asarray(antibody, dtype=np.float64)
        if a.shape != (N_FINGERS, 2) or not np.all(np.isfinite(a[:, 0])):
            raise ValueError("the grip's antibody must have shape (5, 2) with finite angles")
        a = np.column_stack([a[:, 0], _finite_limits(a, config.touch_force_n)])
        self.q, self.antibody, self.config = q, a, config
        self.safe_n = config.safe_fraction * DAMAGE_FORCE_N

    def run(self, hand, choose) -> tuple[GripRun, list[tuple[int, int, float]]]:
        """Close to the antibody, then move the grip with `choose(state) -> action` until
        "hold" or max_adjust moves; the hand is left holding the last command. Returns the
        run and the (state, action, reward) of each move, "hold" last with reward 0 (its
        reward is the lift's, which the caller adds)."""
        cfg, rule = self.config, self.config.grip
        touch = cfg.touch_force_n
        angles = np.clip(self.antibody[:, 0], ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        limits = np.clip(self.antibody[:, 1], touch, self.safe_n)  # finite since __init__
        run = GripRun(angles, limits)
        last = state = None
        for _ in range(rule.closure_commands):
            last, state = state, hand.command(angles, limits)
            run.peak_force_n = np.maximum(run.peak_force_n, state["fsr_n"])
        path = []
        for k in range(rule.max_adjust + 1):
            s = grip_state(state["fsr_n"], None if last is None else last["fsr_n"],
                           self.antibody, rule, touch)
            a = HOLD if k == rule.max_adjust else int(choose(s))
            if a == HOLD:
                path.append((s, a, 0.0))
                break
            run.angles, run.limits = adjust(a, run.angles, run.limits, rule, self.safe_n, touch)
            run.moves.append(GRIP_ACTIONS[a])
            for _ in range(rule.adjust_commands):
                last, state = state, hand.command(run.angles, run.limits)
                run.peak_force_n = np.maximum(run.peak_force_n, state["fsr_n"])
            path.append((s, a, -rule.step_cost))
            if damaged(run.peak_force_n):
                run.damaged = True
                break
        run.flex_deg = np.asarray(state["flex_deg"], float).tolist()
        run.fsr_n = np.asarray(state["fsr_n"], float).tolist()
        return run, path

    def greedy(self, s: int) -> int:
        return int(np.argmax(self.q[s]))

    def to_message(self) -> dict:
        return {"q": self.q.astype(np.float32), "antibody": self.antibody}

    @classmethod
    def from_message(cls, d: dict, config: GraspConfig) -> GripTable:
        return cls(np.asarray(d["q"], dtype=np.float64), np.asarray(d["antibody"], float), config)


def _initial_q(antibody: np.ndarray, trials: list, rule: GripRule, touch_n: float,
               rng: np.random.Generator, own: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Q and its visit counts before the first episode: "hold" at prior_hold (counted as one
    visit) and small random values elsewhere (appendix line 25), then each of the evaluator's
    trials as a one-step "hold" episode at the state its closure reached, averaged in. With
    rule.own_prior, only `own` (the chosen antibody's trial result) counts: "hold" starts at
    the mean reward of its placements, and those whose reading it kept are averaged in."""
    return _q_from(_prior(antibody, trials, rule, touch_n, own), rule, rng)


def _q_from(prior: tuple[list[tuple[int, float]], float], rule: GripRule,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`_initial_q` from what `_prior` read, so that train_grip reads the trials once."""
    samples, start = prior
    q = rng.uniform(-1e-3, 1e-3, (n_grip_states(rule), len(GRIP_ACTIONS)))
    n = np.zeros_like(q)
    q[:, HOLD], n[:, HOLD] = start, 1.0
    for s, r in samples:
        n[s, HOLD] += 1.0
        q[s, HOLD] += (r - q[s, HOLD]) / n[s, HOLD]
    return q, n


def _prior(antibody: np.ndarray, trials: list, rule: GripRule, touch_n: float,
           own: dict | None) -> tuple[list[tuple[int, float]], float]:
    """What the evaluator's trials say before any episode: (state, reward) of each trial
    whose reading is known, as a one-step "hold" episode there, and the value "hold"
    starts from everywhere (rule.prior_hold, or with rule.own_prior the mean reward of the
    chosen antibody's placements)."""
    limits = _finite_limits(antibody, touch_n)
    start = rule.prior_hold
    if rule.own_prior:
        samples, rewards = _own_placements(own or {}, limits, antibody, rule, touch_n)
        if rewards:
            start = float(np.mean(rewards))
    else:
        samples = [(t.get("fsr_n", ()), outcome_reward(t, limits, antibody, rule, touch_n))
                   for t in trials or []]
    states = []
    for fsr, r in samples:
        fsr = np.asarray(fsr, dtype=np.float64)
        if fsr.shape == (N_FINGERS,) and np.all(np.isfinite(fsr)):
            states.append((grip_state(fsr, None, antibody, rule, touch_n), r))
    return states, start


def _own_placements(own: dict, limits, antibody, rule: GripRule, touch_n: float):
    """The chosen antibody's placements: (reading, reward) of its first trial and of each
    passed confirmation (the evaluator keeps their readings), and every placement's reward,
    a failed confirmation's as a drop (its reading is not kept)."""
    if not own:
        return [], []
    first = outcome_reward(own, limits, antibody, rule, touch_n)
    held = outcome_reward({"held": True}, limits, antibody, rule, touch_n)
    samples = [(own.get("fsr_n", ()), first)]
    samples += [(r.get("fsr_n", ()), held) for r in own.get("confirm_readings") or []]
    tried = int(own.get("confirm_trials", 0) or 0)
    passed = int(own.get("confirm_passed", 0) or 0)
    dropped = outcome_reward({"held": False}, limits, antibody, rule, touch_n)
    return samples, [first] + [held] * passed + [dropped] * max(tried - passed, 0)


@dataclass
class GripLog:
    returns: list = field(default_factory=list)
    held: list = field(default_factory=list)
    broken: list = field(default_factory=list)
    moves: list = field(default_factory=list)


def episodes_needed(trial: dict | None, rule: GripRule) -> int:
    """How many grip episodes to run for an antibody with this trial result (its first trial
    and its confirmations): none when it held on every one of at least rule.skip_if_held
    placements, else rule.episodes."""
    if rule.skip_if_held <= 0:
        return rule.episodes
    held, placements = _record(trial)
    return 0 if placements >= rule.skip_if_held and held == placements else rule.episodes


def _explorer(q: np.ndarray, epsilon: float, rng: np.random.Generator):
    """Epsilon-greedy over `q` as it is now, drawing from an episode's own generator."""
    def choose(s: int) -> int:
        if epsilon > 0.0 and rng.random() < epsilon:
            return int(rng.integers(q.shape[1]))
        return int(np.argmax(q[s]))
    return choose


def episode(table: GripTable, hand, obj: str, placement: int, jitter_m: float, choose):
    """One grasp episode on `hand`: place, grip with `choose`, lift and shake, open."""
    hand.scene("place", object=obj, seed=int(placement), jitter_m=jitter_m)
    run, path = table.run(hand, choose)
    hand.command(run.angles, run.limits)
    lifted = hand.scene("lift")
    hand.scene("open")
    return run, path, dict(lifted, damage=bool(lifted.get("damage")) or run.damaged)


def _hand_list(hands) -> list:
    """One TrialHand, or a list of them, as a list."""
    return list(hands) if isinstance(hands, (list, tuple)) else [hands]


@contextmanager
def _episode_pool(workers: int) -> Iterator[ThreadPoolExecutor | None]:
    """Threads for `workers` hands at once; None for one hand (the caller's own thread)."""
    pool = ThreadPoolExecutor(workers) if workers > 1 else None
    try:
        yield pool
    finally:
        if pool:
            pool.shutdown(wait=True, cancel_futures=True)


def _run_batch(batch: list, hands: list, pool) -> list:
    """A batch's episodes, in order: at once, hand k running every k-th (with a pool), or
    one after another on the one hand."""
    def on(k: int) -> list:
        return [episode(job[0], hands[k], *job[1:]) for job in batch[k::len(hands)]]

    if pool is None:
        return on(0)
    done = [f.result() for f in [pool.submit(on, k) for k in range(len(hands))]]
    return [done[i % len(hands)][i // len(hands)] for i in range(len(batch))]


def train_grip(antibody: np.ndarray, trials: list, hands, obj: str, seeds, jitter_m: float,
               config: GraspConfig, algorithm: str = "sarsa", seed: int = 0,
               own: dict | None = None) -> tuple[GripTable, GripLog]:
    """Start Q from the evaluator's trials (`own`: the chosen antibody's, for rule.own_prior),
    then learn from one grasp episode per placement seed in `seeds` on `hands` (a TrialHand,
    or a list of them): epsilon-greedy moves, Eq. 2 (or Eq. 1 for "qlearning") after each,
    the lift and shake's outcome as the last reward.

    Episodes go in batches of `grip.batch`: every episode of a batch acts on Q as it stood
    at the batch's start, with exploration draws of its own (seeded by `seed` and its
    index), and the batch's updates are applied in episode order once all of it is done. So
    the table learnt depends only on the seeds, and a batch runs at once, one episode per
    hand, on as many hands as there are (the primary response's wall time)."""
    rule, touch = config.grip, config.touch_force_n
    hands = _hand_list(hands)
    seeds = [int(x) for x in seeds]
    if seeds and not hands:
        raise ValueError("train_grip needs at least one hand for its episodes")
    rng = np.random.default_rng(seed)
    prior = _prior(np.asarray(antibody, float), trials, rule, touch, own)
    q, visits = _q_from(prior, rule, rng)
    samples, hold_start = prior
    returns: dict[tuple[int, int], list[float]] = {}  # (state, move) -> returns seen after it
    for s, r in samples:
        returns.setdefault((s, HOLD), []).append(r)
    table = GripTable(q, antibody, config)
    td = TDConfig(mu=rule.mu, gamma=rule.gamma, epsilon=rule.epsilon, seed=int(seed))
    agent = make_agent(algorithm, *table.q.shape, td, rng)
    agent.q = table.q  # one array: the agent's updates are the table's
    log = GripLog()
    workers = min(len(hands), rule.batch)
    with _episode_pool(workers) as pool:
        for start in range(0, len(seeds), rule.batch):
            frozen = table.q.copy()
            batch = [
                (table, obj, placement, jitter_m,
                 _explorer(frozen, rule.epsilon * rule.epsilon_decay ** index,
                           np.random.default_rng([int(seed) % 2**32, index])))
                for index, placement in enumerate(seeds[start:start + rule.batch], start)
            ]
            for run, path, lifted in _run_batch(batch, hands[:workers], pool):
                r_end = outcome_reward(lifted, run.limits, table.antibody, rule, touch)
                for i, (s, a, r) in enumerate(path):
                    last = i == len(path) - 1
                    s2, a2 = (s, a) if last else path[i + 1][:2]
                    visits[s, a] += 1.0
                    agent.mu = max(rule.mu, 1.0 / visits[s, a])  # a sample average, floored
                    agent.update(s, a, r + (r_end if last else 0.0), s2, a2, terminal=last)
                g = r_end
                for k, (s, a, r) in enumerate(reversed(path)):
                    g = r + (g if k == 0 else rule.gamma * g)
                    returns.setdefault((s, a), []).append(g)
                log.returns.append(sum(r for _, _, r in path) + r_end)
                log.held.append(bool(lifted.get("held", lifted.get("success"))))
                log.broken.append(bool(lifted.get("broken", False)))
                log.moves.append(run.moves)
    keep_baseline(table.q, visits, rule.min_visits,
                  hand_written_moves(rule) if rule.hand_written_baseline else None)
    if rule.check_returns and not rule.hand_written_baseline:  # that baseline is not hold
        check_returns(table.q, returns, hold_start)
    return table, log


def _record(trial: dict | None) -> tuple[int, int]:
    """(held, placements) of an antibody in the evaluator's trials: its first and its
    confirmations."""
    t = trial or {}
    return (int(held_cleanly(t)) + int(t.get("confirm_passed", 0) or 0),
            1 + int(t.get("confirm_trials", 0) or 0))


def _laplace(record: tuple[int, int]) -> float:
    """(held + 1) / (placements + 2): a hold rate in which more evidence beats less."""
    return (record[0] + 1) / (record[1] + 2)


def beats(held_a: int, n_a: int, held_b: int, n_b: int) -> float:
    """P(rate_a > rate_b) under Beta(1 + held, 1 + failed) posteriors (uniform priors)."""
    from scipy.stats import beta

    x = (np.arange(2000) + 0.5) / 2000  # midpoints: the integral of pdf_a x cdf_b
    return float(np.mean(beta.pdf(x, 1 + held_a, 1 + n_a - held_a)
                         * beta.cdf(x, 1 + held_b, 1 + n_b - held_b)))


@dataclass
class Comparison:
    """What rule `grip.compare` did: the antibody kept, each candidate's (held, placements)
    over its evaluator trials and the compare episodes, and the episodes spent."""

    kept: int
    chosen: int
    records: dict = field(default_factory=dict)
    episodes: int = 0


def compare_antibodies(pick: int, antibodies, trials: list, hands, obj: str, seeds,
                       jitter_m: float, config: GraspConfig) -> tuple[Comparison, list]:
    """Rule `grip.compare`: command the chosen antibody and the next passing ones by their
    own record directly, each at the same first placements of `seeds`, and keep a
    challenger only where its hold rate beats the chosen's with probability
    compare_confidence. The evaluator ranks its antibodies on few placements each (one for
    most of them); where the chosen one has dropped the object, a few more placements can
    show that another holds more often. Returns the comparison and the placements left for
    the grip table's episodes."""
    rule, seeds = config.grip, [int(x) for x in seeds]
    records = {pick: _record(trials[pick] if pick < len(trials) else None)}
    others = [i for i in range(min(len(antibodies), len(trials)))
              if i != pick and held_cleanly(trials[i])]
    others.sort(key=lambda i: -_laplace(_record(trials[i])))
    candidates = [pick] + others[: max(rule.compare_candidates - 1, 0)]
    per = min(rule.compare, len(seeds)) // len(candidates)
    if rule.compare <= 0 or len(candidates) < 2 or per < 1 or not hands:
        return Comparison(pick, pick, records), seeds
    hands = _hand_list(hands)
    q = np.zeros((n_grip_states(rule), len(GRIP_ACTIONS)))
    batch = [(GripTable(q, antibodies[i], config), obj, placement, jitter_m, lambda s: HOLD)
             for i in candidates for placement in seeds[:per]]
    with _episode_pool(len(hands)) as pool:
        done = _run_batch(batch, hands, pool)
    for k, i in enumerate(candidates):
        held, n = _record(trials[i])
        held += sum(held_cleanly(lifted) for _, _, lifted in done[k * per:(k + 1) * per])
        records[i] = (held, n + per)
    h0, n0 = records[pick]
    better = [i for i in candidates[1:]
              if beats(*records[i], h0, n0) >= rule.compare_confidence]
    kept = max(better, key=lambda i: _laplace(records[i]), default=pick)
    used = per * len(candidates)
    return Comparison(kept, pick, records, used), seeds[per:per + len(seeds) - used]


def learn_grip(pick: int, antibodies, trials: list, hands, obj: str, seeds, jitter_m: float,
               config: GraspConfig, algorithm: str = "sarsa",
               seed: int = 0) -> tuple[GripTable, GripLog, Comparison]:
    """Rule `grip` on the antibody `pick`: `compare_antibodies` first (rule grip.compare),
    then `train_grip` on the antibody it kept, with the placements left."""
    comparison, left = compare_antibodies(pick, antibodies, trials, hands, obj, seeds,
                                          jitter_m, config)
    kept = comparison.kept
    table, log = train_grip(antibodies[kept], trials, hands, obj, left, jitter_m, config,
                            algorithm, seed, trials[kept] if kept < len(trials) else None)
    return table, log, comparison


def check_returns(q: np.ndarray, returns: dict, hold_value: float) -> None:
    """In place: wherever the greedy grip would move rather than hold, the move stays only
    if the mean return seen after taking it at that state beats the mean return of holding
    there (`hold_value`, what "hold" started from, where holding was never seen). SARSA's
    value of a move bootstraps from the next state's "hold", which in a state the antibody's
    own closure never reached is still its prior: a tighten that dropped the object in most
    episodes can look better than the hold that kept it. The returns are what happened."""
    for s in range(len(q)):
        hold = returns.get((s, HOLD))
        base = float(np.mean(hold)) if hold else hold_value
        while (a := int(np.argmax(q[s]))) != HOLD:
            took = returns.get((s, a))
            if took and float(np.mean(took)) > base:
                break
            q[s, a] = q[s, HOLD] - 1e-6


def keep_baseline(q: np.ndarray, visits: np.ndarray, min_visits: int,
                  baseline: np.ndarray | None = None) -> None:
    """In place: wherever a move other than the baseline's was tried fewer than `min_visits`
    times at a state, its Q goes just below the baseline's move there, so the greedy grip
    keeps the baseline unless the episodes tried a move enough to trust it (SPIBB's safe
    policy improvement). `baseline` (one move per state): None is "hold" everywhere, the
    antibody's own grip. 0: nothing changes."""
    if min_visits <= 0:
        return
    states = np.arange(len(q))
    base = np.full(len(q), HOLD) if baseline is None else np.asarray(baseline, dtype=int)
    rare = visits < min_visits
    rare[states, base] = False
    below = np.broadcast_to(q[states, base][:, None] - 1e-6, q.shape)
    np.minimum(q, below, out=q, where=rare)


def hand_written_grip(antibody: np.ndarray, config: GraspConfig) -> GripTable:
    """The comparison for the learnt grip table (as `hand_written_policy` is for the finger
    tables): `hand_written_moves` as a greedy table."""
    moves = hand_written_moves(config.grip)
    q = np.zeros((len(moves), len(GRIP_ACTIONS)))
    q[np.arange(len(moves)), moves] = 1.0
    return GripTable(q, antibody, config)


def hand_written_moves(rule: GripRule) -> np.ndarray:
    """The hand-written grip's move at each state, written once, before any run: tighten
    while the total force is under the second level edge or a contact force is falling, with
    fewer than two fingers touching, or with the thumb off the object while others press;
    otherwise hold."""
    n_level, n_bal = len(rule.level_edges) + 1, len(rule.balance_edges) + 1
    s = np.arange(n_grip_states(rule))
    slip = s % 2
    balance_bin = (s // 2) % n_bal
    level_bin = (s // 2 // n_bal) % n_level
    touch_bin = s // 2 // n_bal // n_level
    tighten = (level_bin <= 1) | (slip == 1) | (touch_bin == 0)
    thumb_up = ~tighten & (balance_bin == 0)
    return np.where(tighten, TIGHTEN, np.where(thumb_up, THUMB_UP, HOLD))
