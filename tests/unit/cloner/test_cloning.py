"""Clonal expansion and the section 4 operators: statistics, operator semantics, clamping, seeds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from services.cloner.cloning import (
    CloneConfig,
    clone,
    expand,
    hypermutation_scale,
    multi_point_mutation,
    mutate,
    roulette_donors,
    simple_substitution,
    substring_regeneration,
)
from shared.ranges import LOWER, UPPER

# Far from the clamping bounds: angles 45 +- 7 deg in 0..90, forces 10 +- 1 N in 0..20.
ANTIGEN = np.array([[45.0, 10.0], [40.0, 9.0], [50.0, 11.0], [42.0, 10.5], [48.0, 9.5]])
PLAIN = {
    "mutation_threshold": 0.0,
    "p_substring": 0.0,
    "p_substitution": 0.0,
    "hypermutation": False,
}
FAST = settings(max_examples=40, deadline=None)


def _batch(seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng([seed, 99])  # a stream apart from the operator's own
    return LOWER + rng.random((n, 5, 2)) * (UPPER - LOWER)


def test_gaussian_clones_have_antigen_mean_and_set_spread_per_dimension():
    angle_sigma = (3.0, 4.0, 5.0, 6.0, 7.0)
    force_sigma = (0.3, 0.5, 0.7, 0.9, 1.0)
    cfg = CloneConfig(n=20_000, angle_sigma_deg=angle_sigma, force_sigma_n=force_sigma, **PLAIN)
    clones = clone(ANTIGEN, cfg, np.random.default_rng(1))
    assert clones.shape == (20_000, 5, 2)
    sigma = cfg.sigma
    for finger in range(5):
        for col in range(2):
            z = (clones[:, finger, col] - ANTIGEN[finger, col]) / sigma[finger, col]
            assert stats.kstest(z, "norm").pvalue > 1e-3, (finger, col)
            assert abs(z.mean()) < 0.05
            assert abs(z.std() - 1.0) < 0.03


def test_closure_bias_shifts_the_angle_mean_only():
    shift = (10.0, 2.0, -3.0, 0.0, 5.0)
    cfg = CloneConfig(n=20_000, angle_shift_deg=shift, **PLAIN)
    clones = clone(ANTIGEN, cfg, np.random.default_rng(4))
    mean_step = (clones - ANTIGEN).mean(axis=0)
    np.testing.assert_allclose(mean_step[:, 0], shift, atol=0.15)
    np.testing.assert_allclose(mean_step[:, 1], 0.0, atol=0.02)
    np.testing.assert_allclose((clones - ANTIGEN).std(axis=0), cfg.sigma, rtol=0.03)
    # multi-point mutation: elements left alone are not shifted either
    masked = CloneConfig(n=20_000, angle_shift_deg=10.0, mutation_threshold=0.5)
    step = clone(ANTIGEN, masked, np.random.default_rng(5))[:, :, 0] - ANTIGEN[:, 0]
    assert abs(np.mean(step == 0.0) - 0.5) < 0.05
    assert np.mean(step[step != 0.0]) == pytest.approx(10.0, abs=0.5)


@FAST
@given(seed=st.integers(0, 2**31), threshold=st.floats(0.01, 0.99))
def test_multi_point_mutates_exactly_the_elements_drawn_past_the_threshold(seed, threshold):
    batch = _batch(seed, 50)
    out, mask = multi_point_mutation(batch, np.ones((5, 2)), threshold, np.random.default_rng(seed))
    drawn = np.random.default_rng(seed).random(batch.shape)
    np.testing.assert_array_equal(mask, drawn > threshold)
    np.testing.assert_array_equal(out != batch, mask)


def test_multi_point_rate_is_one_minus_threshold():
    batch = np.zeros((20_000, 5, 2))
    _, mask = multi_point_mutation(batch, 1.0, 0.3, np.random.default_rng(0))
    assert abs(mask.mean() - 0.7) < 0.01


@FAST
@given(
    seed=st.integers(0, 2**31), p=st.floats(0.0, 1.0), mode=st.sampled_from(["uniform", "local"])
)
def test_substring_regeneration_changes_only_a_contiguous_run(seed, p, mode):
    batch = _batch(seed, 40)
    out, lo, hi = substring_regeneration(
        batch, p, np.random.default_rng(seed), mode, local_sigma=np.ones((5, 2))
    )
    changed = (out != batch).reshape(len(batch), 10)
    idx = np.arange(10)
    run = (idx >= lo[:, None]) & (idx <= hi[:, None])
    np.testing.assert_array_equal(changed, run)
    assert np.all(run.sum(axis=1)[lo >= 0] >= 1)
    assert np.all((lo == -1) == (hi == -1)) and np.all(lo <= hi)
    if mode == "uniform":
        assert np.all(out >= LOWER) and np.all(out <= UPPER)


def test_substring_regeneration_rate_and_run_ends_are_uniform():
    batch = np.full((20_000, 5, 2), 5.0)
    _, lo, hi = substring_regeneration(batch, 0.25, np.random.default_rng(3))
    assert abs((lo >= 0).mean() - 0.25) < 0.01
    assert set(np.unique(lo[lo >= 0])) == set(range(10))
    assert set(np.unique(hi[hi >= 0])) == set(range(10))


@FAST
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(2, 30),
    p=st.floats(0.0, 1.0),
    rate=st.floats(0.0, 1.0),
    weighted=st.booleans(),
)
def test_substitution_copies_elements_from_another_antibody(seed, n, p, rate, weighted):
    batch = _batch(seed, n)
    fitness = np.random.default_rng(seed + 1).random(n) if weighted else None
    out, donors, mask = simple_substitution(batch, fitness, p, rate, np.random.default_rng(seed))
    received = donors >= 0
    assert np.all(donors[received] != np.flatnonzero(received))
    assert not mask[~received].any()
    np.testing.assert_array_equal(out[~received], batch[~received])
    for_recipients = out[received]
    from_donor = batch[donors[received]]
    m = mask[received]
    np.testing.assert_array_equal(for_recipients[m], from_donor[m])
    np.testing.assert_array_equal(for_recipients[~m], batch[received][~m])


def test_roulette_favours_fitter_donors_in_proportion():
    weights = np.array([1.0, 2.0, 3.0, 4.0, 0.0])
    recipients = np.repeat(np.arange(5), 40_000)
    donors = roulette_donors(recipients, weights, np.random.default_rng(7))
    assert np.all(donors != recipients)
    assert not np.any(donors == 4)
    for i in range(5):
        got = np.bincount(donors[recipients == i], minlength=5) / 40_000
        expected = np.where(np.arange(5) == i, 0.0, weights) / (weights.sum() - weights[i])
        np.testing.assert_allclose(got, expected, atol=0.01)


def test_roulette_with_no_weight_elsewhere_falls_back_to_uniform_others():
    weights = np.array([0.0, 5.0, 0.0])
    donors = roulette_donors(np.repeat([1], 3000), weights, np.random.default_rng(0))
    assert set(np.unique(donors)) == {0, 2}


def test_hypermutation_shrinks_with_fitness():
    np.testing.assert_allclose(
        hypermutation_scale(np.array([0.0, 0.5, 1.0]), 2.0), [1.0, np.exp(-1.0), np.exp(-2.0)]
    )
    np.testing.assert_array_equal(hypermutation_scale(np.array([3.0, 3.0]), 2.0), [1.0, 1.0])
    cfg = CloneConfig(
        n=20_000,
        angle_sigma_deg=5.0,
        force_sigma_n=1.0,
        **{**PLAIN, "hypermutation": True},
        hypermutation_rho=2.0,
    )
    kids = expand(ANTIGEN[None].repeat(2, 0), cfg, np.random.default_rng(0), np.array([0.0, 1.0]))
    weak, fit = kids[0::2] - ANTIGEN, kids[1::2] - ANTIGEN
    assert abs(weak[:, :, 0].std() / 5.0 - 1.0) < 0.03
    assert abs(fit[:, :, 0].std() / (5.0 * np.exp(-2.0)) - 1.0) < 0.03


@FAST
@given(
    seed=st.integers(0, 2**31),
    angles=st.lists(st.floats(0.0, 90.0), min_size=5, max_size=5),
    forces=st.lists(st.floats(0.0, 20.0), min_size=5, max_size=5),
)
def test_clones_are_clamped_to_the_ranges(seed, angles, forces):
    antigen = np.stack([angles, forces], axis=1)
    cfg = CloneConfig(
        n=200,
        angle_sigma_deg=40.0,
        force_sigma_n=10.0,
        mutation_threshold=0.1,
        p_substring=0.5,
        regeneration="local",
        p_substitution=0.5,
        seed=seed,
    )
    clones = clone(antigen, cfg)
    assert clones.shape == (200, 5, 2)
    assert np.all(clones >= LOWER) and np.all(clones <= UPPER)
    again = mutate(clones, cfg, np.random.default_rng(seed), fitness=np.arange(200.0))
    assert np.all(again >= LOWER) and np.all(again <= UPPER)


def test_seeded_repeatability():
    cfg = CloneConfig(n=300, hypermutation=True, seed=11)
    a = clone(ANTIGEN, cfg)
    b = clone(ANTIGEN, cfg)
    c = clone(ANTIGEN, cfg, np.random.default_rng(11))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    assert not np.array_equal(a, clone(ANTIGEN, CloneConfig(n=300, seed=12)))


def test_expand_shares_clones_evenly_among_parents():
    parents = np.stack([ANTIGEN, ANTIGEN + 20.0, ANTIGEN - 20.0])
    cfg = CloneConfig(n=9, angle_sigma_deg=0.0, force_sigma_n=0.0, **PLAIN)
    kids = expand(parents, cfg, np.random.default_rng(0))
    np.testing.assert_array_equal(kids, np.clip(parents[np.arange(9) % 3], LOWER, UPPER))


def test_default_operators_keep_most_clones_near_the_antigen():
    clones = clone(ANTIGEN, CloneConfig(), np.random.default_rng(0))
    assert clones.shape == (500, 5, 2)
    assert np.median(np.abs(clones - ANTIGEN)[:, :, 0]) < 10.0


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"n": 0}, "n "),
        ({"n": 2.5}, "n "),
        ({"angle_sigma_deg": -1.0}, "angle_sigma_deg"),
        ({"force_sigma_n": (1.0, 2.0)}, "force_sigma_n"),
        ({"angle_shift_deg": float("inf")}, "angle_shift_deg"),
        ({"mutation_threshold": 1.0}, "mutation_threshold"),
        ({"p_substring": 1.5}, "p_substring"),
        ({"p_substitution": -0.1}, "p_substitution"),
        ({"substitution_rate": 2.0}, "substitution_rate"),
        ({"regeneration": "sideways"}, "regeneration"),
        ({"regen_scale": 0.0}, "regen_scale"),
        ({"hypermutation_rho": float("nan")}, "hypermutation_rho"),
        ({"seed": -3}, "seed"),
    ],
)
def test_config_rejects_bad_values_with_a_clear_message(kwargs, word):
    with pytest.raises(ValueError, match=word):
        CloneConfig(**kwargs)


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="antigen"):
        clone(np.zeros((5, 3)), CloneConfig())
    with pytest.raises(ValueError, match="batch"):
        mutate(np.zeros((4, 5)), CloneConfig())
    with pytest.raises(ValueError, match="fitness"):
        mutate(np.zeros((4, 5, 2)), CloneConfig(), fitness=np.ones(3))
