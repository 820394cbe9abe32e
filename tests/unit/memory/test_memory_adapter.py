"""The memory service's handlers, driven through a fake Service (no network): acknowledgements,
coalescing of repeats on a class still being learnt, failed stores, interrupted classes."""

from __future__ import annotations

import argparse
import sqlite3
import time
from pathlib import Path

import numpy as np
import pytest

from services.memory import service
from shared import schemas
from shared.keys import Keys
from shared.runner import QueryRequest
from shared.outbox import Outbox


class FakeService:
    """What services.memory.service.build uses of shared.runner.Service, recording output."""

    def __init__(self) -> None:
        self.keys = Keys("t")
        self.handlers: dict[str, object] = {}
        self.timers: list = []
        self.sent: list[tuple[str, dict]] = []
        self.rejected: list[str] = []
        self.outboxes: dict[str, Outbox] = {}

    def subscribe(self, key, schema, handler, keyed=False) -> None:
        if keyed:  # delivered on the key its glove publishes it under, unless a test says
            self.handlers[schema] = lambda msg, on=None: handler(
                schemas.validate(msg, schema), on or self.keys.antigen(msg["glove"], msg["seq"])
            )
        else:
            self.handlers[schema] = lambda msg: handler(schemas.validate(msg, schema))

    def queryable(self, key, handler) -> None:
        self.query_handler = handler

    def every(self, period_s, fn) -> None:
        self.timers.append(fn)

    def publish(self, key, message, block=True) -> None:
        self.sent.append((key, message))

    def reject(self, reason, key="") -> None:
        self.rejected.append(reason)

    def hand_over(self, consumer, settled_by):
        box = self.outboxes[consumer] = Outbox()

        def send(antigen_id, key, message) -> None:
            box.keep(antigen_id, key, message)
            self.publish(key, message)

        return send

    def take(self, schema: str) -> list[dict]:
        out = [m for _, m in self.sent if m["schema"] == schema]
        self.sent = [(k, m) for k, m in self.sent if m["schema"] != schema]
        return out


def _args(data: Path, deadline: float = 180.0) -> argparse.Namespace:
    return argparse.Namespace(
        data_dir=str(data), forget_every=60.0, **{"memory.primary_deadline_s": deadline}
    )


def _posture(i: int) -> np.ndarray:
    """Demonstration `i`: far (Eq. 4) from every other i."""
    rng = np.random.default_rng(i)
    return np.column_stack([rng.uniform(0, 90, 5), rng.uniform(0, 5, 5)])


def _antigen(n: int, shape: int) -> dict:
    return schemas.make(
        "antigen",
        antigen_id=f"a-{n}",
        glove="g",
        seq=n,
        t=time.time(),
        posture=_posture(shape),
        object="cube:0.05",
    )


def _outcome(antigen_id: str, class_id: str, ok: bool = True, m: int = 3) -> dict:
    m = m if ok else 0
    rng = np.random.default_rng(0)
    rep = {
        "antibodies": rng.uniform(0, 10, (m, 5, 2)),
        "affinity": np.zeros(m),
        "expected_reward": np.ones(m),
        "trial_success": np.ones(m, bool),
        "trial_damage": np.zeros(m, bool),
        "best_index": 0 if ok else -1,
    }
    fields = dict(
        antigen_id=antigen_id,
        class_id=class_id,
        response="primary",
        success=ok,
        latency_s=1.0,
        best={"reward": 0.9} if ok else {},
        repertoire_size=m,
        repertoire_success_rate=1.0 if ok else 0.0,
        trial={},
        t_antigen=time.time(),
        repertoire=rep,
    )
    if ok:
        rep["best_reward"] = 0.9
        fields["policy"] = {"q": np.zeros((3, 4), np.float32), "epsilon": 0.1}
    return schemas.make("outcome", **fields)


@pytest.fixture
def memory(tmp_path: Path, monkeypatch):
    """start(deadline) -> (svc, close): the service built on a fake, its book as svc.book."""
    made = []
    opened = []
    real_open = service.MemoryBook.open
    monkeypatch.setattr(
        service.MemoryBook, "open", lambda *a, **k: opened.append(real_open(*a, **k)) or opened[-1]
    )

    def start(deadline: float = 180.0):
        svc = FakeService()
        close = service.build(_args(tmp_path / "data", deadline), svc)
        svc.book = opened[-1]
        made.append(close)
        return svc, close

    yield start
    for close in made:
        try:
            close()
        except Exception:
            pass


def test_repeats_of_a_class_being_learnt_wait_and_are_answered_from_its_primary(memory) -> None:
    svc, _ = memory()
    for n in range(8):  # 4 repeats each of 2 demonstrations, before any outcome
        svc.handlers["antigen"](_antigen(n, shape=n % 2))
    recalls = svc.take("recall")
    assert [(r["antigen_id"], r["hit"]) for r in recalls] == [("a-0", False), ("a-1", False)]
    c0, c1 = recalls[0]["class_id"], recalls[1]["class_id"]
    assert "affinity" not in recalls[0]  # an empty memory: no class to give a distance to
    assert recalls[1]["affinity"] > 0  # the distance to a-0's class, which it missed
    svc.handlers["outcome"](_outcome("a-0", c0))
    (ack,) = svc.take("stored")
    assert ack == {**ack, "antigen_id": "a-0", "class_id": c0, "stored": True}
    hits = svc.take("recall")
    assert sorted(r["antigen_id"] for r in hits) == ["a-2", "a-4", "a-6"]
    assert all(r["hit"] and r["class_id"] == c0 and r["policy"] is not None for r in hits)
    assert all(r["summary"]["repertoire_size"] == 3 for r in hits)
    assert hits[0]["antigen"].tolist() == _posture(0).tolist()
    # a repeat now is a plain hit
    svc.handlers["antigen"](_antigen(20, shape=0))
    (hit,) = svc.take("recall")
    assert hit["hit"] and hit["antigen_id"] == "a-20"
    # the other class's primary fails (empty repertoire): one waiter resumes it, not three
    svc.handlers["outcome"](_outcome("a-1", c1, ok=False))
    assert svc.take("stored")[0]["stored"] is True
    (resumed,) = svc.take("recall")
    assert resumed["antigen_id"] == "a-3" and not resumed["hit"] and resumed["class_id"] == c1
    assert resumed["resumes"] == (
        "the response it waited on: the primary response gave no usable outcome"
    )
    failed = {c["id"]: c for c in service.answer("classes", {}, svc.book)[1]["classes"]}[c1]
    assert failed["status"] == "failed", failed  # until a-3's outcome: it says why
    assert failed["status_reason"] == "its primary response stored nothing to recall"
    svc.handlers["outcome"](_outcome("a-3", c1))
    svc.handlers["outcome"](_outcome("a-3", c1))  # sent again: acknowledged, not stored twice
    assert [a["stored"] for a in svc.take("stored")] == [True, True]
    assert len(svc.book.get_class(c1)["outcomes"]) == 2  # a-1's failure and a-3's
    hits = svc.take("recall")
    assert sorted(r["antigen_id"] for r in hits) == ["a-5", "a-7"] and all(r["hit"] for r in hits)
    assert not svc.rejected


def test_a_primary_past_its_deadline_is_resumed_by_a_waiter_or_marked(memory) -> None:
    svc, _ = memory(deadline=0.2)
    svc.handlers["antigen"](_antigen(0, shape=0))
    svc.handlers["antigen"](_antigen(1, shape=0))
    svc.handlers["antigen"](_antigen(2, shape=1))
    c0 = svc.take("recall")[0]["class_id"]
    time.sleep(0.25)
    for fn in svc.timers:
        fn()
    recalls = {r["antigen_id"]: r for r in svc.take("recall")}
    assert list(recalls) == ["a-1"] and recalls["a-1"]["class_id"] == c0
    assert not recalls["a-1"]["hit"]
    assert recalls["a-1"]["resumes"] == "the response it waited on: no outcome within 0.2 s"
    time.sleep(0.25)
    for fn in svc.timers:
        fn()
    assert svc.take("recall") == []
    _, classes = service.answer("classes", {}, _book_of(svc))
    status = {c["id"]: (c["status"], c["status_reason"]) for c in classes["classes"]}
    assert all(s == "interrupted" for s, _ in status.values())
    assert "no outcome within 0.2 s" in status[c0][1]


def _book_of(svc: FakeService):
    return svc.book


def test_a_failed_store_is_acknowledged_as_not_stored_and_releases_a_waiter(memory) -> None:
    svc, _ = memory()
    svc.handlers["antigen"](_antigen(0, shape=0))
    svc.handlers["antigen"](_antigen(1, shape=0))
    svc.handlers["antigen"](_antigen(2, shape=0))
    c0 = svc.take("recall")[0]["class_id"]
    book = _book_of(svc)
    pages = book.store._db.execute("PRAGMA page_count").fetchone()[0]
    book.store._db.execute(f"PRAGMA max_page_count = {pages}")
    svc.handlers["outcome"](_outcome("a-0", c0, m=64))  # more than the free pages hold
    (ack,) = svc.take("stored")
    assert ack["stored"] is False and ack["class_id"] == c0
    assert ack["reason"].startswith(f"could not store outcome of a-0 in {c0}: database or disk")
    assert str(book.path) in ack["reason"] and ack["path"] == str(book.path)
    assert svc.rejected and "database or disk is full" in svc.rejected[-1]
    (resumed,) = svc.take("recall")
    assert resumed["antigen_id"] == "a-1" and not resumed["hit"]
    assert book.stored("a-0")["stored"] is False
    # an antigen that cannot be recorded is acknowledged as not stored at once
    for n in range(10, 60):
        svc.handlers["antigen"](_antigen(n, shape=n))
        if svc.take("stored"):
            break
    else:
        raise AssertionError("the full store took every antigen")
    # room again: the resumed primary's outcome is stored and answers the last waiter
    book.store._db.execute("PRAGMA max_page_count = 1073741823")
    svc.take("recall")
    svc.handlers["outcome"](_outcome("a-1", c0))
    assert svc.take("stored")[0]["stored"] is True
    (hit,) = [r for r in svc.take("recall") if r["antigen_id"] == "a-2"]
    assert hit["hit"]


def test_an_antigen_not_recorded_gets_a_not_stored_ack(memory, monkeypatch) -> None:
    svc, _ = memory()
    book = _book_of(svc)

    def full(*a, **k):
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(book.store, "new_class", full)
    svc.handlers["antigen"](_antigen(0, shape=0))
    (ack,) = svc.take("stored")
    assert ack["antigen_id"] == "a-0" and ack["stored"] is False and ack["class_id"] == "-"
    assert ack["reason"] == f"could not record antigen a-0: database or disk is full ({book.path})"
    assert svc.take("recall") == []


def test_restart_marks_half_way_classes_and_the_next_repeat_resumes_into_them(memory) -> None:
    svc, close = memory()
    svc.handlers["antigen"](_antigen(0, shape=0))
    c0 = svc.take("recall")[0]["class_id"]
    close()
    svc, _ = memory()  # a restart: nothing in flight any more
    got = _book_of(svc).get_class(c0)
    assert got["status"] == "interrupted"
    svc.handlers["antigen"](_antigen(1, shape=0))
    svc.handlers["antigen"](_antigen(2, shape=0))
    (resumed,) = svc.take("recall")
    assert (resumed["antigen_id"], resumed["hit"], resumed["class_id"]) == ("a-1", False, c0)
    svc.handlers["outcome"](_outcome("a-1", c0))
    (hit,) = svc.take("recall")
    assert hit["antigen_id"] == "a-2" and hit["hit"]
    assert _book_of(svc).get_class(c0)["status"] == "ready"


def test_startup_errors_exit_4_with_one_line(tmp_path: Path, caplog) -> None:
    """A data dir that cannot be made, a file that cannot be used: one line, exit 4."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SystemExit) as exit_:
        service.build(_args(blocker / "data"), FakeService())
    assert exit_.value.code == 4
    assert str(blocker / "data") in caplog.text and "Not a directory" in caplog.text
    caplog.clear()
    with pytest.raises(SystemExit) as exit_:  # the file given where its directory goes
        service.build(_args(blocker), FakeService())
    assert exit_.value.code == 4
    assert f"data directory {blocker} is a file, not a directory" in caplog.text
    caplog.clear()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "memory.sqlite").write_bytes(b"x" * 4096)
    with pytest.raises(SystemExit) as exit_:
        service.build(_args(bad), FakeService())
    assert exit_.value.code == 4 and "memory.sqlite" in caplog.text


def test_an_antigen_on_another_glove_s_key_is_refused_and_nothing_is_recorded(memory) -> None:
    """The router lets a glove publish under its own id only; memory takes the glove (and
    so the class's glove_id) from the key, not from what the message says of itself."""
    svc, _ = memory()
    forged = _antigen(0, shape=0)
    with pytest.raises(schemas.MessageError, match="is not the glove of the key it came on"):
        svc.handlers["antigen"](dict(forged, glove="someone-else"), svc.keys.antigen("g", 0))
    assert svc.take("recall") == [] and svc.book.list_classes() == []
    svc.handlers["antigen"](forged)  # on its own key: recorded
    assert len(svc.take("recall")) == 1


def test_query_parameters_split_on_semicolon_and_ampersand() -> None:
    assert service._params("angles=1,2,3,4,5&forces=1,1,1,1,1;format=json") == {
        "angles": "1,2,3,4,5",
        "forces": "1,1,1,1,1",
        "format": "json",
    }
    assert service._params("") == {}


def test_a_query_in_an_unknown_format_is_refused_naming_it(memory) -> None:
    svc, _ = memory()
    reply = svc.query_handler(QueryRequest("t/memory/stats", {"format": "xml"}))
    assert reply.error == "format 'xml' is not json or msgpack"
    assert svc.query_handler(QueryRequest("t/memory/stats", {"format": "json"})).error is None


def test_an_antigen_sent_again_is_not_recalled_twice_and_its_recall_is_kept(tmp_path):
    svc = FakeService()
    service.build(_args(tmp_path), svc)
    antigen = {
        "schema": "antigen",
        "v": 1,
        "antigen_id": "g-1",
        "glove": "g",
        "seq": 0,
        "posture": _posture(1),
        "t": time.time(),
        "object": "cube:0.05",
    }
    svc.handlers["antigen"](dict(antigen))
    svc.handlers["antigen"](dict(antigen))  # the glove sent it again (memory came back)
    recalls = svc.take("recall")
    assert len(recalls) == 1 and recalls[0]["hit"] is False
    assert "g-1" in svc.outboxes["cloner"]  # kept until the cloner's batch shows up


def test_a_reply_over_the_bus_limit_is_a_413_that_says_how_to_ask(memory, monkeypatch) -> None:
    """The transport would drop it and the caller would wait out its timeout."""
    from shared import codec

    svc, _ = memory()
    svc.handlers["antigen"](_antigen(0, shape=0))
    monkeypatch.setattr(codec, "MAX_MESSAGE_BYTES", 100)
    reply = svc.query_handler(QueryRequest("t/memory/classes", {"format": "json"}))
    assert reply.error.startswith("the reply to classes is ") and "cluster=N" in reply.error


def test_every_memory_setting_is_a_flag_and_a_config_key_and_a_bad_one_stops_it(tmp_path, capsys):
    from dataclasses import fields

    from services.memory.recall import MemoryConfig
    from shared.runner import parse_service_args, service_parser

    parser = service_parser("memory", "test")
    service.add_args(parser)
    assert {f"memory.{f.name}" for f in fields(MemoryConfig)} <= {a.dest for a in parser._actions}
    path = tmp_path / "memory.toml"
    path.write_text("recall_threshold = 2.0\n[memory]\nfail_limit = 5\nmature_on_failure = false\n")
    args = parse_service_args(parser, ["--config", str(path), "--memory.fail_limit", "4"])
    cfg = service.memory_config(args)
    assert (cfg.recall_threshold, cfg.fail_limit, cfg.mature_on_failure) == (2.0, 4, False)
    for argv, says in [
        (["--recall-threshold", "0"], "--recall-threshold 0.0: memory config recall_threshold"),
        (["--forget-every", "0"], "--forget-every must be a finite number > 0"),
        (["--memory.max_classes", "0"], "--memory.max_classes 0: "),
    ]:
        with pytest.raises(SystemExit) as exc:
            service.main(argv + ["--data-dir", str(tmp_path / "d"), "--connect", "tcp/127.0.0.1:9"])
        assert exc.value.code == 2 and says in capsys.readouterr().err, argv
    assert not (tmp_path / "d").exists()  # refused before anything was made
