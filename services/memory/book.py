"""MemoryBook: the memory service's logic around a MemoryStore (appendix lines 5-14, 41, 43).

Keeps the class antigens in RAM (a (K, 5, 2) array) so recall is one vectorised Eq. 4 over K
classes — well under a millisecond for thousands of classes — while every change goes through
the store first (durable), then updates the index. No bus code here: the service adapter calls
these methods.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Self

import numpy as np

from services.memory import clustering, forgetting
from services.memory.inflight import InFlight
from services.memory.recall import MemoryConfig, RecallResult, recall
from services.memory.store import INTERRUPTED, MemoryStore, UnknownClassError
from shared.ranges import POSTURE_SHAPE


RESTART_REASON = "memory restarted before its primary response stored an outcome"


class MemoryBook:
    """Recall-or-create on each antigen, outcome storage, clustering and forgetting; and the
    primary responses running now, with the demonstrations waiting on them (`inflight`)."""

    def __init__(self, store: MemoryStore, config: MemoryConfig | None = None) -> None:
        self.store = store
        self.config = config or MemoryConfig()
        self._lock = threading.RLock()  # index + store consistency (recall-or-create)
        self._cluster_lock = threading.Lock()  # clustering runs outside _lock: recall never waits
        self.inflight = InFlight(self.config.primary_deadline_s)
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
            self._ids, self._antigens = self.store.class_antigens()
            self._ready = {
                c["id"]
                for c in self.store.list_classes()
                if c["repertoire_size"] or c["best_reward"] is not None
            }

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

    def match(self, antigen: np.ndarray, threshold: float | None = None) -> RecallResult:
        """Nearest class and hit/miss, with no side effect (the `match` query)."""
        threshold = self.config.recall_threshold if threshold is None else threshold
        with self._lock:
            result = recall(antigen, self._antigens, self._ids, threshold)
            return replace(
                result, ready=None if result.nearest is None else result.nearest in self._ready
            )

    def observe(
        self, antigen: np.ndarray, meta: Mapping[str, Any] | None = None, now: float | None = None
    ) -> RecallResult:
        """Appendix lines 5-14: on a hit record the recall (secondary response); on a miss
        create a class holding the antigen (primary response). Returns the RecallResult with
        `class_id` set either way; `hit` tells which happened."""
        now = time.time() if now is None else float(now)
        meta = dict(meta or {})
        with self._lock:
            result = self.match(antigen)
            if result.hit:
                count = self._recall_count(result.class_id)
                self.store.record_recall(
                    result.class_id,
                    now,
                    antigen=antigen,
                    affinity=result.affinity,
                    meta=meta,
                    strength=forgetting.reference_strength(count + 1, self.config),
                )
                return result
            spec = meta.get("object_spec", meta.get("object"))
            class_id = self.store.new_class(antigen, None if spec is None else str(spec), meta, now)
            self._ids.append(class_id)
            self._antigens = np.concatenate(
                [self._antigens, np.asarray(antigen, dtype=np.float64).reshape(1, *POSTURE_SHAPE)]
            )
            return replace(result, class_id=class_id, ready=False)

    def _recall_count(self, class_id: str) -> int:
        summary = self.store.get_summary(class_id)
        if summary is None:
            raise UnknownClassError(class_id)
        return int(summary["recall_count"])

    # -- outcomes ------------------------------------------------------------------------------

    def store_outcome(
        self,
        class_id: str,
        repertoire: Mapping[str, Any],
        policy: Mapping[str, Any] | None,
        outcome: Mapping[str, Any],
        now: float | None = None,
    ) -> dict[str, Any]:
        """Appendix line 41, then line 43 (re-cluster) when `cluster_on_store` is set."""
        with self._lock:
            result = self.store.store_outcome(class_id, repertoire, policy, outcome, now)
            summary = self.store.get_summary(class_id)
            if result["kept"] or (summary and summary["best_reward"] is not None):
                self._ready.add(class_id)
        if self.config.cluster_on_store:
            self.clusters()
        return result

    def is_ready(self, class_id: str) -> bool:
        """Whether the class has a stored best pair to answer from (its primary finished)."""
        with self._lock:
            return class_id in self._ready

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

    def get_class(self, class_id: str) -> dict[str, Any] | None:
        found = self.store.get_class(class_id)
        return None if found is None else self._with_flight(found)

    def list_classes(self) -> list[dict[str, Any]]:
        return [self._with_flight(c) for c in self.store.list_classes()]

    def _with_flight(self, summary: dict[str, Any]) -> dict[str, Any]:
        """A class's primary response running in this process, and how many wait on it."""
        summary["in_flight"] = self.inflight.running(summary["id"], time.time())
        summary["waiting"] = self.inflight.waiting(summary["id"])
        return summary

    def stats(self) -> dict[str, Any]:
        out = self.store.stats()
        out["recall_threshold"] = self.config.recall_threshold
        out["in_flight"] = len(self.inflight.classes())
        out["primary_deadline_s"] = self.config.primary_deadline_s
        info = self.store.cluster_info()
        out["n_clusters"] = None if info is None else info.get("n_clusters")
        return out

    def delete_class(self, class_id: str) -> bool:
        with self._lock:
            removed = self.store.delete_class(class_id)
            self._reload()
            return removed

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
                self._reload()
        if removed and self.config.cluster_on_store:
            self.clusters()
        return removed
