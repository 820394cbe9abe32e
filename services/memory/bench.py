"""Memory benchmarks: does self-organised memory group classes by object shape (section 6), and
does the recall threshold separate repeats from different grasps (appendix line 6)?

`bench_clustering` and `bench_recall` take demonstrations from anywhere (recordings, the glove
teacher); `teacher_demos` makes them with the glove teacher (`services/glove/teacher.py`: real
recordings, each reduced to its antigen by the glove source's stable-window rule), and
`bench_teacher_recall` checks recall on the teacher's repeated demonstrations.
`synthetic_demos` is a light stand-in with the teacher's per-finger patterns, a size effect, a
per-person calibration residual and glove noise, for tests that need no recordings.

    python -m services.memory.bench [--seed N] [--synthetic]    # JSON on stdout
    python -m services.memory.bench --scale                     # bench_memory: 10^3..10^5

`bench_memory` measures memory at scale (issue 21): recall latency and re-clustering time at
10^3..10^5 classes, and the memory's part of a secondary response with 10^4 classes stored.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from services.memory.book import MemoryBook
from services.memory.clustering import clustering_agreement
from services.memory.recall import MemoryConfig, recall
from services.memory.store import MemoryStore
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


# -- memory at scale (issue 21): recall latency, re-clustering, the secondary response --------

SCALE_SIZES = (1_000, 10_000, 100_000)


def scaled_antigens(n: int, seed: int = 0) -> tuple[np.ndarray, list[str]]:
    """n synthetic class antigens (n, 5, 2) and their object specs: the four shapes at sizes
    spread over 0.6..1.6 of the reference, each with a per-class grip offset (4 degrees,
    0.3 N per finger), so classes crowd each other as a long-used memory's would."""
    rng = np.random.default_rng(seed)
    shapes = list(SHAPE_PATTERNS)
    which = rng.integers(0, len(shapes), n)
    scale = np.exp(rng.uniform(math.log(0.6), math.log(1.6), n))
    angles = np.array([SHAPE_PATTERNS[s][0] for s in shapes])[which]
    forces = np.array([SHAPE_PATTERNS[s][1] for s in shapes])[which]
    angles = angles - 16.0 * np.log(scale)[:, None] + rng.normal(0, 4.0, (n, 5))
    forces = forces * (1.0 + 0.3 * np.log(scale))[:, None] + rng.normal(0, 0.3, (n, 5))
    postures = clamp(np.stack([angles, forces], axis=2))
    base = {"cube": 0.05, "hexprism": 0.028, "sphere": 0.027, "cylinder": 0.025}
    height = {"hexprism": "x0.05", "cylinder": "x0.06"}
    specs = [
        f"{shapes[w]}:{base[shapes[w]] * k:.4f}{height.get(shapes[w], '')}"
        for w, k in zip(which, scale)
    ]
    return postures, specs


def _latencies(fn, queries: np.ndarray, specs: Sequence[str | None]) -> np.ndarray:
    import time

    out = np.empty(len(queries))
    for i, (q, spec) in enumerate(zip(queries, specs)):
        t0 = time.perf_counter()
        fn(q, spec)
        out[i] = time.perf_counter() - t0
    return out


def _ms(values: np.ndarray) -> dict[str, float]:
    return {
        "median_ms": float(np.median(values) * 1e3),
        "p99_ms": float(np.percentile(values, 99) * 1e3),
        "max_ms": float(values.max() * 1e3),
    }


class _BenchService:
    """Just enough of shared.runner.Service for services.memory.service.build in-process: what
    it would publish is kept, nothing touches a network."""

    def __init__(self) -> None:
        from shared.keys import Keys

        self.keys = Keys("bench")
        self.handlers: dict[str, Any] = {}
        self.sent: list[tuple[str, dict]] = []

    def subscribe(self, key, schema, handler, keyed=False) -> None:
        if keyed:  # each antigen on its glove's own key, as the glove service puts it
            self.handlers[schema] = lambda msg: handler(
                msg, self.keys.antigen(msg["glove"], msg["seq"])
            )
        else:
            self.handlers[schema] = handler

    def queryable(self, key, handler) -> None:
        pass

    def every(self, period_s, fn) -> None:
        pass

    def publish(self, key, message, block=True) -> None:
        self.sent.append((key, message))

    def reject(self, reason, key="") -> None:
        self.sent.append((key, {"schema": "error", "reason": reason}))

    def hand_over(self, consumer, settled_by):
        def send(antigen_id, key, message) -> None:
            self.publish(key, message)

        return send


def bench_secondary(
    n_classes: int = 10_000, repeats: int = 200, seed: int = 0, data_dir: str | None = None
) -> dict[str, Any]:
    """The memory's part of a secondary response with `n_classes` stored, in-process: the
    memory service's own antigen handler (services.memory.service.build on a stand-in for the
    bus) against a real SQLite file (synchronous=FULL) — validation, object-scoped recall, the
    recall written durably, the class's best pair and policy read, the recall message built
    and validated — timed from the antigen's arrival to the recall handed to the bus. Excludes
    the network (about 0.3 ms a hop here, docs/architecture.md) and the trainer."""
    import argparse
    import tempfile
    import time
    from pathlib import Path

    from services.memory import service
    from shared import schemas

    postures, specs = scaled_antigens(n_classes, seed)
    with tempfile.TemporaryDirectory(dir=data_dir) as tmp:
        book = MemoryBook.open(Path(tmp) / "memory.sqlite", MemoryConfig(cluster_on_store=False))
        try:
            ids = book.store.add_classes(postures, specs, now=time.time())
        finally:
            book.close()
        rng = np.random.default_rng(seed + 1)
        taught = rng.choice(n_classes, size=min(repeats, n_classes), replace=False)
        with MemoryStore(Path(tmp) / "memory.sqlite") as store:  # their primaries' outcomes
            for i in taught:
                store.store_outcome(
                    ids[i],
                    {
                        "antibodies": np.repeat(postures[i][None], 10, axis=0),
                        "affinity": np.zeros(10),
                        "expected_reward": np.ones(10),
                        "trial_success": np.ones(10),
                        "trial_damage": np.zeros(10),
                        "best_index": 0,
                        "best_reward": 1.0,
                    },
                    {"q": np.zeros((64, 27), np.float32), "epsilon": 0.1},
                    {"antigen_id": f"p-{i}", "success": True},
                )
        svc = _BenchService()
        args = argparse.Namespace(
            data_dir=tmp, recall_threshold=None, forget_every=60.0, primary_deadline=180.0
        )
        close = service.build(args, svc)
        try:
            times, hits = [], 0
            for n, i in enumerate(taught):
                antigen = postures[i] + rng.normal(0, [1.0, 0.1], (5, 2))
                msg = schemas.make(
                    "antigen",
                    antigen_id=f"b-{n}",
                    glove="bench",
                    seq=n,
                    t=time.time(),
                    posture=clamp(antigen),
                    object=specs[i],
                )
                svc.sent.clear()
                t0 = time.perf_counter()
                svc.handlers["antigen"](schemas.validate(msg, "antigen"))
                times.append(time.perf_counter() - t0)
                hits += any(m.get("schema") == "recall" and m.get("hit") for _, m in svc.sent)
        finally:
            close()
    return {
        "n_classes": n_classes,
        "repeats": len(times),
        "hits": hits,
        **_ms(np.array(times)),
        "what": "memory handler in-process, real SQLite file (synchronous=FULL), no network",
    }


def bench_memory(
    sizes: Sequence[int] = SCALE_SIZES,
    queries: int = 2000,
    seed: int = 0,
    secondary_classes: int | None = 10_000,
    data_dir: str | None = None,
) -> dict[str, Any]:
    """Memory at scale (issue 21), on synthetic classes (`scaled_antigens`) in a real SQLite
    file per size, each opened as the memory service opens it:

    - recall latency (`MemoryBook.match`, noisy repeats of stored antigens): with the
      antigen's object (only classes of its kind), without one (every class), and the linear
      scan it replaces (`recall.recall` over every class) for comparison;
    - re-clustering time (`MemoryBook.clusters(force=True)`: read, cluster, store labels), and
      recall latency measured meanwhile from another thread: re-clustering never blocks recall;
    - the recall index's build time, and opening the book (loading the index) at that size;
    - with `secondary_classes`, the memory's part of a secondary response end to end
      (`bench_secondary`).

    Returns `{"rows": [...], "secondary": {...} | None, "markdown": str}`."""
    import tempfile
    import threading
    import time
    from pathlib import Path

    import sys

    from services.memory.index import RecallIndex
    from shared.runner import SWITCH_INTERVAL_S

    sys.setswitchinterval(SWITCH_INTERVAL_S)  # as every service runs (docs/architecture.md)
    from services.memory.clustering import cluster

    cluster(scaled_antigens(50, seed)[0])  # load scikit-learn first, as the service does
    rows = []
    for n in sizes:
        postures, specs = scaled_antigens(n, seed)
        rng = np.random.default_rng(seed + n)
        pick = rng.integers(0, n, queries)
        q = clamp(postures[pick] + rng.normal(0, [1.5, 0.15], (queries, 5, 2)))
        q_specs = [specs[i] for i in pick]
        with tempfile.TemporaryDirectory(dir=data_dir) as tmp:
            path = Path(tmp) / "memory.sqlite"
            with MemoryStore(path) as store:
                t0 = time.perf_counter()
                store.add_classes(postures, specs, now=0.0)
                t_fill = time.perf_counter() - t0
            t0 = time.perf_counter()
            book = MemoryBook.open(path, MemoryConfig(cluster_on_store=False))
            t_open = time.perf_counter() - t0
            try:
                ids = book.class_ids
                t0 = time.perf_counter()
                RecallIndex(ids, postures, [None] * n)
                t_index = time.perf_counter() - t0
                with_obj = _latencies(lambda a, s: book.match(a, object=s), q, q_specs)
                without = _latencies(lambda a, s: book.match(a), q, q_specs)
                linear = _latencies(
                    lambda a, s: recall(a, postures, ids), q[: min(queries, 300)], q_specs
                )
                hits = sum(book.match(a, object=s).hit for a, s in zip(q[:200], q_specs[:200]))
                during: list[float] = []
                done = threading.Event()

                def probe() -> None:
                    i = 0
                    while not done.is_set():
                        t0 = time.perf_counter()
                        book.match(q[i % queries], object=q_specs[i % queries])
                        during.append(time.perf_counter() - t0)
                        i += 1
                        time.sleep(0.001)

                thread = threading.Thread(target=probe, daemon=True)
                thread.start()
                t0 = time.perf_counter()
                info = book.clusters(force=True)
                t_cluster = time.perf_counter() - t0
                done.set()
                thread.join(5)
            finally:
                book.close()
        rows.append(
            {
                "n_classes": n,
                "recall_object_ms": _ms(with_obj),
                "recall_all_ms": _ms(without),
                "linear_scan_ms": _ms(linear),
                "hit_rate_repeats": hits / 200,
                "recluster_s": t_cluster,
                "n_clusters": info["n_clusters"],
                "recall_during_recluster_ms": _ms(np.array(during or [0.0])),
                "recalls_during_recluster": len(during),
                "index_build_s": t_index,
                "open_s": t_open,
                "fill_s": t_fill,
            }
        )
    secondary = None
    if secondary_classes:
        secondary = bench_secondary(secondary_classes, seed=seed, data_dir=data_dir)
    return {"rows": rows, "secondary": secondary, "markdown": _memory_markdown(rows, secondary)}


def _memory_markdown(rows: list[dict], secondary: dict | None) -> str:
    lines = [
        "| classes | recall, object (median / p99 ms) | recall, all (median / p99 ms)"
        " | linear scan (median ms) | re-clustering (s) | recall meanwhile (median / max ms)"
        " | index build (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['n_classes']:,} | {r['recall_object_ms']['median_ms']:.3f} /"
            f" {r['recall_object_ms']['p99_ms']:.3f} | {r['recall_all_ms']['median_ms']:.3f} /"
            f" {r['recall_all_ms']['p99_ms']:.3f} | {r['linear_scan_ms']['median_ms']:.3f}"
            f" | {r['recluster_s']:.2f} | {r['recall_during_recluster_ms']['median_ms']:.3f} /"
            f" {r['recall_during_recluster_ms']['max_ms']:.2f} | {r['index_build_s']:.2f} |"
        )
    if secondary:
        lines += [
            "",
            f"Secondary response, memory's part, {secondary['n_classes']:,} classes stored"
            f" ({secondary['what']}): median {secondary['median_ms']:.2f} ms, p99"
            f" {secondary['p99_ms']:.2f} ms over {secondary['repeats']} repeats"
            f" ({secondary['hits']} hits).",
        ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--synthetic", action="store_true", help="the synthetic stand-in instead of the teacher"
    )
    parser.add_argument(
        "--scale", action="store_true", help="recall and re-clustering at 10^3..10^5 classes"
    )
    args = parser.parse_args(argv)
    if args.scale:
        out = bench_memory(seed=args.seed)
        print(out.pop("markdown"))
        print(json.dumps(out, indent=2))
        return 0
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
