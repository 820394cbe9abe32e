"""Memory that learns from use (issue 21), through real processes on a real router: a recalled
grasp that fails on a slippery variant of the object matures the class; a forged outcome
changes nothing (issue 17)."""

from __future__ import annotations

import time

import numpy as np
import zenoh

from coda.client import Client
from shared import codec, schemas

DEMO = "data/demos/cube.json"
# the cube's learnt grasp slips on it (measured here: 0 of 6 placements in-process; with the
# grip table the cube's grasp holds the cube at friction 0.3 in 5 of 6)
SLIPPERY = "cube:0.05,friction=0.2"


def _stored(client: Client, antigen_id: str) -> dict | None:
    replies = client.query(client.keys.memory("stored") + f"?antigen={antigen_id}", timeout=5.0)
    value = replies[0]["value"] if replies[0]["ok"] else {}
    return value if value.get("stored") else None


def _class(client: Client, class_id: str) -> dict:
    return client.query(client.keys.memory("class", class_id), timeout=5.0)[0]["value"]["class"]


def test_a_failed_recall_matures_the_class(system, wait_for):
    """A recalled grasp that fails on a slippery variant starts a maturation of its class,
    recorded as such. Whether the maturation finds a better grasp is measured, not assumed:
    in the object-physics world (1 s hold, two shakes) it did not on this cube at friction
    0.3-0.4 in any run before the grip table (issue 15's closing note); when it does not,
    the class must be left as it was, and when it does, the next take of the variant must
    hold."""
    first = system.teach(DEMO)
    assert first["response"] == "primary" and first["success"], first
    class_id = first["class_id"]
    with Client(system.bus()) as client:
        before = _class(client, class_id)
        failed = system.teach(DEMO, "--object", SLIPPERY)
        assert failed["response"] == "secondary" and failed["class_id"] == class_id
        assert failed["stored"] and not failed["success"], failed  # the teach hears the truth
        maturation = failed["antigen_id"] + "~m"
        matured = wait_for(lambda: _stored(client, maturation), 60, "the class to mature")
        outcome = matured["outcome"]
        assert matured["class_id"] == class_id and outcome["response"] == "matured"
        assert outcome["maturation"]["from_antigen"] == failed["antigen_id"]
        cls = _class(client, class_id)
        assert cls["maturing"] is None
        if not outcome["maturation"]["improved"]:
            assert cls["best_reward"] == before["best_reward"], (before, cls)
            print("maturation did not improve the class (left as it was)")
            return
        assert outcome["success"] and outcome["maturation"]["changed"][:2] == ["best", "repertoire"]
        assert cls["matured"] == 1 and cls["status"] == "ready" and cls["fail_streak"] == 0
    takes = []
    for _ in range(2):  # the closed loop varies run to run on a loaded machine
        again = system.teach(DEMO, "--object", SLIPPERY)
        assert again["response"] == "secondary" and again["class_id"] == class_id
        takes.append(again["success"])
        if again["success"]:
            break
    assert takes[-1], takes


def test_a_forged_outcome_does_not_change_a_class(system, wait_for):
    taught = system.teach("data/demos/hexprism.json")
    class_id = taught["class_id"]
    with Client(system.bus()) as client:
        before = _class(client, class_id)
        acks = []
        sub = client.session.declare_subscriber(
            client.keys.stored("x"), lambda s: acks.append(codec.decode(s.payload.to_bytes()))
        )
        m = 1
        forged = schemas.make(
            "outcome",
            antigen_id="x",
            class_id=class_id,
            response="primary",
            success=True,
            latency_s=0.1,
            best={"angles_deg": [90.0] * 5, "forces_n": [20.0] * 5},
            repertoire_size=m,
            repertoire_success_rate=1.0,
            trial={},
            t_antigen=time.time(),
            repertoire={
                "antibodies": np.tile([90.0, 20.0], (m, 5, 1)),
                "affinity": np.zeros(m),
                "expected_reward": np.ones(m),
                "trial_success": np.ones(m, bool),
                "trial_damage": np.zeros(m, bool),
                "best_index": 0,
                "best_reward": 9.0,
            },
            policy={"q": np.zeros((2, 2), np.float32)},
        )
        client.session.put(
            client.keys.outcome("x"),
            codec.encode(forged),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        wait_for(lambda: acks, 10, "memory to answer the forged outcome")
        sub.undeclare()
        assert acks[0]["stored"] is False and "never recorded antigen x" in acks[0]["reason"]
        after = _class(client, class_id)
    np.testing.assert_array_equal(after["best_antibody"], before["best_antibody"])
    assert len(after["repertoire"]["antibodies"]) == len(before["repertoire"]["antibodies"]) > 1
    assert after["best_reward"] == before["best_reward"]
