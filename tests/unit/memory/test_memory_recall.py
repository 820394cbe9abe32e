"""Recall (appendix lines 5-14): a repeat of a demonstration hits, a different grasp misses;
MemoryBook records recalls and creates classes; MemoryConfig rejects bad settings."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from services.memory.book import MemoryBook
from services.memory.recall import DEFAULT_RECALL_THRESHOLD, MemoryConfig, recall
from shared.affinity import affinity
from shared.ranges import clamp

BASE = np.array([[40.0, 3.0], [55.0, 2.0], [60.0, 2.2], [58.0, 1.6], [50.0, 1.0]])


def _noisy(
    rng: np.random.Generator, posture: np.ndarray, deg: float = 2.0, newton: float = 0.2
) -> np.ndarray:
    return clamp(posture + rng.normal(0, 1, (5, 2)) * [deg, newton])


def test_default_threshold_arithmetic() -> None:
    # worst case of "a few degrees, a few tenths of a newton" on every finger: 3 deg, 0.3 N
    repeat = BASE + np.array([[3.0, 0.3], [-3.0, -0.3]] * 2 + [[3.0, 0.3]])
    assert affinity(repeat, BASE) == pytest.approx(math.sqrt(10 * 0.09))
    assert affinity(repeat, BASE) <= DEFAULT_RECALL_THRESHOLD
    # 10 degrees on three fingers alone is sqrt(3) = 1.73 units
    other = BASE + np.array([[10.0, 0], [10.0, 0], [10.0, 0], [0, 0], [0, 0]])
    assert affinity(other, BASE) == pytest.approx(math.sqrt(3))
    assert affinity(other, BASE) > DEFAULT_RECALL_THRESHOLD


def test_noisy_repeats_hit_and_different_grasps_miss() -> None:
    rng = np.random.default_rng(42)
    stored = _noisy(rng, BASE)
    hits = [recall(_noisy(rng, BASE), stored[None], ["c"]).hit for _ in range(500)]
    assert np.mean(hits) >= 0.99
    # a different object: 10-15 degrees more flex on 3-5 fingers, and a little more force
    misses = []
    for _ in range(500):
        n = rng.integers(3, 6)
        shift = np.zeros((5, 2))
        fingers = rng.choice(5, n, replace=False)
        shift[fingers, 0] = rng.uniform(10, 15, n) * rng.choice([-1, 1])
        shift[fingers, 1] = rng.uniform(0, 0.5, n)
        misses.append(not recall(_noisy(rng, BASE + shift), stored[None], ["c"]).hit)
    assert np.mean(misses) >= 0.95


def test_recall_nearest_on_miss_and_empty_memory() -> None:
    stored = np.stack([BASE, BASE + [[20.0, 0]] * 5])
    r = recall(BASE + [[30.0, 0]] * 5, stored, ["a", "b"], threshold=1.0)
    assert (r.hit, r.class_id, r.nearest) == (False, None, "b")
    assert r.affinity == pytest.approx(math.sqrt(5))  # 10 degrees on each finger from b
    empty = recall(BASE, np.zeros((0, 5, 2)), [])
    assert (empty.hit, empty.nearest, empty.affinity) == (False, None, math.inf)
    assert empty.as_dict()["affinity"] is None
    tie = recall(BASE, np.stack([BASE, BASE]), ["old", "new"])
    assert (tie.hit, tie.class_id, tie.affinity) == (True, "old", 0.0)


@pytest.mark.parametrize(
    ("antigen", "ids", "threshold", "match"),
    [
        (np.zeros((2, 5)), ["a"], 1.0, "shape"),
        (np.full((5, 2), np.inf), ["a"], 1.0, "non-finite"),
        (BASE, ["a", "b"], 1.0, "class ids"),
        (BASE, ["a"], 0.0, "positive"),
    ],
)
def test_recall_rejects_bad_input(antigen, ids, threshold, match) -> None:
    with pytest.raises(ValueError, match=match):
        recall(antigen, BASE[None], ids, threshold)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("recall_threshold", 0),
        ("recall_threshold", float("nan")),
        ("max_antibodies", 0),
        ("max_antibodies", 2.5),
        ("strength_floor", 1.0),
        ("decay_half_life_s", 0),
        ("cluster_method", "dbscan"),
        ("cluster_k_max", 1),
        ("cluster_source", "x"),
        ("forget_horizon_s", -1),
        ("max_strength", 0.5),
        ("cluster_on_store", 1),
    ],
)
def test_config_validation_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        MemoryConfig(**{field: value})


def test_book_observe_recall_or_create(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    config = MemoryConfig(cluster_on_store=False)
    with MemoryBook.open(tmp_path, config) as book:
        first = book.observe(BASE, {"object": "cube:0.05", "person": "ana"}, now=0.0)
        assert (first.hit, first.class_id, first.ready) == (False, "c-000001", False)
        again = book.observe(_noisy(rng, BASE), now=5.0)
        assert (again.hit, again.class_id, again.ready) == (True, "c-000001", False)
        other = book.observe(BASE + [[20.0, 1.0]] * 5, now=6.0)
        assert (other.hit, other.class_id, other.nearest) == (False, "c-000002", "c-000001")
        probe = book.match(BASE)
        assert probe.hit and book.stats()["n_classes"] == 2  # match creates nothing
        summary = book.store.get_summary("c-000001")
        assert summary["recall_count"] == 1 and summary["last_recalled"] == 5.0
        assert summary["strength"] == 1.0 + config.recall_boost
        assert summary["object_spec"] == "cube:0.05"
    with MemoryBook.open(tmp_path / "memory.sqlite", config) as book:  # index rebuilt
        assert book.class_ids == ["c-000001", "c-000002"]
        assert book.observe(_noisy(rng, BASE), now=7.0).class_id == "c-000001"
        seen = book.get_class("c-000001")["antigens_seen"]
        assert [s["response"] for s in seen] == ["primary", "secondary", "secondary"]


def test_book_ready_after_outcome(tmp_path: Path) -> None:
    with MemoryBook.open(tmp_path, MemoryConfig(cluster_on_store=False)) as book:
        cid = book.observe(BASE, now=0.0).class_id
        rep = {
            "antibodies": BASE[None],
            "affinity": [0.0],
            "expected_reward": [1.0],
            "trial_success": [1.0],
            "trial_damage": [0.0],
            "best_index": 0,
            "best_reward": 1.0,
        }
        book.store_outcome(cid, {}, None, {"success": False}, now=0.5)
        assert book.observe(BASE, now=0.6).ready is False  # an outcome without a repertoire
        book.store_outcome(cid, rep, None, {"success": True}, now=1.0)
        assert book.observe(BASE, now=2.0).ready is True
    with MemoryBook.open(tmp_path) as book:
        assert book.match(BASE).ready is True


def test_the_secondary_response_benchmark_runs_the_memory_service_and_recalls(tmp_path):
    """`coda bench memory`'s end-to-end part drives the service's own handlers."""
    from services.memory.bench import bench_secondary

    got = bench_secondary(50, seed=0, data_dir=tmp_path)
    assert got["n_classes"] == 50 and got["hits"] == got["repeats"] == 50
