"""Primary responses in flight, and the demonstrations that wait on them (coalescing).

A demonstration that recalls a class whose primary response is still running would, answered
as a miss, start a second primary into the same class: the same clonal expansion, selection
and SARSA run twice for one grasp. Instead it waits, and is answered from the primary's
stored outcome as a secondary response (chapter §4: memory answers a repeated antigen).

Held in RAM only: a primary started by an earlier run of the service is not waited on (the
restart marks its class interrupted, and the next demonstration resumes it). No bus code:
the service adapter publishes what `finished` and `expired` return.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Primary:
    """One class's running primary response: which demonstration drives it, until when."""

    class_id: str
    antigen_id: str
    deadline: float
    waiters: list[Mapping[str, Any]] = field(default_factory=list)


@dataclass(frozen=True)
class Release:
    """What to do with a class's waiters now: answer `hits` from memory (the class is ready);
    resume the primary with `primary` (a miss into the class) while the rest keep waiting."""

    class_id: str
    hits: tuple[Mapping[str, Any], ...] = ()
    primary: Mapping[str, Any] | None = None
    reason: str = ""


class InFlight:
    """Classes with a primary response running in this process, each with its waiters.

    A waiter is any mapping with an `antigen_id` (the service keeps its recall fields there).
    Releasing N waiters as N misses would start N primaries at once: only the first is
    released as the new primary, the others wait on it in turn.
    """

    def __init__(self, deadline_s: float) -> None:  # MemoryConfig.primary_deadline_s
        if not deadline_s > 0:
            raise ValueError(f"deadline_s must be > 0, got {deadline_s}")
        self.deadline_s = float(deadline_s)
        self._running: dict[str, Primary] = {}

    def start(self, class_id: str, antigen_id: str, now: float) -> None:
        """A primary response for `class_id`, driven by `antigen_id`, starts now."""
        waiters = self._running[class_id].waiters if class_id in self._running else []
        self._running[class_id] = Primary(class_id, antigen_id, now + self.deadline_s, waiters)

    def running(self, class_id: str, now: float) -> bool:
        primary = self._running.get(class_id)
        return primary is not None and now < primary.deadline

    def hold(self, class_id: str, waiter: Mapping[str, Any], now: float) -> bool:
        """Queue `waiter` on the class's primary; False (nothing held) when none is running or
        it is past its deadline: the caller then starts one itself."""
        if not self.running(class_id, now):
            return False
        self._running[class_id].waiters.append(waiter)
        return True

    def finished(self, class_id: str, antigen_id: str, ready: bool, now: float) -> Release:
        """An outcome of `antigen_id` for the class was stored (`ready`: it has a best pair and
        a policy to recall) or could not be used (`ready=False`: no policy, or the store
        failed). A ready class answers every waiter; otherwise the first waiter resumes the
        primary — unless another demonstration's primary still runs for the class, which the
        waiters keep waiting on."""
        primary = self._running.get(class_id)
        if primary is None:
            return Release(class_id)
        if ready:
            del self._running[class_id]
            return Release(class_id, hits=tuple(primary.waiters), reason="stored")
        if antigen_id != primary.antigen_id:
            return Release(class_id)  # a stale primary's failure; the current one runs on
        return self._resume(primary, now, "the primary response gave no usable outcome")

    def expired(self, now: float) -> list[Release]:
        """Classes whose primary is past its deadline: each resumes with its first waiter, or
        is dropped (a Release with no primary) when nobody waits."""
        due = [p for p in self._running.values() if now >= p.deadline]
        return [self._resume(p, now, f"no outcome within {self.deadline_s:g} s") for p in due]

    def _resume(self, primary: Primary, now: float, reason: str) -> Release:
        if not primary.waiters:
            del self._running[primary.class_id]
            return Release(primary.class_id, reason=reason)
        first = primary.waiters.pop(0)
        primary.antigen_id = str(first["antigen_id"])
        primary.deadline = now + self.deadline_s
        return Release(primary.class_id, primary=first, reason=reason)

    def waiting(self, class_id: str) -> int:
        primary = self._running.get(class_id)
        return 0 if primary is None else len(primary.waiters)

    def classes(self) -> dict[str, dict[str, Any]]:
        """What runs, for queries: class id -> driving antigen, deadline, waiters."""
        return {
            cid: {"antigen_id": p.antigen_id, "deadline": p.deadline, "waiting": len(p.waiters)}
            for cid, p in self._running.items()
        }
