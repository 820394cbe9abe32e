"""Memory under faults and load, on real processes and a real router: repeats of a class still
being learnt coalesce onto its one primary response; a full disk is acknowledged as not stored
(nothing stored before is lost, writes work again once there is room); memory killed mid-teach
finds the class half-way on restart, marks it interrupted, and the next repeat resumes it.

The services are started one by one beside the fixture's router (conftest `Procs`), so the
test owns the memory process, and the test process itself plays the glove: it puts antigens
and watches `recall`, `antibodies`, `outcome` and `stored` with a Zenoh session of its own.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
import uuid
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import zenoh

from services.glove.recording import extract
from shared import codec, schemas

DEMOS = {  # five demonstrations, each further than the recall threshold from the others
    "cube": "data/demos/cube.json",
    "cylinder": "data/demos/cylinder.json",
    "hexprism": "data/demos/hexprism.json",
    "sphere": "data/demos/sphere.json",
    "hexprism-p2": "data/demos/hexprism-p2.csv",
}
OBJECTS = {
    "cube": "cube:0.05",
    "cylinder": "cylinder:0.025x0.06",
    "hexprism": "hexprism:0.028x0.05",
    "sphere": "sphere:0.027",
    "hexprism-p2": "hexprism:0.028x0.05",
}
FAST = {  # a smaller primary response, so the tests run in tens of seconds on two cores
    "evaluator": ("--trial-budget", "32", "--top-k", "16"),
    "cloner": ("--clones", "200"),
    "trainer": ("--grasp.grip.episodes", "3", "--grasp.grip.skip_if_held", "0"),
}
PIPELINE = ("hand", "cloner", "evaluator", "trainer")


def _posture(name: str) -> np.ndarray:
    path = Path(DEMOS[name])
    if path.suffix == ".json":
        d = json.loads(path.read_text())
        return np.column_stack([d["angles_deg"], d["forces_n"]]).astype(float)
    return extract(str(path)).antigen


def _object(name: str) -> str:
    path = Path(DEMOS[name])
    if path.suffix == ".json":
        return json.loads(path.read_text()).get("object", OBJECTS[name])
    return OBJECTS[name]


class Glove:
    """The test's own session: puts antigens, collects what comes back per antigen id."""

    KINDS = ("recall", "antibodies", "outcome", "stored")

    def __init__(self, bus) -> None:
        self.bus = bus
        self.keys = bus.keys
        self.session = zenoh.open(bus.zenoh_config())
        self.seen: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
        self.cond = threading.Condition()
        self.seq = 0
        for kind in self.KINDS:
            self.session.declare_subscriber(
                getattr(self.keys, kind)("*"), lambda s, kind=kind: self._on(kind, s)
            )

    def _on(self, kind: str, sample: zenoh.Sample) -> None:
        msg = codec.decode(sample.payload.to_bytes())
        with self.cond:
            self.seen[kind][msg["antigen_id"]].append(msg)
            self.cond.notify_all()

    def close(self) -> None:
        self.session.close()

    def wait_alive(self, services: dict[str, int], timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            live = {
                s: len(list(self.session.liveliness().get(self.keys.alive_all(s), timeout=1)))
                for s in services
            }
            if all(live[s] >= n for s, n in services.items()):
                time.sleep(0.5)  # let the services' own subscriptions settle
                return
            time.sleep(0.2)
        raise AssertionError(f"services not live within {timeout:g} s: {live}")

    def teach(self, name: str) -> str:
        """Put one antigen of demonstration `name`; returns its id."""
        self.seq += 1
        antigen_id = f"t-{uuid.uuid4().hex[:6]}-{self.seq}"
        msg = schemas.make(
            "antigen",
            antigen_id=antigen_id,
            glove="test-glove",
            seq=self.seq,
            t=time.time(),
            posture=_posture(name),
            object=_object(name),
        )
        self.session.put(
            self.keys.antigen("test-glove", self.seq),
            codec.encode(msg),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        return antigen_id

    def wait(self, kind: str, antigen_id: str, timeout: float) -> dict:
        deadline = time.monotonic() + timeout
        with self.cond:
            while not self.seen[kind][antigen_id]:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no {kind} for {antigen_id} within {timeout:g} s")
                self.cond.wait(min(left, 0.5))
            return self.seen[kind][antigen_id][0]

    def all(self, kind: str) -> list[dict]:
        with self.cond:
            return [m for msgs in self.seen[kind].values() for m in msgs]

    def query(self, selector: str, timeout: float = 30.0) -> dict:
        """A memory query, asked again until memory answers (it may be restarting)."""
        sel = f"{self.keys.memory(selector)}{'&' if '?' in selector else '?'}format=json"
        deadline = time.monotonic() + timeout
        while True:
            replies = list(self.session.get(sel, timeout=2.0))
            if replies:
                reply = replies[0]
                body = reply.ok.payload if reply.ok is not None else reply.err.payload
                try:
                    return json.loads(body.to_bytes())
                except ValueError:
                    raise AssertionError(f"{sel}: {codec.decode(body.to_bytes())}") from None
            if time.monotonic() > deadline:
                raise AssertionError(f"no reply to {sel} within {timeout:g} s")
            time.sleep(0.2)


def _start_pipeline(procs, data: Path, hands: int = 1) -> None:
    procs.service("memory", "memory", "--data-dir", str(data))
    for i in range(hands):
        procs.service("hand", f"hand-{i + 1}")
    for service in PIPELINE[1:]:
        procs.service(service, service, *FAST.get(service, ()))


def _logs(procs) -> str:
    return "\n".join(f"--- {name}\n{procs.log(name)[-3000:]}" for name in procs.procs)


@pytest.fixture
def glove(procs):
    g = Glove(procs.bus())
    yield g
    g.close()


def test_twenty_concurrent_teaches_of_five_demonstrations_run_five_primaries(
    procs, glove, tmp_path
) -> None:
    _start_pipeline(procs, tmp_path / "data", hands=2)
    glove.wait_alive({"memory": 1, "hand": 2, "cloner": 1, "evaluator": 1, "trainer": 1})
    names = list(DEMOS) * 4
    ids = [glove.teach(name) for name in names]  # all 20 before any outcome
    try:
        outcomes = [glove.wait("outcome", aid, 300) for aid in ids]
        acks = [glove.wait("stored", aid, 20) for aid in ids]
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n{_logs(procs)}") from None
    primaries = [o for o in outcomes if o["response"] == "primary"]
    assert len(primaries) == 5, [(o["antigen_id"], o["response"]) for o in outcomes]
    # five clonal expansions, not twenty; a secondary response that failed adds a maturation
    # of its class, under an antigen id of its own (issue 21)
    failed = {
        o["antigen_id"] for o in outcomes if o["response"] == "secondary" and not o["success"]
    }
    batches = [b["antigen_id"] for b in glove.all("antibodies")]
    assert len([a for a in batches if not a.endswith("~m")]) == 5
    assert {a[:-2] for a in batches if a.endswith("~m")} <= failed
    assert sum(not r["hit"] and not r.get("mature") for r in glove.all("recall")) == 5
    assert all(a["stored"] for a in acks)
    by_class: dict[str, set[str]] = defaultdict(set)
    for name, o in zip(names, outcomes):
        by_class[o["class_id"]].add(name)
    assert sorted(map(sorted, by_class.values())) == sorted([n] for n in DEMOS)
    classes = glove.query("classes")["classes"]
    # a class whose every take held is ready; one with a failed take may be maturing or
    # marked failing (issue 21), which the object-physics world makes happen now and then
    unlucky = {o["class_id"] for o in outcomes if not o["success"]}
    assert len(classes) == 5 and all(
        c["status"] == "ready" for c in classes if c["id"] not in unlucky
    ), [(c["id"], c["status"]) for c in classes]
    assert all(c["recall_count"] == 3 for c in classes)


# -- a full disk ------------------------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 16 MB tmpfs for the data dir (root only; skipped where mounting is not allowed)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mnt)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.decode().strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(mnt: Path) -> Path:
    """Write zeros until the filesystem is full; returns the filler file."""
    filler = mnt / "filler"
    block = b"\0" * (1 << 16)
    with open(filler, "wb", buffering=0) as fh:
        try:
            while True:
                fh.write(block)
        except OSError:
            pass
        try:  # the last few bytes too
            while True:
                fh.write(b"\0")
        except OSError:
            pass
    return filler


def test_a_full_disk_is_acknowledged_not_stored_and_loses_nothing(procs, glove, small_disk) -> None:
    data = small_disk / "data"
    path = data / "memory.sqlite"
    _start_pipeline(procs, data)
    glove.wait_alive({"memory": 1, "hand": 1, "cloner": 1, "evaluator": 1, "trainer": 1})
    first = glove.teach("cube")
    try:
        outcome = glove.wait("outcome", first, 240)
        ack = glove.wait("stored", first, 20)
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n{_logs(procs)}") from None
    assert ack["stored"] is True and ack["class_id"] == outcome["class_id"]
    time.sleep(1.0)  # the re-clustering after the store writes too; let it finish
    filler = _fill(small_disk)

    t0 = time.monotonic()
    second = glove.teach("sphere")  # a new class: its first write finds no room
    nack = glove.wait("stored", second, 10)
    assert time.monotonic() - t0 < 10
    assert nack["stored"] is False, nack
    assert str(path) in nack["reason"] and nack["path"] == str(path)
    assert "full" in nack["reason"] and "\n" not in nack["reason"]
    assert not glove.seen["recall"][second]  # no primary starts for it
    assert procs.procs["memory"].poll() is None  # memory keeps running
    assert glove.query(f"stored?antigen={first}")["stored"] is True

    filler.unlink()  # room again
    third = glove.teach("cube")  # a repeat: the secondary response's outcome is stored
    assert glove.wait("recall", third, 10)["hit"] is True
    assert glove.wait("stored", third, 120)["stored"] is True
    reply = glove.query(f"stored?antigen={first}")
    assert reply["stored"] is True and reply["class_id"] == outcome["class_id"]
    got = glove.query(f"class/{outcome['class_id']}")["class"]
    assert got["status"] == "ready" and got["best_reward"] is not None
    assert {o["outcome"]["antigen_id"] for o in got["outcomes"]} == {first, third}
    assert procs.stop("memory") == 0


# -- memory killed mid-teach ------------------------------------------------------------------


def test_memory_killed_mid_teach_marks_the_class_interrupted_and_a_repeat_resumes_it(
    procs, glove, tmp_path
) -> None:
    data = tmp_path / "data"
    _start_pipeline(procs, data)
    glove.wait_alive({"memory": 1, "hand": 1, "cloner": 1, "evaluator": 1, "trainer": 1})
    first = glove.teach("cube")
    class_id = glove.wait("recall", first, 20)["class_id"]
    glove.wait("antibodies", first, 20)  # the primary response runs
    procs.stop("memory", signal.SIGKILL)
    procs.stop("trainer", signal.SIGKILL)  # and its outcome is lost with it

    procs.service("memory", "memory", "--data-dir", str(data))
    got = glove.query(f"class/{class_id}")["class"]
    assert got["status"] == "interrupted", got
    assert got["status_reason"] == "memory restarted before its primary response stored an outcome"
    assert got["best_reward"] is None and not got["outcomes"]
    listed = {c["id"]: c for c in glove.query("classes")["classes"]}
    assert listed[class_id]["status"] == "interrupted"
    assert "marked 1 half-way class(es) interrupted" in procs.log("memory")

    procs.service("trainer", "trainer")
    glove.wait_alive({"trainer": 1})
    again = glove.teach("cube")  # recalls the interrupted class: resumes it, into it
    recall = glove.wait("recall", again, 20)
    assert (recall["hit"], recall["class_id"]) == (False, class_id)
    assert recall["resumes"] == (
        "interrupted: memory restarted before its primary response stored an outcome"
    )
    try:
        outcome = glove.wait("outcome", again, 240)
        assert glove.wait("stored", again, 20)["stored"] is True
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n{_logs(procs)}") from None
    assert outcome["class_id"] == class_id and outcome["response"] == "primary"
    got = glove.query(f"class/{class_id}")["class"]
    assert got["status"] == "ready" and got["status_reason"] is None
    assert len(glove.query("classes")["classes"]) == 1
    assert procs.stop("memory") == 0


def test_a_read_only_data_dir_exits_4_at_once_with_one_line(procs, small_disk) -> None:
    data = small_disk / "data"
    data.mkdir()
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    t0 = time.monotonic()
    proc = procs.service("memory", "memory", "--data-dir", str(data))
    assert proc.wait(30) == 4
    assert time.monotonic() - t0 < 30
    log = procs.log("memory")
    assert "Traceback" not in log, log
    errors = [line for line in log.splitlines() if " ERROR " in line]
    assert len(errors) == 1 and str(data / "memory.sqlite") in errors[0], log
    proc = procs.service("memory", "memory2", "--data-dir", str(data / "sub"))
    assert proc.wait(30) == 4
    assert "cannot create" in procs.log("memory2") and "Traceback" not in procs.log("memory2")


def test_a_second_memory_on_the_same_data_dir_exits_4_naming_the_first(procs, tmp_path) -> None:
    """Two memories on one file would each recall a demonstration into a class of its own and
    refuse the other's outcome: the second is refused at startup, and the first serves on."""
    data = tmp_path / "data"
    first = procs.service("memory", "memory", "--data-dir", str(data))
    from coda.client import Client

    with Client(procs.bus()) as client:
        client.wait_alive({"memory": 1}, 60)
        second = procs.service("memory", "memory2", "--data-dir", str(data))
        assert second.wait(60) == 4
        log = procs.log("memory2")
        assert "Traceback" not in log, log
        errors = [line for line in log.splitlines() if " ERROR " in line]
        assert len(errors) == 1, log
        assert f"is in use by another memory service (pid {first.pid}" in errors[0], log
        assert first.poll() is None
        assert client.query(client.keys.memory("stats"))[0]["ok"]
    assert procs.stop("memory") == 0
    procs.service("memory", "memory3", "--data-dir", str(data))  # the lock went with it
    with Client(procs.bus()) as client:
        client.wait_alive({"memory": 1}, 60)
    assert procs.stop("memory3") == 0


def test_a_memory_file_others_may_read_is_said_at_startup_and_left_as_it_is(procs, tmp_path):
    """Files from before memory made them owner-only keep their mode: the owner is told, with
    the command, and nothing changes behind their back."""
    from services.memory.store import MemoryStore

    data = tmp_path / "data"
    with MemoryStore(data / "memory.sqlite") as store:
        store.new_class(np.zeros((5, 2)), object_spec="cube:0.05")
    os.chmod(data, 0o755)
    os.chmod(data / "memory.sqlite", 0o644)
    procs.service("memory", "memory", "--data-dir", str(data))
    from coda.client import Client

    with Client(procs.bus()) as client:
        client.wait_alive({"memory": 1}, 60)
    log = procs.log("memory")
    said = f"other than its owner may read or write {data} (0755), {data / 'memory.sqlite'} (0644)"
    assert said in log, log
    assert f"chmod 700 {data} && chmod 600 {data / 'memory.sqlite'}*" in log, log
    assert (data / "memory.sqlite").stat().st_mode & 0o777 == 0o644  # as it was
    assert procs.stop("memory") == 0
