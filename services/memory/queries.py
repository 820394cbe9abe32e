"""Answers to `<prefix>/memory/**` queries, as plain values for the bus adapter to encode.

Selectors (suffix after `<prefix>/memory/`):

    classes[?cluster=N]                       summaries of every class (with status, in_flight)
    class/<id>                                one class, arrays included
    stored?antigen=<id>                       whether an outcome of that antigen is stored
    match?angles=a1,..,a5&forces=f1,..,f5[&threshold=x][&object=SPEC]   nearest class, hit or
                                              miss (with an object: among classes of its kind);
                                              creates nothing (unlike a published antigen)
    clusters                                  label per class, n_clusters, silhouette
    stats                                     counts, file name (no path), settings

`answer` returns (status, payload): 200 with the result; 400 for a bad parameter, 404 for an
unknown selector or class id, both with `error` saying exactly what is wrong; 500 if the store
itself failed. Payloads hold numpy arrays; `to_jsonable` turns them into lists for JSON.
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from services.memory.store import MemoryFileError
from shared.ranges import (
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    FORCE_MAX_N,
    FORCE_MIN_N,
    N_FINGERS,
)

SELECTORS = ("classes", "class/<id>", "match", "stored", "clusters", "stats")
_PARAMS = {
    "classes": {"cluster"},
    "class": set(),
    "match": {"angles", "forces", "threshold", "object"},
    "stored": {"antigen"},
    "clusters": set(),
    "stats": set(),
}


class QueryError(ValueError):
    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


def _check_params(name: str, params: Mapping[str, str]) -> None:
    allowed = _PARAMS[name]
    unknown = sorted(set(params) - allowed)
    if unknown:
        accepted = ", ".join(sorted(allowed)) if allowed else "none"
        raise QueryError(
            400, f"{name}: unknown parameter {', '.join(map(repr, unknown))} (accepted: {accepted})"
        )


def _number(name: str, text: str) -> float:
    try:
        if "_" in text:  # float() reads 4_0 as 40: a typo, not a number a user means
            raise ValueError(text)
        value = float(text)
    except (TypeError, ValueError):
        raise QueryError(400, f"{name} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise QueryError(400, f"{name} {text!r} is not a finite number")
    return value


def _finger_values(name: str, text: str | None, low: float, high: float, unit: str) -> np.ndarray:
    if text is None:
        raise QueryError(
            400,
            f"match: missing parameter {name!r} ({N_FINGERS} comma-separated"
            f" numbers in {unit}, thumb..little)",
        )
    items = [t.strip() for t in text.split(",")]
    if len(items) != N_FINGERS:
        raise QueryError(
            400,
            f"match: {name} needs {N_FINGERS} comma-separated numbers"
            f" (thumb..little), got {len(items)}",
        )
    values = []
    for i, item in enumerate(items, start=1):
        value = _number(f"match: {name} item {i}", item)
        if not low <= value <= high:
            raise QueryError(
                400, f"match: {name} item {i} = {item} is outside {low:g}..{high:g} {unit}"
            )
        values.append(value)
    return np.array(values)


def _classes(params: Mapping[str, str], book: Any) -> dict[str, Any]:
    classes = book.list_classes()
    if "cluster" in params:
        value = _number("classes: cluster", params["cluster"])
        if value != int(value) or value < 0:
            raise QueryError(400, f"classes: cluster {params['cluster']!r} must be an integer >= 0")
        classes = [c for c in classes if c["cluster"] == int(value)]
    return {"classes": classes, "n": len(classes)}


def _match(params: Mapping[str, str], book: Any) -> dict[str, Any]:
    angles = _finger_values("angles", params.get("angles"), ANGLE_MIN_DEG, ANGLE_MAX_DEG, "degrees")
    forces = _finger_values("forces", params.get("forces"), FORCE_MIN_N, FORCE_MAX_N, "newtons")
    threshold = None
    if "threshold" in params:
        threshold = _number("match: threshold", params["threshold"])
        if threshold <= 0:
            raise QueryError(400, f"match: threshold {params['threshold']!r} must be > 0")
    spec = params.get("object")
    if spec is not None and not spec.strip():
        raise QueryError(400, "match: object is empty; give a spec or leave the parameter out")
    if spec is not None and ":" in spec:  # a catalogue name (no ':') is taken as it is
        from shared.objects import ObjectSpecError, parse_object_spec

        try:
            parse_object_spec(spec)
        except ObjectSpecError as exc:
            raise QueryError(400, f"match: object: {exc}") from None
    result = book.match(np.stack([angles, forces], axis=1), threshold, object=spec)
    return result.as_dict()


def _clusters(book: Any) -> dict[str, Any]:
    info = dict(book.clusters())
    info.pop("digest", None)
    return info


def answer(
    path_suffix: str, params: Mapping[str, str] | None, book: Any
) -> tuple[int, dict[str, Any]]:
    """Handle one query under `<prefix>/memory/`; never raises for bad input."""
    params = dict(params or {})
    parts = [p for p in str(path_suffix).strip("/").split("/") if p]
    try:
        if parts == ["classes"]:
            _check_params("classes", params)
            return 200, _classes(params, book)
        if len(parts) == 2 and parts[0] == "class":
            _check_params("class", params)
            found = book.get_class(parts[1])
            if found is None:
                raise QueryError(404, f"class/{parts[1]}: unknown class id {parts[1]!r}")
            return 200, {"class": found}
        if parts == ["match"]:
            _check_params("match", params)
            return 200, _match(params, book)
        if parts == ["stored"]:
            _check_params("stored", params)
            antigen_id = params.get("antigen", "")
            if not antigen_id:
                raise QueryError(400, "stored: missing parameter 'antigen' (an antigen id)")
            return 200, book.stored(antigen_id)
        if parts == ["clusters"]:
            _check_params("clusters", params)
            return 200, _clusters(book)
        if parts == ["stats"]:
            _check_params("stats", params)
            return 200, _public_stats(book.stats())
        raise QueryError(
            404, f"unknown memory selector {'/'.join(parts)!r}; known: {', '.join(SELECTORS)}"
        )
    except QueryError as exc:
        return exc.status, {"error": str(exc), "path": "/".join(parts)}
    except (sqlite3.Error, MemoryFileError, OSError, ValueError, KeyError) as exc:
        # the store failed: report it (without where its file is), do not take the service down
        error = _hide_path(f"{type(exc).__name__}: {exc}", getattr(book, "path", None))
        if isinstance(exc, json.JSONDecodeError):
            error = f"a stored row cannot be read, the memory file may be damaged: {error}"
        return 500, {"error": error, "path": "/".join(parts)}


def _public_stats(stats: Mapping[str, Any]) -> dict[str, Any]:
    """`stats` as any reader of the bus may see it: the memory file by name (`file`),
    never where it lies on the memory host's disk (issue 17)."""
    out = dict(stats)
    path = out.pop("path", None)
    if path is not None:
        out["file"] = Path(str(path)).name
    return out


def _hide_path(text: str, path: Any) -> str:
    """An error text with the memory file's directory taken out (the file name stays)."""
    if path is None:
        return text
    full = Path(str(path))
    for form in sorted({str(full.resolve()), str(full)}, key=len, reverse=True):
        text = text.replace(form, full.name)
    return text


def to_jsonable(value: Any) -> Any:
    """Arrays to lists and non-finite floats to None, recursively, for a JSON reply."""
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            return to_jsonable(value.tolist())
        return value.tolist()
    if isinstance(value, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, bytes):
        return value.hex()
    return value
