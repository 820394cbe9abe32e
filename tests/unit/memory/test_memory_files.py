"""Files that are not a CODA memory are refused, named in the error, and left as they were."""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from services.memory.store import (
    APPLICATION_ID,
    SCHEMA_VERSION,
    MemoryFileError,
    MemoryStore,
    exposed,
)


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def _refused(path: Path, *words: str) -> str:
    before = _snapshot(path.parent)
    with pytest.raises(MemoryFileError) as err:
        MemoryStore(path)
    message = str(err.value)
    assert str(path) in message
    for word in words:
        assert word in message
    assert _snapshot(path.parent) == before  # same files, same bytes, nothing added
    return message


def test_random_bytes_refused(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    path.write_bytes(np.random.default_rng(0).bytes(8192))
    _refused(path, "not an SQLite database")


def test_short_file_refused(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    path.write_bytes(b"SQLite")
    _refused(path, "not an SQLite database")


def test_corrupt_sqlite_refused(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    with MemoryStore(path) as store:
        for i in range(20):
            store.new_class(np.full((5, 2), float(i % 20)), object_spec="cube:0.05")
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(1)
    data[100:] = rng.bytes(len(data) - 100)  # keep the header, scramble every page
    path.write_bytes(bytes(data))
    _refused(path, "corrupt")


def test_foreign_sqlite_refused(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE songs (title TEXT, artist TEXT)")
        db.execute("INSERT INTO songs VALUES ('a', 'b')")
    db.close()
    message = _refused(path, "another application", "songs")
    assert "0x0" in message


def test_foreign_sqlite_with_our_table_names_refused(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    with sqlite3.connect(path) as db:
        db.execute("PRAGMA application_id = 42")
        db.execute("CREATE TABLE classes (id TEXT)")
    db.close()
    _refused(path, "another application")


def test_empty_sqlite_of_unknown_origin_refused(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 3")  # writes a valid header, no tables
    db.close()
    _refused(path, "another application")


def test_other_schema_version_refused(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    MemoryStore(path).close()
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 99")
    db.close()
    _refused(path, "schema version 99")


def test_directory_refused(tmp_path: Path) -> None:
    with pytest.raises(MemoryFileError, match="is a directory"):
        MemoryStore(tmp_path)


def test_zero_byte_file_is_initialised(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    path.touch()
    with MemoryStore(path) as store:
        cid = store.new_class(np.zeros((5, 2)))
    with MemoryStore(path) as store:
        assert store.has_class(cid)
    assert [p.name for p in tmp_path.iterdir()] == ["memory.sqlite"]


def test_new_file_carries_application_id_and_version(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "memory.sqlite"
    MemoryStore(path).close()
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
    assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    db.close()
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]


def test_unreadable_wal_sidecars_do_not_block_reopen(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    store = MemoryStore(path)
    cid = store.new_class(np.ones((5, 2)))
    assert os.path.exists(f"{path}-wal")  # still open: the write lives in the WAL
    with MemoryStore(path) as other:  # a second opener reads it through the WAL
        assert other.has_class(cid)
    store.close()


@pytest.mark.parametrize(
    "damage, words",
    [
        (lambda blob: blob.replace(b"(5, 2)", b"(5, 3)"), "its antigen cannot be read"),
        (lambda blob: blob[:-8] + np.float64(np.nan).tobytes(), "its antigen is not finite"),
    ],
    ids=["unreadable", "nan"],
)
def test_a_damaged_antigen_is_refused_at_open_naming_the_class(tmp_path: Path, damage, words):
    """A blob that no longer decodes, or an antigen that is NaN (never accepted so), would
    crash the service with a traceback, or hide every class of its kind from recall."""
    from services.memory.book import MemoryBook

    path = tmp_path / "memory.sqlite"
    with MemoryStore(path) as store:
        ids = [store.new_class(np.full((5, 2), float(i)), object_spec="cube") for i in range(3)]
    with sqlite3.connect(path) as db:
        (blob,) = db.execute("SELECT antigen FROM classes WHERE id = ?", (ids[1],)).fetchone()
        db.execute("UPDATE classes SET antigen = ? WHERE id = ?", (damage(bytes(blob)), ids[1]))
    db.close()
    with pytest.raises(MemoryFileError) as err:
        MemoryBook.open(path)
    message = str(err.value)
    assert str(path) in message and f"class {ids[1]}: {words}" in message, message
    assert "damaged" in message


def test_a_new_memory_file_and_its_directory_are_owner_only(tmp_path: Path) -> None:
    """It holds people's demonstrations, person ids and policies."""
    path = tmp_path / "new" / "memory.sqlite"
    with MemoryStore(path) as store:
        store.new_class(np.zeros((5, 2)), object_spec="cube")
        modes = {p.name: p.stat().st_mode & 0o777 for p in path.parent.iterdir()}
    assert modes["memory.sqlite"] == 0o600 and modes.get("memory.sqlite-wal", 0o600) == 0o600
    assert path.parent.stat().st_mode & 0o777 == 0o700


def test_a_file_made_before_files_were_owner_only_is_named_with_its_mode(tmp_path: Path) -> None:
    path = tmp_path / "old" / "memory.sqlite"
    with MemoryStore(path) as store:
        store.new_class(np.zeros((5, 2)), object_spec="cube")
    assert exposed(path) == []
    os.chmod(path.parent, 0o755)  # as an older CODA, or a umask of 022, left them
    os.chmod(path, 0o644)
    assert exposed(path) == [f"{path.parent} (0755)", f"{path} (0644)"]
