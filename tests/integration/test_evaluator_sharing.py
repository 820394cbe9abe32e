"""Two evaluators and two hand simulators share one batch; stopping the owning evaluator and
killing a hand mid-batch still yields exactly one complete repertoire."""

from __future__ import annotations

import queue
import signal
import time

import numpy as np
from conftest import put_batch

from coda.client import Client
from services.cloner.cloning import CloneConfig, clone
from services.evaluator.sharing import owner
from services.glove.recording import extract
from shared import schemas


def test_stop_one_evaluator_and_one_hand_mid_batch(procs, wait_for):
    for hand in ("hand-a", "hand-b"):
        procs.service("hand", hand, "--rate", "2")
    for ev in ("ev-a", "ev-b"):
        procs.service("evaluator", ev, "--trial-budget", "48", "--top-k", "16")
    bus = procs.bus()
    ex = extract("data/demos/cube-p1.csv")
    antigen_id = next(
        f"share-{i}" for i in range(100) if owner(f"share-{i}", ["ev-a", "ev-b"]) == "ev-a"
    )
    batch = clone(ex.antigen, CloneConfig(n=500), np.random.default_rng(0))
    repertoires: queue.Queue = queue.Queue()
    with Client(bus) as client:
        client.wait_alive({"hand": 2, "evaluator": 2}, 40)
        time.sleep(1.0)  # let each evaluator see the other's token
        client.session.declare_subscriber(
            bus.keys.repertoire("*"),
            lambda s: repertoires.put(schemas.parse(s.payload.to_bytes(), "repertoire")),
        )
        put_batch(client.session, bus, antigen_id, ex.antigen, batch)
        wait_for(
            lambda: "trials on" in procs.log("hand-a") or "trials on" in procs.log("hand-b"),
            30,
            "the first trials",
        )
        assert procs.stop("ev-a") == 0  # the owner stops mid-batch
        procs.stop("hand-b", signal.SIGKILL)  # and a simulator dies
        rep = repertoires.get(timeout=120)
        assert rep["antigen_id"] == antigen_id
        assert rep["stats"]["evaluator"] == "ev-b"
        assert len(rep["antibodies"]) > 0 and rep["trials_used"] > 0
        assert len(rep["trials"]) == len(rep["antibodies"])
        assert all("success" in t for t in rep["trials"])
        time.sleep(2.0)
        assert repertoires.empty(), "the batch was evaluated twice"
    assert procs.stop("ev-b") == 0
