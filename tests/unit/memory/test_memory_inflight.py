"""InFlight: demonstrations recalling a class whose primary runs wait on it; a ready outcome
answers them all, a failed or missing one resumes the primary with one waiter at a time."""

from __future__ import annotations

import pytest

from services.memory.inflight import InFlight


def _w(i: int) -> dict:
    return {"antigen_id": f"a-{i}", "class_id": "c-1"}


def test_waiters_are_answered_when_the_class_is_ready() -> None:
    fl = InFlight(deadline_s=10)
    assert not fl.hold("c-1", _w(1), now=0)  # nothing runs: the caller starts the primary
    fl.start("c-1", "a-0", now=0)
    assert fl.running("c-1", now=5)
    assert all(fl.hold("c-1", _w(i), now=1) for i in (1, 2, 3))
    assert fl.waiting("c-1") == 3
    rel = fl.finished("c-1", "a-0", ready=True, now=6)
    assert [w["antigen_id"] for w in rel.hits] == ["a-1", "a-2", "a-3"]
    assert rel.primary is None
    assert not fl.running("c-1", now=6) and fl.waiting("c-1") == 0
    assert fl.finished("c-1", "a-0", ready=True, now=7).hits == ()  # nothing left to answer


def test_a_failed_primary_resumes_with_one_waiter_the_others_keep_waiting() -> None:
    fl = InFlight(deadline_s=10)
    fl.start("c-1", "a-0", now=0)
    for i in (1, 2, 3):
        fl.hold("c-1", _w(i), now=1)
    rel = fl.finished("c-1", "a-0", ready=False, now=4)
    assert rel.hits == () and rel.primary["antigen_id"] == "a-1"
    assert fl.running("c-1", now=13)  # a new deadline from the resume
    assert fl.classes()["c-1"]["antigen_id"] == "a-1"
    assert fl.waiting("c-1") == 2
    # the old primary failing again later does not release another one
    assert fl.finished("c-1", "a-0", ready=False, now=5).primary is None
    assert fl.waiting("c-1") == 2
    # the resumed primary succeeds: the rest are answered from it
    rel = fl.finished("c-1", "a-1", ready=True, now=8)
    assert [w["antigen_id"] for w in rel.hits] == ["a-2", "a-3"]


def test_a_late_ready_outcome_of_a_superseded_primary_still_answers() -> None:
    fl = InFlight(deadline_s=10)
    fl.start("c-1", "a-0", now=0)
    fl.hold("c-1", _w(1), now=1)
    fl.hold("c-1", _w(2), now=1)
    (rel,) = fl.expired(now=10)
    assert rel.primary["antigen_id"] == "a-1" and "within 10 s" in rel.reason
    rel = fl.finished("c-1", "a-0", ready=True, now=11)  # a-0 was slow, not lost
    assert [w["antigen_id"] for w in rel.hits] == ["a-2"]


def test_deadline_with_nobody_waiting_drops_the_class() -> None:
    fl = InFlight(deadline_s=10)
    fl.start("c-1", "a-0", now=0)
    fl.start("c-2", "a-5", now=5)
    assert fl.expired(now=9) == []
    (rel,) = fl.expired(now=10)
    assert rel.class_id == "c-1" and rel.primary is None and rel.hits == ()
    assert not fl.running("c-1", now=10) and fl.running("c-2", now=10)
    assert not fl.hold("c-2", _w(1), now=15)  # past its deadline: the caller resumes it


def test_restart_of_a_class_keeps_its_waiters() -> None:
    fl = InFlight(deadline_s=10)
    fl.start("c-1", "a-0", now=0)
    fl.hold("c-1", _w(1), now=1)
    fl.start("c-1", "a-9", now=20)  # a demonstration found it expired and restarted it
    assert fl.waiting("c-1") == 1 and fl.running("c-1", now=25)


def test_deadline_must_be_positive() -> None:
    with pytest.raises(ValueError):
        InFlight(deadline_s=0)
