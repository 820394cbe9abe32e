"""Memory benchmarks: does self-organised memory group classes by object shape (section 6), and
does the recall threshold separate repeats from different grasps (appendix line 6)?

`bench_clustering` and `bench_recall` take demonstrations from anywhere (recordings, the glove
teacher); `teacher_demos` makes them with the glove teacher (`services/glove/teacher.py`: real
recordings, each reduced to its antigen by the glove source's stable-window rule), and
`bench_teacher_recall` checks recall on the teacher's repeated demonstrations.
`synthetic_demos` is a light stand-in with the teacher's per-finger patterns, a size effect, a
per-person calibration residual and glove noise, for tests that need no recordings.

    python -m services.memory.bench [--seed N] [--synthetic]    # JSON on stdout
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from services.memory.clustering import clustering_agreement
from services.memory.recall import MemoryConfig, recall
from shared.affinity import pairwise_affinity
from shared.ranges import clamp

# Per shape at its reference size: flex angle (deg) and fingertip force (N), thumb..little;
# the pattern across the fingers is the glove teacher's (services/glove/teacher.py GRASPS):
# cube on its flats with the little finger hooked under, hexagonal prism stepped (index and
# middle on one flat, ring and little on the next), sphere curling away from the middle finger,
# cylinder wrapped evenly.
SHAPE_PATTERNS = {
    "cube": ([11.0, 30.0, 28.0, 31.0, 48.0], [4.3, 1.5, 1.4, 0.85, 0.5]),
    "hexprism": ([20.0, 34.0, 33.0, 51.0, 51.0], [3.3, 0.95, 0.95, 1.2, 0.85]),
    "sphere": ([41.0, 50.0, 37.0, 49.0, 62.0], [3.3, 0.8, 1.5, 0.9, 0.5]),
    "cylinder": ([30.0, 50.0, 49.0, 51.0, 50.0], [2.2, 0.9, 0.9, 0.85, 0.7]),
}
SIZE_SCALES = (0.8, 1.0, 1.25)

# The teacher benchmark: four shapes at three sizes each (the middle one is the shipped demo's;
# prisms and cylinders keep their height), demonstrated by people 1..3.
TEACHER_OBJECTS: dict[str, tuple[str, ...]] = {
    "cube": ("cube:0.04", "cube:0.05", "cube:0.06"),
    "hexprism": ("hexprism:0.024x0.05", "hexprism:0.028x0.05", "hexprism:0.032x0.05"),
    "sphere": ("sphere:0.022", "sphere:0.027", "sphere:0.032"),
    "cylinder": ("cylinder:0.02x0.06", "cylinder:0.025x0.06", "cylinder:0.03x0.06"),
}
TEACHER_PEOPLE = (1, 2, 3)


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


def _demo_seed(seed: int, *parts: int) -> int:
    return int(np.random.default_rng([int(seed), *parts]).integers(1, 2**31 - 1))


def _teacher_antigen(spec: str, person: int, demo_seed: int) -> np.ndarray:
    """One teacher demonstration of `spec` by person `person`, reduced to its antigen."""
    from services.glove.recording import StableWindowConfig, extract_recording
    from services.glove.teacher import Person, demonstrate

    recording = demonstrate(spec, Person.from_seed(person), seed=demo_seed)
    try:
        return extract_recording(recording).antigen
    except ValueError:  # a hold too shaky for the default rule; a lenient one still finds it
        lenient = StableWindowConfig(angle_threshold_deg=4.0, force_threshold_n=0.8)
        return extract_recording(recording, lenient).antigen


def teacher_demos(
    shapes: Sequence[str] | None = None,
    sizes: Mapping[str, Sequence[str]] | None = None,
    people: Sequence[int] = TEACHER_PEOPLE,
    seed: int = 0,
    repeats: int = 1,
    key: str = "shape",
) -> list[tuple[str, np.ndarray]]:
    """(label, antigen) for every shape x size x person x repeat, each a glove-teacher recording
    (`services.glove.teacher.demonstrate`, its own demonstration seed drawn from `seed`) reduced
    to its antigen by the stable-window rule. `sizes` maps each shape to its object specs
    (default TEACHER_OBJECTS). The label is the shape (`key="shape"`, for clustering) or
    `"SPEC/pN"` (`key="grasp"`, for recall: the same label means a repeat)."""
    sizes = TEACHER_OBJECTS if sizes is None else sizes
    shapes = tuple(sizes) if shapes is None else tuple(shapes)
    if key not in ("shape", "grasp"):
        raise ValueError(f"key must be 'shape' or 'grasp', got {key!r}")
    out = []
    for i, shape in enumerate(shapes):
        for j, spec in enumerate(sizes[shape]):
            for person in people:
                for r in range(repeats):
                    antigen = _teacher_antigen(spec, person, _demo_seed(seed, i, j, person, r))
                    out.append((shape if key == "shape" else f"{spec}/p{person}", antigen))
    return out


def bench_teacher_recall(
    people: Sequence[int] = TEACHER_PEOPLE,
    repeats: int = 4,
    seed: int = 0,
    threshold: float | None = None,
    sizes: Mapping[str, Sequence[str]] | None = None,
) -> dict[str, Any]:
    """Recall on the teacher's demonstrations: each object of `sizes` (TEACHER_OBJECTS)
    demonstrated `repeats` times by each person. A repeat (same object, same person, another
    demonstration seed) should hit; another shape should miss (`other_shape_false_hit_rate`).
    The same shape at another size by the same person (`neighbour_size_hit_rate`: the next size
    up or down; `other_size_hit_rate`: any other size) and the same object by another person
    (`other_person_hit_rate`) are reported apart: they may go either way."""
    sizes = TEACHER_OBJECTS if sizes is None else sizes
    threshold = MemoryConfig().recall_threshold if threshold is None else float(threshold)
    demos = teacher_demos(sizes=sizes, people=people, seed=seed, repeats=repeats, key="grasp")
    result = bench_recall(demos, threshold)
    where = {spec: (shape, j) for shape, specs in sizes.items() for j, spec in enumerate(specs)}
    spec = np.array([k.rsplit("/", 1)[0] for k, _ in demos])
    person = np.array([k.rsplit("/", 1)[1] for k, _ in demos])
    shape = np.array([where[s][0] for s in spec])
    size = np.array([where[s][1] for s in spec])
    postures = np.array([p for _, p in demos])
    iu = np.triu_indices(len(demos), 1)
    d = pairwise_affinity(postures, postures)[iu]
    hit = d <= threshold

    def same(values: np.ndarray) -> np.ndarray:
        return np.equal.outer(values, values)[iu]

    step = np.abs(np.subtract.outer(size, size))[iu]
    repeat = same(spec) & same(person)
    other_shape = ~same(shape)
    other_size = same(shape) & ~same(spec) & same(person)

    def rate(mask: np.ndarray) -> float | None:
        return float(hit[mask].mean()) if mask.any() else None

    return {
        **result,
        "n_demos": len(demos),
        "repeat_affinity_mean_max": [float(d[repeat].mean()), float(d[repeat].max())],
        "other_shape_false_hit_rate": rate(other_shape),
        "other_shape_affinity_min": float(d[other_shape].min()),
        "other_size_hit_rate": rate(other_size),
        "neighbour_size_hit_rate": rate(other_size & (step == 1)),
        "other_person_hit_rate": rate(same(spec) & ~same(person)),
    }


def bench_clustering(
    demos: Sequence[tuple[str, np.ndarray]] | None = None, config: MemoryConfig | None = None
) -> dict[str, Any]:
    """Cluster the demonstrations' postures and compare with their shape labels: ARI,
    clusters found, silhouette, and a shape x cluster contingency table. Without `demos`, the
    teacher's: `teacher_demos()` (4 shapes x 3 sizes x 3 people)."""
    demos = teacher_demos() if demos is None else demos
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
    parser.add_argument(
        "--synthetic", action="store_true", help="the synthetic stand-in instead of the teacher"
    )
    args = parser.parse_args(argv)
    if not args.synthetic:
        out = {
            "source": "teacher",
            "clustering": bench_clustering(teacher_demos(seed=args.seed)),
            "recall": bench_teacher_recall(seed=args.seed),
        }
        print(json.dumps(out, indent=2))
        return 0
    demos = synthetic_demos(args.seed)
    rng = np.random.default_rng(args.seed + 1)
    repeats = [
        (f"{shape}:{scale}/p{person}", synthetic_posture(shape, scale, person, rng=rng))
        for shape in SHAPE_PATTERNS
        for scale in SIZE_SCALES
        for person in range(3)
        for _ in range(3)
    ]
    out = {
        "source": "synthetic",
        "clustering": bench_clustering(demos),
        "recall": bench_recall(repeats),
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
