"""Selection of the repertoire: affinity filter, expected reward, grasp trials, generations.

Appendix lines 16-24: keep the antibodies close enough to the antigen (Eq. 4 distance <= the
threshold; the chapter says "affinity greater than parameter" in its similarity convention),
measure the reward of every kept antibody, obtain the maximum reward-antibody pair. Section 5
adds that the expected reward is computed "before actually using this configuration in the
hardware"; here the best candidates are then confirmed with grasp trials (DESIGN section 1.3).

Repertoire: every antibody that was trialled during the run lies within the affinity threshold;
the repertoire is the top M of them by the ranking score (expected reward, ties and near-ties
broken towards the antigen, see `score`), each with its own trial outcome, whether it passed or
not. Its success rate is therefore the chapter's measure (cube 100 %, hexagonal prism 83 %):
how many of the antibodies the reward selects actually grasp. Further generations clone the
best survivors and can push better antibodies into the top M; they stop when the repertoire's
success rate has not improved for `patience` generations, when it is 100 % with a full
repertoire, at the generation limit, or when the trial budget is spent.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from services.cloner.cloning import CloneConfig, expand
from shared.affinity import affinity, pairwise_affinity
from shared.ranges import POSTURE_SHAPE, clamp
from shared.reward import RewardConfig, reward

RunTrials = Callable[[np.ndarray], Sequence[Mapping]]
MutateFn = Callable[[np.ndarray, np.ndarray, np.random.Generator], np.ndarray]


def _int_at_least(name: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _number_at_least(name: str, value: object, low: float) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.floating))
        or not math.isfinite(value)
        or value < low
    ):
        raise ValueError(f"{name} must be a finite number >= {low}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class SelectionConfig:
    """Selection parameters (appendix lines 16-24, plus trials and generations).

    affinity_threshold: keep an antibody iff its Eq. 4 distance to the antigen (normalised
        units, shared.affinity) is <= this.
    top_k: antibodies confirmed by grasp trial per generation.
    repertoire_size: M, the size of the final repertoire; None means top_k.
    suppression_radius: candidates closer than this (normalised units) to a better candidate or
        to an antibody already trialled are not trialled (diversity, as in opt-aiNet).
    max_generations: generation limit, the first included.
    trial_budget: total grasp trials allowed over the run.
    patience: stop after this many generations without a better repertoire success rate.
    n_parents: survivors cloned into the next generation.
    affinity_weight: lambda in score = expected reward - lambda * affinity.
    min_expected_reward: if set, candidates expected below it are never trialled.
    seed: seed for the generator used when the caller passes none.
    """

    affinity_threshold: float = 3.0
    top_k: int = 16
    repertoire_size: int | None = None
    suppression_radius: float = 0.5
    max_generations: int = 8
    trial_budget: int = 128
    patience: int = 3
    n_parents: int = 4
    affinity_weight: float = 0.01
    min_expected_reward: float | None = None
    seed: int | None = 0

    def __post_init__(self) -> None:
        _number_at_least("affinity_threshold", self.affinity_threshold, 0.0)
        _number_at_least("suppression_radius", self.suppression_radius, 0.0)
        _number_at_least("affinity_weight", self.affinity_weight, 0.0)
        _int_at_least("top_k", self.top_k, 1)
        if self.repertoire_size is not None:
            _int_at_least("repertoire_size", self.repertoire_size, 1)
        _int_at_least("max_generations", self.max_generations, 1)
        _int_at_least("trial_budget", self.trial_budget, 1)
        _int_at_least("patience", self.patience, 1)
        _int_at_least("n_parents", self.n_parents, 1)
        if self.min_expected_reward is not None:
            _number_at_least("min_expected_reward", self.min_expected_reward, -math.inf)
        if self.seed is not None:
            _int_at_least("seed", self.seed, 0)

    @property
    def m(self) -> int:
        """The repertoire size M."""
        return self.top_k if self.repertoire_size is None else self.repertoire_size


def _check_batch(batch: np.ndarray, name: str = "batch") -> np.ndarray:
    arr = np.asarray(batch, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != POSTURE_SHAPE:
        raise ValueError(f"{name} must have shape (N, 5, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _check_antigen(antigen: np.ndarray) -> np.ndarray:
    arr = np.asarray(antigen, dtype=np.float64)
    if arr.shape != POSTURE_SHAPE or not np.all(np.isfinite(arr)):
        raise ValueError(f"antigen must be a finite (5, 2) posture, got shape {arr.shape}")
    return arr


def filter_by_affinity(
    batch: np.ndarray, antigen: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Appendix lines 16-20: keep antibodies with Eq. 4 distance <= threshold, delete the rest.

    Returns (kept (K, 5, 2), affinities of the kept (K,), mask over the input (N,) bool).
    """
    arr = _check_batch(batch)
    aff = affinity(arr, _check_antigen(antigen))
    mask = aff <= threshold
    return arr[mask], aff[mask], mask


def score(
    batch: np.ndarray,
    antigen: np.ndarray,
    demonstrated: np.ndarray | None,
    reward_cfg: RewardConfig | None = None,
    affinity_weight: float = 0.01,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ranking score = expected reward - affinity_weight * affinity; returns (score, reward, aff).

    The reward decides (appendix lines 21-24); the small affinity term prefers, between nearly
    equal rewards, the antibody closer to what the person showed.
    """
    arr = _check_batch(batch)
    aff = affinity(arr, _check_antigen(antigen))
    rew = reward(arr, demonstrated, reward_cfg)
    return rew - affinity_weight * aff, rew, aff


def rank(
    batch: np.ndarray,
    antigen: np.ndarray,
    demonstrated: np.ndarray | None,
    reward_cfg: RewardConfig | None = None,
    affinity_weight: float = 0.01,
) -> np.ndarray:
    """Indices of `batch` best first by `score`; exact ties go to the lower affinity."""
    s, _, aff = score(batch, antigen, demonstrated, reward_cfg, affinity_weight)
    return np.lexsort((aff, -s))


def suppress(
    batch: np.ndarray,
    radius: float,
    limit: int | None = None,
    taken: np.ndarray | None = None,
) -> np.ndarray:
    """Greedy near-duplicate suppression in normalised units (opt-aiNet's network suppression).

    `batch` is in preference order. Walks it best first, keeping an antibody unless it lies
    within `radius` (Eq. 4) of one already kept or of any posture in `taken` (M, 5, 2); stops
    after `limit` kept. Returns the kept indices in order. One vectorised pass per kept
    antibody, never per candidate.
    """
    arr = _check_batch(batch)
    remaining = np.arange(len(arr))
    if taken is not None and len(taken) and len(arr):
        near = pairwise_affinity(arr, _check_batch(taken, "taken")) <= radius
        remaining = remaining[~near.any(axis=1)]
    kept: list[int] = []
    while remaining.size and (limit is None or len(kept) < limit):
        i = int(remaining[0])
        kept.append(i)
        rest = remaining[1:]
        remaining = rest[affinity(arr[rest], arr[i]) > radius]
    return np.asarray(kept, dtype=np.int64)


def best_pair_index(expected_reward: np.ndarray, success: np.ndarray, damage: np.ndarray) -> int:
    """Appendix line 24: the maximum reward-antibody pair among trial-confirmed antibodies.

    Highest expected reward among those whose trial succeeded without damage; if none did, the
    highest expected reward overall; -1 for an empty set.
    """
    r = np.asarray(expected_reward, dtype=np.float64)
    if r.size == 0:
        return -1
    passed = np.asarray(success, dtype=bool) & ~np.asarray(damage, dtype=bool)
    if passed.any():
        return int(np.argmax(np.where(passed, r, -np.inf)))
    return int(np.argmax(r))


@dataclass(eq=False)
class Repertoire:
    """The selected antibodies of one antigen with their scores and trial outcomes.

    Arrays are aligned and ordered best first by the ranking score. `best_index` defaults to
    `best_pair_index` (appendix line 24). `history` holds one summary dict per generation.
    """

    antigen: np.ndarray
    antibodies: np.ndarray
    affinity: np.ndarray
    expected_reward: np.ndarray
    trial_success: np.ndarray
    trial_damage: np.ndarray
    trial_results: list[dict] = field(default_factory=list)
    best_index: int | None = None
    generations: int = 0
    trials_used: int = 0
    history: list[dict] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.antigen = _check_antigen(self.antigen)
        self.antibodies = np.asarray(self.antibodies, dtype=np.float64).reshape(-1, *POSTURE_SHAPE)
        m = len(self.antibodies)
        self.affinity = np.asarray(self.affinity, dtype=np.float64)
        self.expected_reward = np.asarray(self.expected_reward, dtype=np.float64)
        self.trial_success = np.asarray(self.trial_success, dtype=bool)
        self.trial_damage = np.asarray(self.trial_damage, dtype=bool)
        for name in ("affinity", "expected_reward", "trial_success", "trial_damage"):
            if getattr(self, name).shape != (m,):
                raise ValueError(f"{name} must have shape ({m},), got {getattr(self, name).shape}")
        if not self.trial_results:
            self.trial_results = [{} for _ in range(m)]
        if len(self.trial_results) != m:
            raise ValueError(f"trial_results must hold {m} dicts, got {len(self.trial_results)}")
        if self.best_index is None:
            self.best_index = best_pair_index(
                self.expected_reward, self.trial_success, self.trial_damage
            )
        if not -1 <= self.best_index < m or (m > 0 and self.best_index < 0):
            raise ValueError(f"best_index {self.best_index} out of range for {m} antibodies")

    def __len__(self) -> int:
        return len(self.antibodies)

    @property
    def passed(self) -> np.ndarray:
        """(M,) bool: trial succeeded without damage."""
        return self.trial_success & ~self.trial_damage

    @property
    def success_rate(self) -> float:
        """Fraction of repertoire antibodies that passed the grasp trial without damage."""
        return float(self.passed.mean()) if len(self) else 0.0

    @property
    def best(self) -> np.ndarray | None:
        """The best antibody (5, 2), the SARSA goal state; None for an empty repertoire."""
        return None if self.best_index < 0 else self.antibodies[self.best_index]

    @property
    def best_reward(self) -> float | None:
        return None if self.best_index < 0 else float(self.expected_reward[self.best_index])

    @property
    def best_affinity(self) -> float | None:
        return None if self.best_index < 0 else float(self.affinity[self.best_index])


def _run_trials(
    run_trials: RunTrials, postures: np.ndarray
) -> tuple[list[dict], np.ndarray, np.ndarray]:
    results = list(run_trials(postures.copy()))
    if len(results) != len(postures):
        raise RuntimeError(
            f"run_trials returned {len(results)} results for {len(postures)} postures"
        )
    for k, res in enumerate(results):
        if not isinstance(res, Mapping) or "success" not in res or "damage" not in res:
            raise ValueError(
                f"trial result {k} must be a mapping with 'success' and 'damage', got {res!r}"
            )
    success = np.array([bool(r["success"]) for r in results], dtype=bool)
    damage = np.array([bool(r["damage"]) for r in results], dtype=bool)
    return [dict(r) for r in results], success, damage


def select(
    antigen: np.ndarray,
    batch: np.ndarray,
    run_trials: RunTrials,
    config: SelectionConfig | None = None,
    reward_cfg: RewardConfig | None = None,
    rng: np.random.Generator | None = None,
    mutate_fn: MutateFn | None = None,
) -> Repertoire:
    """The whole selection, with further generations (module docstring); returns the repertoire.

    `batch` (N, 5, 2) is the first generation (the cloner's output). `run_trials(postures
    (K, 5, 2)) -> list of K dicts` with at least `success` and `damage`; fewer or more results
    raise. `mutate_fn(parents (P, 5, 2), fitness (P,), rng) -> (N', 5, 2)` makes the next
    generation; by default `services.cloner.cloning.expand` with CloneConfig(n=N).
    The antigen is the demonstration whose forces set the reward's target band.
    """
    cfg = SelectionConfig() if config is None else config
    rcfg = RewardConfig() if reward_cfg is None else reward_cfg
    rng = np.random.default_rng(cfg.seed) if rng is None else rng
    ag = _check_antigen(antigen)
    candidates = clamp(_check_batch(batch))
    if mutate_fn is None:
        clone_cfg = CloneConfig(n=max(len(candidates), 1))

        def mutate_fn(parents, fitness, r):
            return expand(parents, clone_cfg, r, fitness)

    pool = np.empty((0, *POSTURE_SHAPE))
    pool_aff = pool_rew = pool_score = np.empty(0)
    pool_ok = pool_dmg = np.empty(0, dtype=bool)
    pool_results: list[dict] = []
    history: list[dict] = []
    trials_used = 0
    best_rate, stall = -1.0, 0
    last_kept = np.empty((0, *POSTURE_SHAPE))
    last_kept_score = np.empty(0)

    def repertoire_rows() -> np.ndarray:
        order = np.lexsort((pool_aff, -pool_score))
        return order[: cfg.m]

    generation = 0
    for generation in range(1, cfg.max_generations + 1):
        if generation > 1:
            parents, fitness = _parents(
                pool, pool_score, pool_ok & ~pool_dmg, last_kept, last_kept_score, ag, cfg.n_parents
            )
            candidates = clamp(_check_batch(mutate_fn(parents, fitness, rng), "mutate_fn output"))
        kept, aff, _ = filter_by_affinity(candidates, ag, cfg.affinity_threshold)
        rew = reward(kept, ag, rcfg)
        sc = rew - cfg.affinity_weight * aff
        if cfg.min_expected_reward is not None:
            ok = rew >= cfg.min_expected_reward
            kept, aff, rew, sc = kept[ok], aff[ok], rew[ok], sc[ok]
        order = np.lexsort((aff, -sc))
        last_kept, last_kept_score = kept[order], sc[order]
        limit = min(cfg.top_k, cfg.trial_budget - trials_used)
        pick = order[suppress(kept[order], cfg.suppression_radius, limit, taken=pool)]
        passed_now = 0
        if len(pick):
            results, ok, dmg = _run_trials(run_trials, kept[pick])
            trials_used += len(pick)
            passed_now = int((ok & ~dmg).sum())
            pool = np.concatenate([pool, kept[pick]])
            pool_aff = np.concatenate([pool_aff, aff[pick]])
            pool_rew = np.concatenate([pool_rew, rew[pick]])
            pool_score = np.concatenate([pool_score, sc[pick]])
            pool_ok = np.concatenate([pool_ok, ok])
            pool_dmg = np.concatenate([pool_dmg, dmg])
            pool_results.extend(results)
        rows = repertoire_rows()
        passed = pool_ok[rows] & ~pool_dmg[rows]
        rate = float(passed.mean()) if len(rows) else 0.0
        history.append(
            {
                "generation": generation,
                "candidates": len(candidates),
                "kept": len(kept),
                "trialled": len(pick),
                "passed": passed_now,
                "trials_used": trials_used,
                "repertoire_size": len(rows),
                "repertoire_success_rate": rate,
            }
        )
        if rate > best_rate:
            best_rate, stall = rate, 0
        else:
            stall += 1
        if (
            (rate >= 1.0 and len(rows) >= cfg.m)
            or trials_used >= cfg.trial_budget
            or stall >= cfg.patience
        ):
            break

    rows = repertoire_rows()
    return Repertoire(
        antigen=ag,
        antibodies=pool[rows],
        affinity=pool_aff[rows],
        expected_reward=pool_rew[rows],
        trial_success=pool_ok[rows],
        trial_damage=pool_dmg[rows],
        trial_results=[pool_results[i] for i in rows],
        generations=generation,
        trials_used=trials_used,
        history=history,
    )


def _parents(
    pool: np.ndarray,
    pool_score: np.ndarray,
    pool_passed: np.ndarray,
    last_kept: np.ndarray,
    last_kept_score: np.ndarray,
    antigen: np.ndarray,
    n_parents: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Who is cloned next: the best survivors; if none passed, the best trialled antibodies;
    if nothing was trialled, the best kept candidates; failing all, the antigen itself."""
    if pool_passed.any():
        x, s = pool[pool_passed], pool_score[pool_passed]
    elif len(pool):
        x, s = pool, pool_score
    elif len(last_kept):
        x, s = last_kept, last_kept_score
    else:
        return antigen[None].copy(), np.zeros(1)
    top = np.argsort(-s, kind="stable")[:n_parents]
    return x[top], s[top]
