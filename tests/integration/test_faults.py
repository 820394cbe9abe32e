"""Faults in the middle of a teach, on real processes and a real router: what survives them.

Each test starts `coda teach` in the background, waits for the cloner's batch (the evaluator
is then running trials on the hands), does the damage, and checks what the teach reports.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import ROOT, System

from coda.bench_faults import pids_of

DEMO = "data/demos/cube.json"


class Teach:
    """`coda teach --json` in the background; its progress lines read as they come."""

    def __init__(self, env: dict, demo: str = DEMO, *extra: str):
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "coda.cli", "teach", demo, "--json", *extra],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.progress: list[str] = []

    def wait_for_line(self, text: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                break
            self.progress.append(line)
            if text in line:
                return
        raise AssertionError(f"teach never printed {text!r}:\n{''.join(self.progress)}")

    def result(self, timeout: float = 120.0) -> tuple[int, dict | None, str, float]:
        out, err = self.proc.communicate(timeout=timeout)
        took = time.monotonic() - self.t0
        try:
            view = json.loads(out)
        except ValueError:
            view = None
        return self.proc.returncode, view, "".join(self.progress) + err, took


def env_for(prefix: str, endpoint: str) -> dict:
    return {**os.environ, "CODA_PREFIX": prefix, "CODA_CONNECT": endpoint}


@pytest.fixture
def two_hands(tmp_path):
    system = System(tmp_path, hands=2).start()
    yield system
    code = system.stop()
    assert code == 0, "coda up exited %s:\n%s" % (code, system.log())


def test_a_second_hand_keeps_a_teach_going_when_the_first_is_killed(two_hands):
    teach = Teach(env_for(two_hands.prefix, two_hands.endpoint))
    teach.wait_for_line("cloner    cloned")
    victims = pids_of("services.hand", two_hands.prefix, "hand-1")
    assert len(victims) == 1, two_hands.log()
    os.kill(victims[0], signal.SIGKILL)
    code, view, err, _ = teach.result()
    assert code == 0, err + two_hands.log()
    assert view["success"] is True and view["stored"] is True
    assert view["response"] == "primary"


def test_a_router_outage_mid_teach_loses_no_demonstration(two_hands):
    teach = Teach(env_for(two_hands.prefix, two_hands.endpoint))
    teach.wait_for_line("cloner    cloned")
    routers = pids_of("router", "--listen", two_hands.endpoint)
    assert len(routers) == 1, two_hands.log()
    os.kill(routers[0], signal.SIGKILL)
    # the supervisor brings the router back on the same port within seconds
    code, view, err, took = teach.result()
    assert code == 0, err + two_hands.log()
    assert view["success"] is True and view["stored"] is True
    assert pids_of("router", "--listen", two_hands.endpoint) not in ([], routers)


def start_all(procs, data_dir: Path) -> None:
    """The six services one by one beside the fixture's router, so memory can stay down."""
    procs.service("memory", "memory", "--data-dir", str(data_dir))
    for service in ("hand", "cloner", "evaluator", "trainer", "glove"):
        procs.service(service, service)
    from coda.client import Client

    with Client(procs.bus()) as client:
        client.wait_alive(
            {s: 1 for s in ("memory", "hand", "cloner", "evaluator", "trainer", "glove")}, 60.0
        )


def test_memory_gone_mid_teach_fails_the_teach_naming_it_and_the_class_completes_later(
    procs, tmp_path, wait_for
):
    start_all(procs, tmp_path / "data")
    teach = Teach(env_for(procs.prefix, procs.endpoint))
    teach.wait_for_line("cloner    cloned")
    t_kill = time.monotonic()
    procs.stop("memory", signal.SIGKILL)
    code, view, err, _ = teach.result()
    took = time.monotonic() - t_kill
    assert code == 1 and "memory is not live" in err, err
    assert took < 10.0, f"the teach took {took:.1f} s to notice memory was gone"

    # back again: the trainer still keeps the outcome it could not hand over, and sends it
    procs.service("memory", "memory", "--data-dir", str(tmp_path / "data"))
    from coda.client import Client

    with Client(procs.bus()) as client:
        client.wait_alive({"memory": 1}, 30.0)

        def completed():
            classes = client.query(client.keys.memory("classes"))[0]["value"]["classes"]
            return classes and all(c.get("best_reward") is not None for c in classes)

        wait_for(completed, 60, "the interrupted class to get its outcome")


def test_twenty_concurrent_teaches_of_five_demonstrations_run_five_primaries(two_hands):
    """Through `coda teach`'s own client: repeats of a class still being learnt wait for its
    primary response and are answered from it (memory coalesces them)."""
    import json as _json
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np

    from coda.client import Client

    demos = []
    for name in ("cube", "cylinder", "hexprism", "sphere"):
        d = _json.loads((ROOT / "data/demos" / f"{name}.json").read_text())
        demos.append((np.column_stack([d["angles_deg"], d["forces_n"]]), d["object"]))
    from services.glove.recording import extract

    ex = extract(str(ROOT / "data/demos/hexprism-p2.csv"))
    demos.append((ex.antigen, "hexprism:0.028x0.05"))

    def teach(i: int) -> dict:
        posture, obj = demos[i % 5]
        with Client(two_hands.bus()) as client:
            return client.teach(posture, obj, timeout=170.0)

    with ThreadPoolExecutor(20) as pool:
        outcomes = list(pool.map(teach, range(20)))
    responses = [o["response"] for o in outcomes]
    assert responses.count("primary") == 5, responses
    assert all(o["stored"] for o in outcomes), [o.get("stored_reason") for o in outcomes]
    by_demo = {}
    for i, o in enumerate(outcomes):
        by_demo.setdefault(i % 5, set()).add(o["class_id"])
    assert all(len(ids) == 1 for ids in by_demo.values()), by_demo


def test_a_batch_no_hand_can_try_ends_the_teach_with_why_before_its_deadline(procs, tmp_path):
    """The evaluator retries trials until the batch's deadline, then hands on an empty
    repertoire naming why; the trainer's outcome says so, and memory still stores it."""
    procs.service("memory", "memory", "--data-dir", str(tmp_path / "data"))
    procs.service("evaluator", "evaluator", "--batch-deadline", "2")
    for service in ("cloner", "trainer", "glove"):
        procs.service(service, service)
    from coda.client import Client

    demo = json.loads((ROOT / DEMO).read_text())
    posture = [list(p) for p in zip(demo["angles_deg"], demo["forces_n"])]
    with Client(procs.bus()) as client:
        client.wait_alive({s: 1 for s in ("memory", "cloner", "evaluator", "trainer", "glove")}, 60)
        t0 = time.monotonic()
        # the hand's absence is what is tested: the teach must not give up on it first
        out = client.teach(posture, demo["object"], timeout=60.0, gone_after_s=60.0)
    assert out["success"] is False and out["stored"] is True, out
    assert "no live hand simulator ran" in out["trial"]["error"]
    assert time.monotonic() - t0 < 30.0
