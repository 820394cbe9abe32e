"""Bootstrap intervals for executed-grasp success: over cases, repertoires and placements.

A method's outcomes are an array (cases, repertoires, placements) of 0/1. One bootstrap draw
resamples the cases, then within each drawn case its repertoires and its placements, all with
replacement, so the interval covers which objects and people were drawn, which repertoire the
immune system happened to grow, and where the object happened to land. A paired interval uses
the same draw for both methods (the same placements were executed for every method).
"""

from __future__ import annotations

import numpy as np

DRAWS = 2000
LEVEL = 0.95


def _draw_means(outcomes: list[np.ndarray], rng: np.random.Generator, draws: int) -> np.ndarray:
    """(draws, methods) means, one shared resampling per draw across the methods."""
    stack = np.stack([np.asarray(o, float) for o in outcomes])  # (methods, C, R, P)
    _, n_case, n_rep, n_place = stack.shape
    out = np.empty((draws, len(outcomes)))
    for d in range(draws):
        cases = rng.integers(0, n_case, n_case)
        reps = rng.integers(0, n_rep, (n_case, n_rep))
        places = rng.integers(0, n_place, (n_case, n_rep, n_place))
        picked = stack[:, cases[:, None, None], reps[:, :, None], places]
        out[d] = picked.mean(axis=(1, 2, 3))
    return out


def interval(outcomes, seed: int = 0, draws: int = DRAWS) -> tuple[float, float, float]:
    """(mean, low, high): the rate and its 95 % bootstrap interval."""
    arr = np.asarray(outcomes, float)
    means = _draw_means([arr], np.random.default_rng(seed), draws)[:, 0]
    lo, hi = np.quantile(means, [(1 - LEVEL) / 2, (1 + LEVEL) / 2])
    return float(arr.mean()), float(lo), float(hi)


def paired_difference(a, b, seed: int = 0, draws: int = DRAWS) -> tuple[float, float, float]:
    """(mean, low, high) of rate(a) - rate(b), both resampled with the same draw."""
    arr_a, arr_b = np.asarray(a, float), np.asarray(b, float)
    if arr_a.shape != arr_b.shape:
        raise ValueError(
            f"paired outcomes must have one shape, got {arr_a.shape} and {arr_b.shape}"
        )
    means = _draw_means([arr_a, arr_b], np.random.default_rng(seed), draws)
    diff = means[:, 0] - means[:, 1]
    lo, hi = np.quantile(diff, [(1 - LEVEL) / 2, (1 + LEVEL) / 2])
    return float(arr_a.mean() - arr_b.mean()), float(lo), float(hi)
