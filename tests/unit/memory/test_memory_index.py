"""The recall index (issue 21): exactly the linear Eq. 4 recall, scoped by object kind, through
adds, removals and rebuilds, with recall going on while a rebuild or re-clustering runs."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from services.memory import clustering, index
from services.memory.bench import scaled_antigens
from services.memory.book import MemoryBook
from services.memory.index import RecallIndex, object_kind, object_size
from services.memory.recall import MemoryConfig, recall


@pytest.fixture
def small_index(monkeypatch):
    """Trees from 50 rows and rebuilds after 20 more, so a few hundred classes exercise both."""
    monkeypatch.setattr(index, "LINEAR_MAX", 50)
    monkeypatch.setattr(index, "TAIL_MAX", 20)


def _fits(spec: str, size: tuple, ratio: float) -> bool:
    return all(abs(math.log(a / b)) <= math.log(ratio) for a, b in zip(object_size(spec), size))


def _check(idx: RecallIndex, ids, postures, specs, queries, alive, sizes=None) -> None:
    for q, size in zip(queries, sizes or [()] * len(queries)):
        for kind in (None, "cube", "sphere", "cylinder"):
            ratio = 1.3 if size and kind else math.inf
            keep = [
                i
                for i in range(len(ids))
                if alive[i]
                and (kind is None or object_kind(specs[i]) == kind)
                and (not math.isfinite(ratio) or _fits(specs[i], size, ratio))
            ]
            want = recall(q, postures[keep], [ids[i] for i in keep]) if keep else None
            got = idx.nearest(q, kind, size, ratio)
            if want is None:
                assert got.class_id is None
                continue
            assert got.class_id == want.nearest and got.affinity == pytest.approx(want.affinity)
            assert got.considered == sum(
                alive[i] and (kind is None or object_kind(specs[i]) == kind)
                for i in range(len(ids))
            )


def test_the_index_answers_as_the_linear_scan(small_index) -> None:
    postures, specs = scaled_antigens(400, seed=3)
    ids = [f"c-{i:06d}" for i in range(400)]
    queries = postures[::37] + np.random.default_rng(0).normal(0, [2, 0.2], (11, 5, 2))
    # each query also asks once for an object's size: of its own class, and twice as large
    sizes = [object_size(s) for s in specs[::37]] + [
        tuple(2 * d for d in object_size(s)) for s in specs[: 11 * 37 : 37]
    ]
    queries = np.concatenate([queries, queries])
    idx = RecallIndex(
        ids[:200],
        postures[:200],
        [object_kind(s) for s in specs[:200]],
        [object_size(s) for s in specs[:200]],
    )
    alive = [True] * 200
    _check(idx, ids[:200], postures[:200], specs[:200], queries, alive, sizes)
    for i in range(200, 400):  # past the tail limit: a rebuild is due
        idx.add(ids[i], postures[i], object_kind(specs[i]), object_size(specs[i]))
        alive.append(True)
    idx.remove([ids[i] for i in range(0, 400, 3)])
    for i in range(0, 400, 3):
        alive[i] = False
    assert idx.rebuild_due
    _check(idx, ids, postures, specs, queries, alive, sizes)
    assert idx.rebuild() >= 1 and not idx.rebuild_due
    _check(idx, ids, postures, specs, queries, alive, sizes)
    assert len(idx) == sum(alive)


def test_ties_go_to_the_oldest_class(small_index) -> None:
    same = np.tile([[30.0, 1.0]], (5, 1))
    postures = np.concatenate([np.random.default_rng(1).uniform(0, 80, (80, 5, 2)), [same] * 3])
    postures[:, :, 1] = np.clip(postures[:, :, 1], 0, 20)
    ids = [f"c-{i:06d}" for i in range(len(postures))]
    idx = RecallIndex(ids, postures)
    assert idx.nearest(same).class_id == ids[80]
    idx.remove([ids[80]])
    assert idx.nearest(same).class_id == ids[81]


def test_recall_goes_on_while_the_index_rebuilds(small_index) -> None:
    postures, specs = scaled_antigens(3000, seed=4)
    ids = [f"c-{i:06d}" for i in range(3000)]
    idx = RecallIndex(ids[:100], postures[:100])
    for i in range(100, 3000):
        idx.add(ids[i], postures[i])
    errors = []

    def build() -> None:
        try:
            idx.rebuild()
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    thread = threading.Thread(target=build)
    thread.start()
    n = 0
    while thread.is_alive() or n < 50:
        q = postures[n % 3000]
        assert idx.nearest(q).class_id == ids[n % 3000]  # found while rebuilding, and after
        n += 1
    thread.join()
    assert not errors and idx.builds == 1


def test_the_book_rebuilds_in_the_background_and_recall_is_scoped(small_index, tmp_path) -> None:
    postures, specs = scaled_antigens(120, seed=5)
    with MemoryBook.open(tmp_path / "m.sqlite", MemoryConfig(cluster_on_store=False)) as book:
        for p, s in zip(postures, specs):
            book.observe(p, {"object": s})
        book.wait_index()
        kinds = [object_kind(c["object_spec"]) for c in book.list_classes()]
        for p, s in zip(postures[:20], specs[:20]):
            got = book.match(p, object=s)
            assert got.hit and got.object_kind == object_kind(s)
            assert got.considered == kinds.count(object_kind(s))
            assert book.match(p).considered == len(kinds)
        book.forget(1e12)  # everything decays: every class goes, from the index too
        assert book.match(postures[0]).nearest is None


def test_clustering_past_the_fit_sample_is_linear_and_still_finds_the_shapes(monkeypatch):
    monkeypatch.setattr(clustering, "FIT_SAMPLE", 300)
    from services.memory.bench import synthetic_demos

    demos = synthetic_demos(0, repeats=8)  # 4 shapes x 3 sizes x 3 people x 8
    shapes = [s for s, _ in demos]
    postures = np.array([p for _, p in demos] * 2)
    labels, info = clustering.cluster(postures)
    assert info["fitted_on"] == 300 and len(labels) == len(postures) and labels[0] == 0
    from sklearn.metrics import adjusted_rand_score

    assert adjusted_rand_score(shapes * 2, labels) >= 0.9
    again, _ = clustering.cluster(postures)
    np.testing.assert_array_equal(labels, again)


def test_many_postures_decode_at_once_as_one_by_one() -> None:
    from services.memory.store import decode_arrays, encode_array

    postures, _ = scaled_antigens(50, seed=6)
    blobs = [encode_array(p) for p in postures]
    np.testing.assert_array_equal(decode_arrays(blobs, (5, 2)), postures)
    odd = blobs[:2] + [
        encode_array(np.asfortranarray(postures[2])),
        encode_array(postures[3].astype(np.float32)),
    ]
    np.testing.assert_allclose(decode_arrays(odd, (5, 2)), postures[:4], atol=1e-5)
    assert decode_arrays([], (5, 2)).shape == (0, 5, 2)


def test_a_size_finds_the_oldest_fitting_class_past_the_nearest_neighbours(small_index) -> None:
    """Classes of one kind, most of another size: the nearest that fits is found however
    many nearer ones do not fit, and of equal ones the oldest, on the tree as linearly."""
    rng = np.random.default_rng(5)
    same = np.tile(np.array([[30.0, 1.0]] * 5), (300, 1, 1))  # one posture, 300 classes
    far = same[0] + 20.0  # one class far from it
    ids = [f"c-{i:04d}" for i in range(302)]
    postures = np.concatenate([same, far[None], same[:1] + rng.normal(0, 0.01, (1, 5, 2))])
    sizes = [(0.02, 0.06)] + [(0.05, 0.06)] * 299 + [(0.3, 0.06), (0.05, 0.06)]
    idx = RecallIndex(ids, postures, ["cylinder"] * 302, sizes)
    assert idx.rebuild() == 0 and idx._parts["cylinder"].tree is not None  # all in the tree
    for size, ratio, want in [
        ((0.035, 0.06), 2.0, "c-0000"),  # the 2 cm and every 5 cm class fit: the oldest
        ((0.05, 0.06), 1.5, "c-0001"),  # the 2 cm one does not
        ((0.3, 0.06), 2.0, "c-0300"),  # only the far class fits
        ((0.9, 0.06), 2.0, None),  # nothing fits
    ]:
        got = idx.nearest(same[0], "cylinder", size, ratio)
        assert got.class_id == want, (size, got)
        assert got.considered == 302
    idx.add("c-0302", same[0], "cylinder", (0.9, 0.06))  # in the linear tail
    assert idx.nearest(same[0], "cylinder", (0.9, 0.06), 2.0).class_id == "c-0302"
