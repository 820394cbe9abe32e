"""Memory benchmarks: does self-organised memory group classes by object shape (section 6), and
does the recall threshold separate repeats from different grasps (appendix line 6)?

`bench_clustering` and `bench_recall` take demonstrations from anywhere (the glove teacher,
recordings); `synthetic_demos` is a stand-in generator for tests: a distinct per-finger pattern
per shape, a size effect, a per-person calibration residual and glove noise.

    python -m services.memory.bench [--seed N]     # JSON on stdout, synthetic demos
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from services.memory.clustering import clustering_agreement
from services.memory.recall import MemoryConfig, recall
from shared.affinity import pairwise_affinity
from shared.ranges import clamp

# Per shape at its reference size: flex angle (deg) and fingertip force (N), thumb..little.
SHAPE_PATTERNS = {
    "cube": ([35.0, 45.0, 45.0, 45.0, 40.0], [3.0, 2.0, 2.0, 1.5, 1.0]),
    "hexprism": ([50.0, 60.0, 65.0, 65.0, 60.0], [4.0, 2.5, 2.5, 2.0, 1.5]),
    "sphere": ([60.0, 40.0, 50.0, 60.0, 70.0], [3.5, 1.5, 2.0, 2.5, 2.5]),
    "cylinder": ([25.0, 70.0, 70.0, 70.0, 70.0], [5.0, 3.0, 3.0, 3.0, 2.5]),
}
SIZE_SCALES = (0.8, 1.0, 1.25)


def synthetic_posture(
    shape: str,
    scale: float = 1.0,
    person: int = 0,
    noise_deg: float = 2.0,
    noise_n: float = 0.2,
    rng: np.random.Generator | None = None,
    person_seed: int = 1000,
) -> np.ndarray:
    """One demonstration (5, 2): a larger object opens the hand (about 11 degrees less flex
    per doubling of size) and needs a little more force; each person's calibration leaves a
    fixed gain/offset residual (seeded by `person`); then per-finger glove noise."""
    rng = rng if rng is not None else np.random.default_rng()
    angles, forces = (np.array(v, dtype=np.float64) for v in SHAPE_PATTERNS[shape])
    angles = angles - 16.0 * math.log(scale)
    forces = forces * (1.0 + 0.3 * math.log(scale))
    p = np.random.default_rng(person_seed + person)
    angles = angles * (1.0 + p.normal(0, 0.03)) + p.normal(0, 1.5, 5)
    forces = forces * (1.0 + p.normal(0, 0.05)) + p.normal(0, 0.1, 5)
    posture = np.stack(
        [angles + rng.normal(0, noise_deg, 5), forces + rng.normal(0, noise_n, 5)], axis=1
    )
    return clamp(posture)


def synthetic_demos(
    seed: int = 0,
    shapes: Sequence[str] = tuple(SHAPE_PATTERNS),
    scales: Sequence[float] = SIZE_SCALES,
    people: int = 3,
    repeats: int = 1,
) -> list[tuple[str, np.ndarray]]:
    """(shape, antigen) for every shape x size x person x repeat."""
    rng = np.random.default_rng(seed)
    return [
        (shape, synthetic_posture(shape, scale, person, rng=rng))
        for shape in shapes
        for scale in scales
        for person in range(people)
        for _ in range(repeats)
    ]


def bench_clustering(
    demos: Sequence[tuple[str, np.ndarray]], config: MemoryConfig | None = None
) -> dict[str, Any]:
    """Cluster the demonstrations' postures and compare with their shape labels: ARI,
    clusters found, silhouette, and a shape x cluster contingency table."""
    shapes = [str(s) for s, _ in demos]
    postures = np.array([np.asarray(p, dtype=np.float64) for _, p in demos]).reshape(-1, 5, 2)
    result = clustering_agreement(shapes, postures, config)
    table: dict[str, dict[str, int]] = {}
    for shape, label in zip(shapes, result["labels"]):
        row = table.setdefault(shape, {})
        row[str(label)] = row.get(str(label), 0) + 1
    return {
        "ari": result["ari"],
        "n_clusters": result["n_clusters"],
        "silhouette": result["silhouette"],
        "n": result["n"],
        "n_shapes": result["n_shapes"],
        "contingency": table,
        "scores": result["info"]["scores"],
    }


def bench_recall(
    demos: Sequence[tuple[str, np.ndarray]], threshold: float | None = None
) -> dict[str, Any]:
    """Recall over every ordered pair of demonstrations: pairs with the same key (same grasp:
    e.g. object spec and person) should hit, pairs with different keys should miss."""
    threshold = MemoryConfig().recall_threshold if threshold is None else float(threshold)
    keys = [str(k) for k, _ in demos]
    postures = np.array([np.asarray(p, dtype=np.float64) for _, p in demos]).reshape(-1, 5, 2)
    d = pairwise_affinity(postures, postures)
    same = np.equal.outer(np.array(keys), np.array(keys))
    off = ~np.eye(len(keys), dtype=bool)
    repeat, other = d[same & off], d[~same]
    nearest_ok = 0
    for i in range(len(keys)):
        rest = [j for j in range(len(keys)) if j != i]
        r = recall(postures[i], postures[rest], [keys[j] for j in rest], threshold)
        nearest_ok += r.nearest == keys[i]

    def pct(values: np.ndarray, q: float) -> float | None:
        return float(np.percentile(values, q)) if len(values) else None

    return {
        "threshold": threshold,
        "repeat_pairs": len(repeat),
        "different_pairs": len(other),
        "repeat_hit_rate": float((repeat <= threshold).mean()) if len(repeat) else None,
        "different_miss_rate": float((other > threshold).mean()) if len(other) else None,
        "repeat_affinity_p50_p99": [pct(repeat, 50), pct(repeat, 99)],
        "different_affinity_p1_p50": [pct(other, 1), pct(other, 50)],
        "nearest_is_same_key": nearest_ok / len(keys) if keys else None,
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    demos = synthetic_demos(args.seed)
    rng = np.random.default_rng(args.seed + 1)
    repeats = [
        (f"{shape}:{scale}/p{person}", synthetic_posture(shape, scale, person, rng=rng))
        for shape in SHAPE_PATTERNS
        for scale in SIZE_SCALES
        for person in range(3)
        for _ in range(3)
    ]
    out = {"clustering": bench_clustering(demos), "recall": bench_recall(repeats)}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
