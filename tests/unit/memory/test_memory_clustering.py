"""Self-organised memory (appendix line 43, section 6): classes of the same shape group together
whatever their size or who demonstrated them: on the synthetic stand-in and on the glove
teacher's recorded demonstrations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.memory.bench import (
    bench_clustering,
    bench_recall,
    bench_teacher_recall,
    synthetic_demos,
    synthetic_posture,
    teacher_demos,
)
from services.memory.book import MemoryBook
from services.memory.clustering import FORCE_SHARE_UNITS, cluster, clustering_agreement, features
from services.memory.recall import MemoryConfig


@pytest.mark.parametrize("method", ["kmeans", "agglomerative"])
def test_shapes_recovered_from_demonstrations(method: str) -> None:
    demos = synthetic_demos(seed=3)  # 4 shapes x 3 sizes x 3 people
    result = bench_clustering(demos, MemoryConfig(cluster_method=method))
    assert result["n"] == 36 and result["n_shapes"] == 4
    assert result["ari"] >= 0.9
    assert result["n_clusters"] == 4
    assert result["silhouette"] > 0.4


def test_agreement_over_several_seeds() -> None:
    aris = [bench_clustering(synthetic_demos(seed=s))["ari"] for s in range(5)]
    assert min(aris) >= 0.85 and np.mean(aris) >= 0.95


def test_small_memories() -> None:
    labels, info = cluster(np.zeros((0, 5, 2)))
    assert labels.tolist() == [] and info["n_clusters"] == 0
    one = synthetic_posture("cube", rng=np.random.default_rng(0))
    labels, info = cluster(one[None])
    assert labels.tolist() == [0] and info["n_clusters"] == 1
    rng = np.random.default_rng(1)
    near = np.stack([synthetic_posture("cube", rng=rng) for _ in range(2)])
    assert cluster(near)[0].tolist() == [0, 0]
    far = np.stack([one, synthetic_posture("cylinder", rng=rng)])
    assert cluster(far)[0].tolist() == [0, 1]
    three = np.stack([one, one, synthetic_posture("cylinder", rng=rng)])
    labels, info = cluster(three)
    assert labels.tolist() == [0, 0, 1] and info["reason"] == "silhouette"


def test_one_shape_many_sizes_is_one_cluster_when_tight() -> None:
    demos = synthetic_demos(seed=0, shapes=["sphere"], people=1, repeats=2)
    postures = np.array([p for _, p in demos])
    labels, info = cluster(postures, MemoryConfig(cluster_single_diameter=4.0))
    assert info["n_clusters"] == 1 and set(labels.tolist()) == {0}


def test_labels_deterministic_and_canonical() -> None:
    demos = synthetic_demos(seed=5)
    postures = np.array([p for _, p in demos])
    a, _ = cluster(postures)
    b, _ = cluster(postures)
    assert a.tolist() == b.tolist()
    assert a[0] == 0
    first_seen = [int(x) for x in dict.fromkeys(a.tolist())]
    assert first_seen == list(range(len(first_seen)))


def test_agreement_checks_lengths() -> None:
    with pytest.raises(ValueError, match="shape labels"):
        clustering_agreement(["cube"], np.zeros((2, 5, 2)))


def test_bench_recall_on_repeats() -> None:
    rng = np.random.default_rng(0)
    demos = [
        (f"{shape}/p{person}", synthetic_posture(shape, 1.0, person, rng=rng))
        for shape in ("cube", "cylinder")
        for person in range(2)
        for _ in range(4)
    ]
    result = bench_recall(demos)
    assert result["repeat_hit_rate"] >= 0.95
    assert result["repeat_pairs"] == 4 * 12


def test_book_stores_labels_and_reclusters_on_change(tmp_path: Path) -> None:
    demos = synthetic_demos(seed=1, people=2)
    config = MemoryConfig(cluster_source="antigen", cluster_on_store=False, recall_threshold=0.1)
    with MemoryBook.open(tmp_path, config) as book:
        ids = {}
        for i, (shape, antigen) in enumerate(demos):
            result = book.observe(antigen, {"object": shape}, now=float(i))
            ids.setdefault(result.class_id, shape)
        info = book.clusters()
        assert info["n"] == len(ids) and info["n_clusters"] == 4
        assert book.clusters() is not None
        labels = {c["id"]: c["cluster"] for c in book.list_classes()}
        assert labels == info["labels"]
        by_shape: dict[str, set[int]] = {}
        for cid, shape in ids.items():
            by_shape.setdefault(shape, set()).add(labels[cid])
        assert all(len(v) == 1 for v in by_shape.values())
        digest = info["digest"]
        book.delete_class(next(iter(ids)))
        assert book.clusters()["digest"] != digest
    with MemoryBook.open(tmp_path, config) as book:  # survives restart without re-running
        assert book.store.cluster_info()["n"] == len(ids) - 1


@pytest.fixture(scope="module")
def teacher() -> list[tuple[str, np.ndarray]]:
    return teacher_demos()  # 4 shapes x 3 sizes x 3 people, recorded and extracted


@pytest.mark.parametrize("method", ["kmeans", "agglomerative"])
def test_teacher_demonstrations_cluster_by_shape(teacher, method: str) -> None:
    """The chapter's claim on the glove teacher's recordings: cube 4/5/6 cm, hexagonal prism,
    sphere and cylinder at three radii each, from people 1..3, cluster by shape."""
    assert len(teacher) == 36 and {s for s, _ in teacher} == {
        "cube",
        "hexprism",
        "sphere",
        "cylinder",
    }
    result = bench_clustering(teacher, MemoryConfig(cluster_method=method))
    # No cluster mixes shapes. The teacher's people differ in how far they oppose the thumb
    # (one of these three holds it 20 deg more open), so a shape may split in two by person.
    for shape, clusters in result["contingency"].items():
        assert 1 <= len(clusters) <= 2, (shape, result["contingency"])
    seen = [c for clusters in result["contingency"].values() for c in clusters]
    assert len(seen) == len(set(seen)), result["contingency"]  # each cluster one shape only
    assert result["ari"] >= 0.6 and result["silhouette"] > 0.3, result


def test_features_ignore_size_and_grip_strength() -> None:
    posture = np.array([[10.0, 4.0], [30.0, 1.5], [28.0, 1.4], [31.0, 0.8], [48.0, 0.5]])
    bigger = posture - [[7.0, 0.0]] * 5  # a larger object: every finger opens by 7 degrees
    firmer = posture * ([[1.0, 1.3]] * 5)  # a heavier one, or a stronger person: 30 % more force
    x = features(np.stack([posture, bigger, firmer]))
    np.testing.assert_allclose(x[1], x[0])
    np.testing.assert_allclose(x[2], x[0])
    assert x.shape == (3, 10) and x[0, 5:].sum() == pytest.approx(FORCE_SHARE_UNITS)
    assert np.all(features(np.zeros((1, 5, 2)))[0, 5:] == 0)  # no force: no shares, no NaN


def test_recall_on_teacher_repeats() -> None:
    """A repeat (same object and person, another demonstration) hits at the default threshold;
    another shape does not."""
    result = bench_teacher_recall(repeats=3)
    assert result["threshold"] == 1.5 and result["n_demos"] == 108
    assert result["repeat_hit_rate"] >= 0.97
    assert 0.4 <= result["repeat_affinity_mean_max"][0] <= 1.2
    assert result["other_shape_false_hit_rate"] <= 0.01
