"""The memory store as a process: kill -9 and restart lose nothing acknowledged; a corrupt file
is refused; an independent Zenoh client reads it."""

from __future__ import annotations

import json
import queue
import signal
import time

import numpy as np
import zenoh

from shared import codec, schemas


def _antigen(i: int, antigen_id: str | None = None) -> bytes:
    posture = np.column_stack([np.full(5, 5.0 + 7.0 * i), np.full(5, 0.5 + 0.1 * i)])
    return codec.encode(
        schemas.make(
            "antigen",
            antigen_id=antigen_id or f"g-{i}",
            glove="g",
            seq=i,
            t=time.time(),
            posture=posture,
            object="cube:0.05",
        )
    )


def _classes(bus) -> list[dict]:
    with zenoh.open(bus.zenoh_config()) as session:
        replies = list(session.get(f"{bus.prefix}/memory/classes?format=json", timeout=5))
    assert replies and replies[0].ok is not None
    return json.loads(replies[0].ok.payload.to_bytes())["classes"]


def test_kill_9_and_restart_keep_every_acknowledged_class(procs, tmp_path, wait_for):
    data = tmp_path / "mem"
    procs.service("memory", "memory", "--data-dir", str(data))
    bus = procs.bus()
    recalls: queue.Queue = queue.Queue()
    with zenoh.open(bus.zenoh_config()) as session:
        session.declare_subscriber(
            bus.keys.recall("*"), lambda s: recalls.put(codec.decode(s.payload.to_bytes()))
        )
        wait_for(
            lambda: list(session.liveliness().get(bus.keys.alive_all("memory"), timeout=1)),
            30,
            "memory to be live",
        )
        acked = {}
        for i in range(8):
            session.put(
                bus.keys.antigen("g", i),
                _antigen(i),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            recall = recalls.get(timeout=10)  # the recall is the acknowledgement
            acked[recall["antigen_id"]] = recall["class_id"]
        assert len(set(acked.values())) == 8
    procs.stop("memory", signal.SIGKILL)
    assert procs.procs["memory"].returncode == -signal.SIGKILL

    procs.service("memory", "memory", "--data-dir", str(data))
    classes = wait_for(lambda: _safe(_classes, bus), 30, "memory to answer after restart")
    assert set(acked.values()) <= {c["id"] for c in classes}
    # a repeat of a stored antigen is recognised after the restart
    with zenoh.open(bus.zenoh_config()) as session:
        got: queue.Queue = queue.Queue()
        session.declare_subscriber(
            bus.keys.recall("*"), lambda s: got.put(codec.decode(s.payload.to_bytes()))
        )
        deadline = time.monotonic() + 10
        for take in range(100):  # a new take until the route to this subscriber is there
            assert time.monotonic() < deadline, "no recall of a stored antigen after restart"
            session.put(bus.keys.antigen("g", 99 + take), _antigen(3, f"g-again-{take}"))
            time.sleep(0.5)
            if not got.empty():
                break
        again = got.get(timeout=10)
        assert again["class_id"] == acked["g-3"]
    assert procs.stop("memory") == 0


def _safe(fn, *args):
    try:
        return fn(*args)
    except (AssertionError, zenoh.ZError):
        return None


def test_a_corrupt_memory_file_is_refused_and_left_alone(procs, tmp_path):
    data = tmp_path / "bad"
    data.mkdir()
    path = data / "memory.sqlite"
    garbage = bytes(range(256)) * 64
    path.write_bytes(garbage)
    proc = procs.service("memory", "memory", "--data-dir", str(data))
    assert proc.wait(30) != 0
    assert "memory.sqlite" in procs.log("memory")
    assert path.read_bytes() == garbage
