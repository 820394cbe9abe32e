"""Self-organised memory (appendix line 43, section 6): classes of the same shape group together
whatever their size or who demonstrated them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.memory.bench import bench_clustering, bench_recall, synthetic_demos, synthetic_posture
from services.memory.book import MemoryBook
from services.memory.clustering import cluster, clustering_agreement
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
