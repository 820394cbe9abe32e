"""Durable memory of classes: antigen, repertoire, Q-table and trial outcomes (appendix line 41).

One SQLite file (WAL journal) under the data directory. Each write method is one transaction and
returns only after the commit is on disk (`synchronous=FULL`), so a class whose write returned
survives `kill -9`, a crash of the OS or a power cut. A file that is not ours (not SQLite, corrupt,
another application's database, another schema version) is refused with `MemoryFileError`
naming the file and is never modified, replaced or overwritten.

Arrays are stored as `np.save` bytes (dtype and shape travel with the data; loaded with
`allow_pickle=False`); every other value is JSON. The store holds no policy about recall,
clustering or forgetting: those rules live in `recall.py`, `clustering.py` and `forgetting.py`.
"""

from __future__ import annotations

import io
import json
import math
import os
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Self

import numpy as np

from shared.ranges import POSTURE_SHAPE, check_posture

FILENAME = "memory.sqlite"
APPLICATION = "coda-memory"
APPLICATION_ID = 0x434F4441  # "CODA" as PRAGMA application_id
SCHEMA_VERSION = 3
SQLITE_MAGIC = b"SQLite format 3\x00"

DEFAULT_MAX_ANTIBODIES = 64
DEFAULT_MAX_OUTCOMES = 100
DEFAULT_MAX_ANTIGENS = 200

REPERTOIRE_ARRAYS = ("antibodies", "affinity", "expected_reward", "trial_success", "trial_damage")

_SCHEMA = """
CREATE TABLE meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE classes (
    id            TEXT PRIMARY KEY,
    seq           INTEGER NOT NULL UNIQUE,
    created       REAL NOT NULL,
    updated       REAL NOT NULL,
    last_used     REAL NOT NULL,
    last_recalled REAL,
    recall_count  INTEGER NOT NULL DEFAULT 0,
    antigen       BLOB NOT NULL,
    object_spec   TEXT,
    person_id     TEXT,
    glove_id      TEXT,
    meta          TEXT NOT NULL DEFAULT '{}',
    best_antibody BLOB,
    best_reward   REAL,
    best_affinity REAL,
    cluster       INTEGER,
    strength      REAL NOT NULL DEFAULT 1.0,
    status        TEXT,
    status_reason TEXT,
    status_at     REAL,
    success_count INTEGER NOT NULL DEFAULT 0,
    fail_streak   INTEGER NOT NULL DEFAULT 0,
    matured       INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE antibodies (
    class_id        TEXT NOT NULL REFERENCES classes(id) ON DELETE CASCADE,
    rank            INTEGER NOT NULL,
    posture         BLOB NOT NULL,
    affinity        REAL,
    expected_reward REAL,
    trial_success   REAL,
    trial_damage    REAL,
    is_best         INTEGER NOT NULL DEFAULT 0,
    PRIMARY KEY (class_id, rank)
);
CREATE TABLE policies (
    class_id TEXT PRIMARY KEY REFERENCES classes(id) ON DELETE CASCADE,
    updated  REAL NOT NULL,
    fields   TEXT NOT NULL
);
CREATE TABLE policy_arrays (
    class_id TEXT NOT NULL REFERENCES classes(id) ON DELETE CASCADE,
    name     TEXT NOT NULL,
    data     BLOB NOT NULL,
    PRIMARY KEY (class_id, name)
);
CREATE TABLE outcomes (
    id       INTEGER PRIMARY KEY AUTOINCREMENT,
    class_id TEXT NOT NULL REFERENCES classes(id) ON DELETE CASCADE,
    at       REAL NOT NULL,
    outcome  TEXT NOT NULL,
    antigen_id TEXT
);
CREATE INDEX outcomes_by_class ON outcomes(class_id, id);
CREATE INDEX outcomes_by_antigen ON outcomes(antigen_id, id);
CREATE TABLE antigens_seen (
    id       INTEGER PRIMARY KEY AUTOINCREMENT,
    class_id TEXT NOT NULL REFERENCES classes(id) ON DELETE CASCADE,
    at       REAL NOT NULL,
    antigen  BLOB NOT NULL,
    affinity REAL,
    response TEXT NOT NULL,
    meta     TEXT NOT NULL DEFAULT '{}',
    antigen_id TEXT
);
CREATE INDEX antigens_by_class ON antigens_seen(class_id, id);
CREATE INDEX antigens_by_id ON antigens_seen(antigen_id, id);
"""

_TABLES = (
    "meta",
    "classes",
    "antibodies",
    "policies",
    "policy_arrays",
    "outcomes",
    "antigens_seen",
)

_SUMMARY_COLUMNS = (
    "id, created, updated, last_used, last_recalled, recall_count, object_spec, person_id, "
    "glove_id, best_reward, best_affinity, cluster, strength, status, status_reason, "
    "success_count, fail_streak, matured"
)
_N_SUMMARY = 18  # columns in _SUMMARY_COLUMNS; extra selected columns follow them

INTERRUPTED = "interrupted"
FAILING = "failing"
MATURATION = "maturation"  # antigens_seen.response of a maturation's own antigen id


def _v1_to_v2(db: sqlite3.Connection) -> None:
    """v2: a class's durable status (interrupted, with why) and each outcome's antigen id,
    indexed, so `memory/stored?antigen=` is one index lookup."""
    for column in ("status TEXT", "status_reason TEXT", "status_at REAL"):
        db.execute(f"ALTER TABLE classes ADD COLUMN {column}")
    db.execute("ALTER TABLE outcomes ADD COLUMN antigen_id TEXT")
    db.execute("UPDATE outcomes SET antigen_id = json_extract(outcome, '$.antigen_id')")
    db.execute("CREATE INDEX outcomes_by_antigen ON outcomes(antigen_id, id)")


def _v2_to_v3(db: sqlite3.Connection) -> None:
    """v3: memory that learns from use. Per class its successful responses, its failures in a
    row and how often it matured; per logged demonstration its antigen id, indexed, so an
    outcome is kept only for an antigen memory recorded into that class (forged ones are
    refused, durably across restarts)."""
    for column in (
        "success_count INTEGER NOT NULL DEFAULT 0",
        "fail_streak INTEGER NOT NULL DEFAULT 0",
        "matured INTEGER NOT NULL DEFAULT 0",
    ):
        db.execute(f"ALTER TABLE classes ADD COLUMN {column}")
    db.execute("ALTER TABLE antigens_seen ADD COLUMN antigen_id TEXT")
    db.execute("UPDATE antigens_seen SET antigen_id = json_extract(meta, '$.antigen_id')")
    db.execute("CREATE INDEX antigens_by_id ON antigens_seen(antigen_id, id)")
    db.execute(
        "UPDATE classes SET success_count = (SELECT count(*) FROM outcomes o WHERE"
        " o.class_id = classes.id AND json_extract(o.outcome, '$.success') = 1)"
    )


# version -> the step that brings a file of that version to the next; each runs in the one
# transaction that also bumps the version, so a file is at one version or the next, never between
_MIGRATIONS = {1: _v1_to_v2, 2: _v2_to_v3}


class MemoryFileError(RuntimeError):
    """The memory file cannot be used as it is; the message names the file and the fault."""


class UnknownClassError(KeyError):
    """A class id that is not (or no longer) in memory."""


def encode_array(array: np.ndarray) -> bytes:
    """np.save bytes: self-describing (dtype, shape) and safe to load without pickle."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def decode_array(blob: bytes) -> np.ndarray:
    return np.load(io.BytesIO(blob), allow_pickle=False)


def decode_arrays(blobs: list[bytes], shape: tuple[int, ...]) -> np.ndarray:
    """Many np.save blobs of one shape as one (n, *shape) float64 array. Blobs whose header is
    the first one's (the usual case: every posture is written the same way) are read straight
    from their data bytes, one np.frombuffer for all (np.load costs about 50 us a blob, so
    100,000 classes took seconds to read); any other blob is loaded on its own."""
    out = np.empty((len(blobs), *shape), dtype=np.float64)
    if not blobs:
        return out
    first = io.BytesIO(blobs[0])
    version = np.lib.format.read_magic(first)
    read_header = (
        np.lib.format.read_array_header_1_0
        if version == (1, 0)
        else np.lib.format.read_array_header_2_0
    )
    header_shape, fortran, dtype = read_header(first)
    offset = first.tell()
    head = blobs[0][:offset]
    fast = header_shape == shape and not fortran and dtype == np.dtype("<f8")
    same = [fast and b[:offset] == head and len(b) == offset + 8 * out[0].size for b in blobs]
    if all(same):
        joined = b"".join(memoryview(b)[offset:] for b in blobs)
        return np.frombuffer(joined, dtype="<f8").reshape(out.shape).astype(np.float64)
    for i, blob in enumerate(blobs):
        out[i] = decode_array(blob).reshape(shape)
    return out


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def dumps(value: Any) -> str:
    try:
        return json.dumps(value, default=_json_default, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cannot store value as JSON: {exc}") from None


def _real(value: Any) -> float | None:
    """SQLite stores NaN as NULL; keep that explicit so it round-trips as NaN."""
    value = float(value)
    return None if math.isnan(value) else value


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _now(now: float | None) -> float:
    return time.time() if now is None else float(now)


class MemoryStore:
    """Classes in one SQLite file; every write method is one atomic, durable transaction.

    Caps implement the chapter's contraction (Table 2): at most `max_antibodies` repertoire
    antibodies per class (the best by trial success, then lack of damage, then expected
    reward), and only the newest `max_outcomes` outcomes and `max_antigens` demonstrations.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        max_antibodies: int = DEFAULT_MAX_ANTIBODIES,
        max_outcomes: int = DEFAULT_MAX_OUTCOMES,
        max_antigens: int = DEFAULT_MAX_ANTIGENS,
        check: bool = True,
    ) -> None:
        for name, cap in (
            ("max_antibodies", max_antibodies),
            ("max_outcomes", max_outcomes),
            ("max_antigens", max_antigens),
        ):
            if int(cap) < 1:
                raise ValueError(f"{name} must be at least 1, got {cap}")
        self.path = Path(path)
        self.max_antibodies = int(max_antibodies)
        self.max_outcomes = int(max_outcomes)
        self.max_antigens = int(max_antigens)
        self._lock = threading.RLock()
        sidecars = _sidecars(self.path)  # before the read-only look, which can make them too
        if _inspect(self.path, check=check) == "missing":
            _create(self.path)
            _inspect(self.path, check=False)
        try:
            self._db = sqlite3.connect(
                self.path, isolation_level=None, check_same_thread=False, timeout=10.0
            )
        except sqlite3.Error as exc:
            raise MemoryFileError(f"memory file {self.path}: cannot open: {exc}") from None
        try:
            self._db.execute("PRAGMA busy_timeout = 10000")
            self.journal_mode = self._db.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            self._db.execute("PRAGMA synchronous = FULL")
            self._db.execute("PRAGMA foreign_keys = ON")
            _check_ours(self._db, self.path)
            self._migrate()
            self._probe_writable()
        except sqlite3.Error as exc:
            self._db.close()
            _remove_new_sidecars(sidecars)
            raise MemoryFileError(
                f"memory file {self.path}: cannot open: {_why(exc, self.path)}"
            ) from None
        except BaseException:
            self._db.close()
            _remove_new_sidecars(sidecars)
            raise

    def _migrate(self) -> None:
        """Bring an older file of ours to SCHEMA_VERSION, one transaction per step."""
        version = self._db.execute("PRAGMA user_version").fetchone()[0]
        while version < SCHEMA_VERSION:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                _MIGRATIONS[version](self._db)
                version += 1
                self._db.execute(f"PRAGMA user_version = {version}")
                self._db.execute(
                    "UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(version),)
                )
                self._db.execute("COMMIT")
            except BaseException:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise

    def _probe_writable(self) -> None:
        """Take the write lock and write one row, then roll back: a read-only file, directory
        or mount fails here, at startup, not on the first demonstration."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            self._db.execute("UPDATE meta SET value = value WHERE key = 'application'")
        finally:
            self._db.execute("ROLLBACK")

    @classmethod
    def in_dir(cls, data_dir: str | Path, **kwargs: Any) -> MemoryStore:
        """The store at `DATA_DIR/memory.sqlite`."""
        return cls(Path(data_dir) / FILENAME, **kwargs)

    # -- lifecycle -----------------------------------------------------------------------------

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """BEGIN IMMEDIATE ... COMMIT: the write lock is taken up front, so the transaction
        never fails half-way on a lock; any error rolls everything back."""
        with self._lock:
            if self._db is None:
                raise MemoryFileError(f"memory file {self.path}: store is closed")
            if self._db.in_transaction:  # a rollback that failed last time: finish it now
                self._rollback()
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
                self._db.execute("COMMIT")
            except BaseException:
                self._rollback()  # also when COMMIT itself failed (disk full)
                raise

    def _rollback(self) -> None:
        """Undo the open transaction; a rollback that fails too must not hide the first error
        (SQLite rolls back on its own after a full disk or I/O error)."""
        try:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
        except sqlite3.Error:
            pass

    def _read(self, sql: str, args: tuple = ()) -> list[tuple]:
        with self._lock:
            if self._db is None:
                raise MemoryFileError(f"memory file {self.path}: store is closed")
            return self._db.execute(sql, args).fetchall()

    # -- writes --------------------------------------------------------------------------------

    def new_class(
        self,
        antigen: np.ndarray,
        object_spec: str | None = None,
        meta: Mapping[str, Any] | None = None,
        now: float | None = None,
        *,
        strength: float = 1.0,
    ) -> str:
        """Create a class for a new antigen (appendix lines 12-13); returns its id `c-NNNNNN`.

        Ids come from a counter in the metadata table, so they are never reused after a class
        is forgotten. `meta` may carry `person`/`person_id` and `glove`/`glove_id`.
        """
        antigen = check_posture(antigen, "antigen")
        meta = dict(meta or {})
        person = meta.get("person_id", meta.get("person"))
        glove = meta.get("glove_id", meta.get("glove"))
        at = _now(now)
        meta_json = dumps(meta)
        blob = encode_array(antigen)
        with self._tx() as db:
            seq = int(db.execute("SELECT value FROM meta WHERE key = 'next_class'").fetchone()[0])
            class_id = f"c-{seq:06d}"
            db.execute("UPDATE meta SET value = ? WHERE key = 'next_class'", (str(seq + 1),))
            db.execute(
                "INSERT INTO classes (id, seq, created, updated, last_used, antigen, object_spec,"
                " person_id, glove_id, meta, strength) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                (
                    class_id,
                    seq,
                    at,
                    at,
                    at,
                    blob,
                    None if object_spec is None else str(object_spec),
                    None if person is None else str(person),
                    None if glove is None else str(glove),
                    meta_json,
                    float(strength),
                ),
            )
            self._log_antigen(db, class_id, at, blob, 0.0, "primary", meta_json)
        return class_id

    def add_classes(
        self,
        antigens: np.ndarray,
        object_specs: list[str | None] | None = None,
        now: float | None = None,
    ) -> list[str]:
        """Many new classes in one transaction (imports, benchmarks): as `new_class` each, with
        no meta; returns their ids."""
        antigens = np.asarray(antigens, dtype=np.float64).reshape((-1, *POSTURE_SHAPE))
        specs = list(object_specs) if object_specs is not None else [None] * len(antigens)
        if len(specs) != len(antigens):
            raise ValueError(f"{len(antigens)} antigens but {len(specs)} object specs")
        blobs = [encode_array(check_posture(a, "antigen")) for a in antigens]
        at = _now(now)
        with self._tx() as db:
            seq = int(db.execute("SELECT value FROM meta WHERE key = 'next_class'").fetchone()[0])
            ids = [f"c-{seq + i:06d}" for i in range(len(blobs))]
            db.execute(
                "UPDATE meta SET value = ? WHERE key = 'next_class'", (str(seq + len(blobs)),)
            )
            db.executemany(
                "INSERT INTO classes (id, seq, created, updated, last_used, antigen, object_spec,"
                " meta) VALUES (?,?,?,?,?,?,?,'{}')",
                [
                    (cid, seq + i, at, at, at, blob, None if spec is None else str(spec))
                    for i, (cid, blob, spec) in enumerate(zip(ids, blobs, specs))
                ],
            )
            db.executemany(
                "INSERT INTO antigens_seen (class_id, at, antigen, affinity, response, meta)"
                " VALUES (?,?,?,0.0,'primary','{}')",
                [(cid, at, blob) for cid, blob in zip(ids, blobs)],
            )
        return ids

    def record_recall(
        self,
        class_id: str,
        now: float | None = None,
        *,
        antigen: np.ndarray | None = None,
        affinity: float | None = None,
        meta: Mapping[str, Any] | None = None,
        strength: float | None = None,
    ) -> None:
        """A secondary response (appendix lines 6-10): count it, refresh the class's last use,
        and log the demonstration that triggered it, all in one transaction."""
        at = _now(now)
        blob = None if antigen is None else encode_array(check_posture(antigen, "antigen"))
        with self._tx() as db:
            cur = db.execute(
                "UPDATE classes SET recall_count = recall_count + 1, last_recalled = ?,"
                " last_used = max(last_used, ?), strength = coalesce(?, strength) WHERE id = ?",
                (at, at, strength, class_id),
            )
            if cur.rowcount == 0:
                raise UnknownClassError(class_id)
            if blob is not None:
                self._log_antigen(
                    db,
                    class_id,
                    at,
                    blob,
                    None if affinity is None else float(affinity),
                    "secondary",
                    dumps(dict(meta or {})),
                )

    def _log_antigen(
        self,
        db: sqlite3.Connection,
        class_id: str,
        at: float,
        blob: bytes,
        affinity: float | None,
        response: str,
        meta_json: str,
    ) -> None:
        antigen_id = json.loads(meta_json).get("antigen_id")
        db.execute(
            "INSERT INTO antigens_seen (class_id, at, antigen, affinity, response, meta,"
            " antigen_id) VALUES (?,?,?,?,?,?,?)",
            (
                class_id,
                at,
                blob,
                affinity,
                response,
                meta_json,
                None if antigen_id is None else str(antigen_id),
            ),
        )
        db.execute(
            "DELETE FROM antigens_seen WHERE class_id = ? AND id NOT IN (SELECT id FROM"
            " antigens_seen WHERE class_id = ? ORDER BY id DESC LIMIT ?)",
            (class_id, class_id, self.max_antigens),
        )

    def store_outcome(
        self,
        class_id: str,
        repertoire: Mapping[str, Any] | None,
        policy: Mapping[str, Any] | None,
        outcome: Mapping[str, Any],
        now: float | None = None,
        *,
        result: str | None = None,
        fail_limit: int | None = None,
        matured: bool = False,
    ) -> dict[str, int]:
        """Store repertoire, best antibody-reward pair, Q-table and outcome (appendix line 41).

        The repertoire replaces the previous one, capped to `max_antibodies` (contraction);
        the best antibody is always kept and stored first, so it comes back as `best_index`
        0. An empty or None repertoire (e.g. the outcome of a secondary response) and
        `policy=None` leave what is stored as it is. The outcome is appended, with its
        `antigen_id` in a column of its own (the `stored` query), and any `interrupted` mark
        on the class is cleared: its primary response has an answer now.
        `result` tallies the response in the same transaction: "success" counts one more
        success, ends the class's run of failures and clears a `failing` mark; "failure" adds
        one to the run, and a run of `fail_limit` marks the class `failing` (it is not recalled
        until re-taught). `matured` counts one more maturation that improved the class.
        Returns how many antibodies were kept and dropped.
        """
        if result not in (None, "success", "failure"):
            raise ValueError(f"result must be None, 'success' or 'failure', got {result!r}")
        rep = _validate_repertoire(repertoire) if repertoire else None
        policy_rows = None if policy is None else _split_policy(policy)
        outcome_json = dumps(dict(outcome))
        at = _now(now)
        with self._tx() as db:
            if not db.execute("SELECT 1 FROM classes WHERE id = ?", (class_id,)).fetchone():
                raise UnknownClassError(class_id)
            if rep is None:
                kept = {"kept": 0, "dropped": 0}
                db.execute(
                    "UPDATE classes SET updated = ?, last_used = max(last_used, ?) WHERE id = ?",
                    (at, at, class_id),
                )
            else:
                kept = self._replace_repertoire(db, class_id, rep, at)
            if policy_rows is not None:
                fields_json, arrays = policy_rows
                db.execute("DELETE FROM policy_arrays WHERE class_id = ?", (class_id,))
                db.execute(
                    "INSERT OR REPLACE INTO policies (class_id, updated, fields) VALUES (?,?,?)",
                    (class_id, at, fields_json),
                )
                db.executemany(
                    "INSERT INTO policy_arrays (class_id, name, data) VALUES (?,?,?)",
                    [(class_id, name, blob) for name, blob in arrays],
                )
            antigen_id = outcome.get("antigen_id")
            db.execute(
                "INSERT INTO outcomes (class_id, at, outcome, antigen_id) VALUES (?,?,?,?)",
                (class_id, at, outcome_json, None if antigen_id is None else str(antigen_id)),
            )
            db.execute(
                "UPDATE classes SET status = NULL, status_reason = NULL, status_at = NULL"
                " WHERE id = ? AND status = ?",
                (class_id, INTERRUPTED),
            )
            if matured:
                db.execute("UPDATE classes SET matured = matured + 1 WHERE id = ?", (class_id,))
            if result == "success":
                db.execute(
                    "UPDATE classes SET success_count = success_count + 1, fail_streak = 0,"
                    " status = CASE WHEN status = ? THEN NULL ELSE status END,"
                    " status_reason = CASE WHEN status = ? THEN NULL ELSE status_reason END"
                    " WHERE id = ?",
                    (FAILING, FAILING, class_id),
                )
            elif result == "failure":
                db.execute(
                    "UPDATE classes SET fail_streak = fail_streak + 1 WHERE id = ?", (class_id,)
                )
                streak = db.execute(
                    "SELECT fail_streak FROM classes WHERE id = ?", (class_id,)
                ).fetchone()[0]
                if fail_limit is not None and streak >= fail_limit:
                    db.execute(
                        "UPDATE classes SET status = ?, status_reason = ?, status_at = ?"
                        " WHERE id = ? AND status IS NULL",
                        (
                            FAILING,
                            f"{streak} responses in a row failed; not recalled until re-taught",
                            at,
                            class_id,
                        ),
                    )
            db.execute(
                "DELETE FROM outcomes WHERE class_id = ? AND id NOT IN (SELECT id FROM outcomes"
                " WHERE class_id = ? ORDER BY id DESC LIMIT ?)",
                (class_id, class_id, self.max_outcomes),
            )
        return kept

    def _replace_repertoire(
        self, db: sqlite3.Connection, class_id: str, rep: dict[str, Any], at: float
    ) -> dict[str, int]:
        order = _rank(rep, self.max_antibodies)
        best = rep["best_index"]
        db.execute("DELETE FROM antibodies WHERE class_id = ?", (class_id,))
        db.executemany(
            "INSERT INTO antibodies (class_id, rank, posture, affinity, expected_reward,"
            " trial_success, trial_damage, is_best) VALUES (?,?,?,?,?,?,?,?)",
            [
                (
                    class_id,
                    rank,
                    encode_array(rep["antibodies"][i]),
                    _real(rep["affinity"][i]),
                    _real(rep["expected_reward"][i]),
                    _real(rep["trial_success"][i]),
                    _real(rep["trial_damage"][i]),
                    int(i == best),
                )
                for rank, i in enumerate(order)
            ],
        )
        if best is None:
            best_blob, best_affinity = None, None
        else:
            best_blob = encode_array(rep["antibodies"][best])
            best_affinity = _real(rep["affinity"][best])
        db.execute(
            "UPDATE classes SET best_antibody = ?, best_reward = ?, best_affinity = ?,"
            " updated = ?, last_used = max(last_used, ?) WHERE id = ?",
            (best_blob, rep["best_reward"], best_affinity, at, at, class_id),
        )
        return {"kept": len(order), "dropped": len(rep["antibodies"]) - len(order)}

    def mark_interrupted(self, reason: str, now: float | None = None) -> list[str]:
        """Mark every class left half-way (no outcome, no repertoire, no best pair: its
        primary response never stored an answer) as interrupted, with `reason`, in one
        transaction; returns the ids newly marked. Classes already marked keep their reason."""
        at = _now(now)
        with self._tx() as db:
            ids = [
                r[0]
                for r in db.execute(
                    "SELECT id FROM classes c WHERE status IS NULL AND best_reward IS NULL"
                    " AND NOT EXISTS (SELECT 1 FROM antibodies a WHERE a.class_id = c.id)"
                    " AND NOT EXISTS (SELECT 1 FROM outcomes o WHERE o.class_id = c.id)"
                    " ORDER BY seq"
                )
            ]
            db.executemany(
                "UPDATE classes SET status = ?, status_reason = ?, status_at = ? WHERE id = ?",
                [(INTERRUPTED, str(reason), at, cid) for cid in ids],
            )
        return ids

    def set_status(
        self, class_id: str, status: str | None, reason: str | None = None, now: float | None = None
    ) -> None:
        """Set (or with None clear) one class's durable status and its reason."""
        at = _now(now)
        with self._tx() as db:
            cur = db.execute(
                "UPDATE classes SET status = ?, status_reason = ?, status_at = ? WHERE id = ?",
                (
                    status,
                    None if status is None else reason,
                    None if status is None else at,
                    class_id,
                ),
            )
            if cur.rowcount == 0:
                raise UnknownClassError(class_id)

    def set_clusters(self, labels: Mapping[str, int], info: Mapping[str, Any]) -> None:
        """Cluster labels per class plus the run's summary (appendix line 43), atomically."""
        info_json = dumps(dict(info))
        with self._tx() as db:
            db.execute("UPDATE classes SET cluster = NULL")
            db.executemany(
                "UPDATE classes SET cluster = ? WHERE id = ?",
                [(int(label), cid) for cid, label in labels.items()],
            )
            db.execute(
                "INSERT OR REPLACE INTO meta (key, value) VALUES ('clusters', ?)", (info_json,)
            )

    def delete_class(self, class_id: str) -> bool:
        """Remove a class and everything stored for it; False if it was not there."""
        return bool(self.delete_classes([class_id]))

    def delete_classes(
        self, class_ids: list[str], strengths: Mapping[str, float] | None = None
    ) -> list[str]:
        """Remove several classes and set the others' strength, in one transaction (the
        forgetting step); returns the ids that were present."""
        removed = []
        with self._tx() as db:
            for cid in class_ids:
                for table in (
                    "antibodies",
                    "policy_arrays",
                    "policies",
                    "outcomes",
                    "antigens_seen",
                ):
                    db.execute(f"DELETE FROM {table} WHERE class_id = ?", (cid,))
                if db.execute("DELETE FROM classes WHERE id = ?", (cid,)).rowcount:
                    removed.append(cid)
            db.executemany(
                "UPDATE classes SET strength = ? WHERE id = ?",
                [(float(v), cid) for cid, v in (strengths or {}).items()],
            )
        return removed

    # -- reads ---------------------------------------------------------------------------------

    def has_class(self, class_id: str) -> bool:
        return bool(self._read("SELECT 1 FROM classes WHERE id = ?", (class_id,)))

    def seen_antigen(self, antigen_id: str) -> dict[str, Any] | None:
        """Which class memory recorded a demonstration (or a maturation) into, durably: the
        newest `antigens_seen` row of that antigen id, with its antigen, response and meta;
        None when memory never recorded it (or the row was trimmed past `max_antigens`)."""
        rows = self._read(
            "SELECT class_id, at, antigen, response, meta FROM antigens_seen"
            " WHERE antigen_id = ? ORDER BY id DESC LIMIT 1",
            (str(antigen_id),),
        )
        if not rows:
            return None
        class_id, at, blob, response, meta = rows[0]
        return {
            "antigen_id": str(antigen_id),
            "class_id": class_id,
            "at": at,
            "antigen": decode_array(blob),
            "response": response,
            "meta": json.loads(meta),
        }

    def record_maturation(
        self,
        class_id: str,
        antigen_id: str,
        antigen: np.ndarray,
        meta: Mapping[str, Any] | None = None,
        now: float | None = None,
    ) -> None:
        """Log the antigen id a maturation of the class runs under (response `maturation`), so
        its outcome is known as the class's own, also after a restart."""
        blob = encode_array(check_posture(antigen, "antigen"))
        meta_json = dumps(dict(meta or {}, antigen_id=str(antigen_id)))
        at = _now(now)
        with self._tx() as db:
            if not db.execute("SELECT 1 FROM classes WHERE id = ?", (class_id,)).fetchone():
                raise UnknownClassError(class_id)
            self._log_antigen(db, class_id, at, blob, None, MATURATION, meta_json)

    def recall_view(self, class_id: str) -> dict[str, Any] | None:
        """What a recall hit carries, without the logs get_class reads: best pair, object,
        policy, status and the repertoire's size and trial success rate."""
        rows = self._read(
            "SELECT best_antibody, best_reward, object_spec, recall_count, status,"
            " success_count, fail_streak, matured,"
            " (SELECT count(*) FROM antibodies a WHERE a.class_id = c.id),"
            " (SELECT count(*) FROM antibodies a WHERE a.class_id = c.id"
            "   AND a.trial_success = 1 AND coalesce(a.trial_damage, 0) != 1)"
            " FROM classes c WHERE id = ?",
            (class_id,),
        )
        if not rows:
            return None
        best, reward, spec, recalls, status, successes, streak, matured, size, ok = rows[0]
        return {
            "id": class_id,
            "best_antibody": None if best is None else decode_array(best),
            "best_reward": reward,
            "object_spec": spec,
            "recall_count": int(recalls),
            "status": status,
            "success_count": int(successes),
            "fail_streak": int(streak),
            "matured": int(matured),
            "repertoire_size": int(size),
            "repertoire_success_rate": ok / size if size else 0.0,
            "policy": self._policy(class_id),
        }

    def n_antibodies(self, class_id: str) -> int:
        return int(
            self._read("SELECT count(*) FROM antibodies WHERE class_id = ?", (class_id,))[0][0]
        )

    def repertoire_antibodies(self, class_id: str) -> np.ndarray:
        """The class's stored repertoire postures (M, 5, 2), best first: a maturation's seeds."""
        rows = self._read(
            "SELECT posture FROM antibodies WHERE class_id = ? ORDER BY rank", (class_id,)
        )
        return np.array([decode_array(r[0]) for r in rows], dtype=np.float64).reshape(
            (len(rows), *POSTURE_SHAPE)
        )

    def class_index(self) -> tuple[list[str], np.ndarray, list[str | None]]:
        """Every class id (creation order), antigen (K, 5, 2) and object spec: the recall index."""
        rows = self._read("SELECT id, antigen, object_spec FROM classes ORDER BY seq")
        ids = [r[0] for r in rows]
        try:
            antigens = decode_arrays([r[1] for r in rows], POSTURE_SHAPE)
        except (ValueError, EOFError, TypeError):
            antigens = None
        bad = None
        if antigens is None:  # name the first class whose antigen cannot be read
            for class_id, blob, _ in rows:
                try:
                    decode_array(blob).reshape(POSTURE_SHAPE)
                except (ValueError, EOFError, TypeError) as exc:
                    bad = (class_id, f"its antigen cannot be read ({exc})")
                    break
            bad = bad or ("?", "an antigen cannot be read")
        else:
            finite = np.isfinite(antigens).all(axis=(1, 2))
            if not finite.all():  # never accepted so: written by something else, or damaged
                bad = (ids[int(np.argmin(finite))], "its antigen is not finite")
        if bad is not None:
            raise MemoryFileError(
                f"memory file {self.path}: class {bad[0]}: {bad[1]}; the file is damaged "
                "(keep a copy; `sqlite3 FILE .recover` may save the rest)"
            )
        return ids, antigens, [r[2] for r in rows]

    def get_summary(self, class_id: str) -> dict[str, Any] | None:
        rows = self._read(f"SELECT {_SUMMARY_COLUMNS} FROM classes WHERE id = ?", (class_id,))
        return _summary(rows[0]) if rows else None

    def stored_outcome(self, antigen_id: str) -> dict[str, Any]:
        """Whether an outcome of `antigen_id` is stored, and (the newest, if several) which
        class holds it and the outcome itself: one lookup on the `outcomes_by_antigen` index."""
        rows = self._read(
            "SELECT class_id, outcome FROM outcomes WHERE antigen_id = ? ORDER BY id DESC LIMIT 1",
            (str(antigen_id),),
        )
        if not rows:
            return {"antigen_id": antigen_id, "stored": False, "class_id": None, "success": None}
        class_id, text = rows[0]
        outcome = json.loads(text)
        success = outcome.get("success")
        return {
            "antigen_id": antigen_id,
            "stored": True,
            "class_id": class_id,
            "success": None if success is None else bool(success),
            "outcome": outcome,
        }

    def class_antigens(self) -> tuple[list[str], np.ndarray]:
        """All class ids (creation order) and their antigens (K, 5, 2): the recall index."""
        rows = self._read("SELECT id, antigen FROM classes ORDER BY seq")
        ids = [r[0] for r in rows]
        antigens = np.array([decode_array(r[1]) for r in rows], dtype=np.float64)
        return ids, antigens.reshape((len(ids), *POSTURE_SHAPE))

    def class_postures(self, source: str = "best") -> tuple[list[str], np.ndarray]:
        """Per class its best antibody (falling back to the antigen while it has none), or its
        antigen when `source='antigen'`: what the self-organised memory clusters."""
        if source not in ("best", "antigen"):
            raise ValueError(f"posture source must be 'best' or 'antigen', got {source!r}")
        column = "coalesce(best_antibody, antigen)" if source == "best" else "antigen"
        rows = self._read(f"SELECT id, {column} FROM classes ORDER BY seq")
        return [r[0] for r in rows], decode_arrays([r[1] for r in rows], POSTURE_SHAPE)

    def usage(self) -> list[dict[str, Any]]:
        """What the forgetting rule needs per class: id, last use, recall count, strength."""
        rows = self._read(
            "SELECT id, last_used, recall_count, strength, created, success_count FROM classes"
            " ORDER BY seq"
        )
        return [
            {
                "id": r[0],
                "last_used": r[1],
                "recall_count": r[2],
                "strength": r[3],
                "created": r[4],
                "success_count": r[5],
            }
            for r in rows
        ]

    def list_classes(self) -> list[dict[str, Any]]:
        """Summaries without arrays, one dict per class in creation order."""
        rows = self._read(
            f"SELECT {_SUMMARY_COLUMNS},"
            " (SELECT count(*) FROM antibodies a WHERE a.class_id = c.id),"
            " (SELECT count(*) FROM outcomes o WHERE o.class_id = c.id),"
            " EXISTS (SELECT 1 FROM policies p WHERE p.class_id = c.id),"
            f" {_LAST_OUTCOME_IF_UNANSWERED}"
            " FROM classes c ORDER BY seq"
        )
        out = []
        n = _N_SUMMARY
        for r in rows:
            summary = _summary(r)
            summary.update(repertoire_size=r[n], n_outcomes=r[n + 1], has_policy=bool(r[n + 2]))
            _set_status(summary, r[n], r[n + 1], r[n + 3])
            out.append(summary)
        return out

    def class_status(self, class_id: str) -> tuple[str, str | None] | None:
        """(status, status_reason) as `list_classes` gives them; None if unknown."""
        rows = self._read(
            f"SELECT {_SUMMARY_COLUMNS},"
            " (SELECT count(*) FROM antibodies a WHERE a.class_id = c.id),"
            " (SELECT count(*) FROM outcomes o WHERE o.class_id = c.id),"
            f" {_LAST_OUTCOME_IF_UNANSWERED}"
            " FROM classes c WHERE id = ?",
            (class_id,),
        )
        if not rows:
            return None
        r, n = rows[0], _N_SUMMARY
        summary = _set_status(_summary(r), r[n], r[n + 1], r[n + 2])
        return summary["status"], summary["status_reason"]

    def get_class(self, class_id: str) -> dict[str, Any] | None:
        """Everything stored for a class, arrays back as numpy; None if unknown."""
        with self._lock:
            rows = self._read(
                f"SELECT {_SUMMARY_COLUMNS}, antigen, best_antibody, meta FROM classes"
                " WHERE id = ?",
                (class_id,),
            )
            if not rows:
                return None
            r = rows[0]
            n = _N_SUMMARY
            out = _summary(r)
            out["antigen"] = decode_array(r[n])
            out["best_antibody"] = None if r[n + 1] is None else decode_array(r[n + 1])
            out["meta"] = json.loads(r[n + 2])
            out["repertoire"] = self._repertoire(class_id, out["best_reward"])
            out["policy"] = self._policy(class_id)
            out["outcomes"] = [
                {"at": at, "outcome": json.loads(text)}
                for at, text in self._read(
                    "SELECT at, outcome FROM outcomes WHERE class_id = ? ORDER BY id", (class_id,)
                )
            ]
            seen = self._read(
                "SELECT at, antigen, affinity, response, meta FROM antigens_seen"
                " WHERE class_id = ? ORDER BY id",
                (class_id,),
            )
            rep = out["repertoire"]
            last = json.dumps(out["outcomes"][-1]["outcome"]) if out["outcomes"] else None
            _set_status(
                out, 0 if rep is None else len(rep["antibodies"]), len(out["outcomes"]), last
            )
        out["antigens_seen"] = [
            {
                "at": at,
                "antigen": decode_array(blob),
                "affinity": _nan(aff),
                "response": resp,
                "meta": json.loads(meta),
            }
            for at, blob, aff, resp, meta in seen
        ]
        return out

    def _repertoire(self, class_id: str, best_reward: float | None) -> dict[str, Any] | None:
        rows = self._read(
            "SELECT posture, affinity, expected_reward, trial_success, trial_damage, is_best"
            " FROM antibodies WHERE class_id = ? ORDER BY rank",
            (class_id,),
        )
        if not rows and best_reward is None:
            return None
        best = [i for i, r in enumerate(rows) if r[5]]
        return {
            "antibodies": np.array([decode_array(r[0]) for r in rows], dtype=np.float64).reshape(
                (len(rows), *POSTURE_SHAPE)
            ),
            "affinity": np.array([_nan(r[1]) for r in rows], dtype=np.float64),
            "expected_reward": np.array([_nan(r[2]) for r in rows], dtype=np.float64),
            "trial_success": np.array([_nan(r[3]) for r in rows], dtype=np.float64),
            "trial_damage": np.array([_nan(r[4]) for r in rows], dtype=np.float64),
            "best_index": best[0] if best else None,
            "best_reward": _nan(best_reward),
        }

    def _policy(self, class_id: str) -> dict[str, Any] | None:
        rows = self._read("SELECT fields FROM policies WHERE class_id = ?", (class_id,))
        if not rows:
            return None
        policy = json.loads(rows[0][0])
        for name, blob in self._read(
            "SELECT name, data FROM policy_arrays WHERE class_id = ? ORDER BY name", (class_id,)
        ):
            policy[name] = decode_array(blob)
        return policy

    def cluster_info(self) -> dict[str, Any] | None:
        rows = self._read("SELECT value FROM meta WHERE key = 'clusters'")
        return json.loads(rows[0][0]) if rows else None

    def stats(self) -> dict[str, Any]:
        def count(table: str) -> int:
            return int(self._read(f"SELECT count(*) FROM {table}")[0][0])

        recalls = self._read("SELECT coalesce(sum(recall_count), 0) FROM classes")[0][0]
        size = sum(p.stat().st_size for p in (self.path, Path(f"{self.path}-wal")) if p.exists())
        return {
            "path": str(self.path),
            "schema_version": SCHEMA_VERSION,
            "journal_mode": self.journal_mode,
            "synchronous": "FULL",
            "n_classes": count("classes"),
            "n_antibodies": count("antibodies"),
            "n_policies": count("policies"),
            "n_outcomes": count("outcomes"),
            "n_antigens_seen": count("antigens_seen"),
            "n_recalls": int(recalls),
            "file_bytes": size,
            "max_antibodies": self.max_antibodies,
        }


def _summary(r: tuple) -> dict[str, Any]:
    return {
        "id": r[0],
        "created": r[1],
        "updated": r[2],
        "last_used": r[3],
        "last_recalled": r[4],
        "recall_count": r[5],
        "object_spec": r[6],
        "person_id": r[7],
        "glove_id": r[8],
        "best_reward": r[9],
        "best_affinity": r[10],
        "cluster": r[11],
        "strength": r[12],
        "status": r[13],
        "status_reason": r[14],
        "success_count": r[15],
        "fail_streak": r[16],
        "matured": r[17],
    }


def _status(summary: dict[str, Any], n_antibodies: int, n_outcomes: int) -> str:
    """ready (a stored best pair or repertoire), interrupted (marked: its primary response
    never stored an answer), failed (outcomes but nothing to recall) or pending (created,
    its primary response not answered yet)."""
    if summary["status"]:
        return summary["status"]
    if n_antibodies or summary["best_reward"] is not None:
        return "ready"
    return "failed" if n_outcomes else "pending"


# The newest outcome's JSON of a class with nothing to recall and no marked status (a
# `failed` class's reason is in it); NULL for the others, so listing many classes reads little.
_LAST_OUTCOME_IF_UNANSWERED = (
    "CASE WHEN c.status IS NULL AND c.best_reward IS NULL THEN (SELECT outcome FROM outcomes o"
    " WHERE o.class_id = c.id ORDER BY id DESC LIMIT 1) END"
)


def _set_status(
    summary: dict[str, Any], n_antibodies: int, n_outcomes: int, last_outcome: str | None
) -> dict[str, Any]:
    """Fill `status`, and for a `failed` class its `status_reason`: why its newest response
    left nothing to recall (the trial's error, as the teach printed it), which no column keeps."""
    summary["status"] = _status(summary, n_antibodies, n_outcomes)
    if summary["status"] == "failed" and not summary.get("status_reason"):
        error = None
        try:
            error = ((json.loads(last_outcome) or {}).get("trial") or {}).get("error")
        except (TypeError, ValueError, AttributeError):
            pass
        summary["status_reason"] = (
            f"its primary response found no grasp: {error}"
            if error
            else "its primary response stored nothing to recall"
        )
    return summary


def _validate_repertoire(repertoire: Mapping[str, Any]) -> dict[str, Any]:
    required = (*REPERTOIRE_ARRAYS, "best_index")
    if len(repertoire.get("antibodies", ())) or "best_reward" in repertoire:
        required = (*required, "best_reward")  # an empty repertoire has no best to reward
    missing = [k for k in required if k not in repertoire]
    if missing:
        raise ValueError(f"repertoire is missing {', '.join(missing)}")
    antibodies = np.asarray(repertoire["antibodies"], dtype=np.float64)
    if antibodies.ndim != 3 or antibodies.shape[1:] != POSTURE_SHAPE:
        raise ValueError(f"repertoire antibodies must have shape (M, 5, 2), got {antibodies.shape}")
    if not np.all(np.isfinite(antibodies)):
        raise ValueError("repertoire antibodies have non-finite values")
    m = len(antibodies)
    rep: dict[str, Any] = {"antibodies": antibodies}
    for key in REPERTOIRE_ARRAYS[1:]:
        column = np.asarray(repertoire[key], dtype=np.float64)
        if column.shape != (m,):
            raise ValueError(f"repertoire {key} must have shape ({m},), got {column.shape}")
        rep[key] = column
    best = repertoire["best_index"]
    if best is None or (m == 0 and int(best) < 0):
        rep["best_index"] = None
    else:
        best = int(best)
        if not 0 <= best < m:
            raise ValueError(f"repertoire best_index {best} is outside 0..{m - 1}")
        rep["best_index"] = best
    reward = repertoire.get("best_reward")
    rep["best_reward"] = None if reward is None else _real(reward)
    return rep


def _rank(rep: dict[str, Any], cap: int) -> list[int]:
    """Indices to keep, best first: the best antibody, then by trial success, no damage,
    expected reward (untried antibodies count as neither success nor damage)."""
    success = np.nan_to_num(rep["trial_success"], nan=0.0)
    damage = np.nan_to_num(rep["trial_damage"], nan=0.0)
    reward = np.nan_to_num(rep["expected_reward"], nan=-np.inf)
    order = [int(i) for i in np.lexsort((-reward, damage, -success))]
    best = rep["best_index"]
    if best is not None:
        order.remove(best)
        order.insert(0, best)
    return order[:cap]


def _split_policy(policy: Mapping[str, Any]) -> tuple[str, list[tuple[str, bytes]]]:
    arrays, fields = [], {}
    for name, value in policy.items():
        if isinstance(value, np.ndarray):
            if value.dtype == object:
                raise ValueError(f"policy array {name!r} has dtype object")
            arrays.append((str(name), encode_array(value)))
        else:
            fields[str(name)] = value
    return dumps(fields), arrays


def _inspect(path: Path, check: bool) -> str:
    """'missing' (create it), 'ours', or MemoryFileError saying why the file is not usable.

    Only reads: the header bytes, then a read-only connection; a zero-byte file counts as
    missing (it holds nothing to lose).
    """
    if path.is_dir():
        raise MemoryFileError(
            f"memory file {path} is a directory; pass a file path such as {path / FILENAME}"
        )
    if not path.exists():
        return "missing"
    size = path.stat().st_size
    if size == 0:
        return "missing"
    with path.open("rb") as fh:
        header = fh.read(100)
    if len(header) < 100 or not header.startswith(SQLITE_MAGIC):
        raise MemoryFileError(
            f"memory file {path} is not an SQLite database (bad header, {size} bytes); "
            "refusing to use or overwrite it — move it away or pass another --data-dir"
        )
    sidecars = _sidecars(path)
    try:
        return _inspect_sqlite(path, check)
    except MemoryFileError:
        _remove_new_sidecars(sidecars)  # a read-only look at a WAL file creates -wal/-shm
        raise


def _sidecars(path: Path) -> list[tuple[Path, bool]]:
    """The file's -wal and -shm, each with whether it exists now."""
    return [(p, p.exists()) for p in (Path(f"{path}{suffix}") for suffix in ("-wal", "-shm"))]


def _remove_new_sidecars(sidecars: list[tuple[Path, bool]]) -> None:
    """A refused open leaves no trace: remove the -shm, and an empty -wal, that it made."""
    for sidecar, was_there in sidecars:
        try:
            if (
                not was_there
                and sidecar.exists()
                and (sidecar.name.endswith("-shm") or sidecar.stat().st_size == 0)
            ):
                sidecar.unlink(missing_ok=True)
        except OSError:
            pass


def _inspect_sqlite(path: Path, check: bool) -> str:
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise MemoryFileError(f"memory file {path}: cannot open read-only: {exc}") from None
    try:
        app_id = db.execute("PRAGMA application_id").fetchone()[0]
        version = db.execute("PRAGMA user_version").fetchone()[0]
        objects = [r[0] for r in db.execute("SELECT name FROM sqlite_master")]
        _check_ours(db, path, app_id=app_id, version=version, objects=objects)
        if check:
            result = db.execute("PRAGMA quick_check").fetchone()[0]
            if result != "ok":
                raise MemoryFileError(
                    f"memory file {path} is corrupt (quick_check: {result}); "
                    "refusing to use or overwrite it"
                )
        return "ours"
    except sqlite3.OperationalError as exc:  # cannot read it (permissions, a read-only mount)
        raise MemoryFileError(f"memory file {path}: cannot open: {_why(exc)}") from None
    except sqlite3.DatabaseError as exc:
        raise MemoryFileError(
            f"memory file {path} is corrupt or not a database ({exc}); "
            "refusing to use or overwrite it"
        ) from None
    finally:
        db.close()


def exposed(path: Path) -> list[str]:
    """What of a memory file (its directory, the file, its -wal and -shm) others may read or
    write, each as "PATH (MODE)": files made before they were created owner-only (0600 in a
    0700 directory) keep the mode they were made with."""
    out = []
    for p in (path.parent, path, path.with_name(path.name + "-wal"),
              path.with_name(path.name + "-shm")):
        try:
            mode = p.stat().st_mode & 0o777
        except OSError:
            continue
        if mode & 0o077:
            out.append(f"{p} ({mode:04o})")
    return out


def _create(path: Path) -> None:
    """Build a fully initialised database beside `path`, then move it into place atomically
    (hard link: never over an existing file), so `path` is either absent or complete; a crash
    during creation leaves at most a stray `.memory.sqlite.init-*` file."""
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise MemoryFileError(
            f"memory file {path}: cannot create its directory: {exc.strerror or exc}"
        ) from None
    tmp = path.with_name(f".{path.name}.init-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        # owner-only, as SQLite's -wal and -shm then are too: it holds people's demonstrations
        os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        db = sqlite3.connect(tmp, isolation_level=None)
        try:
            db.execute("PRAGMA synchronous = FULL")
            db.execute("BEGIN IMMEDIATE")
            db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    db.execute(statement)
            db.executemany(
                "INSERT INTO meta (key, value) VALUES (?, ?)",
                [
                    ("application", APPLICATION),
                    ("schema_version", str(SCHEMA_VERSION)),
                    ("created", repr(time.time())),
                    ("next_class", "1"),
                ],
            )
            db.execute("COMMIT")
            db.execute("PRAGMA journal_mode = WAL")  # persistent in the header
        finally:
            db.close()
        with tmp.open("rb+") as fh:
            os.fsync(fh.fileno())
        if path.exists() and path.stat().st_size == 0:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                pass  # another process created it first; the caller inspects what is there
        _fsync_dir(path.parent)
    except (OSError, sqlite3.Error) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else _why(exc)
        raise MemoryFileError(f"memory file {path}: cannot create: {reason}") from None
    finally:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass  # a read-only directory: nothing was created there either


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _check_ours(
    db: sqlite3.Connection,
    path: Path,
    app_id: int | None = None,
    version: int | None = None,
    objects: list[str] | None = None,
) -> None:
    if app_id is None:
        app_id = db.execute("PRAGMA application_id").fetchone()[0]
        version = db.execute("PRAGMA user_version").fetchone()[0]
        objects = [r[0] for r in db.execute("SELECT name FROM sqlite_master")]
    if app_id != APPLICATION_ID:
        tables = ", ".join(sorted(objects)[:8]) or "none"
        raise MemoryFileError(
            f"memory file {path} is an SQLite database of another application "
            f"(application_id {app_id:#x}, expected {APPLICATION_ID:#x}; tables: {tables}); "
            "refusing to use or overwrite it"
        )
    if version != SCHEMA_VERSION and version not in _MIGRATIONS:
        raise MemoryFileError(
            f"memory file {path} has memory schema version {version}; this build reads "
            f"versions {min(_MIGRATIONS)}..{SCHEMA_VERSION} only (older ones are upgraded in"
            " place) — refusing to use or overwrite it"
        )
    missing = [t for t in _TABLES if t not in objects]
    if missing:
        raise MemoryFileError(
            f"memory file {path} lacks tables {', '.join(missing)}; refusing to use or overwrite it"
        )
    meta = dict(
        db.execute(
            "SELECT key, value FROM meta WHERE key IN ('application', 'schema_version')"
        ).fetchall()
    )
    if meta.get("application") != APPLICATION or meta.get("schema_version") != str(version):
        raise MemoryFileError(
            f"memory file {path}: metadata {meta} does not name "
            f"{APPLICATION} schema {version}; refusing to use it"
        )


def _why(exc: BaseException, path: Path | None = None) -> str:
    """The reason of an SQLite or OS error, with what to check when it is about access: the
    file itself when it cannot be written (read-only, immutable), else its directory."""
    text = str(exc)
    if isinstance(exc, sqlite3.OperationalError) and (
        "readonly" in text or "unable to open" in text or "read-only" in text
    ):
        if path is not None and path.exists() and not _writable(path):
            return f"{text} (the file {path.name} itself cannot be written: is it read-only?)"
        return f"{text} (is the data directory writable?)"
    return text


def _writable(path: Path) -> bool:
    """Can this process open the file for writing (root ignores modes, not `chattr +i`)?"""
    try:
        os.close(os.open(path, os.O_WRONLY))
    except OSError:
        return False
    return True
