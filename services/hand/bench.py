"""`coda bench sim`: grasp trials per second per object, in one process and in two processes
side by side, and the hand service's overhead against the same trials called in-process."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from services.hand.sim import HandSim

OBJECTS = (
    "cube:0.05",
    "hexprism:0.028x0.05",
    "sphere:0.027",
    "cylinder:0.025x0.06",
    "mesh:duck_vhacd.obj@0.035",
)
POSTURE = np.array([[50.0, 4.0]] * 5)


def postures(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    batch = np.repeat(POSTURE[None], n, axis=0)
    batch[:, :, 0] += rng.normal(0.0, 5.0, (n, 5))
    return np.clip(batch, [0.0, 0.0], [90.0, 20.0])


def trials_per_s(obj: str, n: int, sim: HandSim | None = None) -> dict:
    own = sim is None
    sim = sim or HandSim()
    try:
        sim.trial(obj, POSTURE, seed=0)  # load and cache the object outside the timing
        t0, c0 = time.perf_counter(), time.process_time()
        results = sim.trials(obj, postures(n), np.arange(n))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        if own:
            sim.close()
    return {
        "object": obj,
        "trials": n,
        "wall_s": wall,
        "trials_per_s": n / wall,
        "cpu_s_per_trial": cpu / n,
        "success_rate": float(np.mean([r.success for r in results])),
    }


def two_processes(obj: str, n: int) -> dict:
    """Two worker processes at once, each running n trials; aggregate trials per second."""
    argv = [sys.executable, "-m", "services.hand.bench", "--worker", obj, "--n", str(n)]
    t0 = time.perf_counter()
    procs = [subprocess.Popen(argv, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [json.loads(p.communicate()[0]) for p in procs]
    wall = time.perf_counter() - t0
    inner = max(o["wall_s"] for o in outs)
    return {
        "object": obj,
        "trials": 2 * n,
        "wall_s": inner,
        "trials_per_s": 2 * n / inner,
        "wall_with_startup_s": wall,
    }


def service_overhead(n: int, obj: str = "cube:0.05") -> dict:
    """The same batch through a real router and hand service, against in-process trials."""
    import os
    import signal
    import socket

    from coda.client import Client
    from shared import handclient
    from shared.bus import BusConfig

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint, prefix = f"tcp/127.0.0.1:{port}", f"bench-{os.getpid()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "coda.cli", "router", "--listen", endpoint],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(1.0)
    hand = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.hand",
            "--prefix",
            prefix,
            "--connect",
            endpoint,
            "--id",
            "bench-hand",
            "--rate",
            "1",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        batch, seeds = postures(n), np.arange(n)
        local = HandSim()
        local.trial(obj, POSTURE, seed=0)
        t0 = time.perf_counter()
        expect = [r.to_dict() for r in local.trials(obj, batch, seeds)]
        inproc = time.perf_counter() - t0
        local.close()
        with Client(BusConfig(connect=[endpoint], prefix=prefix)) as client:
            client.wait_alive({"hand": 1}, 30)
            handclient.run_trials(client.session, client.keys, obj, batch[:1], seeds[:1])
            t0 = time.perf_counter()
            got = handclient.run_trials(client.session, client.keys, obj, batch, seeds)
            bus = time.perf_counter() - t0
        same = all(
            g["success"] == e["success"] and np.allclose(g["fsr_n"], e["fsr_n"])
            for g, e in zip(got, expect)
        )
    finally:
        for proc in (hand, router):
            proc.send_signal(signal.SIGINT)
            proc.wait(10)
    return {
        "object": obj,
        "trials": n,
        "in_process_s": inproc,
        "service_s": bus,
        "overhead_ratio": bus / inproc,
        "identical_results": bool(same),
    }


def bench_sim(n: int = 40, objects=OBJECTS) -> dict:
    from coda.progress import step

    total = len(objects) + len(objects[:2]) + 1
    one = []
    for o in objects:
        step(f"{n} trials in one process, {o}", total=total)
        one.append(trials_per_s(o, n))
    two = []
    for o in objects[:2]:
        step(f"{n} trials in each of two processes, {o}")
        two.append(two_processes(o, n))
    step(f"{n} trials through the hand service over the bus, {objects[0]}")
    for row in two:
        base = next(r for r in one if r["object"] == row["object"])
        row["speedup"] = row["trials_per_s"] / base["trials_per_s"]
    return {"one_process": one, "two_processes": two, "service": service_overhead(n, objects[0])}


def _worker() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--worker")
    parser.add_argument("--n", type=int, default=40)
    args = parser.parse_args()
    print(json.dumps(trials_per_s(args.worker, args.n)))


if __name__ == "__main__":
    _worker()
