"""A maturation gives way to a primary response: the evaluator sets it aside between
generations when a demonstration's batch waits behind it, and runs it again from its start
afterwards, to the same repertoire."""

from __future__ import annotations

import queue

import numpy as np
from conftest import put_batch

from coda.client import Client
from services.cloner.cloning import CloneConfig, clone
from services.glove.recording import extract
from shared import schemas


def _put(client: Client, bus, antigen_id: str, antigen, batch, mature: dict | None) -> None:
    extra = {"mature": mature} if mature else {}
    put_batch(client.session, bus, antigen_id, antigen, batch, class_id="c-y", seed=5, **extra)


def test_a_primary_batch_overtakes_a_running_maturation(procs, wait_for):
    procs.service("hand", "hand-y")
    procs.service("evaluator", "ev-y", "--trial-budget", "40", "--top-k", "8")
    bus = procs.bus()
    ex = extract("data/demos/cube-p1.csv")
    batch = clone(ex.antigen, CloneConfig(n=300), np.random.default_rng(3))
    repertoires: queue.Queue = queue.Queue()
    with Client(bus) as client:
        client.wait_alive({"hand": 1, "evaluator": 1}, 40)
        client.session.declare_subscriber(
            bus.keys.repertoire("*"),
            lambda s: repertoires.put(schemas.parse(s.payload.to_bytes(), "repertoire")),
        )
        _put(client, bus, "y-1~m", ex.antigen, batch, {"from_antigen": "y-1"})
        wait_for(lambda: "trials on" in procs.log("hand-y"), 30, "the maturation's trials")
        _put(client, bus, "y-2", ex.antigen, batch, None)  # a person's demonstration
        first = repertoires.get(timeout=120)
        second = repertoires.get(timeout=120)
        assert [first["antigen_id"], second["antigen_id"]] == ["y-2", "y-1~m"]
        assert first["stats"]["set_aside"] == 0
        assert second["stats"]["set_aside"] >= 1
        assert "set aside for a primary response" in procs.log("ev-y")

        # the same maturation with nothing behind it: the run that was set aside and started
        # again tried the same postures on the same placements
        _put(client, bus, "y-3~m", ex.antigen, batch, {"from_antigen": "y-3"})
        third = repertoires.get(timeout=120)
        assert third["antigen_id"] == "y-3~m" and third["stats"]["set_aside"] == 0
        assert second["trials_used"] == third["trials_used"] > 0
        np.testing.assert_allclose(second["antibodies"], third["antibodies"])
        assert [t["success"] for t in second["trials"]] == [t["success"] for t in third["trials"]]
    assert procs.stop("ev-y") == 0
