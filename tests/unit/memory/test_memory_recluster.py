"""The memory service re-clusters on a thread of its own: every request leads to a pass that
sees the classes stored so far, requests during a pass fold into one more, and stop ends it."""

from __future__ import annotations

import time
from pathlib import Path

from services.memory.bench import synthetic_demos
from services.memory.book import MemoryBook
from services.memory.recall import MemoryConfig
from services.memory.service import Reclusterer


def _wait(cond, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_requests_recluster_off_the_caller_and_stop_ends_it(tmp_path: Path) -> None:
    config = MemoryConfig(cluster_source="antigen", cluster_on_store=False, recall_threshold=0.1)
    with MemoryBook.open(tmp_path, config) as book:
        recluster = Reclusterer(book)
        demos = synthetic_demos(seed=1, people=2)
        for i, (shape, antigen) in enumerate(demos):
            book.observe(antigen, {"object": shape}, now=float(i))
            recluster.request()  # many requests while passes run: folded, never queued up
        assert _wait(lambda: (book.store.cluster_info() or {}).get("n") == len(demos))
        assert 1 <= recluster.passes <= len(demos)
        assert book.store.cluster_info()["n_clusters"] == 4
        recluster.stop()
        assert not recluster._thread.is_alive()
        passes = recluster.passes
        recluster.request()
        time.sleep(0.1)
        assert recluster.passes == passes  # stopped: no more passes
