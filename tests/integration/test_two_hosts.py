"""Two hosts, one router each, under the secure profile (issue 17): network namespaces joined
by a veth pair stand for a processing host (router A, memory, cloner, evaluator, trainer, the
CLI) and a hand host (router B, which logs in to A, a hand simulator and a glove). A teach
across hosts succeeds; the link is cut for longer than the Zenoh lease and healed, and a
second teach (another demonstration, so a primary response) succeeds too."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid

import pytest

from coda.secure import Member, write_profile
from conftest import ROOT

pytestmark = pytest.mark.timeout(150)

A_IP, B_IP = "10.77.0.1", "10.77.0.2"
PORT = 7447
LEASE_MS = 3000  # so that a cut of a few seconds ends the routers' session, as a real one would
ZID_A = "a1a1a1a1a1a1a1a1"


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


class Hosts:
    """Two namespaces, their link, and the processes started in them (all removed at the end)."""

    def __init__(self, tmp):
        tag = uuid.uuid4().hex[:6]
        self.ns = {"a": f"coda-a-{tag}", "b": f"coda-b-{tag}"}
        self.dev = {"a": f"cva{tag}", "b": f"cvb{tag}"}
        self.tmp = tmp
        self.prefix = f"test-{tag}"
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, object] = {}

    def create(self) -> None:
        for ns in self.ns.values():
            ip("netns", "add", ns)
        ip("link", "add", self.dev["a"], "type", "veth", "peer", "name", self.dev["b"])
        for side, addr in (("a", A_IP), ("b", B_IP)):
            ns, dev = self.ns[side], self.dev[side]
            ip("link", "set", dev, "netns", ns)
            ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")

    def link(self, up: bool) -> None:
        ip("-n", self.ns["a"], "link", "set", self.dev["a"], "up" if up else "down")

    def start(self, name: str, side: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "w")
        self.logs[name] = log
        proc = subprocess.Popen(
            ["ip", "netns", "exec", self.ns[side], sys.executable, *argv],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.procs[name] = proc
        return proc

    def run(self, side: str, argv: list[str], timeout: float) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["ip", "netns", "exec", self.ns[side], sys.executable, *argv],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    def log(self) -> str:
        out = []
        for name in self.procs:
            path = self.tmp / f"{name}.log"
            text = path.read_text()[-3000:] if path.exists() else ""
            out.append(f"--- {name}\n{text}")
        return "\n".join(out)

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGINT)
                except OSError:
                    pass
        deadline = time.monotonic() + 10
        for proc in self.procs.values():
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        for log in self.logs.values():
            log.close()
        for ns in self.ns.values():
            ip("netns", "del", ns, check=False)
        for dev in self.dev.values():  # left in the root namespace if setup failed half-way
            ip("link", "del", dev, check=False)


@pytest.fixture
def hosts(tmp_path):
    h = Hosts(tmp_path)
    try:
        h.create()
    except (subprocess.CalledProcessError, FileNotFoundError, PermissionError) as exc:
        h.close()
        reason = getattr(exc, "stderr", "") or str(exc)
        pytest.skip(f"network namespaces are not permitted here (ip netns: {reason.strip()})")
    yield h
    h.close()


WAIT_LIVE = """
import sys
from coda.client import Client
from shared.bus import BusConfig
bus = BusConfig(connect=[sys.argv[1]], prefix=sys.argv[2], zenoh_file=sys.argv[3])
with Client(bus) as c:
    c.wait_alive({s: 1 for s in sys.argv[4].split(",")}, timeout=float(sys.argv[5]))
print("live")
"""


def test_a_teach_across_two_hosts_survives_a_partition(hosts):
    h = hosts
    p = h.prefix
    # processing host A: its services, the CLI, and router B logging in as `router-b`
    a = write_profile(
        h.tmp / "secure-a",
        p,
        [
            *(Member(s, s, s) for s in ("memory", "cloner", "evaluator", "trainer")),
            Member("client", "client", "*"),
            Member("router-b", "router", "*"),
        ],
    )
    # hand host B: the hand and the glove; A is trusted by its zid (B opened that link)
    b = write_profile(
        h.tmp / "secure-b",
        p,
        [Member("hand", "hand", "hand"), Member("glove", "glove", "glove")],
        trusted_zids=[ZID_A],
        uplink=("router-b", a.passwords["router-b"]),
    )
    lease = ["--cfg", f"transport/link/tx/lease:{LEASE_MS}"]
    at_a, at_b = f"tcp/{A_IP}:{PORT}", f"tcp/127.0.0.1:{PORT}"
    h.start(
        "router-a",
        "a",
        ["-m", "coda.cli", "router", "--listen", at_a, "--zenoh-config", str(a.router_config)]
        + ["--cfg", f'id:"{ZID_A}"', *lease],
    )
    h.start(
        "router-b",
        "b",
        ["-m", "coda.cli", "router", "--listen", at_b, "--connect", at_a]
        + ["--zenoh-config", str(b.router_config), *lease],
    )

    def service(side: str, name: str, profile, connect: str, *extra: str) -> None:
        h.start(
            name,
            side,
            ["-m", f"services.{name}", "--prefix", p, "--connect", connect, "--id", name]
            + ["--zenoh-config", str(profile.client_config(name)), *extra],
        )

    service("a", "memory", a, at_a, "--data-dir", str(h.tmp / "data"))
    for name in ("cloner", "evaluator", "trainer"):
        service("a", name, a, at_a)
    service("b", "hand", b, at_b)
    service("b", "glove", b, at_b)
    client = str(a.client_config("client"))
    services = "memory,cloner,evaluator,trainer,hand,glove"

    def wait_live(timeout: float) -> None:
        done = h.run("a", ["-c", WAIT_LIVE, at_a, p, client, services, str(timeout)], timeout + 15)
        assert done.returncode == 0, done.stdout + done.stderr + h.log()

    def teach(demo: str) -> dict:
        done = h.run(
            "a",
            ["-m", "coda.cli", "teach", demo, "--json", "--timeout", "60"]
            + ["--prefix", p, "--connect", at_a, "--zenoh-config", client],
            timeout=90,
        )
        assert done.returncode == 0, done.stdout + done.stderr + h.log()
        return json.loads(done.stdout)

    wait_live(45)
    first = teach("data/demos/cube.json")
    assert first["response"] == "primary" and first["success"] and first["stored"]

    h.link(False)  # the partition: longer than the lease, so both sides drop their session
    time.sleep(LEASE_MS / 1000 + 2.5)
    h.link(True)
    wait_live(30)  # the hand and the glove are seen from host A again
    second = teach("data/demos/cylinder.json")
    assert second["response"] == "primary" and second["success"] and second["stored"]
    assert second["class_id"] != first["class_id"]
    assert "denied" not in h.log(), h.log()
