"""The recall index: nearest class by Eq. 4, scoped to an object's kind, fast at 100,000 classes.

Eq. 4 is the Euclidean distance on the normalised posture (angles / 10 degrees, forces / 1 N:
`shared.affinity`), so an exact nearest-neighbour structure over those 10 numbers answers
recall exactly. Each *partition* (every class, and the classes of one object kind) keeps:

- rows up to its last build in a k-d tree (SciPy's `cKDTree`, which scikit-learn depends on:
  a single query costs about a third of scikit-learn's `KDTree.query`, measured here), when it
  has more than `LINEAR_MAX` of them; below that one vectorised scan is faster;
- rows added since, scanned linearly (at most about `TAIL_MAX` before a rebuild is due);
- an alive flag per row: a forgotten or deleted class is masked at once, and dropped from the
  rows at the next build.

`rebuild()` builds new trees from a snapshot without holding the lock that `nearest` takes, then
swaps them in, merging what was added or removed meanwhile; MemoryBook runs it on a thread of its
own when `rebuild_due`, so neither a rebuild nor re-clustering ever blocks a recall. Ties go to
the oldest class (the lowest insertion order), as in `recall.recall`.

The kind of an object (`object_kind`) is what recall with an object compares: the shape name of
a parametric spec (`cube:0.05,mass=0.3` and `cube:0.04` are both `cube`: sizes, masses and
frictions of one shape share memory, as the recall threshold already lets neighbouring sizes
do), `mesh:<file stem>` / `urdf:<file stem>` for a mesh (`mesh:/m/phone.obj@0.1` is
`mesh:phone`), and the catalogue name for a catalogue object.

Within a kind, recall with an object also asks that the class's object be of about the same
size (`object_size`: a parametric spec's dimensions, a mesh's scale): every dimension within a
factor `MemoryConfig.recall_size_ratio` of the antigen's. Neighbouring sizes share memory, as
the threshold lets them; a 30 cm cylinder is not answered with a 3 cm one's grasp because the
demonstration was the same. A class whose object has no size (a catalogue object, a spec
that does not parse) fits every size of its kind.
"""

from __future__ import annotations

import functools
import math
import os
import threading
from dataclasses import dataclass

import numpy as np

from shared.affinity import normalise
from shared.ranges import POSTURE_SHAPE

LINEAR_MAX = 2048
TAIL_MAX = 1024
_TIES = 2  # extra tree neighbours asked for, so equal distances resolve to the oldest class
_EPS = 1e-12
ALL = "*"  # the partition of every class (recall without an object)
SIZE_DIMS = 3  # a box's three; a cube, sphere or mesh has one, a cylinder or prism two
SIZE_NEIGHBOURS = 64  # tree neighbours asked for with a size, before scanning every tree row


def object_kind(spec: str | None) -> str | None:
    """The catalogue kind of an object spec (module doc); None for no object."""
    if spec is None:
        return None
    return _kind(str(spec))


@functools.lru_cache(maxsize=4096)
def _kind(spec: str) -> str | None:
    text = spec.strip()
    if not text:
        return None
    try:
        from shared.objects import parse_object_spec

        parsed = parse_object_spec(text)
    except (ValueError, ImportError):
        parsed = None
    if parsed is not None:
        name = getattr(parsed, "name", None) or getattr(parsed, "catalogue", None)
        if name:
            return str(name).lower()
        if parsed.shape in ("mesh", "urdf") and parsed.path:
            stem = os.path.splitext(os.path.basename(parsed.path))[0].lower()
            return f"{parsed.shape}:{stem}"
        return parsed.shape
    head = text.split(",", 1)[0].split(":", 1)[0]
    return head.strip().lower() or None


def object_size(spec: str | None) -> tuple[float, ...]:
    """The dimensions recall compares within a kind (module doc): a parametric spec's size,
    a mesh's or URDF's scale, () for a catalogue object, no object or a spec that does not
    parse (such a class fits any size)."""
    if spec is None:
        return ()
    return _size(str(spec))


@functools.lru_cache(maxsize=4096)
def _size(spec: str) -> tuple[float, ...]:
    try:
        from shared.objects import parse_object_spec

        parsed = parse_object_spec(spec.strip())
    except (ValueError, ImportError):
        return ()
    if parsed.name:
        return ()
    dims = (parsed.scale,) if parsed.shape in ("mesh", "urdf") else tuple(parsed.size)
    return tuple(float(d) for d in dims[:SIZE_DIMS] if d > 0)


def features(postures: np.ndarray) -> np.ndarray:
    """(n, 5, 2) postures to (n, 10) Eq. 4 coordinates: Euclidean there is Eq. 4."""
    return normalise(np.asarray(postures, dtype=np.float64)).reshape(-1, 10)


class _Rows:
    """A growable (n, 10) float array with ids, insertion orders and alive flags."""

    def __init__(self, capacity: int = 64) -> None:
        self.x = np.empty((max(capacity, 1), 10))
        self.seq = np.empty(max(capacity, 1), dtype=np.int64)
        self.alive = np.empty(max(capacity, 1), dtype=bool)
        self.size = np.full((max(capacity, 1), SIZE_DIMS), np.nan)  # log dimensions, NaN: none
        self.ids: list[str] = []
        self.n = 0

    def append(
        self, class_id: str, x: np.ndarray, seq: int, alive: bool = True, size=None
    ) -> int:
        if self.n == len(self.x):
            grow = 2 * len(self.x)
            self.x = np.resize(self.x, (grow, 10))
            self.seq = np.resize(self.seq, grow)
            self.alive = np.resize(self.alive, grow)
            self.size = np.vstack([self.size, np.full((grow - len(self.size), SIZE_DIMS), np.nan)])
        self.x[self.n] = x
        self.seq[self.n] = seq
        self.alive[self.n] = alive
        self.size[self.n] = _log_size(()) if size is None else size
        self.ids.append(class_id)
        self.n += 1
        return self.n - 1


@dataclass
class _Part:
    rows: _Rows
    where: dict[str, int]  # class id -> row
    tree: object | None = None
    built: int = 0  # rows [0, built) are in the tree
    dead_in_tree: int = 0


def _log_size(dims) -> np.ndarray:
    out = np.full(SIZE_DIMS, np.nan)
    out[: len(dims)] = np.log(np.asarray(dims, dtype=np.float64))
    return out


def _fits(size: np.ndarray, q: np.ndarray, log_ratio: float) -> np.ndarray:
    """Which rows of (n, SIZE_DIMS) log sizes are within log_ratio of q in every dimension
    both have (a dimension either lacks fits)."""
    off = np.abs(size - q)
    return ~np.any(off > log_ratio + _EPS, axis=-1)


def _scan(rows: _Rows, q: np.ndarray, lo: int, hi: int, qs, log_ratio) -> tuple[float, int]:
    """The nearest live row of rows [lo, hi) (that fits the size, with log_ratio), ties to
    the lowest row, which is the oldest: (distance, row), (inf, -1) when none."""
    if hi <= lo:
        return math.inf, -1
    diff = rows.x[lo:hi] - q
    d2 = np.einsum("ij,ij->i", diff, diff)
    skip = ~rows.alive[lo:hi] | ~np.isfinite(d2)
    if log_ratio is not None:
        skip |= ~_fits(rows.size[lo:hi], qs, log_ratio)
    d2[skip] = np.inf
    j = int(np.argmin(d2))
    return (math.sqrt(d2[j]), lo + j) if math.isfinite(d2[j]) else (math.inf, -1)


def _new_part(ids: list[str], x: np.ndarray, seqs, sizes=None) -> _Part:
    n = len(ids)
    rows = _Rows(max(64, 2 * n))
    rows.x[:n] = x
    rows.seq[:n] = seqs
    rows.alive[:n] = True
    if sizes is not None and n:
        rows.size[:n] = sizes
    rows.ids = list(ids)
    rows.n = n
    part = _Part(rows, {cid: i for i, cid in enumerate(ids)})
    if n > LINEAR_MAX:
        from scipy.spatial import cKDTree

        part.tree = cKDTree(rows.x[:n].copy(), leafsize=16)
        part.built = n
    return part


@dataclass(frozen=True)
class Nearest:
    """The nearest live class in a scope: id (None when the scope is empty), Eq. 4 distance,
    and how many live classes the scope holds."""

    class_id: str | None
    affinity: float
    considered: int


class RecallIndex:
    """Nearest class by Eq. 4, over every class or over one object kind (module doc)."""

    def __init__(
        self,
        ids: list[str],
        antigens: np.ndarray,
        kinds: list[str | None] | None = None,
        sizes: list[tuple[float, ...]] | None = None,
    ) -> None:
        kinds = list(kinds) if kinds is not None else [None] * len(ids)
        sizes = list(sizes) if sizes is not None else [()] * len(ids)
        if not len(kinds) == len(sizes) == len(antigens) == len(ids):
            raise ValueError(
                f"{len(ids)} ids, {len(antigens)} antigens, {len(kinds)} kinds, {len(sizes)} sizes"
            )
        self._lock = threading.Lock()
        self._build_lock = threading.Lock()
        self._seq = 0
        self._kind: dict[str, str | None] = {}
        self._parts: dict[str, _Part] = {}
        self.builds = 0
        x = features(np.asarray(antigens).reshape((-1, *POSTURE_SHAPE)))
        seqs = list(range(len(ids)))
        self._seq = len(ids)
        self._kind = dict(zip(ids, kinds))
        logs = np.array([_log_size(d) for d in sizes]).reshape(-1, SIZE_DIMS)
        self._parts[ALL] = _new_part(list(ids), x, seqs, logs)
        by_kind: dict[str, list[int]] = {}
        for i, kind in enumerate(kinds):
            if kind is not None:
                by_kind.setdefault(kind, []).append(i)
        for kind, rows in by_kind.items():
            self._parts[kind] = _new_part(
                [ids[i] for i in rows], x[rows], [seqs[i] for i in rows], logs[rows]
            )

    # -- changes -------------------------------------------------------------------------------

    def add(
        self, class_id: str, antigen: np.ndarray, kind: str | None = None, size=()
    ) -> None:
        x = features(antigen)[0]
        log = _log_size(size)
        with self._lock:
            seq = self._seq
            self._seq += 1
            self._kind[class_id] = kind
            for name in (ALL, kind):
                if name is None:
                    continue
                part = self._parts.get(name)
                if part is None:
                    part = self._parts[name] = _Part(_Rows(), {})
                part.where[class_id] = part.rows.append(class_id, x, seq, size=log)

    def remove(self, class_ids) -> None:
        with self._lock:
            for cid in class_ids:
                if cid not in self._kind:
                    continue
                kind = self._kind.pop(cid)
                for name in (ALL, kind):
                    part = None if name is None else self._parts.get(name)
                    if part is None or cid not in part.where:
                        continue
                    row = part.where.pop(cid)
                    part.rows.alive[row] = False
                    if row < part.built:
                        part.dead_in_tree += 1

    def __len__(self) -> int:
        with self._lock:
            return len(self._kind)

    def kinds(self) -> dict[str, int]:
        """Live classes per object kind."""
        with self._lock:
            return {k: len(p.where) for k, p in self._parts.items() if k != ALL and p.where}

    # -- recall --------------------------------------------------------------------------------

    def nearest(
        self, antigen: np.ndarray, kind: str | None = None, size=(), size_ratio: float = math.inf
    ) -> Nearest:
        """The nearest live class to `antigen`: among every class (kind None), or among the
        classes of one object kind; with `size`, only those whose object's every dimension is
        within a factor `size_ratio` of it (module doc)."""
        q = features(antigen)[0]
        log_ratio = math.log(size_ratio) if size and math.isfinite(size_ratio) else None
        qs = _log_size(size)
        with self._lock:
            part = self._parts.get(ALL if kind is None else kind)
            if part is None or not part.where:
                return Nearest(None, math.inf, 0)
            rows = part.rows
            tree = part.tree is not None and part.built
            best_d, best_row = math.inf, -1
            if tree and log_ratio is None:
                best_d, best_row = self._tree_nearest(part, q)
            elif tree:  # the nearest that fit among the nearest few, then more, then all
                for extra in (1, SIZE_NEIGHBOURS):
                    k = min(part.built, extra + part.dead_in_tree + _TIES)
                    dist, idx = part.tree.query(q, k=k)
                    dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
                    ok = rows.alive[idx] & _fits(rows.size[idx], qs, log_ratio)
                    # every row level with the best that fits is among these: it is theirs
                    if ok.any() and (k == part.built or dist[-1] > dist[ok].min() + _EPS):
                        tied = ok & (dist <= dist[ok].min() + _EPS)
                        best_row = int(idx[tied][np.argmin(rows.seq[idx[tied]])])
                        best_d = float(dist[ok].min())
                        break
                    if k == part.built:  # every tree row was asked, and none fits
                        break
                else:
                    best_d, best_row = _scan(rows, q, 0, part.built, qs, log_ratio)
            start = part.built if part.tree is not None else 0
            d, j = _scan(rows, q, start, rows.n, qs, log_ratio)
            if d < best_d - _EPS or (
                d <= best_d + _EPS and best_row >= 0 and rows.seq[j] < rows.seq[best_row]
            ):
                best_d, best_row = d, j
            if best_row < 0 or not math.isfinite(best_d):
                return Nearest(None, math.inf, len(part.where))
            return Nearest(rows.ids[best_row], best_d, len(part.where))

    @staticmethod
    def _tree_nearest(part: _Part, q: np.ndarray) -> tuple[float, int]:
        rows = part.rows
        best_d, best_seq, best_row = math.inf, None, -1
        k = min(part.built, 1 + part.dead_in_tree + _TIES)
        dist, idx = part.tree.query(q, k=k)
        for d, i in zip(np.atleast_1d(dist).tolist(), np.atleast_1d(idx).tolist()):
            if not rows.alive[i]:
                continue
            if d < best_d - _EPS or (d <= best_d + _EPS and rows.seq[i] < best_seq):
                best_d, best_seq, best_row = float(d), int(rows.seq[i]), int(i)
        return best_d, best_row

    # -- rebuilding ----------------------------------------------------------------------------

    @property
    def rebuild_due(self) -> bool:
        """Whether a partition has enough rows outside its tree (added, or dead inside it) that
        a rebuild would speed recall up."""
        with self._lock:
            for part in self._parts.values():
                tail = part.rows.n - part.built
                if part.dead_in_tree > 64 or (len(part.where) > LINEAR_MAX and tail > TAIL_MAX):
                    return True
            return False

    def rebuild(self) -> int:
        """Build fresh trees from a snapshot, outside the recall lock, then swap them in with
        what was added or removed meanwhile; returns how many partitions were rebuilt."""
        with self._build_lock:
            with self._lock:
                due = {
                    name: (
                        part.rows.n,
                        np.flatnonzero(part.rows.alive[: part.rows.n]),
                        part.rows.x[: part.rows.n].copy(),
                        part.rows.seq[: part.rows.n].copy(),
                        list(part.rows.ids),
                        part.rows.size[: part.rows.n].copy(),
                    )
                    for name, part in self._parts.items()
                    if part.dead_in_tree > 64
                    or (len(part.where) > LINEAR_MAX and part.rows.n - part.built > TAIL_MAX)
                    or (part.tree is None and len(part.where) > LINEAR_MAX)
                }
            fresh = {}
            for name, (n, live, x, seq, ids, size) in due.items():
                fresh[name] = (n, _new_part([ids[i] for i in live], x[live], seq[live], size[live]))
            with self._lock:
                for name, (n, new) in fresh.items():
                    old = self._parts[name]
                    for cid, row in list(new.where.items()):  # removed since the snapshot
                        if cid not in old.where:
                            new.rows.alive[row] = False
                            new.where.pop(cid)
                            if row < new.built:
                                new.dead_in_tree += 1
                    for i in range(n, old.rows.n):  # added since the snapshot
                        if old.rows.alive[i]:
                            cid = old.rows.ids[i]
                            new.where[cid] = new.rows.append(
                                cid, old.rows.x[i], old.rows.seq[i], size=old.rows.size[i]
                            )
                    self._parts[name] = new
                self.builds += 1
            return len(fresh)
