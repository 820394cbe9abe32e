"""The store under faults: a full disk rolls a write back whole and writes work again once
there is room; a read-only file, directory or mount is refused at open naming the path; an
older file is upgraded in place; half-way classes are marked interrupted, durably."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest

from services.memory.book import RESTART_REASON, MemoryBook
from services.memory.queries import answer
from services.memory.store import SCHEMA_VERSION, MemoryFileError, MemoryStore


def _antigen(i: int) -> np.ndarray:
    return np.column_stack([np.full(5, 5.0 + 9.0 * i), np.full(5, 0.5 + 0.2 * i)])


def _repertoire(m: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "antibodies": np.stack([rng.uniform(0, 90, (m, 5)), rng.uniform(0, 20, (m, 5))], axis=2),
        "affinity": rng.random(m),
        "expected_reward": rng.random(m),
        "trial_success": np.ones(m),
        "trial_damage": np.zeros(m),
        "best_index": 0,
        "best_reward": 0.5 + seed,
    }


def _empty_repertoire() -> dict:
    """What the trainer sends for a primary whose repertoire came out empty."""
    return {
        "antibodies": np.zeros((0, 5, 2)),
        "affinity": np.zeros(0),
        "expected_reward": np.zeros(0),
        "trial_success": np.zeros(0, bool),
        "trial_damage": np.zeros(0, bool),
        "best_index": -1,
    }


def _policy() -> dict:
    return {"q": np.arange(12, dtype=np.float32).reshape(3, 4), "epsilon": 0.1}


# -- a full disk ------------------------------------------------------------------------------


def _fill(store: MemoryStore) -> None:
    """Cap the file at its current size: the next write that needs a page fails as a full
    disk does (SQLITE_FULL, 'database or disk is full')."""
    pages = store._db.execute("PRAGMA page_count").fetchone()[0]
    store._db.execute(f"PRAGMA max_page_count = {pages}")


def test_a_full_disk_rolls_the_outcome_back_whole_and_writes_work_again(tmp_path: Path) -> None:
    with MemoryStore(tmp_path / "memory.sqlite", max_antibodies=500) as store:
        cid = store.new_class(_antigen(0), "cube:0.05")
        store.store_outcome(cid, _repertoire(4), _policy(), {"antigen_id": "a-1", "n": 1})
        before = store.get_class(cid)
        _fill(store)
        with pytest.raises(sqlite3.OperationalError, match="full"):
            store.store_outcome(cid, _repertoire(400, seed=1), _policy(), {"antigen_id": "a-2"})
        with pytest.raises(sqlite3.OperationalError, match="full"):
            for i in range(1, 200):  # new classes until one does not fit
                store.new_class(_antigen(i), "cube:0.05")
        after = store.get_class(cid)
        assert len(after["repertoire"]["antibodies"]) == 4
        np.testing.assert_array_equal(
            after["repertoire"]["antibodies"], before["repertoire"]["antibodies"]
        )
        assert after["best_reward"] == before["best_reward"]
        assert [o["outcome"] for o in after["outcomes"]] == [{"antigen_id": "a-1", "n": 1}]
        assert store.stored_outcome("a-2")["stored"] is False
        assert store._db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert not store._db.in_transaction
        store._db.execute("PRAGMA max_page_count = 1073741823")  # room again
        store.store_outcome(cid, _repertoire(400, seed=1), _policy(), {"antigen_id": "a-2"})
        assert store.stored_outcome("a-2") == {
            "antigen_id": "a-2",
            "stored": True,
            "class_id": cid,
            "success": None,
            "outcome": {"antigen_id": "a-2"},
        }
        assert len(store.get_class(cid)["repertoire"]["antibodies"]) == 400


# -- read-only places -------------------------------------------------------------------------


@pytest.fixture
def readonly(tmp_path: Path):
    """(dir, freeze): a directory to fill, then freeze() makes it read-only — a read-only
    tmpfs mount as root (who ignores file modes), file modes otherwise."""
    d = tmp_path / "ro"
    d.mkdir()
    mounted = False
    if os.geteuid() == 0:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(d)], capture_output=True
        )
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
        mounted = True

    def freeze() -> None:
        if mounted:
            subprocess.run(["mount", "-o", "remount,ro", str(d)], check=True)
        else:
            for p in d.rglob("*"):
                p.chmod(0o444 if p.is_file() else 0o555)
            d.chmod(0o555)

    yield d, freeze
    if mounted:
        subprocess.run(["umount", str(d)], check=False)
    else:
        for p in [d, *d.rglob("*")]:
            p.chmod(0o755)


def test_an_existing_file_on_a_read_only_mount_is_refused_at_open(readonly) -> None:
    d, freeze = readonly
    path = d / "memory.sqlite"
    with MemoryStore(path) as store:
        store.new_class(_antigen(0))
    before = path.read_bytes()
    freeze()
    with pytest.raises(MemoryFileError) as err:
        MemoryStore(path)
    message = str(err.value)
    assert str(path) in message and "cannot open" in message and "corrupt" not in message
    assert "\n" not in message
    assert path.read_bytes() == before


def test_a_new_file_in_a_read_only_directory_is_refused(readonly) -> None:
    d, freeze = readonly
    freeze()
    for path in (d / "memory.sqlite", d / "sub" / "memory.sqlite"):
        with pytest.raises(MemoryFileError) as err:
            MemoryStore(path)
        assert str(path) in str(err.value) and "cannot create" in str(err.value)
    assert not list(d.iterdir())


def test_a_read_only_file_in_a_writable_directory_is_refused(tmp_path: Path) -> None:
    if os.geteuid() == 0:
        pytest.skip("root writes read-only files; the mount tests cover this")
    path = tmp_path / "memory.sqlite"
    MemoryStore(path).close()
    path.chmod(0o444)
    with pytest.raises(MemoryFileError, match="readonly"):
        MemoryStore(path)


def test_an_immutable_file_is_refused_naming_the_file_and_leaving_no_trace(tmp_path: Path):
    """Even root cannot write a file under `chattr +i`: the refusal names the file, not the
    directory (which is writable), and the -wal/-shm its open made are removed."""
    import subprocess

    path = tmp_path / "memory.sqlite"
    MemoryStore(path).close()
    before = sorted(p.name for p in tmp_path.iterdir())
    if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available on this file system")
    try:
        with pytest.raises(MemoryFileError) as err:
            MemoryStore(path)
        message = str(err.value)
        assert "the file memory.sqlite itself cannot be written" in message, message
        assert "is the data directory writable" not in message
        assert sorted(p.name for p in tmp_path.iterdir()) == before
    finally:
        subprocess.run(["chattr", "-i", str(path)], check=True)


# -- an older file is upgraded ----------------------------------------------------------------


def _downgrade_to_v2(path: Path) -> None:
    """Make `path` what a version 2 build wrote: no success/failure counts per class, no
    antigen_id column in the demonstration log."""
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("DROP INDEX antigens_by_id")
    for column in ("success_count", "fail_streak", "matured"):
        db.execute(f"ALTER TABLE classes DROP COLUMN {column}")
    db.execute("ALTER TABLE antigens_seen DROP COLUMN antigen_id")
    db.execute("PRAGMA user_version = 2")
    db.execute("UPDATE meta SET value = '2' WHERE key = 'schema_version'")
    db.close()


def _downgrade_to_v1(path: Path) -> None:
    """Make `path` what a version 1 build wrote: no status columns, no antigen_id column."""
    _downgrade_to_v2(path)
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("DROP INDEX outcomes_by_antigen")
    for column in ("status", "status_reason", "status_at"):
        db.execute(f"ALTER TABLE classes DROP COLUMN {column}")
    db.execute("ALTER TABLE outcomes DROP COLUMN antigen_id")
    db.execute("PRAGMA user_version = 1")
    db.execute("UPDATE meta SET value = '1' WHERE key = 'schema_version'")
    db.close()


def test_a_version_1_file_is_upgraded_in_place_keeping_everything(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    with MemoryStore(path) as store:
        cid = store.new_class(_antigen(0), "cube:0.05")
        store.store_outcome(cid, _repertoire(3), _policy(), {"antigen_id": "a-7", "success": True})
        half = store.new_class(_antigen(1))
        before = store.get_class(cid)
    _downgrade_to_v1(path)
    with MemoryStore(path) as store:
        assert store._db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert store.stats()["schema_version"] == SCHEMA_VERSION
        got = store.get_class(cid)
        np.testing.assert_array_equal(
            got["repertoire"]["antibodies"], before["repertoire"]["antibodies"]
        )
        assert got["outcomes"] == before["outcomes"]
        assert store.stored_outcome("a-7") == {
            "antigen_id": "a-7",
            "stored": True,
            "class_id": cid,
            "success": True,
            "outcome": {"antigen_id": "a-7", "success": True},
        }
        plan = store._db.execute(
            "EXPLAIN QUERY PLAN SELECT class_id FROM outcomes WHERE antigen_id = ?", ("a-7",)
        ).fetchall()
        assert "outcomes_by_antigen" in str(plan)
        assert store.mark_interrupted("r") == [half]


# -- half-way classes -------------------------------------------------------------------------


def test_half_way_classes_are_marked_interrupted_on_reopen_and_cleared_by_an_outcome(
    tmp_path: Path,
) -> None:
    path = tmp_path / "memory.sqlite"
    with MemoryBook.open(path) as book:
        ready = book.observe(_antigen(0)).class_id
        book.store_outcome(ready, _repertoire(3), _policy(), {"antigen_id": "a-0"})
        half = book.observe(_antigen(3)).class_id
        failed = book.observe(_antigen(6)).class_id
        refused = "every live hand refused the trials: mesh 'nosuch.obj' not found"
        book.store_outcome(
            failed, _empty_repertoire(), None, {"antigen_id": "a-6", "trial": {"error": refused}}
        )
        assert {c["id"]: c["status"] for c in book.list_classes()} == {
            ready: "ready",
            half: "pending",
            failed: "failed",
        }
    with MemoryBook.open(path) as book:
        assert book.mark_interrupted(now=100.0) == [half]
        for _ in range(2):
            status, reply = answer(f"class/{half}", {}, book)
            assert status == 200
            assert reply["class"]["status"] == "interrupted"
            assert reply["class"]["status_reason"] == RESTART_REASON
            assert reply["class"]["in_flight"] is False
    with MemoryBook.open(path) as book:  # durable, and not marked twice
        assert book.mark_interrupted() == []
        classes = {c["id"]: c for c in answer("classes", {}, book)[1]["classes"]}
        assert classes[half]["status"] == "interrupted"
        assert classes[half]["status_reason"] == RESTART_REASON
        assert classes[ready]["status"] == "ready" and classes[ready]["status_reason"] is None
        assert classes[failed]["status"] == "failed"
        why = f"its primary response found no grasp: {refused}"
        assert classes[failed]["status_reason"] == why  # the teach's `no grasp:` line, kept
        assert answer(f"class/{failed}", {}, book)[1]["class"]["status_reason"] == why
        assert book.class_status(failed) == ("failed", why)
        assert book.class_status(half) == ("interrupted", RESTART_REASON)
        assert book.class_status("c-999999") is None
        json.dumps(classes)  # plain values
        # resumed on demand: a demonstration recalls it (a miss into it), its outcome arrives
        again = book.observe(_antigen(3))
        assert again.hit and again.class_id == half and not again.ready
        book.store_outcome(half, _repertoire(2, seed=2), _policy(), {"antigen_id": "a-9"})
        summary = {c["id"]: c for c in book.list_classes()}[half]
        assert summary["status"] == "ready" and summary["status_reason"] is None
        assert book.is_ready(half)


def test_mark_stalled_leaves_ready_and_unknown_classes_alone(tmp_path: Path) -> None:
    with MemoryBook.open(tmp_path / "memory.sqlite") as book:
        ready = book.observe(_antigen(0)).class_id
        book.store_outcome(ready, _repertoire(3), _policy(), {"antigen_id": "a-0"})
        half = book.observe(_antigen(3)).class_id
        assert not book.mark_stalled(ready, "x")
        assert not book.mark_stalled("c-999999", "x")
        assert book.mark_stalled(half, "its primary response gave no outcome within 1 s")
        got = book.get_class(half)
        assert got["status"] == "interrupted" and "within 1 s" in got["status_reason"]


# -- the stored query -------------------------------------------------------------------------


def test_the_stored_query(tmp_path: Path) -> None:
    with MemoryBook.open(tmp_path / "memory.sqlite") as book:
        cid = book.observe(_antigen(0)).class_id
        book.store_outcome(cid, _repertoire(3), _policy(), {"antigen_id": "a-1", "success": False})
        assert answer("stored", {"antigen": "a-1"}, book) == (
            200,
            {
                "antigen_id": "a-1",
                "stored": True,
                "class_id": cid,
                "success": False,
                "outcome": {"antigen_id": "a-1", "success": False},
            },
        )
        assert answer("stored", {"antigen": "a-2"}, book)[1]["stored"] is False
        status, reply = answer("stored", {}, book)
        assert status == 400 and "antigen" in reply["error"]
        status, reply = answer("stored", {"antigen": "a-1", "x": "1"}, book)
        assert status == 400 and "unknown parameter 'x'" in reply["error"]
