"""Selection of the repertoire: affinity filter, expected reward, grasp trials, generations.

Appendix lines 16-24: keep the antibodies close enough to the antigen (Eq. 4 distance <= the
threshold; the chapter says "affinity greater than parameter" in its similarity convention),
measure the reward of every kept antibody, obtain the maximum reward-antibody pair. Section 5
adds that the expected reward is computed "before actually using this configuration in the
hardware"; here the best candidates are then confirmed with grasp trials (DESIGN section 1.3).

What a trial senses feeds back (section 7: "if bad antibodies are being produced, actions would
alter the clonal/mutation procedure"). The task reward is evaluated once more on the hand's
measured flex and fingertip force (the *sensed reward*): a finger that never touched scores no
force however far it was commanded. A trialled antibody is ranked by its sensed reward instead
of its expected one (affinity maturation driven by what the hand measured), the best are
cloned into the next generation, and each parent is first moved along its sensed deficit: a
finger that pressed less than the target band closes by up to `closure_drift.step_deg` more, one
that pressed past the band opens (`closure_drift`); a parent whose trial crushed the object
releases the fingers that stopped on it instead (`release_on_break`). Closing every finger on
the object by the full step after a fall (`squeeze_on_drop`) was tried and is off.

Repertoire: every antibody that was trialled during the run lies within the affinity threshold;
the repertoire is the top M of them by the ranking score, each with its own first trial
outcome, whether it passed or not. Its success rate is therefore the chapter's measure (cube
100 %, hexagonal prism 83 %): how many of the antibodies the reward selects actually grasp.
Further generations stop when the repertoire has made no progress (a better success rate, or
a better mean sensed reward) for `patience` generations, at the generation limit, or when the
trial budget less the confirmation reserve is spent.

Finally the confirmation (`confirmation.rounds`, successive halving): the antibodies that passed are
retrialled on fresh placements, the most robust so far first (`_Pool.robustness`: own trials
and neighbours' in Eq. 4 distance, Laplace-smoothed), and the maximum reward-antibody pair
(appendix line 24) is the most robust of them — a posture that held on several placements and
whose neighbourhood holds too, not one lucky seed. The repertoire always contains it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import ClassVar
from dataclasses import dataclass, field, replace

import numpy as np

from services.cloner.cloning import CloneConfig, expand
from shared.affinity import affinity, pairwise_affinity
from shared.ranges import (
    ANGLE,
    FORCE,
    POSTURE_SHAPE,
    check_posture,
    check_postures,
    clamp,
    int_at_least,
)
from shared.reward import RewardConfig, reward

RunTrials = Callable[[np.ndarray], Sequence[Mapping]]
MutateFn = Callable[[np.ndarray, np.ndarray, np.random.Generator], np.ndarray]


def _number_at_least(name: str, value: object, low: float, high: float = math.inf) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not math.isfinite(value)
        or value < low
        or value > high
    ):
        bound = f">= {low}" if high == math.inf else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


# -- the evaluator's rules: each a named group with `enabled` ---------------------------------
# Beyond the chapter's clone-filter-trial loop, each was added for a failure seen on the dev
# side, and is switched off by its `enabled` (--selection.NAME.enabled false, or
# `coda bench grasp --ablate NAME`); docs/immune.md says why each is there, and
# docs/RESULTS.md's choices table how those tried on dev were decided.


@dataclass(frozen=True)
class ClosureDrift:
    """Each parent is moved along its sensed deficit before it is cloned: a finger that pressed
    less than the target band closes by up to `step_deg`, one past it opens (`closure_drift`),
    at each multiple in `levels` (a line search; 0 keeps a copy where it is)."""

    enabled: bool = True
    step_deg: float = 10.0
    levels: tuple[float, ...] = (0.0, 1.0, 2.0)

    def __post_init__(self) -> None:
        _number_at_least("closure_drift.step_deg", self.step_deg, 0.0)
        levels = tuple(self.levels)
        if not levels:
            raise ValueError("closure_drift.levels must hold at least one multiple")
        for v in levels:
            _number_at_least("closure_drift.levels", v, 0.0)
        object.__setattr__(self, "levels", tuple(float(v) for v in levels))

    @property
    def applied(self) -> float:
        """The step in effect: 0 when off (a release still moves a crushing parent)."""
        return self.step_deg if self.enabled else 0.0


@dataclass(frozen=True)
class Confirmation:
    """The passing antibodies are retrialled on fresh placements at the end, as (candidates,
    placements) per round, the most robust so far first (successive halving); its trials are
    reserved out of the budget once an antibody has passed."""

    enabled: bool = True
    rounds: tuple[tuple[int, int], ...] = ((8, 1), (4, 2), (2, 3))

    def __post_init__(self) -> None:
        rounds = tuple(tuple(r) for r in self.rounds)
        for r in rounds:
            if len(r) != 2:
                raise ValueError(
                    f"confirmation.rounds must hold (candidates, placements), got {r}"
                )
            int_at_least("confirmation.rounds candidates", r[0], 1)
            int_at_least("confirmation.rounds placements", r[1], 1)
        object.__setattr__(self, "rounds", tuple((int(k), int(n)) for k, n in rounds))

    @property
    def applied(self) -> tuple[tuple[int, int], ...]:
        """The rounds in effect: none when off."""
        return self.rounds if self.enabled else ()


@dataclass(frozen=True)
class ReleaseOnBreak:
    """A parent whose trial broke the object is cloned with its fingers back where they
    stopped on it, not where it stands (`closure_drift`, *release*); chosen on the delicate
    split."""

    enabled: bool = True


@dataclass(frozen=True)
class SqueezeOnDrop:
    """While nothing has passed, a parent whose trial touched the object but let it fall
    (nothing broken, no hand damage) is cloned with every finger on the object closed by the
    full drift step (`closure_drift`, *squeeze*; with that group off there is no step, and
    no squeeze); with `short_only`, only the fingers that pressed less than the person did.
    Tried on the heavy split and not adopted."""

    enabled: bool = False
    short_only: bool = False


@dataclass(frozen=True)
class _Growth:
    """A factor a selection setting grows by after a generation that held nothing."""

    name: ClassVar[str]
    enabled: bool
    factor: float

    def __post_init__(self) -> None:
        _number_at_least(f"{self.name}.factor", self.factor, 1.0)

    @property
    def applied(self) -> float:
        """The factor in effect: 1 (no growth) when off."""
        return self.factor if self.enabled else 1.0


@dataclass(frozen=True)
class AffinityGrowth(_Growth):
    """After a generation at whose end no antibody trialled so far has passed, the affinity
    threshold is multiplied by `factor` for the next one: the demonstration's neighbourhood
    held nothing (a glove that misreads the thumb, a person whose grip does not fit the
    robot's hand), so the search reaches further from it. Chosen on dev (1.5)."""

    name: ClassVar[str] = "affinity_growth"
    enabled: bool = True
    factor: float = 1.5


@dataclass(frozen=True)
class SuppressionGrowth(_Growth):
    """On the same condition, and while no trial so far has broken the object (after one, the
    radius is back at suppression_radius), the suppression radius is multiplied by `factor`:
    the next candidates keep further from every antibody trialled, all of which failed. A
    crush is left out: it says the grasp is in the right place but too hard, and the release
    corrects it by a small step, which a grown radius would suppress. Tried on the dev side
    (factor 2) and not adopted."""

    name: ClassVar[str] = "suppression_growth"
    enabled: bool = False
    factor: float = 2.0


@dataclass(frozen=True)
class StopWhenAllPass:
    """Stop the generations as soon as the repertoire is full and every antibody in it passed
    (the confirmation still runs). A speed rule, tried on dev and the probe split and not
    adopted: the primary response did not get faster."""

    enabled: bool = False


@dataclass(frozen=True)
class BestFromPool:
    """The best may be any antibody trialled in the run (it then takes the M-th place of the
    repertoire); off: only the top M by score are candidates."""

    enabled: bool = True


SELECTION_RULES: dict[str, type] = {
    "closure_drift": ClosureDrift,
    "confirmation": Confirmation,
    "release_on_break": ReleaseOnBreak,
    "squeeze_on_drop": SqueezeOnDrop,
    "affinity_growth": AffinityGrowth,
    "suppression_growth": SuppressionGrowth,
    "stop_when_all_pass": StopWhenAllPass,
    "best_from_pool": BestFromPool,
}


@dataclass(frozen=True)
class SelectionConfig:
    """Selection parameters (appendix lines 16-24, plus trials, sensing and generations), and
    the evaluator's rules as named groups (SELECTION_RULES, each with `enabled`).

    affinity_threshold: keep an antibody iff its Eq. 4 distance to the antigen (normalised
        units, shared.affinity) is <= this.
    top_k: antibodies confirmed by grasp trial per generation.
    repertoire_size: M, the size of the final repertoire; None means top_k.
    suppression_radius: candidates closer than this (normalised units) to a better candidate or
        to an antibody already trialled are not trialled (diversity, as in opt-aiNet).
    max_generations: generation limit, the first included.
    trial_budget: total grasp trials allowed over the run, confirmation included.
    patience: stop after this many generations without progress: a better repertoire success
        rate, or the same rate and a mean sensed reward of the repertoire better by more than
        min_gain.
    n_parents: survivors cloned into the next generation.
    affinity_weight: lambda in score = reward - lambda * affinity.
    min_expected_reward: if set, candidates expected below it are never trialled.
    sensed_weight: w in a trialled antibody's reward (1 - w) expected + w sensed; 0 ranks
        by the expected reward alone (no feedback from the trials' sensors).
    robust_radius: kernel radius (Eq. 4 units) of the robustness estimate; 0: own trials only.
    seed: seed for the generator used when the caller passes none.
    The rule groups: closure_drift, confirmation, release_on_break, squeeze_on_drop,
    affinity_growth, suppression_growth, stop_when_all_pass, best_from_pool (each class's
    docstring above says what it does).
    """

    affinity_threshold: float = 4.5
    top_k: int = 10
    repertoire_size: int | None = None
    suppression_radius: float = 0.5
    max_generations: int = 4
    trial_budget: int = 48
    patience: int = 2
    min_gain: float = 0.005
    n_parents: int = 4
    affinity_weight: float = 0.01
    min_expected_reward: float | None = None
    sensed_weight: float = 1.0
    robust_radius: float = 1.0
    closure_drift: ClosureDrift = field(default_factory=ClosureDrift)
    confirmation: Confirmation = field(default_factory=Confirmation)
    release_on_break: ReleaseOnBreak = field(default_factory=ReleaseOnBreak)
    squeeze_on_drop: SqueezeOnDrop = field(default_factory=SqueezeOnDrop)
    affinity_growth: AffinityGrowth = field(default_factory=AffinityGrowth)
    suppression_growth: SuppressionGrowth = field(default_factory=SuppressionGrowth)
    stop_when_all_pass: StopWhenAllPass = field(default_factory=StopWhenAllPass)
    best_from_pool: BestFromPool = field(default_factory=BestFromPool)
    seed: int | None = 0

    def __post_init__(self) -> None:
        for name, cls in SELECTION_RULES.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"selection.{name} must be a {cls.__name__}")
        _number_at_least("affinity_threshold", self.affinity_threshold, 0.0)
        _number_at_least("suppression_radius", self.suppression_radius, 0.0)
        _number_at_least("affinity_weight", self.affinity_weight, 0.0)
        _number_at_least("sensed_weight", self.sensed_weight, 0.0, 1.0)
        _number_at_least("robust_radius", self.robust_radius, 0.0)
        int_at_least("top_k", self.top_k, 1)
        if self.repertoire_size is not None:
            int_at_least("repertoire_size", self.repertoire_size, 1)
        int_at_least("max_generations", self.max_generations, 1)
        int_at_least("trial_budget", self.trial_budget, 1)
        int_at_least("patience", self.patience, 1)
        _number_at_least("min_gain", self.min_gain, 0.0)
        int_at_least("n_parents", self.n_parents, 1)
        if self.min_expected_reward is not None:
            _number_at_least("min_expected_reward", self.min_expected_reward, -math.inf)
        if self.seed is not None:
            int_at_least("seed", self.seed, 0)

    @property
    def m(self) -> int:
        """The repertoire size M."""
        return self.top_k if self.repertoire_size is None else self.repertoire_size


def switch_rules(config: SelectionConfig, names, enabled: bool = False) -> SelectionConfig:
    """`config` with the rule groups `names` (SELECTION_RULES; an iterable, `-` read as `_`)
    switched off (on, with enabled=True); their other fields are kept. For `coda bench grasp
    --ablate` and `--enable`. ValueError names an unknown group and lists the known ones."""
    changes = {}
    for raw in names:
        name = raw.strip().replace("-", "_")
        if name not in SELECTION_RULES:
            raise ValueError(
                f"unknown evaluator rule group {raw!r}; known: {', '.join(SELECTION_RULES)}"
            )
        changes[name] = replace(getattr(config, name), enabled=enabled)
    return replace(config, **changes)


def filter_by_affinity(
    batch: np.ndarray, antigen: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Appendix lines 16-20: keep antibodies with Eq. 4 distance <= threshold, delete the rest.

    Returns (kept (K, 5, 2), affinities of the kept (K,), mask over the input (N,) bool).
    """
    arr = check_postures(batch)
    aff = affinity(arr, check_posture(antigen))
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
    arr = check_postures(batch)
    aff = affinity(arr, check_posture(antigen))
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
    arr = check_postures(batch)
    remaining = np.arange(len(arr))
    if taken is not None and len(taken) and len(arr):
        near = pairwise_affinity(arr, check_postures(taken, "taken")) <= radius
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


def sensed_postures(results: Sequence[Mapping]) -> np.ndarray:
    """(K, 5, 2) what each trial measured: flex (deg) and fingertip force (N) per finger.

    Rows are NaN for a result without finite `flex_deg` and `fsr_n` of five values (a hand
    that senses nothing, such as a test double).
    """
    out = np.full((len(results), *POSTURE_SHAPE), np.nan)
    for k, res in enumerate(results):
        try:
            flex = np.asarray(res.get("flex_deg"), dtype=np.float64)
            fsr = np.asarray(res.get("fsr_n"), dtype=np.float64)
        except (TypeError, ValueError):
            continue
        if flex.shape == (5,) and fsr.shape == (5,) and np.all(np.isfinite(flex + fsr)):
            out[k, :, ANGLE], out[k, :, FORCE] = flex, fsr
    return out


def sensed_reward(
    sensed: np.ndarray,
    damage: np.ndarray,
    antigen: np.ndarray,
    reward_cfg: RewardConfig | None = None,
) -> np.ndarray:
    """The task reward of what the hand measured (K,); NaN where nothing was sensed.

    The reward (section 7) of the measured flex and force, minus the damage penalty where the
    trial flagged damage (a peak can pass the threshold between the sensor windows).
    """
    cfg = RewardConfig() if reward_cfg is None else reward_cfg
    arr = np.asarray(sensed, dtype=np.float64)
    out = np.full(len(arr), np.nan)
    ok = np.all(np.isfinite(arr), axis=(1, 2))
    if ok.any():
        out[ok] = reward(np.maximum(arr[ok], 0.0), antigen, cfg)
        out[ok] -= cfg.damage_penalty * np.asarray(damage, dtype=bool)[ok]
    return out


def closure_drift(
    sensed: np.ndarray,
    antigen: np.ndarray,
    step_deg: float,
    reward_cfg: RewardConfig | None = None,
    broken: np.ndarray | None = None,
    command: np.ndarray | None = None,
    dropped: np.ndarray | None = None,
    short_only: bool = False,
) -> np.ndarray:
    """(K, 5, 2) the angle step each trialled antibody's sensing asks for; 0 where unsensed.

    Per finger, read against the reward (section 7): its target force band [lo, hi] (around the
    demonstration's forces), the damage threshold d, and its notion of closing on nothing (no
    contact force, F < F_c, while curled past A_e):

    - pressed less than lo: close by step * (1 - f / lo) — the full step if it never touched —
      unless it curled past A_e without touching: then it closed on nothing (it missed the
      object, or went past it) and opens by the full step;
    - pressed past hi: open by step * (f - hi) / (d - hi), at most the full step;
    - in the band: stay.

    Where a trial broke the object (`broken`, with the antibodies' `command` (K, 5, 2) given),
    no finger closes further, and every finger that stopped on the object (it pressed, F >=
    F_c, or stopped more than RELEASE_LAG_DEG short of its command) is sent back to where it
    stopped, the thumb RELEASE_THUMB_DEG further (*release*): a servo commanded past the
    contact angle presses the harder the further past it is, and the thumb presses back as
    hard as all the fingers it opposes together, so the overshoot is what crushed the object.
    The drift levels then try that release once (level 1) and twice (level 2).

    Where a trial touched the object but let it fall (`dropped`: no pass, nothing broken, no
    hand damage), every finger on the object (F >= F_c) that is not asked to open closes by the
    full step (*squeeze*): the band is what the person pressed, and a robot finger presses the
    harder the further its command is past contact, so the fall says the band was not enough.
    With `short_only`, only the fingers that pressed less than the demonstration's force.

    Forces are left to the mutation and the reward.
    """
    cfg = RewardConfig() if reward_cfg is None else reward_cfg
    lo, hi = cfg.band(antigen)
    dmg = np.asarray(cfg.damage_force_n)
    arr = np.asarray(sensed, dtype=np.float64)
    a, f = arr[..., ANGLE], arr[..., FORCE]
    deficit = np.clip(1.0 - f / lo, 0.0, 1.0)
    excess = np.clip((f - hi) / (dmg - hi), 0.0, 1.0)
    empty = (f < cfg.contact_force_n) & (a >= cfg.empty_angle_deg)
    out = np.zeros(arr.shape)
    out[..., ANGLE] = np.nan_to_num(step_deg * np.where(empty, -1.0, deficit - excess), nan=0.0)
    if broken is not None and command is not None:
        out[..., ANGLE] = np.where(np.asarray(broken, bool)[:, None],
                                   release(a, f, np.asarray(command)[..., ANGLE],
                                           cfg.contact_force_n, out[..., ANGLE]),
                                   out[..., ANGLE])
    if dropped is not None:
        on_object = np.nan_to_num(f, nan=0.0) >= cfg.contact_force_n
        squeeze = np.asarray(dropped, bool)[:, None] & on_object & (out[..., ANGLE] >= 0.0)
        if short_only:
            squeeze &= np.nan_to_num(f, nan=0.0) < np.asarray(antigen)[:, FORCE]
        out[..., ANGLE] = np.where(squeeze, step_deg, out[..., ANGLE])
    return out


RELEASE_LAG_DEG = 5.0  # a free finger's servo lags its command by 2-3 deg in the trial
RELEASE_THUMB_DEG = 10.0  # the thumb's extra opening: it presses back on every finger


def release(flex: np.ndarray, force: np.ndarray, command: np.ndarray, contact_n: float,
            drift: np.ndarray) -> np.ndarray:
    """(K, 5) angle drift of trials that broke the object (`closure_drift`): never closing,
    every finger that stopped on the object back to where it stopped, the thumb further."""
    short = np.nan_to_num(flex - command, nan=0.0)  # < 0: stopped before its command
    on_object = (np.nan_to_num(force, nan=0.0) >= contact_n) | (short < -RELEASE_LAG_DEG)
    out = np.minimum(drift, 0.0)
    out = np.where(on_object, np.minimum(out, short), out)
    out[:, 0] -= RELEASE_THUMB_DEG * on_object[:, 0]  # the thumb presses back on them all
    return out


@dataclass(eq=False)
class Repertoire:
    """The selected antibodies of one antigen with their scores and trial outcomes.

    Arrays are aligned and ordered best first by the ranking score. `best_index` defaults to
    `best_pair_index` (appendix line 24). `history` holds one summary dict per generation.
    `sensed_reward` is the reward of what each antibody's first trial measured (NaN if the hand
    sensed nothing); `confirm_trials`/`confirm_passed` count the extra placements each was
    confirmed on and how many of them passed (0 if not confirmed); an antibody's trial result
    also lists, under `confirm_readings`, what the hand sensed on each confirmation it passed.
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
    sensed_reward: np.ndarray | None = None
    confirm_trials: np.ndarray | None = None
    confirm_passed: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.antigen = check_posture(self.antigen)
        self.antibodies = np.asarray(self.antibodies, dtype=np.float64).reshape(-1, *POSTURE_SHAPE)
        m = len(self.antibodies)
        self.affinity = np.asarray(self.affinity, dtype=np.float64)
        self.expected_reward = np.asarray(self.expected_reward, dtype=np.float64)
        self.trial_success = np.asarray(self.trial_success, dtype=bool)
        self.trial_damage = np.asarray(self.trial_damage, dtype=bool)
        if self.sensed_reward is None:
            self.sensed_reward = np.full(m, np.nan)
        self.sensed_reward = np.asarray(self.sensed_reward, dtype=np.float64)
        for name in ("confirm_trials", "confirm_passed"):
            value = getattr(self, name)
            setattr(self, name, np.zeros(m, np.int64) if value is None else np.asarray(value))
        for name in (
            "affinity",
            "expected_reward",
            "trial_success",
            "trial_damage",
            "sensed_reward",
            "confirm_trials",
            "confirm_passed",
        ):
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
    # a broken object is no success (the pool keeps damage apart: success & ~damage is
    # shared.ranges.held_cleanly)
    success = np.array([bool(r["success"]) and not r.get("broken") for r in results], dtype=bool)
    damage = np.array([bool(r["damage"]) for r in results], dtype=bool)
    return [dict(r) for r in results], success, damage


def _floats(values) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).reshape(-1)]


class _Pool:
    """Every antibody trialled in one run, with its scores, outcomes and sensing."""

    def __init__(self, cfg: SelectionConfig) -> None:
        self.cfg = cfg
        self.x = np.empty((0, *POSTURE_SHAPE))
        self.sensed = np.empty((0, *POSTURE_SHAPE))
        self.aff = self.expected = self.sensed_r = np.empty(0)
        self.ok = self.dmg = np.empty(0, dtype=bool)
        self.confirm_trials = self.confirm_passed = np.empty(0, dtype=np.int64)
        self.results: list[dict] = []

    def __len__(self) -> int:
        return len(self.x)

    def add(self, x, aff, expected, results, ok, dmg, antigen, rcfg) -> None:
        sensed = sensed_postures(results)
        sr = sensed_reward(sensed, dmg, antigen, rcfg)
        self.x = np.concatenate([self.x, x])
        self.sensed = np.concatenate([self.sensed, sensed])
        self.aff = np.concatenate([self.aff, aff])
        self.expected = np.concatenate([self.expected, expected])
        self.sensed_r = np.concatenate([self.sensed_r, sr])
        self.ok = np.concatenate([self.ok, ok])
        self.dmg = np.concatenate([self.dmg, dmg])
        zeros = np.zeros(len(x), dtype=np.int64)
        self.confirm_trials = np.concatenate([self.confirm_trials, zeros])
        self.confirm_passed = np.concatenate([self.confirm_passed, zeros])
        for res, s in zip(results, sr, strict=True):
            res["sensed_reward"] = None if math.isnan(s) else float(s)
        self.results.extend(results)

    def confirm(self, rows, results, ok, dmg) -> None:
        """Count confirmation trials of rows already in the pool (their scores stay those of
        the first trial, so the repertoire order does not move)."""
        np.add.at(self.confirm_trials, rows, 1)
        np.add.at(self.confirm_passed, rows, (ok & ~dmg).astype(np.int64))
        for i, res, good in zip(rows, results, ok & ~dmg, strict=True):
            if good and "flex_deg" in res and "fsr_n" in res:  # the trainer's sensed goal
                self.results[i].setdefault("confirm_readings", []).append(
                    {"flex_deg": _floats(res["flex_deg"]), "fsr_n": _floats(res["fsr_n"])}
                )
        for i in np.unique(rows):
            self.results[i]["confirm_trials"] = int(self.confirm_trials[i])
            self.results[i]["confirm_passed"] = int(self.confirm_passed[i])

    @property
    def passed(self) -> np.ndarray:
        return self.ok & ~self.dmg

    def robustness(self, radius: float) -> np.ndarray:
        """(P,) each antibody's estimated chance to pass on a new placement.

        Its own trials (first and confirmation) plus its neighbours' first trials weighted by
        exp(-(d / radius)^2), d the Eq. 4 distance — a posture whose neighbours pass too lies
        inside the region of grasps that work, so the shifts a placement jitter causes are
        less likely to take it out —, with one pass and one failure added (Laplace), so more
        evidence beats less: one lucky pass scores 2/3, four passes out of four 5/6. radius 0
        counts its own trials only.
        """
        own_pass = self.passed + self.confirm_passed
        own_n = 1 + self.confirm_trials
        if radius > 0 and len(self) > 1:
            w = np.exp(-((pairwise_affinity(self.x, self.x) / radius) ** 2))
            np.fill_diagonal(w, 0.0)
            own_pass = own_pass + w @ self.passed
            own_n = own_n + w.sum(axis=1)
        return (own_pass + 1.0) / (own_n + 2.0)

    @property
    def score(self) -> np.ndarray:
        """(1 - w) expected + w sensed - lambda affinity; the expected alone where unsensed."""
        w = self.cfg.sensed_weight
        sensed = self.sensed_r
        rew = np.where(np.isfinite(sensed), (1 - w) * self.expected + w * sensed, self.expected)
        return rew - self.cfg.affinity_weight * self.aff

    def order(self) -> np.ndarray:
        """All rows best first by score; exact ties to the lower affinity."""
        return np.lexsort((self.aff, -self.score))

    def repertoire_rows(self) -> np.ndarray:
        return self.order()[: self.cfg.m]


def _reserve(pool: _Pool, cfg: SelectionConfig) -> int:
    """Trials kept back for the confirmation: only once something has passed."""
    passed = int(pool.passed.sum())
    return sum(min(k, passed) * n for k, n in cfg.confirmation.applied)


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
    (K, 5, 2)) -> list of K dicts` with at least `success` and `damage`, and, for the sensed
    reward and the closure drift, the measured `flex_deg` and `fsr_n` (five numbers each);
    fewer or more results raise. Every call must place the object afresh (new seeds): the
    confirmation retrials the same postures. `mutate_fn(parents (P, 5, 2), fitness (P,), rng)
    -> (N', 5, 2)` makes the next generation from the drifted parents; by default
    `services.cloner.cloning.expand` with CloneConfig(n=N). The antigen is the demonstration
    whose forces set the reward's target band.
    """
    cfg = SelectionConfig() if config is None else config
    rcfg = RewardConfig() if reward_cfg is None else reward_cfg
    rng = np.random.default_rng(cfg.seed) if rng is None else rng
    ag = check_posture(antigen)
    candidates = clamp(check_postures(batch))
    if mutate_fn is None:
        clone_cfg = CloneConfig(n=max(len(candidates), 1))

        def mutate_fn(parents, fitness, r):
            return expand(parents, clone_cfg, r, fitness)

    pool = _Pool(cfg)
    history: list[dict] = []
    trials_used = 0
    best_rate, best_score, stall = -1.0, -math.inf, 0
    last_kept = np.empty((0, *POSTURE_SHAPE))
    last_kept_score = np.empty(0)

    generation, threshold = 0, cfg.affinity_threshold
    radius = cfg.suppression_radius
    for generation in range(1, cfg.max_generations + 1):
        if generation > 1:
            parents, fitness = _parents(pool, last_kept, last_kept_score, ag, cfg, rcfg)
            candidates = clamp(check_postures(mutate_fn(parents, fitness, rng), "mutate_fn output"))
            if not pool.passed.any():  # nothing near the demonstration held: reach further,
                threshold *= cfg.affinity_growth.applied
                if any(r.get("broken") for r in pool.results):  # a crush is to be released
                    radius = cfg.suppression_radius  # by a small step: back to the start
                else:  # and away from all that failed
                    radius *= cfg.suppression_growth.applied
        kept, aff, _ = filter_by_affinity(candidates, ag, threshold)
        rew = reward(kept, ag, rcfg)
        sc = rew - cfg.affinity_weight * aff
        if cfg.min_expected_reward is not None:
            ok = rew >= cfg.min_expected_reward
            kept, aff, rew, sc = kept[ok], aff[ok], rew[ok], sc[ok]
        order = np.lexsort((aff, -sc))
        last_kept, last_kept_score = kept[order], sc[order]
        available = cfg.trial_budget - trials_used - _reserve(pool, cfg)
        limit = max(min(cfg.top_k, available), 0)
        pick = order[suppress(kept[order], radius, limit, taken=pool.x)]
        passed_now, first_pass = 0, None
        if len(pick):
            results, ok, dmg = _run_trials(run_trials, kept[pick])
            trials_used += len(pick)
            passed = ok & ~dmg
            passed_now = int(passed.sum())
            first_pass = int(np.argmax(passed)) if passed_now else None
            pool.add(kept[pick], aff[pick], rew[pick], results, ok, dmg, ag, rcfg)
        rows = pool.repertoire_rows()
        rate = float(pool.passed[rows].mean()) if len(rows) else 0.0
        sensed = pool.sensed_r[-len(pick) :] if len(pick) else np.empty(0)
        history.append(
            {
                "generation": generation,
                "affinity_threshold": threshold,
                "suppression_radius": radius,
                "candidates": len(candidates),
                "kept": len(kept),
                "trialled": len(pick),
                "passed": passed_now,
                "first_pass": first_pass,
                "sensed_reward_max": _nanmax(sensed),
                "trials_used": trials_used,
                "repertoire_size": len(rows),
                "repertoire_success_rate": rate,
            }
        )
        mean_score = _nanmean(pool.sensed_r[rows])
        if rate > best_rate or (rate == best_rate and mean_score > best_score + cfg.min_gain):
            best_rate, best_score, stall = rate, max(mean_score, best_score), 0
        else:
            stall += 1
        if (
            (cfg.stop_when_all_pass.enabled and rate >= 1.0 and len(rows) >= cfg.m)
            or cfg.trial_budget - trials_used - _reserve(pool, cfg) <= 0
            or stall >= cfg.patience
        ):
            break

    rows = pool.repertoire_rows()
    candidates = np.arange(len(pool)) if cfg.best_from_pool.enabled else rows
    trials_used += _confirm(
        pool, candidates, run_trials, cfg, cfg.trial_budget - trials_used, ag, rcfg
    )
    rows, best_index = _with_best(pool, rows, candidates)
    return Repertoire(
        antigen=ag,
        antibodies=pool.x[rows],
        affinity=pool.aff[rows],
        expected_reward=pool.expected[rows],
        trial_success=pool.ok[rows],
        trial_damage=pool.dmg[rows],
        trial_results=[pool.results[i] for i in rows],
        best_index=best_index,
        generations=generation,
        trials_used=trials_used,
        history=history,
        sensed_reward=pool.sensed_r[rows],
        confirm_trials=pool.confirm_trials[rows],
        confirm_passed=pool.confirm_passed[rows],
    )


def _nanmean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else -math.inf


def _nanmax(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None


def _confirm(
    pool: _Pool,
    rows: np.ndarray,
    run_trials: RunTrials,
    cfg: SelectionConfig,
    budget: int,
    antigen: np.ndarray,
    rcfg: RewardConfig,
) -> int:
    """Retrial the passing antibodies among `rows` on fresh placements, round by round, the
    most robust first (`confirmation.rounds`); returns the trials used. One batch per round."""
    used = 0
    for k, n in cfg.confirmation.applied:
        passed = rows[pool.passed[rows]]
        if not len(passed) or used >= budget:
            break
        rob = pool.robustness(cfg.robust_radius)[passed]
        top = passed[np.lexsort((-pool.score[passed], -rob))][:k]
        again = np.tile(top, n)[: budget - used]
        results, ok, dmg = _run_trials(run_trials, pool.x[again])
        pool.confirm(again, results, ok, dmg)
        used += len(again)
    return used


def _with_best(pool: _Pool, rows: np.ndarray, candidates: np.ndarray) -> tuple[np.ndarray, int]:
    """Appendix line 24 with confirmation: the repertoire rows and the best's index in them.

    The best is the most robust antibody that passed among `candidates` (`_Pool.robustness`:
    its own trials, confirmation included, and its neighbours'), the better scored among
    equals; if it is not in the top M it takes the place of the M-th (the repertoire always
    holds its best). If none passed, the highest reward in the repertoire (expected, or sensed
    where measured); -1 for an empty repertoire.
    """
    if not len(rows):
        return rows, -1
    passed = candidates[pool.passed[candidates]]
    if not len(passed):
        reward_only = pool.score[rows] + pool.cfg.affinity_weight * pool.aff[rows]
        return rows, int(np.argmax(reward_only))
    rob = pool.robustness(pool.cfg.robust_radius)[passed]
    # among equal robustness the better score (lexsort: last key first)
    best = int(passed[np.lexsort((-pool.score[passed], -rob))[0]])
    if best not in rows:
        keep = rows[: pool.cfg.m - 1]
        order = pool.order()
        rows = order[np.isin(order, np.append(keep, best))]
    return rows, int(np.flatnonzero(rows == best)[0])


def _parents(
    pool: _Pool,
    last_kept: np.ndarray,
    last_kept_score: np.ndarray,
    antigen: np.ndarray,
    cfg: SelectionConfig,
    rcfg: RewardConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Who is cloned next, moved along their sensed drift at each of `closure_drift.levels`.

    The best survivors by score; if none passed, the best trialled antibodies; if nothing was
    trialled, the best kept candidates; failing all, the antigen itself. Returns (P * L, 5, 2)
    parents (level-major) and their fitness (the parent's score, repeated).
    """
    if len(pool):
        score = pool.score
        if pool.passed.any():
            rows = np.flatnonzero(pool.passed)
            rows = rows[np.argsort(-score[rows], kind="stable")[: cfg.n_parents]]
        else:
            rows = np.argsort(-score, kind="stable")[: cfg.n_parents]
        x, s = pool.x[rows], score[rows]
        broken = np.array([bool(pool.results[i].get("broken")) for i in rows], dtype=bool)
        dropped = ~pool.ok[rows] & ~pool.dmg[rows] & ~broken
        release_on, squeeze_on = cfg.release_on_break.enabled, cfg.squeeze_on_drop.enabled
        drift = closure_drift(pool.sensed[rows], antigen, cfg.closure_drift.applied, rcfg, broken,
                              x if release_on else None, dropped if squeeze_on else None,
                              cfg.squeeze_on_drop.short_only)
        # a parent that crushed the object, or (squeeze on) let it fall, is not cloned where
        # it stands: its clones would outscore the moved ones on the expected reward and be
        # trialled, and fail, again
        moved_on = broken if release_on else np.zeros(len(rows), dtype=bool)
        if squeeze_on:
            moved_on = moved_on | dropped
    elif len(last_kept):
        x, s = last_kept[: cfg.n_parents], last_kept_score[: cfg.n_parents]
        drift, moved_on = np.zeros_like(x), np.zeros(len(x), dtype=bool)
    else:
        return antigen[None].copy(), np.zeros(1)
    if not np.any(drift):
        return x, s
    multiples = np.asarray(cfg.closure_drift.levels)
    levels = multiples[:, None, None, None]
    moved = clamp(x[None] + levels * drift[None]).reshape(-1, *POSTURE_SHAPE)
    fitness = np.tile(s, len(multiples))
    if moved_on.any():
        stays = (multiples == 0)[:, None] & moved_on[None, :]
        keep = ~stays.reshape(-1)
        if keep.any():
            moved, fitness = moved[keep], fitness[keep]
    return moved, fitness
