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
    return schemas.make(
        "hand_state",
        hand="h",
        seq=i,
        cmd_seq=i,
        t=time.time(),
        flex_deg=np.full(5, 40.0),
        fsr_n=np.full(5, 1.0),
        palm_force_n=0.0,
        stalled=np.zeros(5, bool),
    )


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


def pubsub(endpoint: str, prefix: str, kind: str, n: int) -> dict:
    """n messages through the router; raw bytes vs CODA's codec + validation + runner queue."""
    bus = BusConfig(connect=[endpoint], prefix=prefix)
    make = _state_message if kind == "hand_state" else _batch_message
    schema = kind
    messages = [make(i) for i in range(min(n, 200))]
    payloads = [codec.encode(m) for m in messages]
    out: dict = {}
    for rep, mode in enumerate(("raw", "coda", "raw", "coda")):
        key = f"{prefix}/bench/{mode}/{kind}/{rep}"
        got = threading.Event()
        count = [0]
        rx = Service("bench-rx", bus)
        rx.session = open_session(bus)
        tx = open_session(bus)
        if mode == "raw":

            def on_sample(sample: zenoh.Sample) -> None:
                sample.payload.to_bytes()
                count[0] += 1
                if count[0] >= n:
                    got.set()

            sub = rx.session.declare_subscriber(key, on_sample)
        else:

            def handler(msg: dict, k: str) -> None:
                count[0] += 1
                if count[0] >= n:
                    got.set()

            rx.subscribe(key, schema, handler)
            worker = threading.Thread(target=rx._worker, daemon=True)
            worker.start()
            sub = None
        pub = tx.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(0.5)
        t0 = time.perf_counter()
        for i in range(n):
            if mode == "raw":
                pub.put(payloads[i % len(payloads)])
            else:
                pub.put(codec.encode(messages[i % len(messages)]))
        got.wait(120)
        dt = time.perf_counter() - t0
        rx.stop_event.set()
        if sub is not None:
            sub.undeclare()
        for d in rx._declared:
            d.undeclare()
        pub.undeclare()
        tx.close()
        rx.session.close()
        if mode not in out or dt < out[mode]["seconds"]:  # best of two, alternating
            out[mode] = {
                "messages": count[0],
                "seconds": dt,
                "msgs_per_s": count[0] / dt,
                "bytes": len(payloads[0]),
            }
    out["overhead_ratio"] = out["coda"]["seconds"] / out["raw"]["seconds"]
    return out


def pingpong(endpoint: str, prefix: str, n: int) -> dict:
    """n hand_state round trips A -> B -> A through the router, one at a time (the closed
    loop's pattern: a command, then the state that answers it): raw zenoh-python echoing the
    bytes vs CODA services (encode, queue, decode, validate, handle, encode back)."""
    bus = BusConfig(connect=[endpoint], prefix=prefix)
    message = _state_message(0)
    payload = codec.encode(message)
    out: dict = {}
    for rep, mode in enumerate(("raw", "coda", "raw", "coda")):
        ping, pong = f"{prefix}/bench/ping/{mode}/{rep}", f"{prefix}/bench/pong/{mode}/{rep}"
        a, b = Service("bench-a", bus), Service("bench-b", bus)
        a.session, b.session = open_session(bus), open_session(bus)
        back = threading.Event()
        if mode == "raw":
            echo = b.session.declare_publisher(pong)
            subs = [
                b.session.declare_subscriber(ping, lambda s: echo.put(s.payload.to_bytes())),
                a.session.declare_subscriber(pong, lambda s: back.set()),
            ]
            out_pub = a.session.declare_publisher(ping)

            def send() -> None:
                out_pub.put(payload)

        else:
            b.subscribe(ping, "hand_state", lambda msg, key: b.publish(pong, msg))
            a.subscribe(pong, "hand_state", lambda msg, key: back.set())
            for svc in (a, b):
                threading.Thread(target=svc._worker, daemon=True).start()
            subs = []

            def send() -> None:
                a.publish(ping, message)

        time.sleep(0.5)
        rtts = []
        for i in range(n + 50):
            back.clear()
            t0 = time.perf_counter()
            send()
            if not back.wait(5):
                raise RuntimeError(f"{mode} ping {i} got no answer in 5 s")
            if i >= 50:  # warm-up
                rtts.append(time.perf_counter() - t0)
        for svc in (a, b):
            svc.stop_event.set()
            for d in svc._declared + (subs if svc is a else []):
                d.undeclare()
        a.session.close()
        b.session.close()
        rtts_us = 1e6 * np.asarray(rtts)
        row = {
            "round_trips": n,
            "median_us": float(np.median(rtts_us)),
            "p90_us": float(np.percentile(rtts_us, 90)),
            "bytes": len(payload),
        }
        if mode not in out or row["median_us"] < out[mode]["median_us"]:
            out[mode] = row
    out["overhead_ratio"] = out["coda"]["median_us"] / out["raw"]["median_us"]
    return out


def get_roundtrip(endpoint: str, prefix: str, n: int) -> dict:
    """n gets on a memory-style queryable: raw bytes vs CODA's runner + codec."""
    bus = BusConfig(connect=[endpoint], prefix=prefix)
    reply_msg = schemas.make("scene_reply", hand="h", action="lift", result={"success": True})
    reply_bytes = codec.encode(reply_msg)
    out: dict = {}
    for rep, mode in enumerate(("raw", "coda", "raw", "coda")):
        key = f"{prefix}/bench/q/{mode}/{rep}"
        server = Service("bench-q", bus)
        server.session = open_session(bus)
        client = open_session(bus)
        if mode == "raw":
            q = server.session.declare_queryable(
                key, lambda query: query.reply(query.key_expr, reply_bytes)
            )
        else:
            server.queryable(key, lambda query: server.reply(query, reply_msg))
            threading.Thread(target=server._worker, daemon=True).start()
            q = None
        time.sleep(0.5)
        for _ in range(20):
            list(client.get(key, timeout=5))
        t0 = time.perf_counter()
        for _ in range(n):
            replies = list(client.get(key, timeout=5))
            if mode == "coda":
                schemas.parse(replies[0].ok.payload.to_bytes(), "scene_reply")
        dt = time.perf_counter() - t0
        server.stop_event.set()
        if q is not None:
            q.undeclare()
        for d in server._declared:
            d.undeclare()
        client.close()
        server.session.close()
        if mode not in out or dt < out[mode]["seconds"]:
            out[mode] = {"gets": n, "seconds": dt, "ms_per_get": 1e3 * dt / n}
    out["overhead_ratio"] = out["coda"]["seconds"] / out["raw"]["seconds"]
    return out


def latencies(demos: list[str], hands: int = 2, repeats: int = 1) -> dict:
    """Teach each demo into a fresh `coda up`, then repeat it: primary and secondary latencies."""
    from coda.client import Client
    from services.glove.recording import extract

    from coda.launcher import UpProcess

    up = UpProcess(f"speed-{os.getpid()}", Path("/tmp") / f"coda-speed-{os.getpid()}", hands)
    rows = []
    try:
        up.wait_ready(90)
        with Client(up.bus()) as client:
            for demo in demos:
                ex = extract(demo)
                for _ in range(1 + repeats):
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
                            "train_s": stages.get("train_s"),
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
    gets: int = 500,
    repeats: int = 1,
    pingpongs: int = 2000,
) -> dict:
    endpoint, prefix = f"tcp/127.0.0.1:{free_port()}", f"bus-{os.getpid()}"
    router = _router(endpoint)
    try:
        bus = {
            "pingpong": pingpong(endpoint, prefix, pingpongs),
            "hand_state": pubsub(endpoint, prefix, "hand_state", messages),
            "antibodies_500": pubsub(endpoint, prefix, "antibodies", max(200, messages // 50)),
            "get": get_roundtrip(endpoint, prefix, gets),
        }
    finally:
        router.send_signal(signal.SIGINT)
        router.wait(10)
    return {"bus": bus, "stages": stage_throughput(), "latency": latencies(demos, repeats=repeats)}
