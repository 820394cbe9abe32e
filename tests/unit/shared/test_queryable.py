"""Service.queryable parses a query as subscribe parses a message: a good one reaches its
handler and the handler's reply goes back; a bad one gets an error reply naming the field,
reported on the errors key, and the service goes on (no network: a stand-in query)."""

from __future__ import annotations

import numpy as np
import pytest

from shared import codec, schemas
from shared.bus import BusConfig
from shared.runner import QueryRequest, Reply, Service, query_params


class Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class FakeQuery:
    """What Service.answer uses of zenoh.Query, recording the replies."""

    def __init__(self, key: str, payload: bytes | None = None, parameters: str = "") -> None:
        self.key_expr = key
        self.selector = key + (f"?{parameters}" if parameters else "")
        self.parameters = parameters
        self.payload = None if payload is None else Payload(payload)
        self.ok: list[tuple] = []
        self.err: list[tuple] = []

    def reply(self, key, payload, encoding=None) -> None:
        self.ok.append((str(key), payload, encoding))

    def reply_err(self, payload, encoding=None) -> None:
        self.err.append((payload, encoding))


def _service() -> tuple[Service, list]:
    svc = Service("hand", BusConfig(connect=["tcp/127.0.0.1:9"], prefix="t"))
    published: list = []
    svc.publish = lambda key, message, block=True, hold=True: published.append((key, message))
    return svc, published


def _scene(**fields) -> bytes:
    return codec.encode({"schema": "scene", "v": 1, **fields})


def test_a_good_query_reaches_its_handler_and_its_reply_goes_back():
    svc, published = _service()
    seen = []

    def handler(msg: dict) -> dict:
        seen.append(msg)
        return schemas.make("scene_reply", hand="h", action=msg["action"], result={})

    q = FakeQuery("t/hand/h/scene", _scene(action="open"))
    svc.answer(q, "scene", handler)
    assert seen[0]["action"] == "open" and not q.err
    assert codec.decode(q.ok[0][1])["action"] == "open" and not published


def test_a_bad_query_gets_an_error_reply_naming_the_field():
    svc, published = _service()
    called = []
    for query, says in [
        (FakeQuery("t/hand/h/scene", _scene(action="dance")), "scene.action: 'dance'"),
        (FakeQuery("t/hand/h/scene", _scene(action="place", seed=-1)), "scene.seed"),
        (FakeQuery("t/hand/h/scene"), "scene: the query carries no payload"),
        (FakeQuery("t/hand/h/scene", b"\xc1junk"), "scene:"),
    ]:
        svc.answer(query, "scene", called.append)
        assert not query.ok and len(query.err) == 1
        report = codec.decode(query.err[0][0])
        assert report["schema"] == "error" and says in report["reason"], report["reason"]
        assert says in published[-1][1]["reason"] and published[-1][0] == "t/errors/hand"
    assert not called and svc.rejected == 4


def test_a_handler_that_fails_answers_with_the_reason_and_the_service_goes_on():
    svc, _ = _service()

    def refuses(msg: dict) -> dict:
        raise schemas.MessageError("trial_request.seeds: 2 seeds for 3 postures")

    def crashes(msg: dict) -> dict:
        raise RuntimeError("pybullet went away")

    request = codec.encode(schemas.make("trial_request", object="cube:0.05",
                                        postures=np.full((3, 5, 2), 1.0),
                                        seeds=np.arange(2), jitter_m=0.0))
    for handler, says in [(refuses, "2 seeds for 3 postures"),
                          (crashes, "RuntimeError: pybullet went away")]:
        q = FakeQuery("t/hand/h/trial", request)
        svc.answer(q, "trial_request", handler)
        assert says in codec.decode(q.err[0][0])["reason"]


def test_a_selector_query_gets_its_parameters_and_may_answer_in_its_own_format():
    svc, published = _service()
    seen = []

    def handler(request: QueryRequest) -> Reply:
        seen.append(request)
        if "bad" in request.params:
            return Reply(b'{"status": 400}', "application/json", error="memory: bad parameter")
        return Reply(b'{"status": 200}', "application/json", key="t/memory/stats")

    q = FakeQuery("t/memory/match", parameters="angles=1,2,3,4,5&forces=1,1,1,1,1;format=json")
    svc.answer(q, None, handler)
    assert seen[0] == QueryRequest("t/memory/match", {
        "angles": "1,2,3,4,5", "forces": "1,1,1,1,1", "format": "json"})
    assert q.ok == [("t/memory/stats", b'{"status": 200}', "application/json")]
    bad = FakeQuery("t/memory/match", parameters="bad=1")
    svc.answer(bad, None, handler)
    assert bad.err == [(b'{"status": 400}', "application/json")] and not bad.ok
    assert published[-1][1]["reason"] == "memory: bad parameter"


def test_query_parameters_split_on_semicolon_and_ampersand():
    assert query_params("a=1&b=2;c=") == {"a": "1", "b": "2", "c": ""}
    assert query_params("") == {} and query_params(None) == {}
    with pytest.raises(schemas.MessageError, match="parameter 'angles' is given twice"):
        query_params("angles=1,2,3,4,5&forces=1,1,1,1,1&angles=9,9,9,9,9")


def test_an_error_reply_says_when_the_object_itself_was_refused():
    """A caller tells an object no hand can place from a hand's trouble by the report's
    `refused`, not by its text."""
    svc, published = _service()

    def too_wide(msg: dict) -> dict:
        raise schemas.MessageError("object spec 'cube:0.15': too wide", schemas.MessageError.OBJECT)

    def silent(msg: dict) -> dict:
        raise schemas.MessageError("hand on /dev/x sent no reading")

    for handler, refused in [(too_wide, "object"), (silent, None)]:
        q = FakeQuery("t/hand/h/scene", _scene(action="open"))
        svc.answer(q, "scene", handler)
        report = codec.decode(q.err[0][0])
        assert report.get("refused") == refused and published[-1][1]["reason"] == report["reason"]
