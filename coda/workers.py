"""Worker processes for the benchmarks: spawned (no inherited pybullet or Zenoh state) and
deaf to Ctrl-C, which a terminal sends to the whole process group: the parent alone stops
the run, with one line, and the pool's exit ends them (no traceback from every worker)."""

from __future__ import annotations

import multiprocessing as mp
import signal


def _ignore_interrupt() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def worker_pool(processes: int):
    """A spawn-context Pool of `processes` workers that ignore SIGINT."""
    return mp.get_context("spawn").Pool(processes, initializer=_ignore_interrupt)
