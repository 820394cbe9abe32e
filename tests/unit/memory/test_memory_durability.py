"""Acknowledged writes survive kill -9 of the writing process (store.py: WAL, synchronous=FULL,
one transaction per write)."""

from __future__ import annotations

import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from memory_kill_child import antigen_for, policy_for, repertoire_for

from services.memory.store import MemoryStore

CHILD = Path(__file__).with_name("memory_kill_child.py")
ROOT = Path(__file__).resolve().parents[3]


def _run_and_kill(path: Path, start: int, writes: int, rng: random.Random) -> list[list[str]]:
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.Popen(
        [sys.executable, str(CHILD), str(path), str(start)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
        start_new_session=True,
    )
    lines: list[list[str]] = []
    try:
        deadline = time.monotonic() + 20
        while len(lines) < writes:
            assert time.monotonic() < deadline, "child too slow"
            line = proc.stdout.readline()
            assert line, f"child ended early: {proc.stderr.read()}"
            if line.endswith("\n") and line.startswith(("new", "out")):
                lines.append(line.split())
        time.sleep(rng.uniform(0, 0.02))  # land somewhere inside a later write
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        # lines printed before the kill took effect are acknowledged too
        # a line cut short by the kill was never acknowledged: only whole lines count
        lines += [
            line.split()
            for line in proc.stdout.read().split("\n")[:-1]
            if line.startswith(("new", "out"))
        ]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return lines


def test_acknowledged_classes_survive_kill_9(tmp_path: Path) -> None:
    path = tmp_path / "memory.sqlite"
    rng = random.Random(7)
    created: dict[str, int] = {}
    stored: set[str] = set()
    start = 0
    for _ in range(4):
        for kind, cid, i in _run_and_kill(path, start, rng.randint(3, 30), rng):
            if kind == "new":
                created[cid] = int(i)
            else:
                stored.add(cid)
        start = max(created.values()) + 1000  # fresh content per round; ids keep counting

    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    with MemoryStore(path, max_antibodies=8) as store:
        present = {c["id"] for c in store.list_classes()}
        assert set(created) <= present
        for cid in present:  # acknowledged or not, whatever is there is whole
            got = store.get_class(cid)
            i = got["meta"]["i"]
            np.testing.assert_array_equal(got["antigen"], antigen_for(i))
            assert got["object_spec"] == f"cube:{i}"
            if cid in created:
                assert created[cid] == i
            if cid in stored or got["repertoire"] is not None:
                rep, want = got["repertoire"], repertoire_for(i)
                got_order = np.argsort(rep["expected_reward"])  # stored best-first, compare as sets
                want_order = np.argsort(want["expected_reward"])
                np.testing.assert_array_equal(
                    rep["antibodies"][got_order], want["antibodies"][want_order]
                )
                np.testing.assert_array_equal(
                    rep["affinity"][got_order], want["affinity"][want_order]
                )
                assert rep["best_reward"] == want["best_reward"]
                np.testing.assert_array_equal(got["policy"]["q"], policy_for(i)["q"])
                assert got["outcomes"][-1]["outcome"] == {"i": i}
            else:
                assert got["policy"] is None and got["outcomes"] == []
        # ids are never reused after a crash: every acknowledged id names one demonstration
        assert len(set(created.values())) == len(created)
