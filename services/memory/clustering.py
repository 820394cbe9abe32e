"""Self-organised memory: cluster stored postures (appendix line 43; chapter section 6: "cluster
similar postures, suggesting which of those postures correspond to similar shaped objects but
with different dimensions"; Table 1: self-organised memory).

Postures are flattened to 10 numbers in the units of Eq. 4 (`shared.affinity.normalise`), so
cluster geometry is recall geometry. The number of clusters is chosen by the data:

* n = 0 or 1: no clustering to do (labels [] or [0]);
* all pairwise affinities <= `cluster_single_diameter`: one cluster (this also settles n = 2);
* otherwise k in 2..min(k_max, n - 1) by the best silhouette score (KMeans with fixed n_init
  and random_state, or Ward agglomerative); a best score below `cluster_min_silhouette`
  means no real structure, reported as one cluster.

Labels are renumbered in order of first appearance, so the oldest class is always in cluster 0
and labels do not shuffle between runs on the same data.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from services.memory.recall import MemoryConfig
from shared.affinity import normalise, pairwise_affinity
from shared.ranges import POSTURE_SHAPE

SILHOUETTE_SAMPLE = 2000  # silhouette is O(n^2); past this many classes it is estimated


def features(postures: np.ndarray) -> np.ndarray:
    """(n, 5, 2) postures in degrees/newtons to (n, 10) in Eq. 4 units."""
    postures = np.asarray(postures, dtype=np.float64).reshape((-1, *POSTURE_SHAPE))
    return normalise(postures).reshape(len(postures), int(np.prod(POSTURE_SHAPE)))


def _canonical(labels: np.ndarray) -> np.ndarray:
    mapping: dict[int, int] = {}
    for label in labels:
        mapping.setdefault(int(label), len(mapping))
    return np.array([mapping[int(label)] for label in labels], dtype=np.int64)


def _fit(x: np.ndarray, k: int, config: MemoryConfig) -> np.ndarray:
    if config.cluster_method == "agglomerative":
        from sklearn.cluster import AgglomerativeClustering

        return AgglomerativeClustering(n_clusters=k, linkage="ward").fit_predict(x)
    from sklearn.cluster import KMeans

    model = KMeans(n_clusters=k, n_init=config.cluster_n_init, random_state=config.cluster_seed)
    return model.fit_predict(x)


def cluster(
    postures: np.ndarray, config: MemoryConfig | None = None
) -> tuple[np.ndarray, dict[str, Any]]:
    """Cluster labels for (n, 5, 2) postures, and a summary: n, n_clusters, silhouette
    (None when fewer than two clusters), method, reason, and the silhouette of every k tried."""
    from sklearn.metrics import silhouette_score
    from threadpoolctl import threadpool_limits

    config = config or MemoryConfig()
    x = features(postures)
    n = len(x)
    info: dict[str, Any] = {
        "n": n,
        "method": config.cluster_method,
        "silhouette": None,
        "scores": {},
    }
    if n == 0:
        return np.zeros(0, dtype=np.int64), {**info, "n_clusters": 0, "reason": "empty"}
    if n == 1:
        return np.zeros(1, dtype=np.int64), {**info, "n_clusters": 1, "reason": "single"}
    p = np.asarray(postures, dtype=np.float64).reshape((-1, *POSTURE_SHAPE))
    diameter = float(pairwise_affinity(p, p).max())
    info["diameter"] = diameter
    if diameter <= config.cluster_single_diameter:
        return np.zeros(n, dtype=np.int64), {**info, "n_clusters": 1, "reason": "diameter"}
    if n == 2:
        return np.array([0, 1], dtype=np.int64), {**info, "n_clusters": 2, "reason": "diameter"}
    best_labels, best_score = None, -np.inf
    # one thread: these problems are tiny, and OpenMP threads on a busy machine made a
    # 360-posture run 6-70x slower than single-threaded
    with warnings.catch_warnings(), threadpool_limits(1):
        warnings.simplefilter("ignore")  # duplicate points make KMeans warn; harmless here
        for k in range(2, min(config.cluster_k_max, n - 1) + 1):
            labels = _fit(x, k, config)
            distinct = len(np.unique(labels))
            if not 2 <= distinct <= n - 1:
                continue
            score = float(
                silhouette_score(
                    x,
                    labels,
                    sample_size=min(n, SILHOUETTE_SAMPLE),
                    random_state=config.cluster_seed,
                )
            )
            info["scores"][k] = score
            if score > best_score:
                best_labels, best_score = labels, score
    if best_labels is None or best_score < config.cluster_min_silhouette:
        info["silhouette"] = None if best_labels is None else best_score
        return np.zeros(n, dtype=np.int64), {**info, "n_clusters": 1, "reason": "low_silhouette"}
    labels = _canonical(best_labels)
    return labels, {
        **info,
        "n_clusters": int(labels.max()) + 1,
        "silhouette": best_score,
        "reason": "silhouette",
    }


def clustering_agreement(
    shapes: Sequence[str], postures: np.ndarray, config: MemoryConfig | None = None
) -> dict[str, Any]:
    """How well the self-organised clusters recover object shape: adjusted Rand index between
    cluster labels and shape labels (1 = identical partitions, about 0 = chance)."""
    from sklearn.metrics import adjusted_rand_score

    if len(shapes) != len(postures):
        raise ValueError(f"{len(shapes)} shape labels but {len(postures)} postures")
    labels, info = cluster(postures, config)
    ari = float(adjusted_rand_score(list(shapes), labels)) if len(labels) else float("nan")
    return {
        "ari": ari,
        "n_clusters": info["n_clusters"],
        "silhouette": info["silhouette"],
        "n": info["n"],
        "n_shapes": len(set(shapes)),
        "labels": labels.tolist(),
        "info": info,
    }
