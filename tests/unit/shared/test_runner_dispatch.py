"""The runner's dispatch: a message that finds the service idle is handled at once on the
thread it arrived on; one that finds a handler running waits in the queue, and none
overtakes a message that came before it."""

from __future__ import annotations

import threading

import numpy as np

from shared import codec, schemas
from shared.bus import BusConfig
from shared.runner import Service


def _service() -> Service:
    return Service("test", BusConfig(connect=["tcp/127.0.0.1:9"], prefix="t"))


def _cmd(seq: int) -> bytes:
    return codec.encode(schemas.make("hand_cmd", seq=seq, angles_deg=np.full(5, 10.0)))


def _item(handler, seq: int) -> tuple:
    return ("msg", "hand_cmd", handler, "t/hand/h/cmd", _cmd(seq))


def _drain(svc: Service) -> None:
    """What the worker does with each queued item."""
    while not svc.work.empty():
        with svc._handling:
            svc._handle(svc.work.get_nowait())
            svc._pending -= 1


def test_an_idle_service_handles_on_the_arriving_thread():
    svc = _service()
    seen = []
    svc._deliver(_item(lambda m: seen.append((m["seq"], threading.get_ident())), 7))
    assert seen == [(7, threading.get_ident())]
    assert svc.work.empty() and svc._pending == 0


def test_a_busy_service_queues_and_keeps_arrival_order():
    svc = _service()
    seen: list[int] = []

    def handler(m: dict) -> None:
        seen.append(m["seq"])

    with svc._handling:  # a handler is running
        svc._deliver(_item(handler, 1))
        svc._deliver(_item(handler, 2))
    assert seen == [] and svc._pending == 2
    svc._deliver(_item(handler, 3))  # idle again, but 1 and 2 wait: 3 must not overtake
    assert seen == [] and svc._pending == 3
    _drain(svc)
    assert seen == [1, 2, 3] and svc._pending == 0
    svc._deliver(_item(handler, 4))  # nothing queued: at once
    assert seen == [1, 2, 3, 4]


def test_a_bad_message_on_the_fast_path_is_rejected_and_the_next_one_handled():
    svc = _service()
    seen: list[int] = []
    svc._deliver(("msg", "hand_cmd", lambda m: seen.append(m["seq"]), "t/k", b"\xc1junk"))
    svc._deliver(_item(lambda m: seen.append(m["seq"]), 5))
    assert svc.rejected == 1 and seen == [5]


def test_a_failing_handler_does_not_leave_the_service_busy():
    svc = _service()

    def boom(m: dict) -> None:
        raise RuntimeError("handler bug")

    svc._deliver(_item(boom, 1))
    assert svc.rejected == 1
    assert svc._handling.acquire(blocking=False)
    svc._handling.release()


def test_nothing_is_handled_after_stop():
    svc = _service()
    seen = []
    svc.stop()
    svc._deliver(_item(lambda m: seen.append(m), 1))
    assert seen == [] and svc.work.empty()


class _Payload:
    def __init__(self, data: bytes):
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    def __init__(self, data: bytes, key: str = "t/hand/h/cmd"):
        self.payload, self.key_expr = _Payload(data), key


class _Session:
    """Keeps the callback a subscription declares, so that a test can call it as Zenoh does."""

    def __init__(self):
        self.callbacks = []

    def declare_subscriber(self, key, callback):
        self.callbacks.append(callback)
        return None


def _subscribed(handler, inline: bool = True) -> tuple[Service, object]:
    svc = _service()
    svc.session = _Session()
    svc.subscribe("t/hand/h/cmd", "hand_cmd", handler, inline=inline)
    return svc, svc.session.callbacks[0]


def test_the_subscription_path_handles_queues_and_rejects_like_deliver():
    seen: list[int] = []
    svc, on_sample = _subscribed(lambda m: seen.append(m["seq"]))
    on_sample(_Sample(_cmd(1)))
    assert seen == [1]
    with svc._handling:
        on_sample(_Sample(_cmd(2)))
    assert seen == [1] and svc._pending == 1
    on_sample(_Sample(_cmd(3)))  # must wait behind 2
    assert seen == [1]
    _drain(svc)
    assert seen == [1, 2, 3]
    on_sample(_Sample(b"\xc1junk"))
    assert svc.rejected == 1 and seen == [1, 2, 3]
    svc.stop()
    on_sample(_Sample(_cmd(4)))
    assert seen == [1, 2, 3]


def test_queued_shows_the_waiting_messages_of_one_schema_and_skips_a_bad_one():
    svc = _service()
    with svc._handling:  # a long handler is running
        svc._deliver(_item(print, 1))
        svc._deliver(("msg", "hand_cmd", print, "t/hand/h/cmd", b"\x00not msgpack"))
        svc.call_soon(lambda: None)
        svc._deliver(_item(print, 2))
        assert [m["seq"] for m in svc.queued("hand_cmd")] == [1, 2]
        assert svc.queued("antibodies") == []
    assert svc._pending == 4  # looking took nothing out of the queue


def test_a_subscription_not_inline_hands_even_an_idle_message_to_the_worker():
    seen: list[int] = []
    svc, on_sample = _subscribed(lambda m: seen.append(m["seq"]), inline=False)
    on_sample(_Sample(_cmd(1)))
    assert seen == [] and [m["seq"] for m in svc.queued("hand_cmd")] == [1]
    _drain(svc)
    assert seen == [1]
    svc.stop()
    on_sample(_Sample(_cmd(2)))
    assert svc.work.empty()


def test_an_instance_id_that_no_message_could_carry_is_refused_at_start():
    import subprocess
    import sys

    for bad, says in (("hand 1", "has a space"), ("x" * 101, "at most 100 characters")):
        run = subprocess.run([sys.executable, "-m", "services.cloner", "--id", bad],
                             capture_output=True, text=True, timeout=60)
        assert run.returncode == 2 and says in run.stderr, run.stderr
