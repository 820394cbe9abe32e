"""The runner's work queue under a burst: held back while the worker catches up, dropped (and
counted) only when the worker is stuck."""

from __future__ import annotations

import queue
import threading
import time

from shared import runner
from shared.bus import BusConfig
from shared.runner import Service


def _service(size: int) -> Service:
    svc = Service("test", BusConfig(connect=["tcp/127.0.0.1:9"], prefix="t"))
    svc.work = queue.Queue(maxsize=size)
    return svc


def test_a_burst_waits_for_a_slow_worker_instead_of_being_dropped(monkeypatch):
    monkeypatch.setattr(runner, "QUEUE_WAIT_S", 2.0)
    svc = _service(2)
    seen: list[int] = []

    def slow_worker() -> None:
        while len(seen) < 6:
            _, _, fn, _, _ = svc.work.get(timeout=5)
            time.sleep(0.05)
            fn()

    t = threading.Thread(target=slow_worker)
    t.start()
    for i in range(6):
        svc.call_soon(lambda i=i: seen.append(i))
    t.join(10)
    assert seen == list(range(6)) and svc.rejected == 0


def test_a_stuck_worker_makes_it_drop_and_count(monkeypatch):
    monkeypatch.setattr(runner, "QUEUE_WAIT_S", 0.05)
    svc = _service(1)
    svc.call_soon(lambda: None)
    svc.call_soon(lambda: None)  # nobody drains: dropped after the wait, and counted
    assert svc.rejected == 1 and svc.work.qsize() == 1
