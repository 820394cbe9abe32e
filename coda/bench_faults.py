"""`coda bench faults`: kill one part in the middle of a teach and see what is lost.

Each fault gets a `coda up --hands 2` of its own with an empty memory, so the demonstration
handed in is a primary response; the part is killed with SIGKILL as the cloner's batch comes
out (the evaluator is then running trials), and the row records what
the teach reported, how long the part took to be live again (the supervisor restarts it) and
whether the demonstration was lost (no stored, successful outcome).
"""

from __future__ import annotations

import os
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from coda.client import Client, ClientError
from coda.launcher import UpProcess

# (fault, what is killed: a service instance id or "router", the object taught)
FAULTS = (
    ("none", None, "cube:0.05"),
    ("hand-1 killed", "hand-1", "cube:0.04"),
    ("cloner killed", "cloner", "cylinder:0.025x0.06"),
    ("evaluator killed", "evaluator", "sphere:0.03"),
    ("trainer killed", "trainer", "cube:0.045"),
    ("memory killed", "memory", "cylinder:0.022x0.06"),
    ("router killed", "router", "hexprism:0.028x0.05"),
)
DEMO = np.array([[20.0, 3.0], [45.0, 1.5], [45.0, 1.5], [45.0, 1.0], [40.0, 0.5]])


def pids_of(*words: str) -> list[int]:
    """Processes whose command line holds every one of `words`."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            raw = (entry / "cmdline").read_bytes()
            argv = [a.decode(errors="replace") for a in raw.split(b"\0")]
        except OSError:
            continue
        if all(w in argv for w in words):
            found.append(int(entry.name))
    return found


def _victim(up: UpProcess, target: str) -> tuple[str, ...]:
    if target == "router":
        return ("router", "--listen", up.endpoint)
    return ("--prefix", up.prefix, "--id", target)


def _recovered(up: UpProcess, client: Client, target: str, old: list[int], t0: float) -> float:
    """Seconds from the kill until a new process runs and (for a service) its token is up."""
    words = _victim(up, target)
    deadline = t0 + 60.0
    while time.monotonic() < deadline:
        now = pids_of(*words)
        if now and now != old:
            if target == "router":
                if client.session.info.routers_zid():
                    return time.monotonic() - t0
            elif any(inst == target for _, inst in client.alive(timeout=0.5)):
                return time.monotonic() - t0
        time.sleep(0.05)
    return float("nan")


def run_fault(up: UpProcess, fault: str, target: str | None, obj: str, timeout: float) -> dict:
    row: dict = {"fault": fault, "object": obj}
    killed = threading.Event()
    recovery: list[float] = []

    with Client(up.bus()) as client, Client(up.bus()) as watcher:

        def on_event(kind: str, msg: dict) -> None:
            if kind != "antibodies" or target is None or killed.is_set():
                return
            old = pids_of(*_victim(up, target))
            t0 = time.monotonic()
            for pid in old:
                os.kill(pid, signal.SIGKILL)
            killed.set()
            threading.Thread(
                target=lambda: recovery.append(_recovered(up, watcher, target, old, t0)),
                daemon=True,
            ).start()

        t0 = time.monotonic()
        try:
            out = client.teach(DEMO, obj, timeout=timeout, on_event=on_event)
            row.update(
                teach="success" if out["success"] else "failed",
                stored=bool(out.get("stored")),
                response=out.get("response"),
                reason=out.get("stored_reason") or (out.get("trial") or {}).get("error", ""),
            )
        except ClientError as exc:
            row.update(teach="error", stored=False, response=None, reason=str(exc))
        row["teach_s"] = round(time.monotonic() - t0, 2)
        deadline = time.monotonic() + 60
        while killed.is_set() and not recovery and time.monotonic() < deadline:
            time.sleep(0.1)
    if target is not None and not killed.is_set():
        row["reason"] = "no primary response to interrupt (recalled from memory?)"
    row["recover_s"] = round(recovery[0], 2) if recovery else None
    row["lost"] = 0 if row["teach"] == "success" and row["stored"] else 1
    return row


def bench_faults(timeout: float = 120.0, log=print) -> dict:
    """Every fault once, each in a system of its own (empty memory: a primary response)."""
    rows, restarts = [], {}
    for fault, target, obj in FAULTS:
        data_dir = Path(tempfile.mkdtemp(prefix="coda-faults-"))
        up = UpProcess(f"faults-{os.getpid()}", data_dir, hands=2, log_path=data_dir / "up.log")
        up.wait_ready()
        try:
            row = run_fault(up, fault, target, obj, timeout)
            with Client(up.bus()) as client:
                try:
                    status = client.query(client.keys.supervisor(), timeout=3.0)[0]["value"]
                    row["restarts"] = sum(
                        c.get("restarts", 0) for c in status.get("children", {}).values()
                    )
                except ClientError:
                    row["restarts"] = None
        finally:
            row["up_exit"] = up.stop()
        log(
            f"{fault:<18} teach {row['teach']:<8} stored {row['stored']!s:<5} "
            f"{row['teach_s']:>6.1f} s  recovered {row['recover_s']} s  lost {row['lost']}"
        )
        rows.append(row)
        restarts[fault] = row["restarts"]
    return {"rows": rows, "lost": sum(r["lost"] for r in rows), "hands": 2}
