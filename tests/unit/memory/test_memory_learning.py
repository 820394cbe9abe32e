"""Memory that learns from use (issue 21) and keeps only what it started (issue 17), on the
service's handlers through a fake Service and on MemoryBook: recall scoped to the object's kind,
forged outcomes refused, a failed secondary response maturing the class, a class that keeps
failing re-taught, successes strengthening a class, and the v2 -> v3 migration."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from test_memory_adapter import FakeService, _args
from test_memory_faults import _downgrade_to_v2

from services.memory import forgetting, service
from services.memory.book import MemoryBook
from services.memory.index import object_kind
from services.memory.queries import answer
from services.memory.recall import MemoryConfig
from services.memory.store import SCHEMA_VERSION, MemoryStore
from shared import schemas

PHONE = "mesh:/objects/phone.obj@0.1"
MOUSE = "mesh:/objects/mouse.obj@0.1"
REST = np.array([[20.0, 0.6], [15.0, 0.4], [14.0, 0.4], [16.0, 0.3], [18.0, 0.2]])


def _build(tmp_path: Path) -> FakeService:
    svc = FakeService()
    opened = []
    real_open = service.MemoryBook.open

    def spy(*a, **k):
        opened.append(real_open(*a, **k))
        return opened[-1]

    service.MemoryBook.open = spy
    try:
        svc.close = service.build(_args(tmp_path / "data"), svc)
    finally:
        service.MemoryBook.open = real_open
    svc.book = opened[-1]
    return svc


@pytest.fixture
def svc(tmp_path: Path):
    made = _build(tmp_path)
    yield made
    made.close()


def _antigen(n: int, posture: np.ndarray, obj: str | None = "cube:0.05") -> dict:
    fields = dict(antigen_id=f"a-{n}", glove="g", seq=n, t=time.time(), posture=posture)
    if obj is not None:
        fields["object"] = obj
    return schemas.make("antigen", **fields)


def _posture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(5, 85, 5), rng.uniform(0.2, 5, 5)])


def _repertoire(m: int, level: float) -> dict:
    antibodies = np.full((m, 5, 2), level) + np.arange(m)[:, None, None] * 0.1
    return {
        "antibodies": antibodies,
        "affinity": np.zeros(m),
        "expected_reward": np.linspace(0.9, 0.5, m),
        "trial_success": np.ones(m, bool),
        "trial_damage": np.zeros(m, bool),
        "best_index": 0,
        "best_reward": 0.9,
    }


def _outcome(antigen_id: str, class_id: str, response: str, ok: bool, m: int = 0, level=10.0):
    fields = dict(
        antigen_id=antigen_id,
        class_id=class_id,
        response=response,
        success=ok,
        latency_s=0.5,
        best={},
        repertoire_size=m,
        repertoire_success_rate=1.0 if m else 0.0,
        trial={"success": ok},
        t_antigen=time.time(),
    )
    if m:
        fields["repertoire"] = _repertoire(m, level)
        fields["policy"] = {"q": np.full((3, 4), level, np.float32), "epsilon": 0.1}
    return schemas.make("outcome", **fields)


def _teach(svc: FakeService, n: int, posture: np.ndarray, obj: str = "cube:0.05") -> str:
    """A demonstration whose primary response stores a repertoire of 10: its class id."""
    svc.handlers["antigen"](_antigen(n, posture, obj))
    (recall,) = svc.take("recall")
    assert not recall["hit"]
    svc.handlers["outcome"](_outcome(f"a-{n}", recall["class_id"], "primary", True, m=10))
    assert svc.take("stored")[0]["stored"]
    return recall["class_id"]


# -- recall with the object -----------------------------------------------------------------


def test_object_kind_is_the_shape_the_mesh_or_the_catalogue_name() -> None:
    assert object_kind("cube:0.05") == object_kind("cube:0.04,mass=0.3,friction=0.2") == "cube"
    assert object_kind("hexprism:0.028x0.05") == "hexprism"
    assert object_kind(PHONE) == "mesh:phone" and object_kind(MOUSE) == "mesh:mouse"
    assert object_kind("egg") == "egg" and object_kind("Bottle,mass=0.2") == "bottle"
    assert object_kind(None) is None and object_kind("") is None


def test_a_phone_demonstration_never_gets_the_mouse_grasp(svc: FakeService) -> None:
    mouse = _teach(svc, 0, REST, MOUSE)
    near = REST + np.array([[6.0, 0.3], [-5.0, 0.2], [5.0, -0.2], [-4.0, 0.3], [5.0, 0.2]])
    book = svc.book
    assert book.match(near).hit and book.match(near).class_id == mouse  # close postures
    assert book.match(near).affinity < 1.5
    for n in range(1, 6):  # the phone, demonstrated again and again: never the mouse's class
        svc.handlers["antigen"](_antigen(n, near + 0.1 * n, PHONE))
        (recall,) = svc.take("recall")
        assert recall["class_id"] != mouse and recall["object_kind"] == "mesh:phone"
        if n == 1:
            assert not recall["hit"]  # a primary response of its own
            phone = recall["class_id"]
            svc.handlers["outcome"](_outcome("a-1", phone, "primary", True, m=4, level=20))
            svc.take("stored")
        else:
            assert recall["hit"] and recall["class_id"] == phone
    mouse_class = book.get_class(mouse)
    assert mouse_class["recall_count"] == 0 and len(mouse_class["antigens_seen"]) == 1
    # memory/match says which classes it considered
    q = {"angles": ",".join(str(a) for a in near[:, 0]), "forces": ",".join(map(str, near[:, 1]))}
    status, got = answer("match", dict(q, object=MOUSE), book)
    assert status == 200 and got["class_id"] == mouse and got["object_kind"] == "mesh:mouse"
    assert got["scope"] == "classes of kind mesh:mouse within 2x its size"
    assert got["considered"] == 1
    status, got = answer("match", dict(q, object="mesh:/other/kettle.obj@1"), book)
    assert status == 200 and not got["hit"] and got["nearest"] is None and got["considered"] == 0
    status, got = answer("match", q, book)  # no object: every class, as before
    assert got["object_kind"] is None and got["scope"] == "all classes" and got["considered"] == 2
    status, got = answer("match", dict(q, object="cube:zz"), book)
    assert status == 400 and got["error"].startswith("match: object: object spec 'cube:zz'")


def test_a_variant_of_the_same_shape_recalls_the_class(svc: FakeService) -> None:
    cube = _teach(svc, 0, REST, "cube:0.05")
    svc.handlers["antigen"](_antigen(1, REST, "cube:0.05,friction=0.3"))
    (recall,) = svc.take("recall")
    assert recall["hit"] and recall["class_id"] == cube and recall["object_kind"] == "cube"
    assert recall["object"] == "cube:0.05,friction=0.3"  # the grasp runs on what was shown
    svc.handlers["antigen"](_antigen(2, REST, "sphere:0.027"))
    (recall,) = svc.take("recall")
    assert not recall["hit"] and recall["class_id"] != cube


def test_a_much_larger_object_of_the_same_shape_is_not_answered_from_memory(
    svc: FakeService,
) -> None:
    small = _teach(svc, 0, REST, "cylinder:0.03x0.06")
    for n, (obj, hit) in enumerate(
        [
            ("cylinder:0.3x0.06", False),  # ten times the radius: the same take, a typo
            ("cylinder:0.04x0.08", True),  # the next size shares the class
            ("cylinder:0.03x0.2", False),  # taller past the ratio in one dimension
            ("mesh:/objects/duck.obj@0.6", False),  # another kind
        ],
        start=1,
    ):
        svc.handlers["antigen"](_antigen(n, REST, obj))
        (recall,) = svc.take("recall")
        assert recall["hit"] is hit and (recall["class_id"] == small) is hit, obj
    status, got = answer("match", {"angles": "0,0,0,0,0", "forces": "0,0,0,0,0",
                                   "object": "cylinder:0.3x0.06"}, svc.book)
    assert status == 200 and got["scope"] == "classes of kind cylinder within 2x its size"
    assert MemoryConfig(recall_size_ratio=1.0).recall_size_ratio == 1.0
    with pytest.raises(ValueError, match="recall_size_ratio"):
        MemoryConfig(recall_size_ratio=0.5)


def test_an_antigen_without_an_object_recalls_among_every_class(tmp_path: Path) -> None:
    with MemoryBook.open(tmp_path / "m.sqlite") as book:
        cid = book.observe(REST, {"object": MOUSE}).class_id
        got = book.observe(REST + 0.5, {})
        assert got.hit and got.class_id == cid and got.object_kind is None
        bare = book.observe(_posture(9), {}).class_id  # a class with no object
        assert not book.match(_posture(9), object=MOUSE).hit  # not of the mouse's kind
        assert book.match(_posture(9)).class_id == bare


# -- issue 17: only outcomes of responses memory started ------------------------------------


def test_a_forged_outcome_is_refused_and_never_changes_the_class(svc: FakeService) -> None:
    cid = _teach(svc, 0, REST)
    before = svc.book.get_class(cid)
    forged = _outcome("x", cid, "primary", True, m=1, level=90.0)
    forged["repertoire"]["antibodies"][:] = [90.0, 20.0]
    svc.handlers["outcome"](forged)
    (ack,) = svc.take("stored")
    assert ack["stored"] is False and ack["antigen_id"] == "x" and "path" not in ack
    assert ack["reason"] == (
        f"refused outcome of x for {cid}: memory never recorded antigen x"
        " (forged, or from another memory)"
    )
    assert svc.rejected[-1] == ack["reason"]
    # a real antigen id naming another class is refused too
    other = _teach(svc, 1, _posture(1))
    svc.handlers["outcome"](_outcome("a-1", cid, "primary", True, m=1, level=90.0))
    (ack,) = svc.take("stored")
    assert (
        ack["stored"] is False and f"recorded antigen a-1 into {other}, not {cid}" in ack["reason"]
    )
    after = svc.book.get_class(cid)
    np.testing.assert_array_equal(after["best_antibody"], before["best_antibody"])
    assert after["repertoire"]["antibodies"].shape == (10, 5, 2)
    np.testing.assert_array_equal(after["policy"]["q"], before["policy"]["q"])
    assert after["outcomes"] == before["outcomes"] and svc.book.stored("x")["stored"] is False


def test_a_secondary_outcome_never_replaces_what_memory_answered_from(svc: FakeService) -> None:
    cid = _teach(svc, 0, REST)
    svc.handlers["antigen"](_antigen(1, REST + 0.2))
    assert svc.take("recall")[0]["hit"]
    svc.handlers["outcome"](_outcome("a-1", cid, "secondary", True, m=1, level=90.0))
    assert svc.take("stored")[0]["stored"]
    got = svc.book.get_class(cid)
    assert got["repertoire"]["antibodies"].shape == (10, 5, 2) and got["success_count"] == 2


def test_an_outcome_resent_after_a_restart_is_kept(tmp_path: Path) -> None:
    svc = _build(tmp_path)
    svc.handlers["antigen"](_antigen(0, REST))
    cid = svc.take("recall")[0]["class_id"]
    svc.close()
    svc = _build(tmp_path)  # the trainer resends the outcome before the glove the antigen
    try:
        svc.handlers["outcome"](_outcome("a-0", cid, "primary", True, m=3))
        (ack,) = svc.take("stored")
        assert ack["stored"] is True and svc.book.get_class(cid)["status"] == "ready"
    finally:
        svc.close()


# -- maturation -------------------------------------------------------------------------------


def test_a_failed_secondary_matures_the_class(svc: FakeService) -> None:
    cid = _teach(svc, 0, REST)
    old = svc.book.get_class(cid)
    svc.handlers["antigen"](_antigen(1, REST + 0.3, "cube:0.05,friction=0.3"))
    assert svc.take("recall")[0]["hit"]
    svc.handlers["outcome"](_outcome("a-1", cid, "secondary", False))
    (ack,) = svc.take("stored")
    assert ack["stored"] and ack["response"] == "secondary" and ack["maturing"] == "a-1~m"
    (miss,) = svc.take("recall")  # a new primary response into the class, under its own id
    assert (miss["antigen_id"], miss["hit"], miss["class_id"]) == ("a-1~m", False, cid)
    assert miss["object"] == "cube:0.05,friction=0.3" and miss["mature"]["from_antigen"] == "a-1"
    np.testing.assert_array_equal(miss["antigen"], REST + 0.3)
    np.testing.assert_array_equal(miss["seeds"], old["repertoire"]["antibodies"])
    assert "a-1~m" in svc.outboxes["cloner"]
    assert svc.book.get_class(cid)["maturing"] == "a-1~m"
    # another failure while it matures starts no second maturation
    svc.handlers["antigen"](_antigen(2, REST + 0.4, "cube:0.05,friction=0.3"))
    svc.take("recall")
    svc.handlers["outcome"](_outcome("a-2", cid, "secondary", False))
    assert "maturing" not in svc.take("stored")[0] and svc.take("recall") == []
    # the matured grasp succeeds: it replaces the class's best, repertoire and policy
    svc.handlers["outcome"](_outcome("a-1~m", cid, "primary", True, m=5, level=30.0))
    (ack,) = svc.take("stored")
    assert ack["stored"] and ack["response"] == "matured"
    assert ack["changed"] == ["best", "repertoire", "policy"]
    got = svc.book.get_class(cid)
    assert got["best_antibody"][0, 0] == 30.0 and got["repertoire"]["antibodies"].shape[0] == 5
    assert got["matured"] == 1 and got["fail_streak"] == 0 and got["maturing"] is None
    stored = svc.book.stored("a-1~m")["outcome"]
    assert stored["response"] == "matured" and stored["maturation"]["improved"] is True
    # the next take is answered from the matured class
    svc.handlers["antigen"](_antigen(3, REST + 0.3, "cube:0.05,friction=0.3"))
    (hit,) = svc.take("recall")
    assert hit["hit"] and hit["best"][0, 0] == 30.0 and hit["policy"]["q"][0, 0] == 30.0


def test_a_matured_grasp_that_fails_too_keeps_the_class(svc: FakeService) -> None:
    cid = _teach(svc, 0, REST)
    before = svc.book.get_class(cid)
    svc.handlers["antigen"](_antigen(1, REST))
    svc.take("recall")
    svc.handlers["outcome"](_outcome("a-1", cid, "secondary", False))
    svc.take("stored"), svc.take("recall")
    svc.handlers["outcome"](_outcome("a-1~m", cid, "matured", False, m=5, level=30.0))
    (ack,) = svc.take("stored")
    assert ack["stored"] and ack["response"] == "matured" and ack["changed"] == []
    got = svc.book.get_class(cid)
    np.testing.assert_array_equal(got["best_antibody"], before["best_antibody"])
    assert got["repertoire"]["antibodies"].shape[0] == 10 and got["fail_streak"] == 1


def test_a_matured_outcome_for_no_maturation_is_refused(svc: FakeService) -> None:
    cid = _teach(svc, 0, REST)
    svc.handlers["outcome"](_outcome("a-0~m", cid, "matured", True, m=1, level=90.0))
    assert svc.take("stored")[0]["stored"] is False


def test_a_class_that_keeps_failing_is_re_taught_not_recalled(svc: FakeService) -> None:
    cid = _teach(svc, 0, REST)
    book = svc.book
    svc.handlers["antigen"](_antigen(1, REST))
    svc.take("recall")
    svc.handlers["outcome"](_outcome("a-1", cid, "secondary", False))  # 1 in a row
    svc.take("stored"), svc.take("recall")
    svc.handlers["outcome"](_outcome("a-1~m", cid, "matured", False, m=3))  # did not help
    assert book.get_class(cid)["fail_streak"] == 1
    for n in (2, 5):  # 2, then 3 failed takes in a row
        svc.handlers["antigen"](_antigen(n, REST))
        assert svc.take("recall")[-1]["hit"]
        svc.handlers["outcome"](_outcome(f"a-{n}", cid, "secondary", False))
        svc.take("stored")
        if n == 2:  # the second failure matures the class again
            assert [r["antigen_id"] for r in svc.take("recall")] == ["a-2~m"]
            svc.handlers["outcome"](_outcome("a-2~m", cid, "matured", False, m=3))
    assert svc.take("recall") == []  # no maturation for a failing class
    got = book.get_class(cid)
    assert got["status"] == "failing" and got["fail_streak"] == 3
    assert "3 responses in a row failed" in got["status_reason"]
    assert book.stats()["n_failing"] == 1
    # the next demonstration re-teaches it: a primary response into the class
    svc.handlers["antigen"](_antigen(3, REST))
    (miss,) = svc.take("recall")
    assert (miss["hit"], miss["class_id"]) == (False, cid) and "mature" not in miss
    svc.handlers["outcome"](_outcome("a-3", cid, "primary", True, m=4, level=40.0))
    got = book.get_class(cid)
    assert got["status"] == "ready" and got["fail_streak"] == 0
    svc.handlers["antigen"](_antigen(4, REST))
    assert [r["hit"] for r in svc.take("recall")] == [True]


def test_repeated_successes_strengthen_a_class(tmp_path: Path) -> None:
    config = MemoryConfig(cluster_on_store=False)
    assert forgetting.reference_strength(2, config, successes=2) == 3.0
    assert forgetting.strength(0.0, 0, 1.0, config, successes=6) == config.max_strength
    with MemoryBook.open(tmp_path / "m.sqlite", config) as book:
        cid = book.observe(REST, {"antigen_id": "a-0"}, now=0.0).class_id
        idle = book.observe(_posture(3), {"antigen_id": "a-9"}, now=0.0).class_id
        book.store_outcome(cid, _repertoire(3, 10.0), None, {}, now=0.0, result="success")
        for n in range(1, 4):
            book.observe(REST, {"antigen_id": f"a-{n}"}, now=float(n))
            book.store_outcome(cid, {}, None, {}, now=float(n), result="success")
        assert book.get_class(cid)["success_count"] == 4
        usage = {u["id"]: u for u in book.store.usage()}
        _, strengths = forgetting.plan(usage.values(), 3.0, config)
        assert strengths[cid] == config.max_strength and strengths[idle] == 1.0


# -- the schema ---------------------------------------------------------------------------------


def test_a_version_2_file_is_upgraded_and_knows_its_antigens(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    with MemoryBook.open(path) as book:
        cid = book.observe(REST, {"antigen_id": "a-0", "object": "cube:0.05"}).class_id
        book.store_outcome(cid, _repertoire(3, 10.0), None, {"antigen_id": "a-0", "success": True})
        book.observe(REST, {"antigen_id": "a-1", "object": "cube:0.05"})
    _downgrade_to_v2(path)
    with MemoryStore(path) as store:
        assert store._db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 3
        assert store.seen_antigen("a-1")["class_id"] == cid
        assert store.seen_antigen("a-1")["response"] == "secondary"
        assert store.get_summary(cid)["success_count"] == 1
        plan = store._db.execute(
            "EXPLAIN QUERY PLAN SELECT class_id FROM antigens_seen WHERE antigen_id = ?", ("a",)
        ).fetchall()
        assert "antigens_by_id" in str(plan)


def test_a_response_whose_grasp_never_ran_is_stored_but_not_a_failure(svc: FakeService) -> None:
    """No hand to execute on (a real hand unplugged): the teach ends, but the class's grasp
    was not tried, so no failure is counted and no maturation starts."""
    cid = _teach(svc, 0, REST)
    book = svc.book
    for n in (1, 2, 3):  # more than fail_limit such responses in a row
        svc.handlers["antigen"](_antigen(n, REST))
        assert svc.take("recall")[-1]["hit"]
        outcome = _outcome(f"a-{n}", cid, "secondary", False)
        outcome["trial"] = {"error": "hand hand-bridge refused place: no reading"}
        svc.handlers["outcome"](outcome)
        assert svc.take("stored")[0]["stored"]
        assert svc.take("recall") == []  # no maturation
    got = book.get_class(cid)
    assert got["fail_streak"] == 0 and got["status"] != "failing"
    # a grasp that ran and failed still counts
    svc.handlers["antigen"](_antigen(4, REST))
    svc.take("recall")
    svc.handlers["outcome"](_outcome("a-4", cid, "secondary", False))
    svc.take("stored")
    assert book.get_class(cid)["fail_streak"] == 1
