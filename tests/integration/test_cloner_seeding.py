"""A real cloner process seeds from what was demonstrated, not from the antigen id: the same
posture sent twice under two ids (as a glove restarted between runs would) gets the same
batch; another posture gets another."""

from __future__ import annotations

import queue
import time

import numpy as np
import zenoh

from coda.client import Client
from shared import codec, schemas

POSTURE = np.array([[20.0, 2.5], [45, 1.4], [35, 1.1], [35, 1.0], [50, 0.4]])


def _miss(antigen_id: str, posture: np.ndarray) -> bytes:
    return codec.encode(
        schemas.make(
            "recall",
            antigen_id=antigen_id,
            hit=False,
            class_id=f"c-{antigen_id}",
            affinity=0.0,
            antigen=posture,
            t_antigen=time.time(),
            object="cube:0.05",
        )
    )


def test_the_same_demonstration_under_another_id_gets_the_same_batch(procs):
    procs.service("cloner", "cloner-a")
    bus = procs.bus()
    batches: queue.Queue = queue.Queue()
    with Client(bus) as client:
        client.wait_alive({"cloner": 1}, 30)
        client.session.declare_subscriber(
            bus.keys.antibodies("*"),
            lambda s: batches.put(schemas.parse(s.payload.to_bytes(), "antibodies")),
        )
        # the route from the cloner's publisher to this subscriber is there once a warm-up
        # recall's batch comes back (a fixed sleep was not always long enough)
        warm = POSTURE.copy()
        warm[0, 0] += 10.0
        deadline = time.monotonic() + 30
        for n in range(1000):  # a new id each time: the cloner answers an id once
            warm_id = f"glove-warmup-{n}"
            client.session.put(bus.keys.recall(warm_id), _miss(warm_id, warm))
            try:
                batches.get(timeout=1.0)
                break
            except queue.Empty:
                assert time.monotonic() < deadline, procs.log("cloner-a")
        moved = POSTURE.copy()
        moved[1, 0] += 2.0
        for antigen_id, posture in (
            ("glove-1a2b3c4d-0", POSTURE),
            ("glove-9f8e7d6c-0", POSTURE),
            ("glove-9f8e7d6c-1", moved),
        ):
            client.session.put(
                bus.keys.recall(antigen_id),
                _miss(antigen_id, posture),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        got = {}
        while len(got) < 3:  # a warm-up batch sent again by the cloner's outbox is skipped
            b = batches.get(timeout=30)
            if not b["antigen_id"].startswith("glove-warmup-"):
                got[b["antigen_id"]] = b
    first, again, other = (
        got[k] for k in ("glove-1a2b3c4d-0", "glove-9f8e7d6c-0", "glove-9f8e7d6c-1")
    )
    assert first["seed"] == again["seed"]
    assert np.array_equal(first["antibodies"], again["antibodies"])
    assert other["seed"] != first["seed"]
    assert not np.array_equal(other["antibodies"], first["antibodies"])
    assert procs.stop("cloner-a") == 0
