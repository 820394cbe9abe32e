"""A maturation's clones (issue 21): part from the class's stored repertoire, part from the
new antigen, deterministic for a seed."""

from __future__ import annotations

import numpy as np
import pytest

from services.cloner.cloning import CloneConfig, clone, clone_seeded
from shared.affinity import affinity
from shared.ranges import LOWER, UPPER

ANTIGEN = np.array([[10.0, 4.0], [30.0, 1.2], [26.0, 1.3], [35.0, 0.7], [54.0, 0.3]])
SEEDS = np.array([np.tile([[60.0, 3.0]], (5, 1)), np.tile([[70.0, 2.0]], (5, 1))])


def test_a_share_comes_from_the_seeds_and_the_rest_from_the_antigen() -> None:
    config = CloneConfig(n=200, mutation_threshold=0.0, p_substring=0, p_substitution=0)
    batch = clone_seeded(ANTIGEN, SEEDS, config, np.random.default_rng(1), share=0.25)
    assert batch.shape == (200, 5, 2)
    assert np.all(batch >= LOWER) and np.all(batch <= UPPER)
    near_antigen = affinity(batch, ANTIGEN) < affinity(batch, SEEDS[0])
    assert near_antigen[:150].all() and not near_antigen[150:].any()
    from_first = affinity(batch[150:], SEEDS[0]) < affinity(batch[150:], SEEDS[1])
    assert from_first.sum() == 25  # 50 clones shared evenly over the 2 seeds


def test_seeded_clones_repeat_for_a_seed_and_without_seeds_are_plain_clones() -> None:
    config = CloneConfig(n=64)
    a = clone_seeded(ANTIGEN, SEEDS, config, np.random.default_rng(7))
    b = clone_seeded(ANTIGEN, SEEDS, config, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    plain = clone(ANTIGEN, config, np.random.default_rng(7))
    np.testing.assert_array_equal(
        clone_seeded(ANTIGEN, None, config, np.random.default_rng(7)), plain
    )
    empty = np.zeros((0, 5, 2))
    np.testing.assert_array_equal(
        clone_seeded(ANTIGEN, empty, config, np.random.default_rng(7)), plain
    )
    with pytest.raises(ValueError, match="share"):
        clone_seeded(ANTIGEN, SEEDS, config, share=1.5)
