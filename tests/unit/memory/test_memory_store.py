"""MemoryStore: what goes in comes back, across close and reopen; caps; validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from services.memory.store import MemoryStore, UnknownClassError


def _antigen(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(10, 80, 5), rng.uniform(0.5, 5, 5)], axis=1)


def _repertoire(m: int, seed: int = 0, best: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "antibodies": np.stack([rng.uniform(0, 90, (m, 5)), rng.uniform(0, 20, (m, 5))], axis=2),
        "affinity": rng.random(m),
        "expected_reward": rng.random(m),
        "trial_success": (rng.random(m) > 0.4).astype(float),
        "trial_damage": (rng.random(m) > 0.8).astype(float),
        "best_index": best,
        "best_reward": 0.75,
    }


def test_round_trip_across_reopen(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    antigen = _antigen()
    rep = _repertoire(10, best=3)
    q = np.arange(24, dtype=np.float32).reshape(4, 6)
    visits = np.arange(4, dtype=np.int32)
    with MemoryStore(path) as store:
        cid = store.new_class(antigen, "cube:0.05", {"person": "ana", "glove": "g1"}, now=10.0)
        store.store_outcome(
            cid,
            rep,
            {"q": q, "visits": visits, "epsilon": 0.1, "goal": [1, 2]},
            {"success": True, "latency_s": 0.5},
            now=11.0,
        )
        store.record_recall(cid, now=20.0, antigen=antigen + 1, affinity=0.4)
    with MemoryStore(path) as store:
        got = store.get_class(cid)
    assert cid == "c-000001"
    np.testing.assert_array_equal(got["antigen"], antigen)
    assert (got["object_spec"], got["person_id"], got["glove_id"]) == ("cube:0.05", "ana", "g1")
    assert (got["created"], got["updated"], got["last_recalled"], got["last_used"]) == (
        10.0,
        11.0,
        20.0,
        20.0,
    )
    assert got["recall_count"] == 1
    np.testing.assert_array_equal(got["best_antibody"], rep["antibodies"][3])
    assert got["best_reward"] == 0.75
    assert got["best_affinity"] == rep["affinity"][3]
    stored = got["repertoire"]
    assert stored["best_index"] == 0
    np.testing.assert_array_equal(stored["antibodies"][0], rep["antibodies"][3])
    assert sorted(stored["expected_reward"]) == sorted(rep["expected_reward"])
    assert got["policy"]["q"].dtype == np.float32
    np.testing.assert_array_equal(got["policy"]["q"], q)
    assert got["policy"]["visits"].dtype == np.int32
    assert (got["policy"]["epsilon"], got["policy"]["goal"]) == (0.1, [1, 2])
    assert got["outcomes"] == [{"at": 11.0, "outcome": {"success": True, "latency_s": 0.5}}]
    assert [s["response"] for s in got["antigens_seen"]] == ["primary", "secondary"]
    np.testing.assert_array_equal(got["antigens_seen"][1]["antigen"], antigen + 1)


def test_repertoire_cap_keeps_the_best(tmp_path: Path) -> None:
    rep = _repertoire(50, best=7)
    with MemoryStore(tmp_path / "m.sqlite", max_antibodies=10) as store:
        cid = store.new_class(_antigen())
        assert store.store_outcome(cid, rep, None, {}) == {"kept": 10, "dropped": 40}
        got = store.get_class(cid)["repertoire"]
    assert len(got["antibodies"]) == 10
    np.testing.assert_array_equal(got["antibodies"][0], rep["antibodies"][7])
    rest = got["trial_success"][1:], got["trial_damage"][1:], got["expected_reward"][1:]
    # ordered by success (desc), then damage (asc), then expected reward (desc)
    keys = list(zip(-rest[0], rest[1], -rest[2]))
    assert keys == sorted(keys)
    assert (np.delete(rep["trial_success"], 7) == 1).sum() >= 9
    assert all(got["trial_success"][1:] == 1)


def test_outcome_and_antigen_logs_are_capped(tmp_path: Path) -> None:
    with MemoryStore(tmp_path / "m.sqlite", max_outcomes=3, max_antigens=2) as store:
        cid = store.new_class(_antigen())
        for i in range(6):
            store.store_outcome(cid, _repertoire(2), None, {"i": i}, now=float(i))
            store.record_recall(cid, now=float(i), antigen=_antigen(i))
        got = store.get_class(cid)
    assert [o["outcome"]["i"] for o in got["outcomes"]] == [3, 4, 5]
    assert len(got["antigens_seen"]) == 2


def test_policy_none_keeps_previous_policy_and_nan_round_trips(tmp_path: Path) -> None:
    rep = _repertoire(3)
    rep["trial_success"] = np.array([1.0, math.nan, 0.0])
    with MemoryStore(tmp_path / "m.sqlite") as store:
        cid = store.new_class(_antigen())
        store.store_outcome(cid, rep, {"q": np.ones(3, dtype=np.float32)}, {})
        store.store_outcome(cid, rep, None, {})
        got = store.get_class(cid)
    np.testing.assert_array_equal(got["policy"]["q"], np.ones(3, dtype=np.float32))
    assert np.isnan(got["repertoire"]["trial_success"]).sum() == 1


def test_empty_repertoire(tmp_path: Path) -> None:
    rep = {
        "antibodies": np.zeros((0, 5, 2)),
        "affinity": [],
        "expected_reward": [],
        "trial_success": [],
        "trial_damage": [],
        "best_index": None,
        "best_reward": None,
    }
    with MemoryStore(tmp_path / "m.sqlite") as store:
        cid = store.new_class(_antigen())
        store.store_outcome(cid, rep, None, {"success": False})
        got = store.get_class(cid)
    assert got["best_antibody"] is None and got["repertoire"] is None
    assert got["outcomes"][0]["outcome"] == {"success": False}


def test_outcome_without_repertoire_keeps_the_stored_one(tmp_path: Path) -> None:
    rep = _repertoire(4, best=2)
    with MemoryStore(tmp_path / "m.sqlite") as store:
        cid = store.new_class(_antigen(), now=0.0)
        store.store_outcome(cid, rep, {"q": np.ones(2, np.float32)}, {"n": 1}, now=1.0)
        assert store.store_outcome(cid, {}, None, {"n": 2}, now=2.0) == {"kept": 0, "dropped": 0}
        store.store_outcome(cid, None, None, {"n": 3}, now=3.0)
        got = store.get_class(cid)
    np.testing.assert_array_equal(got["best_antibody"], rep["antibodies"][2])
    assert len(got["repertoire"]["antibodies"]) == 4 and got["policy"] is not None
    assert [o["outcome"]["n"] for o in got["outcomes"]] == [1, 2, 3]
    assert got["last_used"] == 3.0


def test_ids_are_stable_and_never_reused(tmp_path: Path) -> None:
    path = tmp_path / "m.sqlite"
    with MemoryStore(path) as store:
        ids = [store.new_class(_antigen(i)) for i in range(3)]
        assert store.delete_class(ids[2])
        assert not store.delete_class(ids[2])
    with MemoryStore(path) as store:
        assert store.new_class(_antigen()) == "c-000004"
        assert [c["id"] for c in store.list_classes()] == ["c-000001", "c-000002", "c-000004"]
        assert store.get_class(ids[2]) is None
        assert store.stats()["n_classes"] == 3


def test_delete_removes_everything(tmp_path: Path) -> None:
    with MemoryStore(tmp_path / "m.sqlite") as store:
        cid = store.new_class(_antigen())
        store.store_outcome(cid, _repertoire(5), {"q": np.zeros(2)}, {})
        store.delete_class(cid)
        stats = store.stats()
    assert (
        stats["n_antibodies"],
        stats["n_policies"],
        stats["n_outcomes"],
        stats["n_antigens_seen"],
    ) == (0, 0, 0, 0)


@pytest.mark.parametrize(
    ("antigen", "match"),
    [(np.zeros((5, 3)), "shape"), (np.full((5, 2), np.nan), "non-finite")],
)
def test_bad_antigen_rejected(tmp_path: Path, antigen: np.ndarray, match: str) -> None:
    with MemoryStore(tmp_path / "m.sqlite") as store:
        with pytest.raises(ValueError, match=match):
            store.new_class(antigen)
        assert store.stats()["n_classes"] == 0


def test_bad_repertoire_rejected_and_nothing_written(tmp_path: Path) -> None:
    with MemoryStore(tmp_path / "m.sqlite") as store:
        cid = store.new_class(_antigen())
        rep = _repertoire(4)
        for key, value, match in [
            ("affinity", np.zeros(3), "affinity must have shape"),
            ("best_index", 9, "outside"),
            ("antibodies", np.zeros((4, 5)), "antibodies must have shape"),
        ]:
            with pytest.raises(ValueError, match=match):
                store.store_outcome(cid, {**rep, key: value}, None, {})
        with pytest.raises(ValueError, match="missing"):
            store.store_outcome(cid, {"antibodies": rep["antibodies"]}, None, {})
        with pytest.raises(ValueError, match="JSON"):
            store.store_outcome(cid, rep, None, {"x": object()})
        with pytest.raises(UnknownClassError):
            store.store_outcome("c-999999", rep, None, {})
        with pytest.raises(UnknownClassError):
            store.record_recall("c-999999")
        assert store.stats()["n_outcomes"] == 0
        assert store.get_class(cid)["repertoire"] is None


def test_closed_store_raises(tmp_path: Path) -> None:
    store = MemoryStore(tmp_path / "m.sqlite")
    store.close()
    store.close()
    with pytest.raises(Exception, match="closed"):
        store.new_class(_antigen())
