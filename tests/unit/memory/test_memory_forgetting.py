"""Forgetting (Table 1: unused data is deleted; Table 2: contraction and homeostasis), with time
passed explicitly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from services.memory import forgetting
from services.memory.book import MemoryBook
from services.memory.recall import DAY_S, MemoryConfig

CONFIG = MemoryConfig(
    forget_horizon_s=10.0,
    decay_half_life_s=5.0,
    strength_floor=0.25,
    recall_boost=0.5,
    max_strength=2.0,
    cluster_on_store=False,
)


def _antigen(i: int) -> np.ndarray:
    return np.stack([np.full(5, 5.0 + 8 * i), np.full(5, 0.5 + i)], axis=1)


def test_strength_rule() -> None:
    assert forgetting.strength(0, 0, 10.0, CONFIG) == 1.0  # within the horizon
    assert forgetting.strength(0, 0, 15.0, CONFIG) == pytest.approx(0.5)  # one half-life past
    assert forgetting.strength(0, 0, 20.0, CONFIG) == pytest.approx(0.25)
    assert forgetting.strength(0, 1, 10.0, CONFIG) == 1.5
    assert forgetting.strength(0, 9, 10.0, CONFIG) == 2.0  # capped
    assert forgetting.strength(100, 0, 50.0, CONFIG) == 1.0  # clock behind: no decay
    assert forgetting.time_to_forget(0, CONFIG) == pytest.approx(20.0)
    assert forgetting.time_to_forget(2, CONFIG) == pytest.approx(25.0)


def test_default_forgetting_times() -> None:
    config = MemoryConfig()
    assert forgetting.time_to_forget(0, config) / DAY_S == pytest.approx(44.0)
    assert forgetting.time_to_forget(100, config) / DAY_S == pytest.approx(58.0)
    assert config.decay_rate == pytest.approx(math.log(2) / (7 * DAY_S))


def test_unused_classes_forgotten_recalled_ones_kept(tmp_path: Path) -> None:
    with MemoryBook.open(tmp_path, CONFIG) as book:
        a = book.observe(_antigen(0), now=0.0).class_id
        b = book.observe(_antigen(3), now=0.0).class_id
        c = book.observe(_antigen(6), now=12.0).class_id
        assert book.observe(_antigen(0), now=8.0).class_id == a  # a recall refreshes a
        assert book.forget(now=19.9) == []
        assert book.forget(now=20.1) == [b]  # b: 20 s unused, strength just under the floor
        assert book.class_ids == [a, c]
        strengths = {s["id"]: s["strength"] for s in book.store.usage()}
        assert strengths[a] == pytest.approx(1.5 * 2 ** (-(20.1 - 8 - 10) / 5))
        assert book.forget(now=20.1) == []  # deterministic, idempotent
        assert book.forget(now=8.0 + 10 + 5 * math.log2(1.5 / 0.25) + 0.01) == [a]
        assert book.forget(now=1000.0) == [c]
        assert book.class_ids == [] and book.stats()["n_classes"] == 0
        # a forgotten antigen is new again: a primary response with a fresh id
        again = book.observe(_antigen(3), now=1001.0)
        assert (again.hit, again.class_id) == (False, "c-000004")


def test_homeostasis_caps_the_number_of_classes(tmp_path: Path) -> None:
    config = MemoryConfig(max_classes=2, forget_horizon_s=100.0, cluster_on_store=False)
    with MemoryBook.open(tmp_path, config) as book:
        ids = [book.observe(_antigen(i), now=float(i)).class_id for i in range(4)]
        book.observe(_antigen(0), now=4.0)  # recalled: strongest
        assert book.forget(now=5.0) == [ids[1], ids[2]]
        assert book.class_ids == [ids[0], ids[3]]


def test_forget_plan_is_pure() -> None:
    usage = [
        {"id": "c-1", "last_used": 0.0, "recall_count": 0},
        {"id": "c-2", "last_used": 15.0, "recall_count": 0},
    ]
    removed, kept = forgetting.plan(usage, 21.0, CONFIG)
    assert removed == ["c-1"] and kept == {"c-2": 1.0}
