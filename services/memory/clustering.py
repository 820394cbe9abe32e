"""Self-organised memory: cluster stored postures (appendix line 43; chapter section 6: "cluster
similar postures, suggesting which of those postures correspond to similar shaped objects but
with different dimensions"; Table 1: self-organised memory).

What is clustered is the posture's *shape*, not its size (`features`): a larger or smaller object
of the same shape moves all the fingers' flex together (the fingers close further on a smaller
one) and changes the grip's overall force with its weight, while the shape sets the pattern
across the fingers (which curl further than the others, which press hardest). So each posture
becomes 10 size-normalised numbers: its five flex angles minus their mean, in Eq. 4 units
(10 degrees), and its five fingertip forces as shares of their total, times FORCE_SHARE_UNITS.
On raw Eq. 4 coordinates the clusters partly follow size and grip instead: adjusted Rand index
against shape on the teacher's demonstrations 0.82 on average (0.53 when the mass grows with the
size), against 1.00 on these features (docs/memory.md).

The number of clusters is chosen by the data:

* n = 0 or 1: no clustering to do (labels [] or [0]);
* all pairwise Eq. 4 affinities <= `cluster_single_diameter`: one cluster (this also settles
  n = 2);
* otherwise k in 2..min(k_max, n - 1) by the best silhouette score in the feature space
  (KMeans with fixed n_init and random_state, or Ward agglomerative); a best score below
  `cluster_min_silhouette` means no real structure, reported as one cluster.

Labels are renumbered in order of first appearance, so the oldest class is always in cluster 0
and labels do not shuffle between runs on the same data.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from services.memory.recall import MemoryConfig
from shared.affinity import ANGLE_UNIT_DEG, pairwise_affinity
from shared.ranges import POSTURE_SHAPE

SILHOUETTE_SAMPLE = 2000  # silhouette is O(n^2); past this many classes it is estimated
# Past this many postures the clustering is fitted on a fixed sample of them (the postures
# farthest from the mean always in it, so the diameter rule still sees the extremes) and every
# posture takes the label of the nearest cluster centre: re-clustering grows linearly with the
# classes (10,000 took 6.8 s and a 10,000 x 10,000 distance matrix before; 100,000 would not fit)
FIT_SAMPLE = 3000
_EXTREMES = 200
# Feature units per unit of force share: a tenth of the grip moving from one finger to another
# weighs as much as 10 degrees of flex (one Eq. 4 unit). On the glove teacher's demonstrations
# (4 shapes x 3 sizes x 3 people; 8 sets of people, with fixed mass and with mass growing with
# volume) any weight from 0 to 15 gives ARI 1.00; on the noisier synthetic stand-in (10 seeds)
# 0 gives mean 0.99, 5 and 10 give 1.00, 15 gives 0.95.
FORCE_SHARE_UNITS = 10.0
MIN_TOTAL_FORCE_N = 1e-6  # below this a posture presses nothing: its shares are all zero


def features(postures: np.ndarray) -> np.ndarray:
    """(n, 5, 2) postures in degrees/newtons to (n, 10) size-normalised shape features:
    angle minus the posture's mean angle, in units of 10 degrees (five numbers), then each
    finger's share of the total fingertip force times FORCE_SHARE_UNITS (five numbers)."""
    postures = np.asarray(postures, dtype=np.float64).reshape((-1, *POSTURE_SHAPE))
    angles, forces = postures[:, :, 0], postures[:, :, 1]
    pattern = (angles - angles.mean(axis=1, keepdims=True)) / ANGLE_UNIT_DEG
    total = forces.sum(axis=1, keepdims=True)
    shares = np.divide(forces, total, out=np.zeros_like(forces), where=total > MIN_TOTAL_FORCE_N)
    return np.hstack([pattern, FORCE_SHARE_UNITS * shares])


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
        "features": "shape",
        "silhouette": None,
        "scores": {},
    }
    if n == 0:
        return np.zeros(0, dtype=np.int64), {**info, "n_clusters": 0, "reason": "empty"}
    if n == 1:
        return np.zeros(1, dtype=np.int64), {**info, "n_clusters": 1, "reason": "single"}
    p = np.asarray(postures, dtype=np.float64).reshape((-1, *POSTURE_SHAPE))
    if n > FIT_SAMPLE:
        return _cluster_sampled(p, x, config, info)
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


def _cluster_sampled(
    p: np.ndarray, x: np.ndarray, config: MemoryConfig, info: dict[str, Any]
) -> tuple[np.ndarray, dict[str, Any]]:
    """`cluster` on FIT_SAMPLE of the postures, then every posture to its nearest centre (in
    the feature space the clusters were fitted in). Deterministic: a seeded sample."""
    n = len(x)
    flat = p.reshape(n, -1) / np.tile([10.0, 1.0], 5)
    far = np.argsort(-((flat - flat.mean(axis=0)) ** 2).sum(axis=1), kind="stable")[:_EXTREMES]
    rest = np.setdiff1d(np.arange(n), far)
    rng = np.random.default_rng(config.cluster_seed)
    pick = np.sort(np.concatenate([far, rng.choice(rest, FIT_SAMPLE - len(far), replace=False)]))
    labels_s, sub = cluster(p[pick], config)
    info = {**info, **{k: v for k, v in sub.items() if k != "n"}, "fitted_on": len(pick)}
    if sub["n_clusters"] <= 1:
        return np.zeros(n, dtype=np.int64), info
    centres = np.stack([x[pick][labels_s == k].mean(axis=0) for k in range(sub["n_clusters"])])
    d2 = (x * x).sum(1)[:, None] + (centres * centres).sum(1)[None, :] - 2 * x @ centres.T
    labels = _canonical(np.argmin(d2, axis=1))
    return labels, {**info, "n_clusters": int(labels.max()) + 1}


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
