"""Clonal expansion: N antibodies from one antigen (appendix line 15), mutated per section 4.

A posture is a (5, 2) array (rows thumb..little; column 0 flex angle in degrees, column 1
fingertip force in newtons). The paratope an operator works on is the posture flattened in
row-major order: thumb angle, thumb force, index angle, index force, ..., little force.

The mutation pipeline, applied to a batch (N, 5, 2) of parents in this order:

1. Gaussian mutation with the user-set spread (Figure 7: "mutated under a normal distribution
   set by the user"), one sigma per dimension (per finger, angles and forces apart). With
   multi-point mutation on (``mutation_threshold > 0``) an element is mutated only if a uniform
   draw is above the threshold (section 4, multi-point mutation); with it off, every element is.
   With hypermutation on, each parent's sigma is scaled by exp(-rho * f) (CLONALG), f its
   fitness rescaled to [0, 1] over the batch, so fitter parents mutate less. The normal
   distribution's mean may be shifted towards closure (``angle_shift_deg`` > 0 per finger): a
   robot hand smaller than the teacher's must close further than the glove read, and the task
   reward (section 7) rewards closing, so the user may skew the spread that way.
2. Substring regeneration (section 4): with probability ``p_substring`` per antibody, two random
   points on the paratope are drawn and every element between them (inclusive) is replaced by a
   random value: uniform within the servo and force ranges (``regeneration="uniform"``, the
   chapter's "randomly generated elements") or Gaussian around the current value with
   ``regen_scale`` times the sigma (``regeneration="local"``, a milder variant that stays near
   the antigen).
3. Simple substitution (section 4): with probability ``p_substitution`` per antibody, a donor
   is drawn from the other antibodies by roulette wheel on fitness and each element is copied
   from it with probability ``substitution_rate``. Donors are taken from the population as it
   stands after step 2, so a donor's elements are never themselves half-substituted.
4. Clamping to the ranges (shared.ranges.clamp).

Every operator draws from the one ``numpy.random.Generator`` passed in, in a fixed order, so a
seed gives the same batch; nothing loops per antibody.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from shared.affinity import affinity
from shared.ranges import (
    LOWER,
    N_FINGERS,
    POSTURE_SHAPE,
    UPPER,
    check_posture,
    check_postures,
    clamp,
)

PARATOPE = N_FINGERS * 2
REGENERATION_MODES = ("uniform", "local")

Fitness = np.ndarray | Callable[[np.ndarray], np.ndarray] | None


def _per_finger(
    name: str, value: float | Sequence[float], signed: bool = False
) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(N_FINGERS, float(arr))
    if arr.shape != (N_FINGERS,):
        raise ValueError(
            f"{name} must be a number or {N_FINGERS} numbers (thumb..little), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)) or (not signed and np.any(arr < 0)):
        raise ValueError(
            f"{name} must be finite{'' if signed else ' and >= 0'}, got {arr.tolist()}"
        )
    return tuple(float(v) for v in arr)


def _probability(name: str, value: float, upper_open: bool = False) -> float:
    v = float(value)
    ok = 0.0 <= v < 1.0 if upper_open else 0.0 <= v <= 1.0
    if not (math.isfinite(v) and ok):
        bound = "[0, 1)" if upper_open else "[0, 1]"
        raise ValueError(f"{name} must be in {bound}, got {value!r}")
    return v


@dataclass(frozen=True)
class CloneConfig:
    """How many clones and how they are mutated (appendix line 15; section 4 operators).

    n: clones per antigen (chapter: 500 for the cube test).
    angle_sigma_deg, force_sigma_n: Gaussian spread, one number or one per finger.
    angle_shift_deg: mean of the Gaussian angle step (closure bias), one number or per finger;
        0 is the plain zero-mean mutation. Only mutated elements are shifted.
    mutation_threshold: multi-point mutation; an element mutates only if U(0,1) > threshold.
        0 switches the operator off (every element gets Gaussian noise).
    p_substring: probability per antibody of substring regeneration.
    regeneration: "uniform" (within the ranges) or "local" (around the current value).
    regen_scale: sigma multiplier for "local" regeneration.
    p_substitution: probability per antibody of simple substitution from a roulette-picked donor.
    substitution_rate: probability that each element is copied from the donor.
    hypermutation: scale each parent's sigma by exp(-hypermutation_rho * f), f in [0, 1].
    seed: seed for the generator used when the caller passes none.
    """

    n: int = 500
    angle_sigma_deg: float | Sequence[float] = 8.0
    force_sigma_n: float | Sequence[float] = 0.5
    angle_shift_deg: float | Sequence[float] = 0.0
    mutation_threshold: float = 0.2
    p_substring: float = 0.05
    regeneration: str = "uniform"
    regen_scale: float = 3.0
    p_substitution: float = 0.05
    substitution_rate: float = 0.5
    hypermutation: bool = False
    hypermutation_rho: float = 2.0
    seed: int | None = 0

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 1:
            raise ValueError(f"n (clones per antigen) must be an integer >= 1, got {self.n!r}")
        object.__setattr__(self, "n", int(self.n))
        object.__setattr__(
            self, "angle_sigma_deg", _per_finger("angle_sigma_deg", self.angle_sigma_deg)
        )
        object.__setattr__(self, "force_sigma_n", _per_finger("force_sigma_n", self.force_sigma_n))
        object.__setattr__(
            self, "angle_shift_deg", _per_finger("angle_shift_deg", self.angle_shift_deg, True)
        )
        object.__setattr__(
            self,
            "mutation_threshold",
            _probability("mutation_threshold", self.mutation_threshold, True),
        )
        for name in ("p_substring", "p_substitution", "substitution_rate"):
            object.__setattr__(self, name, _probability(name, getattr(self, name)))
        if self.regeneration not in REGENERATION_MODES:
            raise ValueError(
                f"regeneration must be one of {REGENERATION_MODES}, got {self.regeneration!r}"
            )
        if not (math.isfinite(self.regen_scale) and self.regen_scale > 0):
            raise ValueError(f"regen_scale must be finite and > 0, got {self.regen_scale!r}")
        if not (math.isfinite(self.hypermutation_rho) and self.hypermutation_rho >= 0):
            raise ValueError(
                f"hypermutation_rho must be finite and >= 0, got {self.hypermutation_rho!r}"
            )
        if self.seed is not None and (
            isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0
        ):
            raise ValueError(f"seed must be None or an integer >= 0, got {self.seed!r}")

    @property
    def sigma(self) -> np.ndarray:
        """The (5, 2) Gaussian spread: column 0 degrees, column 1 newtons."""
        return np.stack([self.angle_sigma_deg, self.force_sigma_n], axis=1)

    @property
    def shift(self) -> np.ndarray:
        """The (5, 2) mean of the Gaussian step: the closure bias on angles, 0 on forces."""
        return np.stack([self.angle_shift_deg, np.zeros(N_FINGERS)], axis=1)


def _fitness_values(fitness: Fitness, batch: np.ndarray) -> np.ndarray | None:
    if fitness is None:
        return None
    f = fitness(batch) if callable(fitness) else fitness
    f = np.asarray(f, dtype=np.float64)
    if f.shape != (len(batch),):
        raise ValueError(f"fitness must have shape ({len(batch)},), got {f.shape}")
    if not np.all(np.isfinite(f)):
        raise ValueError("fitness contains non-finite values")
    return f


def hypermutation_scale(fitness: np.ndarray | None, rho: float) -> np.ndarray | float:
    """CLONALG's rate exp(-rho * f) with f the fitness rescaled to [0, 1] over the batch.

    The least fit parent keeps the user's sigma (factor 1), the fittest gets exp(-rho). With no
    fitness, or all equal (the first generation, where every parent is the antigen), there is
    nothing to rank and the factor is 1.
    """
    if fitness is None:
        return 1.0
    f = np.asarray(fitness, dtype=np.float64)
    span = f.max() - f.min() if f.size else 0.0
    if span <= 0:
        return np.ones_like(f)
    return np.exp(-rho * (f - f.min()) / span)


def multi_point_mutation(
    batch: np.ndarray,
    sigma: np.ndarray,
    threshold: float,
    rng: np.random.Generator,
    shift: np.ndarray | float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian mutation of the elements whose U(0,1) draw is above `threshold` (section 4).

    `sigma` and `shift` (the step's mean) broadcast against (N, 5, 2). Draws: the uniforms
    (N, 5, 2) first, only when threshold > 0; then the normals (N, 5, 2). Returns the mutated
    batch and the mask of elements chosen for mutation.
    """
    shape = batch.shape
    if threshold > 0:
        mask = rng.random(shape) > threshold
    else:
        mask = np.ones(shape, dtype=bool)
    out = rng.standard_normal(shape)
    out *= sigma
    out += shift
    if threshold > 0:
        out *= mask
    out += batch
    return out, mask


def substring_regeneration(
    batch: np.ndarray,
    p: float,
    rng: np.random.Generator,
    mode: str = "uniform",
    local_sigma: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replace the paratope between two random points by random values (section 4).

    Per antibody: with probability p, points i, j ~ U{0..9}; the flattened elements from
    min(i, j) to max(i, j) inclusive are redrawn, uniformly within the ranges ("uniform") or
    as current value + N(0, local_sigma) ("local"). Returns the batch and per antibody the run's
    first and last flat index (-1 where not regenerated).
    """
    n = len(batch)
    chosen = rng.random(n) < p
    ends = rng.integers(0, PARATOPE, size=(n, 2))
    lo = np.where(chosen, ends.min(axis=1), -1)
    hi = np.where(chosen, ends.max(axis=1), -1)
    if mode not in REGENERATION_MODES:
        raise ValueError(f"regeneration must be one of {REGENERATION_MODES}, got {mode!r}")
    if mode == "local" and local_sigma is None:
        raise ValueError("local regeneration needs local_sigma")
    out = np.array(batch, dtype=np.float64)
    rows = np.flatnonzero(chosen)
    if len(rows) == 0:
        return out, lo, hi
    idx = np.arange(PARATOPE)
    mask = ((idx >= lo[rows, None]) & (idx <= hi[rows, None])).reshape(len(rows), *POSTURE_SHAPE)
    sub = out[rows]
    if mode == "uniform":
        fresh = LOWER + rng.random(sub.shape) * (UPPER - LOWER)
    else:
        sig = np.broadcast_to(local_sigma, batch.shape)[rows]
        fresh = sub + rng.standard_normal(sub.shape) * sig
    out[rows] = np.where(mask, fresh, sub)
    return out, lo, hi


def roulette_donors(
    recipients: np.ndarray, weights: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """For each recipient index, a donor index != itself drawn with probability ∝ weights.

    The roulette wheel [23] with the recipient's own slot removed: a point is drawn on the wheel
    of total W - w_i and shifted past slot i, so the draw is exact and vectorised. If every other
    antibody has weight 0 the donor is drawn uniformly among the others.
    """
    n = len(weights)
    w = np.asarray(weights, dtype=np.float64)
    cum = np.cumsum(w)
    own = w[recipients]
    others = cum[-1] - own
    u = rng.random(len(recipients))
    point = u * others
    before = cum[recipients] - own
    point = point + np.where(point >= before, own, 0.0)
    donors = np.minimum(np.searchsorted(cum, point, side="right"), n - 1)
    k = np.minimum((u * (n - 1)).astype(np.int64), n - 2)
    uniform = k + (k >= recipients)
    bad = (others <= 0) | (donors == recipients) | (w[donors] <= 0)
    return np.where(bad, uniform, donors)


def roulette_weights(fitness: np.ndarray | None, n: int) -> np.ndarray:
    """Roulette weights from fitness: as given if all >= 0, else shifted so the least fit is 0."""
    if fitness is None:
        return np.ones(n)
    f = np.asarray(fitness, dtype=np.float64)
    return f - f.min() if f.min() < 0 else f


def simple_substitution(
    batch: np.ndarray,
    fitness: np.ndarray | None,
    p: float,
    rate: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Copy elements into an antibody from a roulette-picked other antibody (section 4).

    Per antibody: with probability p it receives; its donor is drawn by roulette wheel on
    `fitness` (uniform if None); each element is copied with probability `rate`. Returns the
    batch, the donor index per antibody (-1 if none) and the mask of copied elements.
    """
    n = len(batch)
    chosen = rng.random(n) < p if n >= 2 else np.zeros(n, dtype=bool)
    donors = np.full(n, -1, dtype=np.int64)
    mask = np.zeros(batch.shape, dtype=bool)
    out = np.array(batch, dtype=np.float64)
    recipients = np.flatnonzero(chosen)
    if len(recipients) == 0:
        return out, donors, mask
    donors[recipients] = roulette_donors(recipients, roulette_weights(fitness, n), rng)
    mask[recipients] = rng.random((len(recipients), *POSTURE_SHAPE)) < rate
    out[recipients] = np.where(mask[recipients], batch[donors[recipients]], batch[recipients])
    return out, donors, mask


def mutate(
    batch: np.ndarray,
    config: CloneConfig,
    rng: np.random.Generator | None = None,
    fitness: Fitness = None,
) -> np.ndarray:
    """Mutate every antibody of `batch` (N, 5, 2) once through the whole pipeline; (N, 5, 2).

    `fitness` (an (N,) array, or a callable on a batch returning one; larger is fitter) drives
    hypermutation (evaluated on the parents) and the substitution roulette (evaluated on the
    population after steps 1-2 if callable; an array is the parents' fitness, inherited by
    their mutants). None: no hypermutation ranking, uniform roulette.
    """
    rng = np.random.default_rng(config.seed) if rng is None else rng
    parents = check_postures(batch)
    needed = config.hypermutation or not callable(fitness)
    parent_fitness = _fitness_values(fitness, parents) if needed else None
    sigma = config.sigma
    if config.hypermutation:
        scale = hypermutation_scale(parent_fitness, config.hypermutation_rho)
        sigma = sigma * np.reshape(scale, (-1, 1, 1))
    out, _ = multi_point_mutation(parents, sigma, config.mutation_threshold, rng, config.shift)
    if config.p_substring > 0:
        out, _, _ = substring_regeneration(
            out, config.p_substring, rng, config.regeneration, config.regen_scale * sigma
        )
    if config.p_substitution > 0:
        roulette = _fitness_values(fitness, out) if callable(fitness) else parent_fitness
        out, _, _ = simple_substitution(
            out, roulette, config.p_substitution, config.substitution_rate, rng
        )
    return clamp(out)


def closeness(antigen: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Affinity-based fitness 1 / (1 + Eq. 4 distance to the antigen): closer is fitter."""
    ag = check_posture(antigen)
    return lambda batch: 1.0 / (1.0 + affinity(batch, ag))


def clone(
    antigen: np.ndarray,
    config: CloneConfig,
    rng: np.random.Generator | None = None,
    fitness: Fitness = None,
) -> np.ndarray:
    """N = config.n mutated clones of the antigen (appendix line 15): (N, 5, 2), clamped.

    The substitution roulette defaults to affinity-based fitness (closeness to the antigen),
    so donors near the demonstration are favoured. Hypermutation ranks parents, and here every
    parent is the antigen, so it only acts in later generations (see `expand`).
    """
    ag = check_posture(antigen)
    parents = np.broadcast_to(ag, (config.n, *POSTURE_SHAPE))
    return mutate(parents, config, rng, closeness(ag) if fitness is None else fitness)


def expand(
    parents: np.ndarray,
    config: CloneConfig,
    rng: np.random.Generator | None = None,
    fitness: np.ndarray | None = None,
) -> np.ndarray:
    """A further generation: config.n clones shared evenly among `parents` (P, 5, 2), mutated.

    Parent k gets clones k, k+P, k+2P, ... so every parent is represented; `fitness` (P,) is
    inherited by its clones for hypermutation and the substitution roulette.
    """
    pa = check_postures(parents, "parents")
    if len(pa) == 0:
        raise ValueError("expand needs at least one parent")
    which = np.arange(config.n) % len(pa)
    f = None if fitness is None else _fitness_values(fitness, pa)[which]
    return mutate(pa[which], config, rng, f)


SEED_SHARE = 0.5


def clone_seeded(
    antigen: np.ndarray,
    seeds: np.ndarray | None,
    config: CloneConfig,
    rng: np.random.Generator | None = None,
    share: float = SEED_SHARE,
) -> np.ndarray:
    """N = config.n clones for a maturation (issue 21): a share of them from `seeds` (the
    class's stored repertoire, best first; shared among the seeds as `expand` does, the better
    seeds first when they do not divide evenly) and the rest from the new antigen, as `clone`
    does. Memory cells mature from what the class already knew and from the demonstration that
    it failed on. No seeds (or share 0): plain `clone`. Clamped, (N, 5, 2)."""
    share = _probability("share", share)
    sd = None if seeds is None else check_postures(seeds, "seeds")
    n_seeded = 0 if sd is None or not len(sd) else min(config.n - 1, round(config.n * share))
    if n_seeded <= 0:
        return clone(antigen, config, rng)
    rng = np.random.default_rng(config.seed) if rng is None else rng
    ag = check_posture(antigen)
    from_antigen = clone(ag, _with_n(config, config.n - n_seeded), rng)
    which = np.arange(n_seeded) % len(sd)
    from_seeds = mutate(sd[which], _with_n(config, n_seeded), rng, closeness(ag))
    return np.concatenate([from_antigen, from_seeds])


def _with_n(config: CloneConfig, n: int) -> CloneConfig:
    from dataclasses import replace

    return replace(config, n=int(n))
