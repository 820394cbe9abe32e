"""1,000 malformed payloads on the antigen key: every one rejected on the errors key, every
service still alive, and a valid demonstration still processed afterwards."""

from __future__ import annotations

import threading

import msgpack
import numpy as np
import zenoh

from coda.client import Client
from shared import codec
from shared.keys import SERVICES


def malformed(i: int) -> bytes:
    good = dict(
        schema="antigen",
        v=1,
        antigen_id=f"bad-{i}",
        glove="fuzz",
        seq=i,
        t=1.0,
        posture=np.array([[30.0, 2.0]] * 5),
        object="cube:0.05",
    )
    kind = i % 8
    if kind == 0:
        return bytes(np.random.default_rng(i).integers(0, 256, 64, dtype=np.uint8))
    if kind == 1:
        return codec.encode(dict(good, schema="outcome"))
    if kind == 2:
        return codec.encode(dict(good, posture=np.full((5, 2), np.nan)))
    if kind == 3:
        return codec.encode(dict(good, posture=np.zeros((3, 2))))
    if kind == 4:
        return codec.encode(dict(good, posture=np.full((5, 2), 1e6)))
    if kind == 5:
        return msgpack.packb([1, 2, 3])
    if kind == 6:
        return codec.encode(dict(good, v=99))
    return codec.encode(dict(good, object="blob:7"))


def test_a_thousand_malformed_payloads(system, wait_for):
    payloads = [malformed(i) for i in range(995)]
    # past the codec's limit, within the transport's (a larger one Zenoh drops itself: below)
    payloads += [b"\x00" * (codec.MAX_MESSAGE_BYTES + 100_000)] * 5
    errors: list[dict] = []
    lock = threading.Lock()

    def on_error(sample: zenoh.Sample) -> None:
        with lock:
            errors.append(codec.decode(sample.payload.to_bytes()))

    with zenoh.open(system.bus().zenoh_config()) as session:
        sub = session.declare_subscriber(f"{system.prefix}/errors/memory", on_error)
        pub = session.declare_publisher(
            f"{system.prefix}/antigen/fuzz/0", congestion_control=zenoh.CongestionControl.BLOCK
        )
        for payload in payloads:
            pub.put(payload)
        wait_for(lambda: len(errors) >= len(payloads), 60, "1000 rejections on the errors key")
        sub.undeclare()
    assert len(errors) == len(payloads)
    reasons = [e["reason"] for e in errors]
    assert all(e["schema"] == "error" and e["service"] == "memory" for e in errors)
    assert sum("not msgpack" in r for r in reasons) >= 100
    assert any("NaN" in r for r in reasons) and any("shape" in r for r in reasons)
    assert any("exceeds" in r for r in reasons) and any("schema" in r for r in reasons)
    assert any("antigen.object" in r for r in reasons)

    with Client(system.bus()) as client:
        assert {s for s, _ in client.alive()} == set(SERVICES)
    outcome = system.teach("data/demos/sphere.json")
    assert outcome["response"] in ("primary", "secondary") and "success" in outcome


def test_a_message_past_the_codec_limit_is_dropped_by_the_router_and_the_link_lives(procs):
    """Held to the codec's limit in the transport (shared.bus.MAX_RX_BYTES), the router drops a
    20 MB put without buffering it for anyone, and what comes after still arrives."""
    import queue
    import time

    from shared.bus import open_session

    got: queue.Queue = queue.Queue()
    with open_session(procs.bus()) as sub, open_session(procs.bus()) as pub:
        sub.declare_subscriber("big/**", lambda s: got.put(len(s.payload.to_bytes())))
        # the route is there once a small put arrives (a fixed sleep lost the first put now
        # and then on a busy machine)
        deadline = time.monotonic() + 10
        while got.empty() and time.monotonic() < deadline:
            pub.put("big/ping", b"p")
            time.sleep(0.1)
        assert not got.empty(), "the subscriber never received a put"
        time.sleep(0.5)
        while not got.empty():
            got.get()
        # BLOCK, as the services send what must arrive: with the default DROP the 2 MB put
        # was dropped now and then on a busy machine while the 20 MB one still filled the
        # publisher's queue (CI failed on it once), which says nothing about the router
        for n in (1_000_000, 20_000_000, 2_000_000):
            pub.put("big/x", b"x" * n, congestion_control=zenoh.CongestionControl.BLOCK)
        sizes = [got.get(timeout=10), got.get(timeout=10)]
        time.sleep(1.0)
        assert sizes == [1_000_000, 2_000_000] and got.empty()
