"""What a teach reports as its demonstration's messages arrive (pure logic, no bus)."""

from __future__ import annotations

import queue
import threading
import time

from coda.client import Client
from coda.demo import describe, describe_wait


class _Watch:
    def check(self, only=None) -> None:
        pass

    def trouble(self, only=None) -> str | None:
        return None


def _client() -> Client:
    client = Client.__new__(Client)  # no session: _await_outcome reads only the queue here
    client._stored_record = lambda antigen_id: None
    return client


def test_an_outcome_sent_again_until_memory_acknowledges_it_is_reported_once() -> None:
    events: queue.Queue = queue.Queue()
    outcome = {"antigen_id": "a-1", "class_id": "c-1", "success": True, "response": "primary"}
    events.put(("repertoire", {"antigen_id": "a-1"}))
    events.put(("outcome", outcome))
    events.put(("outcome", dict(outcome)))  # the trainer's outbox, after a memory restart
    events.put(("outcome", {**outcome, "antigen_id": "a-2"}))  # someone else's
    events.put(("stored", {"antigen_id": "a-1", "class_id": "c-1", "stored": True}))
    seen = []
    got = _client()._await_outcome(
        "a-1", events, _Watch(), 30.0, 15.0, lambda kind, msg: seen.append(kind)
    )
    assert seen == ["repertoire", "outcome"]
    assert got["success"] is True and got["stored"] is True


def test_a_miss_into_a_class_that_cannot_answer_is_not_called_a_new_class() -> None:
    resumed = {"hit": False, "class_id": "c-000006", "resumes": "interrupted: memory restarted"}
    line = describe("recall", resumed)
    assert "new class" not in line
    assert "class c-000006 matched but cannot answer (interrupted: memory restarted)" in line
    assert describe("recall", {"hit": False, "class_id": "c-000007"}).endswith(
        "no match: new class c-000007"
    )


def test_a_long_wait_names_the_stage_it_waits_in() -> None:
    events: queue.Queue = queue.Queue()
    events.put(("repertoire", {"antigen_id": "a-1", "antibodies": []}))
    quiet: list[tuple] = []

    def on_quiet(kind, msg, quiet_s, trouble):  # the outcome comes only after two quiet spells
        quiet.append((kind, quiet_s))
        assert trouble is None
        if len(quiet) == 2:
            events.put(("outcome", {"antigen_id": "a-1", "success": False,
                                    "response": "primary", "class_id": "c-1"}))
            events.put(("stored", {"antigen_id": "a-1", "class_id": "c-1", "stored": True}))

    got = _client()._await_outcome(
        "a-1", events, _Watch(), 30.0, 15.0, None, on_quiet=on_quiet, quiet_s=0.3
    )
    assert got["stored"] is True
    assert [k for k, _ in quiet] == ["repertoire", "repertoire"]
    assert quiet[1][1] > quiet[0][1] >= 0.3  # seconds since the repertoire, growing
    assert "the trainer's outcome (training, then the grasp on the hand)" in describe_wait(
        "repertoire", {}, 12
    )
    assert "memory's recall (or a running primary response" in describe_wait(None, None, 10)
    assert "the trainer's secondary response" in describe_wait("recall", {"hit": True}, 10)
    assert "the cloner's antibodies" in describe_wait("recall", {"hit": False}, 10)


def test_a_failed_recall_reports_the_maturation_memory_started() -> None:
    events: queue.Queue = queue.Queue()
    outcome = {"antigen_id": "a-1", "class_id": "c-1", "success": False, "response": "secondary"}
    events.put(("outcome", outcome))
    events.put(("stored", {"antigen_id": "a-1", "class_id": "c-1", "stored": True,
                           "maturing": "a-1~m"}))
    got = _client()._await_outcome("a-1", events, _Watch(), 30.0, 15.0, None)
    assert got["maturing"] == "a-1~m" and got["stored"] is True and got["success"] is False
    events.put(("outcome", {**outcome, "success": True}))
    events.put(("stored", {"antigen_id": "a-1", "class_id": "c-1", "stored": True}))
    assert "maturing" not in _client()._await_outcome("a-1", events, _Watch(), 30.0, 15.0, None)


def test_a_waiting_line_says_what_already_looks_wrong() -> None:
    """No router, or a needed service without a live instance, is named in the waiting
    lines as soon as it is seen, not only when the teach gives up on it."""
    from types import SimpleNamespace

    from coda.client import LiveWatch

    watch = LiveWatch.__new__(LiveWatch)  # no session: trouble() reads only its own record
    watch.client = SimpleNamespace(bus=SimpleNamespace(connect=["tcp/127.0.0.1:7447"]))
    watch.router_grace_s, watch._lock = 30.0, threading.Lock()
    watch.no_router_since, watch.since = None, {}
    assert watch.trouble() is None
    import re

    watch.since = {"evaluator": time.monotonic() - 30, "memory": time.monotonic() - 10}
    # seconds as whole numbers, from a clock that moves on while the test runs
    assert re.fullmatch(r"evaluator has had no live instance for 3\d s", watch.trouble())
    assert re.fullmatch(r"memory has had no live instance for 1\d s", watch.trouble(("memory",)))
    watch.no_router_since = time.monotonic() - 12
    said = watch.trouble()
    assert re.fullmatch(r"no router at tcp/127\.0\.0\.1:7447 for 1\d s \(the teach gives up "
                        r"after 30 s\)", said), said
    line = describe_wait("repertoire", {}, 12, said)
    assert line.endswith("nothing new for 12 s; " + said)


def test_the_outcome_line_says_how_a_grasp_failed() -> None:
    ran = {"response": "primary", "success": False,
           "trial": {"failure": "dropped in the vertical shake"}}
    assert describe("outcome", ran).endswith("grasp failed: dropped in the vertical shake")
    none = {"response": "primary", "success": False, "trial": {"error": "every hand refused"}}
    assert describe("outcome", none).endswith("grasp failed: every hand refused")
    assert describe("outcome", {"response": "secondary", "success": True}).endswith("succeeded")
