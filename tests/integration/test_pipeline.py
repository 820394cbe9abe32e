"""The walking skeleton, end to end through real processes on a real router."""

from __future__ import annotations

import json
import os
from pathlib import Path

import zenoh

from coda.client import Client
from shared import codec
from shared.keys import SERVICES

ROOT = Path(__file__).resolve().parents[2]


def test_six_services_are_live_by_liveliness(system):
    with Client(system.bus()) as client:
        services = {s for s, _ in client.alive()}
    assert services == set(SERVICES)


def test_a_demonstration_is_taught_and_stored(system, wait_for):
    outcome = system.teach("data/demos/cube.json")
    assert outcome["response"] == "primary"
    assert outcome["class_id"].startswith("c-")
    for field in ("success", "latency_s", "best", "repertoire_size", "repertoire_success_rate"):
        assert field in outcome
    assert outcome["repertoire_size"] > 0
    assert set(outcome["best"]) >= {"angles_deg", "forces_n", "reward", "affinity"}
    # the trainer read `coda up --service-config trainer=FILE` (conftest: 3 grip episodes)
    assert outcome["stages"]["grip_episodes"] == 3

    def stored():
        done = system.coda("query", f"memory/class/{outcome['class_id']}", "--json")
        if done.returncode != 0:
            return None
        return json.loads(done.stdout)[0]["value"]["class"]

    cls = wait_for(stored, 15, "the class to be stored")
    assert cls["id"] == outcome["class_id"]
    # glove_id is the source that published it (the key's); the file's glove is kept beside
    assert cls["person_id"] == "p1" and cls["glove_id"] == "glove"
    assert cls["meta"]["recorded_with"] == "sim-glove-1"

    # an independent zenoh client, not the coda CLI, sees the memory store
    with zenoh.open(system.bus().zenoh_config()) as session:
        replies = list(session.get(f"{system.prefix}/memory/**", timeout=5.0))
        assert replies and all(r.ok is not None for r in replies)
        stats = codec.decode(replies[0].ok.payload.to_bytes())
        assert stats["n_classes"] >= 1
        json_reply = list(session.get(f"{system.prefix}/memory/classes?format=json", timeout=5.0))
        classes = json.loads(json_reply[0].ok.payload.to_bytes())["classes"]
        assert outcome["class_id"] in {c["id"] for c in classes}

    again = system.teach("data/demos/cube.json")
    assert again["response"] == "secondary"
    assert again["class_id"] == outcome["class_id"]


def test_bad_query_gets_an_error_reply_that_says_why(system):
    done = system.coda("query", "memory/match?angles=1,2,x", "--json")
    assert done.returncode == 1
    reply = json.loads(done.stdout)[0]
    assert reply["ok"] is False and "angles" in json.dumps(reply["value"])


def test_coda_errors_shows_what_a_service_refused(system):
    """An operator sees the refusals the docs point to (`<p>/errors/*`) without writing code."""
    import subprocess
    import sys
    import time

    env = {**os.environ, "CODA_PREFIX": system.prefix, "CODA_CONNECT": system.endpoint}
    watch = subprocess.Popen(
        [sys.executable, "-m", "coda.cli", "errors", "--count", "1", "--duration", "60"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        time.sleep(3.0)  # subscribed by then (it says so on stderr)
        with zenoh.open(system.bus().zenoh_config()) as session:
            session.put(f"{system.prefix}/antigen/g/1", b"not a message")
        out, err = watch.communicate(timeout=60)
    finally:
        watch.kill()
    assert watch.returncode == 0, err
    assert "coda errors: watching" in err
    assert " refused " in out and "antigen/g/1: " in out and "msgpack" in out, out
