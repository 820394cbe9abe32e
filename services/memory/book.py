"""MemoryBook: the memory service's logic around a MemoryStore (appendix lines 5-14, 41, 43).

Keeps a recall index in RAM (`index.RecallIndex`: every class, and the classes of each object
kind, behind a KD-tree once large, rebuilt on a thread of its own) so recall stays well under a
millisecond at 100,000 classes, while every change goes through the store first (durable), then
updates the index. Recall with an object considers only classes of that object's kind.
Memory learns from use: a failed secondary response starts a maturation of the class
(`begin_maturation`), whose outcome replaces the class's best, repertoire and policy only when
its grasp is better (`store_response`); a class whose responses keep failing is marked
`failing` and re-taught rather than recalled; outcomes are kept only for antigens memory
recorded into that class (`check_outcome`). No bus code here: the service adapter calls these
methods.
"""

from __future__ import annotations

import hashlib
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Self

import numpy as np

from services.memory import clustering, forgetting
from services.memory.index import RecallIndex, object_kind, object_size
from services.memory.inflight import InFlight
from services.memory.recall import MemoryConfig, RecallResult
from services.memory.store import (
    FAILING,
    INTERRUPTED,
    MATURATION,
    MemoryStore,
    UnknownClassError,
)
from shared.ranges import check_posture

log = logging.getLogger("coda")

RESTART_REASON = "memory restarted before its primary response stored an outcome"


def grasp_ran(outcome: Mapping[str, Any]) -> bool:
    """Whether an outcome's grasp ran on a hand: the trainer's outcome for a grasp that could
    not run carries `trial.error` in place of a trial result."""
    trial = outcome.get("trial")
    return not (isinstance(trial, Mapping) and trial.get("error"))


class MemoryBook:
    """Recall-or-create on each antigen, outcome storage, clustering and forgetting; and the
    primary responses running now, with the demonstrations waiting on them (`inflight`)."""

    def __init__(self, store: MemoryStore, config: MemoryConfig | None = None) -> None:
        self.store = store
        self.config = config or MemoryConfig()
        self._lock = threading.RLock()  # index + store consistency (recall-or-create)
        self._cluster_lock = threading.Lock()  # clustering runs outside _lock: recall never waits
        self.inflight = InFlight(self.config.primary_deadline_s)
        self.maturing: dict[str, tuple[str, float]] = {}  # class -> (maturation antigen, until)
        self._rebuilding: threading.Thread | None = None
        self.background_index = True  # rebuild the recall index on a thread of its own
        self._reload()

    @classmethod
    def open(cls, path: str | Path, config: MemoryConfig | None = None) -> MemoryBook:
        """Open (or create) the store at `path`, or at `path/memory.sqlite` for a directory."""
        config = config or MemoryConfig()
        caps = {
            "max_antibodies": config.max_antibodies,
            "max_outcomes": config.max_outcomes,
            "max_antigens": config.max_antigens,
        }
        path = Path(path)
        store = MemoryStore.in_dir(path, **caps) if path.is_dir() else MemoryStore(path, **caps)
        return cls(store, config)

    def _reload(self) -> None:
        with self._lock:
            ids, antigens, specs = self.store.class_index()
            self._ids = ids
            self._kind = {cid: object_kind(spec) for cid, spec in zip(ids, specs)}
            sizes = [object_size(spec) for spec in specs]
            self.index = RecallIndex(ids, antigens, [self._kind[c] for c in ids], sizes)
            classes = self.store.list_classes()
            self._ready = {
                c["id"] for c in classes if c["repertoire_size"] or c["best_reward"] is not None
            }
            self._failing = {c["id"] for c in classes if c["status"] == FAILING}

    def _index_changed(self) -> None:
        """Rebuild the recall index's trees off the caller's thread when enough changed."""
        if not self.index.rebuild_due:
            return
        if not self.background_index:
            self.index.rebuild()
            return
        if self._rebuilding is not None and self._rebuilding.is_alive():
            return
        self._rebuilding = threading.Thread(target=self._rebuild, name="memory-index", daemon=True)
        self._rebuilding.start()

    def _rebuild(self) -> None:
        try:
            self.index.rebuild()
        except Exception:  # a failed build leaves the old trees and the linear tail working
            log.exception("rebuilding the recall index failed")

    def wait_index(self, timeout: float = 30.0) -> None:
        """Wait for a background rebuild of the recall index (tests, benchmarks)."""
        thread = self._rebuilding
        if thread is not None:
            thread.join(timeout)

    @property
    def path(self) -> Path:
        return self.store.path

    def close(self) -> None:
        self.store.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- recall --------------------------------------------------------------------------------

    def match(
        self, antigen: np.ndarray, threshold: float | None = None, object: str | None = None
    ) -> RecallResult:
        """Nearest class and hit/miss, with no side effect (the `match` query). With `object`,
        only classes of that object's kind and about its size are considered
        (index.object_kind, index.object_size)."""
        threshold = self.config.recall_threshold if threshold is None else float(threshold)
        if not (threshold > 0 and np.isfinite(threshold)):
            raise ValueError(f"recall threshold must be a positive number, got {threshold}")
        antigen = check_posture(antigen, "antigen")
        kind, size = object_kind(object), object_size(object)
        ratio = self.config.recall_size_ratio if kind is not None and size else None
        found = self.index.nearest(antigen, kind, size, ratio or math.inf)
        hit = found.class_id is not None and found.affinity <= threshold
        with self._lock:
            ready = None
            if found.class_id is not None:
                ready = found.class_id in self._ready and found.class_id not in self._failing
        return RecallResult(
            hit,
            found.class_id if hit else None,
            found.affinity,
            found.class_id,
            threshold,
            ready,
            kind,
            found.considered,
            ratio,
        )

    def observe(
        self, antigen: np.ndarray, meta: Mapping[str, Any] | None = None, now: float | None = None
    ) -> RecallResult:
        """Appendix lines 5-14: on a hit record the recall (secondary response); on a miss
        create a class holding the antigen (primary response). Returns the RecallResult with
        `class_id` set either way; `hit` tells which happened. The antigen's object (meta
        `object`) scopes recall to classes of its kind."""
        now = time.time() if now is None else float(now)
        meta = dict(meta or {})
        spec = meta.get("object_spec", meta.get("object"))
        with self._lock:
            result = self.match(antigen, object=spec)
            if result.hit:
                summary = self.store.get_summary(result.class_id)
                if summary is None:
                    raise UnknownClassError(result.class_id)
                self.store.record_recall(
                    result.class_id,
                    now,
                    antigen=antigen,
                    affinity=result.affinity,
                    meta=meta,
                    strength=forgetting.reference_strength(
                        int(summary["recall_count"]) + 1,
                        self.config,
                        int(summary.get("success_count") or 0),
                    ),
                )
                return result
            class_id = self.store.new_class(antigen, None if spec is None else str(spec), meta, now)
            self._ids.append(class_id)
            kind = object_kind(spec)
            self._kind[class_id] = kind
            self.index.add(class_id, antigen, kind, object_size(spec))
        self._index_changed()
        return replace(result, class_id=class_id, ready=False)

    # -- outcomes ------------------------------------------------------------------------------

    def store_outcome(
        self,
        class_id: str,
        repertoire: Mapping[str, Any],
        policy: Mapping[str, Any] | None,
        outcome: Mapping[str, Any],
        now: float | None = None,
        **tally: Any,
    ) -> dict[str, Any]:
        """Appendix line 41, then line 43 (re-cluster) when `cluster_on_store` is set. `tally`:
        store.store_outcome's result / fail_limit / matured."""
        with self._lock:
            result = self.store.store_outcome(class_id, repertoire, policy, outcome, now, **tally)
            self._refresh(class_id)
        if self.config.cluster_on_store:
            self.clusters()
        return result

    def _refresh(self, class_id: str) -> dict[str, Any] | None:
        """Bring the RAM view of one class (ready, failing) up to what is stored."""
        summary = self.store.get_summary(class_id)
        if summary is None:
            self._ready.discard(class_id)
            self._failing.discard(class_id)
            return None
        if summary["best_reward"] is not None or self.store.n_antibodies(class_id):
            self._ready.add(class_id)
        else:
            self._ready.discard(class_id)
        (self._failing.add if summary["status"] == FAILING else self._failing.discard)(class_id)
        return summary

    def is_ready(self, class_id: str) -> bool:
        """Whether the class has a stored best pair to answer from (its primary finished) and
        is not marked failing (then it is re-taught, not recalled)."""
        with self._lock:
            return class_id in self._ready and class_id not in self._failing

    def recall_view(self, class_id: str) -> dict[str, Any] | None:
        """What a recall hit carries (store.recall_view): best pair, policy, object, summary."""
        return self.store.recall_view(class_id)

    # -- outcomes of responses: who may say what, and what a response changes ------------------

    def check_outcome(self, antigen_id: str, class_id: str) -> tuple[dict | None, str | None]:
        """Issue 17: an outcome is kept only for an antigen memory recorded (a demonstration, or
        a maturation memory started), naming the class memory recorded it into. Returns (the
        recorded antigen, None) or (None, why the outcome is refused). Durable: the record is
        the `antigens_seen` log, so it holds after a restart."""
        seen = self.store.seen_antigen(antigen_id)
        if seen is None:
            return None, (
                f"refused outcome of {antigen_id} for {class_id}: memory never recorded antigen"
                f" {antigen_id} (forged, or from another memory)"
            )
        if seen["class_id"] != class_id:
            return None, (
                f"refused outcome of {antigen_id} for {class_id}: memory recorded antigen"
                f" {antigen_id} into {seen['class_id']}, not {class_id}"
            )
        return seen, None

    def store_response(
        self,
        seen: Mapping[str, Any],
        outcome: Mapping[str, Any],
        repertoire: Mapping[str, Any] | None,
        policy: Mapping[str, Any] | None,
        now: float | None = None,
    ) -> dict[str, Any]:
        """Store the outcome of a response memory started (`seen`: check_outcome's record) and
        learn from it, in one transaction:

        - primary (a new class, a resumed or a re-taught one): stored as it comes;
        - secondary: never changes the class's best, repertoire or policy (memory answered it
          from them); a failure may start a maturation (the caller asks `begin_maturation`);
        - maturation (`response: "matured"`): its repertoire, best and policy replace the
          class's only when its grasp is better, i.e. it succeeded where the class's grasp had
          just failed; otherwise the class is kept as it was.

        Every success adds to the class's successes (forgetting: strength) and ends its run of
        failures; every failed take (primary or secondary) lengthens the run, but not one
        whose grasp never ran (`grasp_ran`: no hand to execute it on, a real hand unplugged),
        which says nothing of the class's grasp, and `fail_limit`
        failures in a row mark the class `failing`. A maturation that did not help leaves the
        class as it was, its run included: it was not an answer from the class. Returns what
        was stored and what changed.
        """
        class_id = str(outcome["class_id"])
        success = bool(outcome.get("success"))
        ran = grasp_ran(outcome)
        summary = dict(outcome)
        if seen.get("response") == MATURATION:
            summary["response"] = "matured"
        response = summary.get("response", "primary")
        changed: list[str] = []
        improved = None
        with self._lock:
            before = self.store.get_summary(class_id)
            if before is None:
                raise UnknownClassError(class_id)
            if response == "secondary":
                repertoire, policy = None, None
            elif response == "matured":
                improved = success
                if not improved:
                    repertoire, policy = None, None
                else:
                    changed = ["best", "repertoire"] + (["policy"] if policy is not None else [])
                summary["maturation"] = dict(
                    summary.get("maturation") or {},
                    improved=improved,
                    changed=changed,
                    previous_best_reward=before["best_reward"],
                    best_reward=(
                        (repertoire or {}).get("best_reward") if improved else before["best_reward"]
                    ),
                )
                self.maturing.pop(class_id, None)
            elif repertoire:
                changed = ["best", "repertoire"] + (["policy"] if policy is not None else [])
            result = self.store.store_outcome(
                class_id,
                repertoire or {},
                policy,
                summary,
                now,
                result=(
                    "success" if success
                    else None if response == "matured" or not ran
                    else "failure"
                ),
                fail_limit=self.config.fail_limit,
                matured=bool(improved),
            )
            after = self._refresh(class_id) or {}
        if self.config.cluster_on_store:
            self.clusters()
        return {
            **result,
            "response": response,
            "success": success,
            "ran": ran,
            "changed": changed,
            "improved": improved,
            "failing": after.get("status") == FAILING,
            "became_failing": after.get("status") == FAILING and before["status"] != FAILING,
            "fail_streak": after.get("fail_streak"),
        }

    def maturation_due(self, class_id: str, now: float | None = None) -> bool:
        """Whether a failed secondary response of the class should start a maturation now:
        maturation is on, the class can still answer (not failing) and none runs for it."""
        now = time.time() if now is None else float(now)
        if not self.config.mature_on_failure:
            return False
        with self._lock:
            running = self.maturing.get(class_id)
            if running is not None and now < running[1]:
                return False
            return class_id in self._ready and class_id not in self._failing

    def begin_maturation(
        self, class_id: str, from_antigen_id: str, now: float | None = None
    ) -> dict[str, Any] | None:
        """Start a maturation of the class from the failed secondary response of
        `from_antigen_id`: a new primary response under an antigen id of its own,
        `<from_antigen_id>~m`, recorded durably into the class, seeded with the failed
        demonstration (its antigen and object) and the class's stored repertoire. Returns what
        the recall for it carries, or None when none is due (maturation_due)."""
        now = time.time() if now is None else float(now)
        if not self.maturation_due(class_id, now):
            return None
        seen = self.store.seen_antigen(from_antigen_id)
        cls = self.store.get_summary(class_id)
        if seen is None or cls is None:
            return None
        antigen_id = f"{from_antigen_id}~m"
        spec = seen["meta"].get("object") or cls["object_spec"]
        meta = {
            "object": spec,
            "from_antigen": from_antigen_id,
            **{k: seen["meta"][k] for k in ("person", "glove") if k in seen["meta"]},
        }
        with self._lock:
            self.store.record_maturation(class_id, antigen_id, seen["antigen"], meta, now)
            self.maturing[class_id] = (antigen_id, now + self.config.maturation_deadline_s)
        view = self.store.recall_view(class_id) or {}
        return {
            "antigen_id": antigen_id,
            "class_id": class_id,
            "antigen": seen["antigen"],
            "object": spec,
            "t_antigen": now,
            "seeds": self.store.repertoire_antibodies(class_id),
            "mature": {
                "from_antigen": from_antigen_id,
                "reason": f"the secondary response of {from_antigen_id} failed",
                "previous_best_reward": view.get("best_reward"),
                "fail_streak": view.get("fail_streak"),
            },
        }

    # -- half-way classes ----------------------------------------------------------------------

    def mark_interrupted(self, now: float | None = None) -> list[str]:
        """At startup: no primary response runs yet, so every class without an outcome or a
        best pair was left half-way by an earlier run. Mark them, durably and with a reason a
        query shows; the next demonstration that recalls one resumes it (a miss into it)."""
        return self.store.mark_interrupted(RESTART_REASON, now)

    def mark_stalled(self, class_id: str, reason: str, now: float | None = None) -> bool:
        """A primary that gave no outcome by its deadline, with nobody waiting: mark its class
        interrupted unless an outcome made it ready meanwhile. False if it is gone or ready."""
        with self._lock:
            if class_id in self._ready or not self.store.has_class(class_id):
                return False
            self.store.set_status(class_id, INTERRUPTED, reason, now)
            return True

    def stored(self, antigen_id: str) -> dict[str, Any]:
        """Whether an outcome of `antigen_id` is stored: the `stored` query."""
        return self.store.stored_outcome(antigen_id)

    # -- reads ---------------------------------------------------------------------------------

    @property
    def class_ids(self) -> list[str]:
        with self._lock:
            return list(self._ids)

    def class_status(self, class_id: str) -> tuple[str, str | None] | None:
        """(status, status_reason) of one class, as `list_classes` gives them."""
        return self.store.class_status(class_id)

    def get_class(self, class_id: str) -> dict[str, Any] | None:
        found = self.store.get_class(class_id)
        return None if found is None else self._with_flight(found)

    def list_classes(self) -> list[dict[str, Any]]:
        return [self._with_flight(c) for c in self.store.list_classes()]

    def _with_flight(self, summary: dict[str, Any]) -> dict[str, Any]:
        """A class's primary response running in this process, and how many wait on it."""
        now = time.time()
        summary["in_flight"] = self.inflight.running(summary["id"], now)
        summary["waiting"] = self.inflight.waiting(summary["id"])
        running = self.maturing.get(summary["id"])
        summary["maturing"] = running[0] if running is not None and now < running[1] else None
        return summary

    def stats(self) -> dict[str, Any]:
        out = self.store.stats()
        out["recall_threshold"] = self.config.recall_threshold
        out["in_flight"] = len(self.inflight.classes())
        out["primary_deadline_s"] = self.config.primary_deadline_s
        info = self.store.cluster_info()
        out["n_clusters"] = None if info is None else info.get("n_clusters")
        out["object_kinds"] = self.index.kinds()
        out["n_failing"] = len(self._failing)
        out["maturing"] = len(self.maturing)
        return out

    def delete_class(self, class_id: str) -> bool:
        with self._lock:
            removed = self.store.delete_class(class_id)
            self._forgot([class_id])
            return removed

    def _forgot(self, class_ids: list[str]) -> None:
        ids = set(class_ids)
        self.index.remove(class_ids)
        self._ids = [c for c in self._ids if c not in ids]
        for cid in ids:
            self._kind.pop(cid, None)
            self._ready.discard(cid)
            self._failing.discard(cid)
            self.maturing.pop(cid, None)

    # -- clustering ----------------------------------------------------------------------------

    def _digest(self, ids: list[str], postures: np.ndarray) -> str:
        h = hashlib.sha256(
            repr(
                (
                    self.config.cluster_method,
                    self.config.cluster_source,
                    self.config.cluster_k_max,
                    self.config.cluster_n_init,
                    self.config.cluster_seed,
                    self.config.cluster_min_silhouette,
                    self.config.cluster_single_diameter,
                    ids,
                )
            ).encode()
        )
        h.update(np.ascontiguousarray(postures).tobytes())
        return h.hexdigest()

    def clusters(self, force: bool = False) -> dict[str, Any]:
        """Current clustering of memory; re-run (and stored) only when classes changed."""
        with self._cluster_lock:
            ids, postures = self.store.class_postures(self.config.cluster_source)
            digest = self._digest(ids, postures)
            info = self.store.cluster_info()
            if not force and info is not None and info.get("digest") == digest:
                return info
            labels, summary = clustering.cluster(postures, self.config)
            info = {
                "labels": {cid: int(label) for cid, label in zip(ids, labels)},
                "n": summary["n"],
                "n_clusters": summary["n_clusters"],
                "silhouette": summary["silhouette"],
                "method": summary["method"],
                "source": self.config.cluster_source,
                "reason": summary["reason"],
                "scores": {str(k): v for k, v in summary["scores"].items()},
                "digest": digest,
            }
            self.store.set_clusters(info["labels"], info)
            return info

    # -- forgetting ----------------------------------------------------------------------------

    def forget(self, now: float) -> list[str]:
        """Remove classes whose strength at `now` fell below the floor, and the weakest past
        `max_classes` (forgetting.py); store the others' strength. Deterministic in `now`."""
        with self._lock:
            removed, strengths = forgetting.plan(self.store.usage(), now, self.config)
            self.store.delete_classes(removed, strengths)
            if removed:
                self._forgot(removed)
        if removed:
            self._index_changed()
        if removed and self.config.cluster_on_store:
            self.clusters()
        return removed
