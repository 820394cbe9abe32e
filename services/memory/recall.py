"""Recall: does an antigen belong to a stored class? (appendix lines 5-14, secondary response).

The test is Eq. 4 as `shared.affinity.affinity` computes it for the evaluator (angles in units
of 10 degrees, forces in units of 1 N, Euclidean over the 10 numbers; smaller is closer), so
recall and selection agree on what "close" means. A hit is affinity <= threshold.

Default threshold 1.5 (docs/memory.md shows the arithmetic): a repeat of the same grasp by the
same person, varying about 2 degrees and 0.2 N per finger, lies about 0.9 away (99.8 % within
1.5); a grasp that differs by 10 degrees or more on three or more fingers lies at least
sqrt(3) = 1.73 away before noise (95 % beyond 1.5). A missed repeat costs a new primary
response; a false hit drives the hand with another object's grasp, so the default leans to
specificity (chapter Table 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.affinity import affinity
from shared.ranges import POSTURE_SHAPE

DEFAULT_RECALL_THRESHOLD = 1.5
DAY_S = 86400.0
CLUSTER_METHODS = ("kmeans", "agglomerative")
CLUSTER_SOURCES = ("best", "antigen")


@dataclass(frozen=True)
class MemoryConfig:
    """Memory service settings; validated on construction so a bad value fails at start-up."""

    recall_threshold: float = DEFAULT_RECALL_THRESHOLD
    """Largest Eq. 4 affinity that still counts as the same antigen (a hit)."""
    max_antibodies: int = 64
    """Repertoire antibodies kept per class (contraction, Table 2)."""
    max_outcomes: int = 100
    """Newest trial outcomes kept per class."""
    max_antigens: int = 200
    """Newest demonstrations kept per class."""
    max_classes: int = 10000
    """Homeostasis: past this many classes, forget() removes the weakest."""
    forget_horizon_s: float = 30 * DAY_S
    """A class unused for this long starts to decay; until then it keeps its strength."""
    decay_half_life_s: float = 7 * DAY_S
    """Past the horizon, strength halves every this many seconds."""
    strength_floor: float = 0.25
    """A class whose strength falls below this is forgotten (Table 1: unused data is deleted)."""
    recall_boost: float = 0.5
    """Each recall adds this to the class's reference strength (secondary response)."""
    max_strength: float = 4.0
    """Cap on the reference strength, so no class is remembered forever."""
    cluster_method: str = "kmeans"
    """'kmeans' or 'agglomerative' (Ward)."""
    cluster_source: str = "best"
    """Cluster each class's 'best' antibody (antigen until it has one) or its 'antigen'."""
    cluster_k_max: int = 8
    """Largest number of clusters tried; the silhouette score picks k in 2..min(k_max, n-1)."""
    cluster_n_init: int = 10
    cluster_seed: int = 0
    cluster_min_silhouette: float = 0.25
    """Below this best silhouette, the postures are reported as one cluster."""
    cluster_single_diameter: float = 3.0
    """If every pair of postures is within this affinity, they form one cluster."""
    cluster_on_store: bool = True
    """Re-run clustering after every stored outcome (appendix line 43)."""
    primary_deadline_s: float = 180.0
    """How long demonstrations recalling a class wait on its running primary response before
    one of them resumes it (coalescing, inflight.py)."""
    success_boost: float = 0.5
    """Each successful response adds this to the class's reference strength (forgetting.py):
    repeated successes strengthen a class (chapter §4: memory cells mature with use)."""
    mature_on_failure: bool = True
    """A failed secondary response starts a maturation of the class (docs/memory.md)."""
    recall_size_ratio: float = 2.0
    """Recall with an object answers only from classes whose object is within this factor of
    its size in every dimension (index.object_size): neighbouring sizes share memory, a
    ten-times larger object of the same shape does not."""
    fail_limit: int = 3
    """After this many failed takes in a row (primary or secondary responses; a maturation
    that did not help is not counted) a class is marked `failing` and is not recalled until
    re-taught."""
    maturation_deadline_s: float = 300.0
    """A maturation with no outcome after this long no longer stops another from starting."""

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, rule: str) -> None:
            if not ok:
                raise ValueError(f"memory config {name}={getattr(self, name)!r}: must be {rule}")

        def finite(name: str) -> float:
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            need(ok and math.isfinite(value), name, "a finite number")
            return float(value)

        def integer(name: str, low: int) -> None:
            value = getattr(self, name)
            ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
            need(ok and value >= low, name, f"an integer >= {low}")

        need(finite("recall_threshold") > 0, "recall_threshold", "> 0")
        need(finite("recall_size_ratio") >= 1, "recall_size_ratio", ">= 1")
        for name in (
            "max_antibodies",
            "max_outcomes",
            "max_antigens",
            "max_classes",
            "cluster_n_init",
            "fail_limit",
        ):
            integer(name, 1)
        integer("cluster_k_max", 2)
        integer("cluster_seed", 0)
        need(finite("forget_horizon_s") >= 0, "forget_horizon_s", ">= 0")
        need(finite("decay_half_life_s") > 0, "decay_half_life_s", "> 0")
        need(0 < finite("strength_floor") < 1, "strength_floor", "between 0 and 1")
        need(finite("recall_boost") >= 0, "recall_boost", ">= 0")
        need(finite("success_boost") >= 0, "success_boost", ">= 0")
        need(finite("maturation_deadline_s") > 0, "maturation_deadline_s", "> 0")
        need(isinstance(self.mature_on_failure, bool), "mature_on_failure", "true or false")
        need(finite("primary_deadline_s") > 0, "primary_deadline_s", "> 0")
        need(finite("max_strength") >= 1, "max_strength", ">= 1")
        need(
            -1 <= finite("cluster_min_silhouette") <= 1,
            "cluster_min_silhouette",
            "between -1 and 1",
        )
        need(finite("cluster_single_diameter") >= 0, "cluster_single_diameter", ">= 0")
        need(
            self.cluster_method in CLUSTER_METHODS,
            "cluster_method",
            f"one of {', '.join(CLUSTER_METHODS)}",
        )
        need(
            self.cluster_source in CLUSTER_SOURCES,
            "cluster_source",
            f"one of {', '.join(CLUSTER_SOURCES)}",
        )
        need(isinstance(self.cluster_on_store, bool), "cluster_on_store", "true or false")

    @property
    def decay_rate(self) -> float:
        """Exponential decay rate past the horizon, per second (ln 2 / half-life)."""
        return math.log(2) / self.decay_half_life_s


@dataclass(frozen=True)
class RecallResult:
    """Outcome of matching an antigen against memory.

    `class_id` is the matched class on a hit and None on a miss; `nearest` and `affinity`
    name the closest class either way (None and inf when memory is empty). `ready` is set by
    MemoryBook: whether the class already has a stored repertoire (its primary response ended)
    and can answer (a `failing` class cannot: it is re-taught instead).
    `object_kind` is the scope recall searched: the kind of the antigen's object (only classes
    of that kind were considered), or None (every class); `considered` counts them (the
    kind's classes, whatever their size). `size_ratio` is set when the object had a size:
    only classes of the kind within that factor of it could answer.
    """

    hit: bool
    class_id: str | None
    affinity: float
    nearest: str | None
    threshold: float
    ready: bool | None = None
    object_kind: str | None = None
    considered: int | None = None
    size_ratio: float | None = None

    @property
    def scope(self) -> str:
        if self.object_kind is None:
            return "all classes"
        within = "" if self.size_ratio is None else f" within {self.size_ratio:g}x its size"
        return f"classes of kind {self.object_kind}{within}"

    def as_dict(self) -> dict:
        distance = None if math.isinf(self.affinity) else self.affinity
        return {
            "hit": self.hit,
            "class_id": self.class_id,
            "affinity": distance,  # kept for old readers; it is a distance (Eq. 4)
            "affinity_distance": distance,
            "nearest": self.nearest,
            "threshold": self.threshold,
            "ready": self.ready,
            "object_kind": self.object_kind,
            "scope": self.scope,
            "considered": self.considered,
        }


def recall(
    antigen: np.ndarray,
    classes_antigens: np.ndarray,
    class_ids: list[str],
    threshold: float = DEFAULT_RECALL_THRESHOLD,
) -> RecallResult:
    """Nearest stored class by Eq. 4; a hit if its affinity is <= threshold (appendix line 6).

    Ties go to the earliest class in `class_ids` (the oldest memory).
    """
    antigen = np.asarray(antigen, dtype=np.float64)
    if antigen.shape != POSTURE_SHAPE:
        raise ValueError(f"antigen must have shape {POSTURE_SHAPE}, got {antigen.shape}")
    if not np.all(np.isfinite(antigen)):
        raise ValueError("antigen has non-finite values")
    if not (math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"recall threshold must be a positive number, got {threshold}")
    stored = np.asarray(classes_antigens, dtype=np.float64).reshape((-1, *POSTURE_SHAPE))
    if len(stored) != len(class_ids):
        raise ValueError(f"{len(stored)} class antigens but {len(class_ids)} class ids")
    if not len(stored):
        return RecallResult(False, None, math.inf, None, float(threshold))
    distances = affinity(stored, antigen)
    best = int(np.argmin(distances))
    value = float(distances[best])
    hit = value <= threshold
    return RecallResult(
        hit, class_ids[best] if hit else None, value, class_ids[best], float(threshold)
    )


def __getattr__(name: str):
    """`from services.memory.recall import MemoryBook` without an import cycle (book imports
    this module)."""
    if name == "MemoryBook":
        from services.memory.book import MemoryBook

        return MemoryBook
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
