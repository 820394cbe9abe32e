"""Progress of long work (benchmarks, `make demo`): what runs, how far, the estimate.

A command opens one `job`; the code doing the work calls `step(what, total=N)` as each part
starts, without knowing who shows it (a no-op when no job is open, so the benchmark functions
stay plain functions). On a terminal the job is a `rich` progress bar on stderr; elsewhere
(CI, a pipe, a test) each step is one line on stderr, so stdout keeps only the results.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any, TextIO

_current: Job | None = None


def _seconds(s: float) -> str:
    return f"{s:.0f} s" if s < 90 else f"{s / 60:.1f} min"


class Job:
    """One long piece of work, shown on `stream` (stderr by default)."""

    def __init__(self, title: str, total: int | None = None, stream: TextIO | None = None):
        self.title, self.total = title, total
        self.stream = stream or sys.stderr
        self.done = 0
        self.t0 = self.t_count = time.monotonic()  # t_count: where this run of steps began
        self._bar = None
        if getattr(self.stream, "isatty", lambda: False)():
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                SpinnerColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                SpinnerColumn(),
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TextColumn("left"),
                TimeRemainingColumn(),
                console=Console(file=self.stream),
                transient=False,
            )
            self._bar.start()
            self._task = self._bar.add_task(title, total=total)

    def estimate(self) -> str:
        """'about N s left' from the mean time per finished step, or '' before the first."""
        if not self.total or not self.done:
            return ""
        per = (time.monotonic() - self.t_count) / self.done
        return f", about {_seconds(per * max(self.total - self.done, 0))} left"

    def recount(self, total: int) -> None:
        """A second run of steps in the same job (PPO after the grasp cases): counted and
        estimated from 1 again, the elapsed time and the final "done in" still the job's."""
        if getattr(self, "_started", False):
            self.done, self._started, self.t_count = 0, False, time.monotonic()
        self.total = total

    def step(self, what: str, total: int | None = None) -> None:
        """`what` starts now; the step before it is done (the first call starts the job)."""
        if total is not None:
            self.total = total
        if getattr(self, "_started", False):
            self.done += 1
        self._started = True
        if self._bar is not None:
            self._bar.update(
                self._task,
                completed=self.done,
                total=self.total,
                description=f"{self.title}: {what}",
            )
            return
        count = f"[{self.done + 1}/{self.total}] " if self.total else f"[{self.done + 1}] "
        elapsed = _seconds(time.monotonic() - self.t0)
        print(
            f"{self.title}: {count}{what} ({elapsed} so far{self.estimate()})",
            file=self.stream,
            flush=True,
        )

    def close(self, finished: bool = True) -> None:
        """End the job: "done in ..." when it finished, "stopped after ..." when an error ended
        it once it had started, nothing when it never started (a bad flag, before any work)."""
        started = getattr(self, "_started", False)
        if started and finished:
            self.done += 1
        if self._bar is not None:
            word = "done" if finished else "stopped"
            self._bar.update(self._task, completed=self.done, description=f"{self.title}: {word}")
            self._bar.stop()
        elif finished or started:
            word = "done in" if finished else "stopped after"
            print(
                f"{self.title}: {word} {_seconds(time.monotonic() - self.t0)}",
                file=self.stream,
                flush=True,
            )


def each(items: list, outputs: Iterable, describe: Callable[[Any], str]) -> Iterator[tuple]:
    """(item, output) pairs of `outputs` (one per item, in order, as `Pool.imap` gives them),
    each item a step as it is waited for: once the last output is in, nothing is left, so no
    line says "about N s left" after the work is done."""
    outputs = iter(outputs)
    if _current is not None:
        _current.recount(len(items))
    for item in items:
        step(describe(item))
        yield item, next(outputs)


@contextmanager
def job(title: str, total: int | None = None, stream: TextIO | None = None) -> Iterator[Job]:
    """Open the job that `step` reports to, for the time of the with-block."""
    global _current
    outer, _current = _current, Job(title, total, stream)
    try:
        yield _current
    except BaseException:
        _current.close(finished=False)
        raise
    else:
        _current.close()
    finally:
        _current = outer


def step(what: str, total: int | None = None) -> None:
    """Report that `what` starts (total: how many steps the whole job has, when known)."""
    if _current is not None:
        _current.step(what, total)
