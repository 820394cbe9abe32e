"""`coda bench speed`: response latencies through the running system, per-stage throughput, and
the bus's cost against raw zenoh-python pub/sub and get, as ratios measured in one run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from coda.bench_peer import arrived, close, keys, state_fields
from coda.launcher import free_port
from shared import codec, schemas
from shared.bus import BusConfig, open_session
from shared.runner import Service

ROOT = Path(__file__).resolve().parents[1]


def _router(endpoint: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "coda.cli", "router", "--listen", endpoint],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    from coda.launcher import wait_port

    wait_port(endpoint, 10)
    return proc


def _state_message(i: int) -> dict:
    return schemas.make("hand_state", **state_fields("h", i, np.full(5, 40.0)))


def _batch_message(i: int, n: int = 500) -> dict:
    rng = np.random.default_rng(i)
    return schemas.make(
        "antibodies",
        antigen_id=f"a-{i}",
        class_id="c",
        antigen=np.full((5, 2), 2.0),
        antibodies=np.clip(rng.normal(10, 1, (n, 5, 2)), 0, 20),
        t_antigen=0.0,
        seed=0,
    )


MODES = ("bytes", "codec", "checked", "coda")


class _Peer:
    """A `coda.bench_peer` process: the far side of one way of doing a path."""

    def __init__(self, role, mode, endpoint, prefix, tag, count=0, kind="antibodies"):
        argv = [role, mode, "--connect", endpoint, "--prefix", prefix, "--tag", tag]
        self.name = f"{role}/{mode}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "coda.bench_peer", *argv, "--count", str(count), "--kind", kind],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )

    def wait_ready(self) -> None:
        line = self.proc.stdout.readline().strip()
        if line != "ready":
            self.proc.kill()
            raise RuntimeError(f"bench peer {self.name} did not start (said {line!r})")

    def close(self) -> None:
        self.proc.stdin.close()
        if self.proc.wait(10) != 0:
            raise RuntimeError(f"bench peer {self.name} exited with {self.proc.returncode}")


class _Peers:
    """One peer per way of doing a path, all up at once, so that the driver can alternate
    between them message by message: a slow spell of the machine then hits every way alike."""

    def __init__(self, role: str, endpoint: str, prefix: str, count: int = 0, kind: str = ""):
        self.tags = {m: f"{role}-{m}-{os.getpid()}-{time.monotonic_ns()}" for m in MODES}
        self.peers = [
            _Peer(role, m, endpoint, prefix, self.tags[m], count, kind or "antibodies")
            for m in MODES
        ]
        try:
            for peer in self.peers:
                peer.wait_ready()
        except BaseException:
            self.close()
            raise
        time.sleep(0.3)  # let the router propagate the declarations

    def close(self) -> None:
        errors = []
        for peer in self.peers:
            try:
                peer.close()
            except Exception as exc:
                peer.proc.kill()
                errors.append(str(exc))
        if errors:
            raise RuntimeError("; ".join(errors))


def _driver(bus: BusConfig) -> Service:
    svc = Service("bench-driver", bus)
    svc.session = open_session(bus)
    return svc


def _rotations(n: int):
    """n rounds of every mode, each round starting one mode further on (no mode always first)."""
    for i in range(n):
        k = i % len(MODES)
        yield i, MODES[k:] + MODES[:k]


def _ratios(out: dict, field: str) -> dict:
    """overhead: CODA against zenoh-python doing the same job by hand (validating what
    arrives); unchecked: against decoding only; transport: against bytes nobody decodes."""
    out["overhead_ratio"] = out["coda"][field] / out["checked"][field]
    out["unchecked_ratio"] = out["coda"][field] / out["codec"][field]
    out["transport_ratio"] = out["coda"][field] / out["bytes"][field]
    return out


def _raw_commander(drv: Service, bus: BusConfig, tag: str, mode: str, cmd: dict):
    """send() for hand-written zenoh-python: put a command, wait for the state answering it."""
    back, seq = threading.Event(), [0]
    pub = drv.session.declare_publisher(bus.keys.hand_cmd(tag))
    fixed = codec.encode(cmd)

    def on_state(sample) -> None:
        m = arrived(mode, sample.payload.to_bytes(), "hand_state")
        if m is None or m["cmd_seq"] == seq[0]:
            back.set()

    drv._declared += [pub, drv.session.declare_subscriber(bus.keys.hand_state(tag), on_state)]

    def send() -> None:
        seq[0] += 1
        back.clear()
        pub.put(fixed if mode == "bytes" else codec.encode(cmd | {"seq": seq[0]}))
        if not back.wait(5):
            raise RuntimeError(f"{mode}: command {seq[0]} got no state in 5 s")

    return send


def closed_loop(endpoint: str, prefix: str, n: int) -> dict:
    """n command -> state round trips to a hand peer process in each way, one at a time and
    the ways alternating: the trainer's closed loop over the bus
    (services.trainer.handlink.HandLink for CODA) against a hand, without the physics."""
    from services.trainer.handlink import HandLink

    bus = BusConfig(connect=[endpoint], prefix=prefix)
    angles = np.full(5, 40.0)
    cmd = schemas.make("hand_cmd", seq=1, angles_deg=angles, sender="bench")
    peers = _Peers("hand", endpoint, prefix)
    drv = _driver(bus)
    link = None
    try:
        link = HandLink(drv.session, bus.keys, peers.tags["coda"], "bench")
        send = {m: _raw_commander(drv, bus, peers.tags[m], m, cmd) for m in MODES[:-1]}
        send["coda"] = lambda: link.command(angles)
        rtts: dict[str, list[float]] = {m: [] for m in MODES}
        for i, order in _rotations(n + 50):
            for mode in order:
                t0 = time.perf_counter()
                send[mode]()
                if i >= 50:  # warm-up
                    rtts[mode].append(time.perf_counter() - t0)
    finally:
        if link is not None:
            link.close()
        close(drv)
        peers.close()
    out: dict = {}
    for mode in MODES:
        us = 1e6 * np.asarray(rtts[mode])
        out[mode] = {
            "round_trips": n,
            "median_us": float(np.median(us)),
            "p90_us": float(np.percentile(us, 90)),
        }
    out["raw_bytes"] = len(codec.encode(cmd))
    return _ratios(out, "median_us")


ROUNDS = 24


def pubsub(endpoint: str, prefix: str, kind: str, n: int, rounds: int = ROUNDS) -> dict:
    """Bursts of n messages streamed to a sink peer process, as fast as the publisher can put
    them, the ways taking turns burst by burst. Two measures, medians over the bursts: the
    time until the sink has received (and, but for `bytes`, decoded) the n-th, and the CPU
    time a message costs the sender and the receiver together. With the driver, the sink and
    the router on two cores the first swings by tens of percent with the scheduler from burst
    to burst; the second does not, so the overhead is taken from it."""
    bus = BusConfig(connect=[endpoint], prefix=prefix)
    make = _state_message if kind == "hand_state" else _batch_message
    messages = [make(i) for i in range(min(n, 200))]
    payloads = [codec.encode(m) for m in messages]
    peers = _Peers("sink", endpoint, prefix, count=n, kind=kind)
    drv = _driver(bus)
    try:
        done, send, sink_cpu = {}, {}, {m: [] for m in MODES}

        def on_done(sample, mode: str) -> None:
            sink_cpu[mode].append(float(sample.payload.to_bytes()))
            done[mode].set()

        for mode in MODES:
            k = keys(prefix, peers.tags[mode])
            done[mode] = threading.Event()
            drv._declared.append(
                drv.session.declare_subscriber(k["done"], lambda s, m=mode: on_done(s, m))
            )
            pub = drv.session.declare_publisher(
                k["stream"], congestion_control=zenoh.CongestionControl.BLOCK
            )
            drv._declared.append(pub)
            if mode == "bytes":
                send[mode] = lambda i, pub=pub: pub.put(payloads[i % len(payloads)])
            elif mode != "coda":
                send[mode] = lambda i, pub=pub: pub.put(codec.encode(messages[i % len(messages)]))
            elif kind == "hand_state":  # as the hand sends its states: a declared publisher
                put = drv.publisher(k["stream"])
                send[mode] = lambda i, put=put: put(messages[i % len(messages)])
            else:  # as the cloner sends batches, each to its antigen's key: a put
                send[mode] = lambda i, key=k["stream"]: drv.publish(
                    key, messages[i % len(messages)]
                )
        time.sleep(0.3)
        bursts: dict[str, list[float]] = {m: [] for m in MODES}
        driver_cpu: dict[str, list[float]] = {m: [] for m in MODES}
        for _, order in _rotations(rounds):
            for mode in order:
                done[mode].clear()
                t0, c0 = time.perf_counter(), time.process_time()
                for i in range(n):
                    send[mode](i)
                if not done[mode].wait(120):
                    raise RuntimeError(f"{mode}: the peer did not receive {n} messages in 120 s")
                bursts[mode].append(time.perf_counter() - t0)
                driver_cpu[mode].append(time.process_time() - c0)
    finally:
        close(drv)
        peers.close()
    out = {}
    for mode, times in bursts.items():
        dt = float(np.median(times))
        # the sink's CPU between one burst's last message and the next's: the first burst's
        # reading also holds the sink's start-up, so it only opens the count
        sink = np.diff(sink_cpu[mode])
        cpu = np.asarray(driver_cpu[mode][1:]) + sink
        out[mode] = {
            "messages": n,
            "seconds": dt,
            "msgs_per_s": n / dt,
            "bursts_s": times,
            "cpu_us_per_msg": 1e6 * float(np.median(cpu)) / n,
            "bursts_cpu_us_per_msg": (1e6 * cpu / n).tolist(),
            "sink_cpu_us_per_msg": 1e6 * float(np.median(sink)) / n,
            "driver_cpu_us_per_msg": 1e6 * float(np.median(driver_cpu[mode][1:])) / n,
            "bytes": len(payloads[0]),
        }
    out = _ratios(out, "cpu_us_per_msg")
    out["throughput_ratio"] = out["checked"]["msgs_per_s"] / out["coda"]["msgs_per_s"]
    return out


def get_roundtrip(endpoint: str, prefix: str, n: int) -> dict:
    """n gets on a server peer process's queryable in each way (the memory store's pattern),
    one at a time and the ways alternating; the median time of one."""
    bus = BusConfig(connect=[endpoint], prefix=prefix)
    peers = _Peers("server", endpoint, prefix)
    drv = _driver(bus)
    times: dict[str, list[float]] = {m: [] for m in MODES}
    get_key = {m: keys(prefix, peers.tags[m])["get"] for m in MODES}
    try:
        for i, order in _rotations(n + 20):
            for mode in order:
                key = get_key[mode]
                t0 = time.perf_counter()
                replies = list(drv.session.get(key, timeout=5))
                if not replies or replies[0].ok is None:
                    raise RuntimeError(f"{mode}: get {i} had no reply")
                arrived(mode, replies[0].ok.payload.to_bytes(), "scene_reply")
                if i >= 20:  # warm-up
                    times[mode].append(time.perf_counter() - t0)
    finally:
        close(drv)
        peers.close()
    out = {
        m: {"gets": n, "ms_per_get": 1e3 * float(np.median(t)), "seconds": float(np.sum(t))}
        for m, t in times.items()
    }
    return _ratios(out, "ms_per_get")


def latencies(demos: list[str], hands: int = 2, repeats: int = 1) -> dict:
    """Teach each demo into a fresh `coda up`, then repeat it: primary and secondary latencies."""
    from coda.client import Client
    from services.glove.recording import extract

    from coda.launcher import UpProcess

    from coda.progress import step

    up = UpProcess(f"speed-{os.getpid()}", Path("/tmp") / f"coda-speed-{os.getpid()}", hands)
    rows = []
    try:
        step(f"starting coda up with {hands} hand simulators")
        up.wait_ready(90)
        with Client(up.bus()) as client:
            for demo in demos:
                ex = extract(demo)
                for i in range(1 + repeats):
                    step(f"teach {os.path.basename(demo)} ({'first' if i == 0 else 'repeat'})")
                    t0 = time.perf_counter()
                    msg = client.teach(
                        ex.antigen,
                        ex.object,
                        timeout=300,
                        person=ex.person,
                        source=os.path.basename(demo),
                    )
                    stages = msg.get("stages") or {}
                    rows.append(
                        {
                            "demo": os.path.basename(demo),
                            "object": ex.object,
                            "response": msg["response"],
                            "success": msg["success"],
                            "latency_s": msg["latency_s"],
                            "round_trip_s": time.perf_counter() - t0,
                            "repertoire_s": stages.get("repertoire_s"),
                            "evaluate_s": stages.get("evaluate_s"),
                            "train_s": stages.get("train_s"),
                            "grasp_s": stages.get("grasp_s"),
                            "finger_train_s": stages.get("finger_train_s"),
                            "repertoire_success_rate": msg["repertoire_success_rate"],
                        }
                    )
    finally:
        up.stop()
    prim = [r["latency_s"] for r in rows if r["response"] == "primary"]
    sec = [r["latency_s"] for r in rows if r["response"] == "secondary"]
    prim_ok = [r["latency_s"] for r in rows if r["response"] == "primary" and r["success"]]
    return {
        "rows": rows,
        "hands": hands,
        "primary_median_s": float(np.median(prim)) if prim else None,
        "primary_success_median_s": float(np.median(prim_ok)) if prim_ok else None,
        "secondary_median_s": float(np.median(sec)) if sec else None,
        "secondary_max_s": float(np.max(sec)) if sec else None,
        "n_primary": len(prim),
        "n_secondary": len(sec),
    }


def stage_throughput() -> dict:
    """Per-stage work rates of the pure logic, in this process."""
    from services.cloner.cloning import CloneConfig, clone
    from shared.affinity import affinity
    from shared.reward import reward

    antigen = np.array([[20.0, 2.5], [45, 1.4], [35, 1.1], [35, 1.0], [50, 0.4]])
    cfg = CloneConfig(n=500)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(50):
        batch = clone(antigen, cfg, rng)
    clone_s = (time.perf_counter() - t0) / 50
    t0 = time.perf_counter()
    for _ in range(50):
        affinity(batch, antigen)
        reward(batch, antigen)
    eval_s = (time.perf_counter() - t0) / 50
    return {
        "clone_batches_per_s": 1 / clone_s,
        "clones_per_s": 500 / clone_s,
        "evaluations_per_s": 500 / eval_s,
    }


def bench_speed(
    demos: list[str],
    messages: int = 20000,
    gets: int = 1000,
    repeats: int = 1,
    round_trips: int = 2000,
) -> dict:
    from coda.progress import step

    endpoint, prefix = f"tcp/127.0.0.1:{free_port()}", f"bus-{os.getpid()}"
    router = _router(endpoint)
    try:
        bus = {}
        step(f"bus: closed loop, {round_trips} round trips", total=6 + len(demos) * (1 + repeats))
        bus["closed_loop"] = closed_loop(endpoint, prefix, round_trips)
        step(f"bus: hand_state stream, {messages} messages")
        bus["hand_state"] = pubsub(endpoint, prefix, "hand_state", messages)
        step(f"bus: 500-antibody batch stream, {max(200, messages // 4)} messages")
        bus["antibodies_500"] = pubsub(endpoint, prefix, "antibodies", max(200, messages // 4))
        step(f"bus: get round trips, {gets}")
        bus["get"] = get_roundtrip(endpoint, prefix, gets)
    finally:
        router.send_signal(signal.SIGINT)
        router.wait(10)
    step("per-stage throughput (pure logic)")
    stages = stage_throughput()
    return {"bus": bus, "stages": stages, "latency": latencies(demos, repeats=repeats)}
