"""Glove recordings in, one antigen out: the chapter's protocol (section 6) saves the readings
as the antigen "once the sensor readings remain stable during grasping".

Three file kinds are read:

- a JSON antigen (`.json`): `{"angles_deg": [5], "forces_n": [5], "object", "glove", "person"}`;
- a CSV recording (`.csv`, `.tsv`, `.txt`): a header line, then one frame per line
  (time in seconds, five flex angles in degrees, five fingertip forces in newtons);
- a JSONL recording (`.jsonl`, `.ndjson`): one JSON object per frame.

`# object: SPEC`, `# person: ID` and `# glove: ID` comment lines (or a `NAME.meta.json`
sidecar beside the file) say what was grasped, by whom, with which glove. Another glove's
column names and units are read through a `ColumnMapping`. Every fault raises `RecordingError`
naming the file, the line where there is one, and what is wrong.

The antigen of a recording is the mean of its stable window (`stable_antigen`).
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.ndimage import median_filter

from shared.ranges import (
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    FINGERS,
    FORCE_MAX_N,
    FORCE_MIN_N,
    N_FINGERS,
)

ANGLE_FIELDS = tuple(f"{f}_deg" for f in FINGERS)
FORCE_FIELDS = tuple(f"{f}_n" for f in FINGERS)
FIELDS = ("t", *ANGLE_FIELDS, *FORCE_FIELDS)
DEFAULT_HEADER = ",".join(FIELDS)
META_KEYS = ("object", "person", "glove")
FRAME_WIDTH = len(FIELDS)  # time + 5 angles + 5 forces

# Keys a JSON antigen may carry besides the posture and META_KEYS: what `Extraction.to_dict`
# adds, so that `coda glove extract --json` output is itself a valid antigen file.
_JSON_INFO_KEYS = ("schema", "v", "window", "frames", "source", "note")
_GROUP_FIELDS = {"angles": ANGLE_FIELDS, "forces": FORCE_FIELDS}
_META_LINE = re.compile(r"^#\s*(object|person|glove)\s*:\s*(.*?)\s*$", re.IGNORECASE)


class RecordingError(ValueError):
    """A recording that yields no antigen; the message reads `FILE:LINE: what is wrong`."""

    def __init__(self, path: str | Path, reason: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.reason = reason
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {reason}")


# --------------------------------------------------------------------------- data


@dataclass(frozen=True, eq=False)
class Recording:
    """Glove frames (n, 11): time in s, five angles in deg, five forces in N, FIELDS order."""

    frames: np.ndarray
    source: str = ""
    object: str | None = None
    person: str | None = None
    glove: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def t(self) -> np.ndarray:
        return self.frames[:, 0]

    @property
    def angles(self) -> np.ndarray:
        return self.frames[:, 1 : 1 + N_FINGERS]

    @property
    def forces(self) -> np.ndarray:
        return self.frames[:, 1 + N_FINGERS :]

    def __len__(self) -> int:
        return len(self.frames)


@dataclass(frozen=True)
class StableWindowConfig:
    """When readings count as stable: the spread over every `window_s` slice of the window
    stays below the thresholds for at least `min_duration_s`, while the hand grips.

    Defaults suit a 50-100 Hz glove and a human hold: tremor and sensor noise give a windowed
    std well under 1 deg and 0.1 N, closing the hand gives several degrees.
    """

    window_s: float = 0.25
    angle_threshold_deg: float = 1.5
    force_threshold_n: float = 0.3
    min_duration_s: float = 0.5
    spike_kernel: int = 5
    grip_force_n: float = 0.5
    min_frames: int = 10
    choose: str = "longest"

    def __post_init__(self):
        for name in ("window_s", "angle_threshold_deg", "force_threshold_n", "min_duration_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(
                    f"StableWindowConfig.{name} must be a positive number, got {value}"
                )
        if not (math.isfinite(self.grip_force_n) and self.grip_force_n >= 0):
            raise ValueError(
                f"StableWindowConfig.grip_force_n must be >= 0, got {self.grip_force_n}"
            )
        if self.spike_kernel < 1 or self.spike_kernel % 2 == 0:
            raise ValueError(
                f"StableWindowConfig.spike_kernel must be odd and >= 1, got {self.spike_kernel}"
            )
        if self.min_frames < 3:
            raise ValueError(f"StableWindowConfig.min_frames must be >= 3, got {self.min_frames}")
        if self.choose not in ("longest", "last"):
            raise ValueError(
                f"StableWindowConfig.choose must be 'longest' or 'last', got {self.choose!r}"
            )


@dataclass(frozen=True)
class Window:
    """The stable window: frames start_index..end_index inclusive, times start_s..end_s.

    spread_deg and spread_n are the largest windowed std met inside it (the rule's measure).
    """

    start_s: float
    end_s: float
    start_index: int
    end_index: int
    spread_deg: float
    spread_n: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    @property
    def count(self) -> int:
        return self.end_index - self.start_index + 1

    def to_dict(self) -> dict[str, float | int]:
        return {
            "start_s": self.start_s,
            "end_s": self.end_s,
            "duration_s": self.duration_s,
            "start_index": self.start_index,
            "end_index": self.end_index,
            "spread_deg": self.spread_deg,
            "spread_n": self.spread_n,
        }


@dataclass(frozen=True, eq=False)
class Extraction:
    """An antigen (5, 2) and where it came from; a JSON antigen has no window and no frames."""

    antigen: np.ndarray
    window: Window | None
    frames: int
    source: str
    object: str | None = None
    person: str | None = None
    glove: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able, and itself a valid JSON antigen file (angles_deg, forces_n at the top)."""
        return {
            "schema": "coda.glove.extraction",
            "v": 1,
            "angles_deg": [float(a) for a in self.antigen[:, 0]],
            "forces_n": [float(f) for f in self.antigen[:, 1]],
            "object": self.object,
            "person": self.person,
            "glove": self.glove,
            "source": self.source,
            "frames": self.frames,
            "window": self.window.to_dict() if self.window else None,
        }


@dataclass(frozen=True)
class ColumnMapping:
    """Another glove's layout: our field -> its column name, and its units to ours.

    ours = theirs * scale + offset. Scale and offset keys are a field name or a group
    (`t`, `angles`, `forces`); a field's own entry wins over its group's. Fields not named
    keep their default column name. Columns listed in `ignore` are skipped (e.g. an IMU).
    """

    columns: dict[str, str] = field(default_factory=dict)
    scale: dict[str, float] = field(default_factory=dict)
    offset: dict[str, float] = field(default_factory=dict)
    ignore: tuple[str, ...] = ()
    delimiter: str = ","
    source: str = "mapping"

    def __post_init__(self):
        def fail(reason: str):
            raise RecordingError(self.source, reason)

        for key, name in self.columns.items():
            if key not in FIELDS:
                fail(f"unknown field {key!r} in columns; fields are {', '.join(FIELDS)}")
            if not isinstance(name, str) or not name.strip():
                fail(f"column name for {key!r} must be a non-empty string, got {name!r}")
        names = list(self.column_names().values())
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            fail(f"several fields map to column(s) {', '.join(dupes)}")
        for what in ("scale", "offset"):
            for key, value in getattr(self, what).items():
                if key not in FIELDS and key not in _GROUP_FIELDS:
                    fail(f"unknown field {key!r} in {what}; use a field or angles/forces")
                if (
                    isinstance(value, bool)
                    or not isinstance(value, (int, float))
                    or not math.isfinite(value)
                ):
                    fail(f"{what} for {key!r} must be a finite number, got {value!r}")
        if len(self.delimiter) != 1:
            fail(f"delimiter must be one character, got {self.delimiter!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "mapping") -> ColumnMapping:
        if not isinstance(data, dict):
            raise RecordingError(source, "a column mapping must be a JSON object")
        known = ("columns", "scale", "offset", "ignore", "delimiter")
        unknown = [k for k in data if k not in known]
        if unknown:
            raise RecordingError(
                source, f"unknown key(s) {', '.join(map(repr, unknown))}; use {', '.join(known)}"
            )
        for key in ("columns", "scale", "offset"):
            if not isinstance(data.get(key, {}), dict):
                raise RecordingError(source, f"{key!r} must be an object")
        ignore = data.get("ignore", [])
        if not isinstance(ignore, list) or not all(isinstance(i, str) for i in ignore):
            raise RecordingError(source, "'ignore' must be a list of column names")
        return cls(
            columns=dict(data.get("columns", {})),
            scale=dict(data.get("scale", {})),
            offset=dict(data.get("offset", {})),
            ignore=tuple(ignore),
            delimiter=data.get("delimiter", ","),
            source=source,
        )

    @classmethod
    def load(cls, path: str | Path) -> ColumnMapping:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise RecordingError(path, f"cannot read mapping: {exc.strerror or exc}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise RecordingError(path, f"not valid JSON: {exc.msg}", exc.lineno) from None
        return cls.from_dict(data, source=str(path))

    def column_names(self) -> dict[str, str]:
        """Our field -> the column name to look for."""
        return {f: self.columns.get(f, f).strip() for f in FIELDS}

    def units(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-field (scale, offset) arrays in FIELDS order."""
        scale, offset = np.ones(FRAME_WIDTH), np.zeros(FRAME_WIDTH)
        for arr, table in ((scale, self.scale), (offset, self.offset)):
            for group, members in (("t", ("t",)), *_GROUP_FIELDS.items()):
                if group in table:
                    arr[[FIELDS.index(m) for m in members]] = table[group]
            for key, value in table.items():
                if key in FIELDS:
                    arr[FIELDS.index(key)] = value
        return scale, offset


DEFAULT_MAPPING = ColumnMapping(source="default layout")


# --------------------------------------------------------------------------- checks

_LIMITS = {
    **{f: (ANGLE_MIN_DEG, ANGLE_MAX_DEG, "deg") for f in ANGLE_FIELDS},
    **{f: (FORCE_MIN_N, FORCE_MAX_N, "N") for f in FORCE_FIELDS},
}


def _check_frame(path: str, line: int | None, values: np.ndarray, last_t: float | None) -> None:
    """Finite, in range, and later than the previous frame; else RecordingError at `line`."""
    for name, value in zip(FIELDS, values, strict=True):
        if not math.isfinite(value):
            raise RecordingError(path, f"{name} is {value} (not a finite number)", line)
        if name in _LIMITS:
            lo, hi, unit = _LIMITS[name]
            if not lo <= value <= hi:
                raise RecordingError(
                    path, f"{name} = {value:g} {unit} is outside {lo:g}..{hi:g} {unit}", line
                )
    if last_t is not None and values[0] <= last_t:
        raise RecordingError(
            path, f"time {values[0]:g} s is not after the previous frame's {last_t:g} s", line
        )


def _number(path: str, line: int, name: str, text: Any) -> float:
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise RecordingError(path, f"{name}: {text!r} is not a number", line)
    try:
        return float(text)
    except ValueError:
        raise RecordingError(path, f"{name}: {str(text).strip()!r} is not a number", line) from None


def validate_frames(frames: np.ndarray, source: str = "recording") -> np.ndarray:
    """Check an in-memory (n, 11) frame array as a file's frames are checked ("frame i")."""
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 2 or frames.shape[1] != FRAME_WIDTH:
        raise RecordingError(
            source, f"frames must have shape (n, {FRAME_WIDTH}), got {frames.shape}"
        )
    last_t = None
    for i, row in enumerate(frames):
        try:
            _check_frame(source, None, row, last_t)
        except RecordingError as exc:
            raise RecordingError(source, f"frame {i}: {exc.reason}") from None
        last_t = row[0]
    return frames


# --------------------------------------------------------------------------- readers


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise RecordingError(path, "no such file") from None
    except OSError as exc:
        raise RecordingError(path, f"cannot read: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise RecordingError(path, f"not UTF-8 text (byte 0x{data[exc.start]:02x})", line) from None


def _content_lines(path: Path, meta: dict[str, str]) -> Iterator[tuple[int, str]]:
    """(line number, stripped text) of each line that is neither blank nor a `#` comment;
    `# object/person/glove: VALUE` comments go into `meta` (the first of each wins)."""
    for lineno, raw in enumerate(_read_text(path).splitlines(), 1):
        line = raw.strip()
        if line.startswith("#"):
            match = _META_LINE.match(line)
            if match and match.group(2):
                meta.setdefault(match.group(1).lower(), match.group(2))
        elif line:
            yield lineno, line


def _sidecar(path: Path) -> dict[str, str]:
    """`NAME.meta.json` beside NAME.csv: object/person/glove for files that cannot say it."""
    side = path.with_name(path.stem + ".meta.json")
    if not side.exists():
        return {}
    try:
        data = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(side, f"unreadable sidecar: {exc}") from None
    if not isinstance(data, dict):
        raise RecordingError(side, "a sidecar must be a JSON object")
    unknown = [k for k in data if k not in META_KEYS]
    if unknown:
        raise RecordingError(
            side, f"unknown key(s) {', '.join(map(repr, unknown))}; use {', '.join(META_KEYS)}"
        )
    return {k: str(v) for k, v in data.items() if v is not None}


def read_csv(path: str | Path, mapping: ColumnMapping | None = None) -> Recording:
    """A CSV recording: `#` comment lines, one header line, one frame per line."""
    path = Path(path)
    src = str(path)
    mapping = mapping or DEFAULT_MAPPING
    scale, offset = mapping.units()
    wanted = {name: i for i, name in enumerate(mapping.column_names().values())}
    meta: dict[str, str] = {}
    header: list[str] | None = None
    picks: list[int | None] = []
    rows: list[np.ndarray] = []
    last_t = None
    for lineno, line in _content_lines(path, meta):
        cells = [c.strip() for c in next(csv.reader([line], delimiter=mapping.delimiter))]
        if header is None:
            header = cells
            picks = _header_picks(src, lineno, header, wanted, mapping)
            continue
        if len(cells) != len(header):
            raise RecordingError(
                src, f"expected {len(header)} values (as in the header), got {len(cells)}", lineno
            )
        values = np.empty(FRAME_WIDTH)
        for cell, name, slot in zip(cells, header, picks, strict=True):
            if slot is not None:
                values[slot] = _number(src, lineno, name, cell)
        values = values * scale + offset
        _check_frame(src, lineno, values, last_t)
        last_t = values[0]
        rows.append(values)
    if header is None:
        raise RecordingError(src, f"no header line; expected e.g. {DEFAULT_HEADER}")
    return _recording(path, rows, meta)


def _header_picks(src, lineno, header, wanted, mapping) -> list[int | None]:
    """For each header column the FIELDS slot it fills, or None for an ignored column."""
    if all(_is_number(c) for c in header):
        raise RecordingError(
            src,
            f"expected a header line, got numbers; the default header is {DEFAULT_HEADER}",
            lineno,
        )
    picks: list[int | None] = []
    seen: set[str] = set()
    for name in header:
        if name in seen:
            raise RecordingError(src, f"column {name!r} appears twice in the header", lineno)
        seen.add(name)
        if name in wanted:
            picks.append(wanted[name])
        elif name in mapping.ignore:
            picks.append(None)
        else:
            raise RecordingError(
                src,
                f"unknown column {name!r}; expected {', '.join(wanted)} "
                "(map another glove's columns with a mapping file)",
                lineno,
            )
    missing = [name for name in wanted if name not in seen]
    if missing:
        raise RecordingError(src, f"missing column(s) {', '.join(missing)}", lineno)
    return picks


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_jsonl(path: str | Path, mapping: ColumnMapping | None = None) -> Recording:
    """A JSONL recording: each line `{"t", "angles_deg": [5], "forces_n": [5]}` or flat fields
    named as in the CSV header (through `mapping`); a line with only META_KEYS is metadata."""
    path = Path(path)
    src = str(path)
    mapping = mapping or DEFAULT_MAPPING
    scale, offset = mapping.units()
    wanted = {name: i for i, name in enumerate(mapping.column_names().values())}
    meta: dict[str, str] = {}
    rows: list[np.ndarray] = []
    last_t = None
    for lineno, line in _content_lines(path, meta):
        try:
            item = json.loads(line, parse_constant=_reject_constant)
        except json.JSONDecodeError as exc:
            raise RecordingError(src, f"not valid JSON: {exc.msg}", lineno) from None
        except ValueError as exc:
            raise RecordingError(src, str(exc), lineno) from None
        if not isinstance(item, dict):
            raise RecordingError(src, "each line must be a JSON object", lineno)
        for key in META_KEYS:
            if item.get(key) is not None:
                meta.setdefault(key, str(item.pop(key)))
            item.pop(key, None)
        if not item:
            continue
        if "angles_deg" in item or "forces_n" in item:
            unknown = [k for k in item if k not in ("t", "angles_deg", "forces_n")]
            if unknown:
                raise RecordingError(src, f"unknown key(s) {', '.join(map(repr, unknown))}", lineno)
            if "t" not in item:
                raise RecordingError(src, "missing 't' (time in seconds)", lineno)
            values = np.array(
                [_number(src, lineno, "t", item["t"])]
                + _five(src, lineno, item, "angles_deg")
                + _five(src, lineno, item, "forces_n")
            )
        else:
            unknown = [k for k in item if k not in wanted and k not in mapping.ignore]
            if unknown:
                raise RecordingError(src, f"unknown key(s) {', '.join(map(repr, unknown))}", lineno)
            missing = [k for k in wanted if k not in item]
            if missing:
                raise RecordingError(src, f"missing key(s) {', '.join(missing)}", lineno)
            values = np.array([_number(src, lineno, k, item[k]) for k in wanted]) * scale + offset
        _check_frame(src, lineno, values, last_t)
        last_t = values[0]
        rows.append(values)
    return _recording(path, rows, meta)


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a finite number")


def _five(src: str, line: int | None, item: dict, key: str) -> list[float]:
    values = item.get(key)
    if not isinstance(values, list):
        raise RecordingError(
            src, f"{key} must be a list of {N_FINGERS} numbers, got {values!r}", line
        )
    if len(values) != N_FINGERS:
        raise RecordingError(
            src,
            f"{key} must have {N_FINGERS} numbers ({', '.join(FINGERS)}), got {len(values)}",
            line,
        )
    return [_number(src, line, f"{key}[{i}] ({FINGERS[i]})", v) for i, v in enumerate(values)]


def _recording(path: Path, rows: list[np.ndarray], meta: dict[str, str]) -> Recording:
    for key, value in _sidecar(path).items():
        meta.setdefault(key, value)
    frames = np.array(rows, dtype=np.float64).reshape(-1, FRAME_WIDTH)
    return Recording(frames, source=str(path), **{k: meta.get(k) for k in META_KEYS})


def read_antigen_json(path: str | Path) -> Extraction:
    """A JSON antigen file: the posture itself, no window."""
    path = Path(path)
    src = str(path)
    text = _read_text(path)
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise RecordingError(src, f"not valid JSON: {exc.msg}", exc.lineno) from None
    except ValueError as exc:
        raise RecordingError(src, f"{exc} (NaN and Infinity are not allowed)") from None
    if not isinstance(data, dict):
        raise RecordingError(src, "a JSON antigen must be an object with angles_deg and forces_n")
    unknown = [k for k in data if k not in ("angles_deg", "forces_n", *META_KEYS, *_JSON_INFO_KEYS)]
    if unknown:
        key = unknown[0]
        raise RecordingError(
            src,
            f"unknown key {key!r}; an antigen has angles_deg, forces_n, object, glove, person",
            _line_of(text, key),
        )
    for key in ("angles_deg", "forces_n"):
        if key not in data:
            raise RecordingError(
                src, f"missing {key!r} ({N_FINGERS} numbers, {', '.join(FINGERS)})"
            )
    angles = _five(src, _line_of(text, "angles_deg"), data, "angles_deg")
    forces = _five(src, _line_of(text, "forces_n"), data, "forces_n")
    for key, values, (lo, hi, unit) in (
        ("angles_deg", angles, _LIMITS[ANGLE_FIELDS[0]]),
        ("forces_n", forces, _LIMITS[FORCE_FIELDS[0]]),
    ):
        for i, value in enumerate(values):
            if not lo <= value <= hi:
                raise RecordingError(
                    src,
                    f"{key}[{i}] ({FINGERS[i]}) = {value:g} {unit} "
                    f"is outside {lo:g}..{hi:g} {unit}",
                    _line_of(text, key),
                )
    meta = {}
    for key in META_KEYS:
        value = data.get(key)
        if value is not None and not isinstance(value, (str, int)):
            raise RecordingError(src, f"{key} must be a string, got {value!r}", _line_of(text, key))
        meta[key] = None if value is None else str(value)
    antigen = np.column_stack([angles, forces]).astype(np.float64)
    return Extraction(antigen, None, 0, src, **meta)


def _line_of(text: str, key: str) -> int | None:
    """The line where `"key"` first appears, so a JSON fault points at its line."""
    at = text.find(f'"{key}"')
    return text.count("\n", 0, at) + 1 if at >= 0 else None


def read_recording(path: str | Path, mapping: ColumnMapping | None = None) -> Recording:
    """A CSV or JSONL recording, chosen by suffix (unknown suffixes: sniffed)."""
    path = Path(path)
    kind = _kind(path)
    if kind == "json":
        raise RecordingError(path, "a JSON antigen holds no frames; use extract()")
    return read_jsonl(path, mapping) if kind == "jsonl" else read_csv(path, mapping)


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix == ".json":
        return "json"
    if suffix in (".jsonl", ".ndjson"):
        return "jsonl"
    if suffix in (".csv", ".tsv", ".txt"):
        return "csv"
    text = _read_text(path).lstrip()
    if text.startswith("{"):
        try:
            json.loads(text)
            return "json"
        except json.JSONDecodeError:
            return "jsonl"
    return "csv"


# --------------------------------------------------------------------------- stable window


@dataclass(frozen=True)
class _Scan:
    """Per sliding window (start j covers frames j..j+w-1): spread and grip, for find/explain."""

    w: int
    filtered: np.ndarray  # (n, 10) spike-filtered readings
    ratio: np.ndarray  # (m,) worst channel std / its threshold
    worst: np.ndarray  # (m,) index of that channel
    std: np.ndarray  # (m, 10)
    grip: np.ndarray  # (m,) mean total fingertip force over the window


def _scan(frames: np.ndarray, config: StableWindowConfig) -> _Scan:
    """Median-filter spikes away, then measure every window's per-channel std.

    A median of `spike_kernel` samples removes any spike up to (kernel-1)/2 samples long and
    leaves steps (closing, releasing) in place. The std is taken over short windows
    (`window_s`), so a slow drift adds only rate * window_s / sqrt(12) to it and a hold that
    drifts a little still counts as stable, while closing the hand does not.
    """
    t = frames[:, 0]
    readings = frames[:, 1:]
    dt = float(np.median(np.diff(t)))
    w = min(len(t), max(3, round(config.window_s / dt) + 1))
    k = min(config.spike_kernel, len(t) - (len(t) % 2 == 0))
    filtered = median_filter(readings, size=(k, 1), mode="mirror") if k > 1 else readings
    windows = sliding_window_view(filtered, w, axis=0)  # (m, 10, w)
    std = windows.std(axis=-1)
    thresholds = np.r_[
        [config.angle_threshold_deg] * N_FINGERS, [config.force_threshold_n] * N_FINGERS
    ]
    ratios = std / thresholds
    grip = windows[:, N_FINGERS:, :].sum(axis=1).mean(axis=-1)
    return _Scan(w, filtered, ratios.max(axis=1), ratios.argmax(axis=1), std, grip)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (first, last) index pairs of the True runs in `mask`."""
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def stable_antigen(
    frames: np.ndarray, config: StableWindowConfig | None = None
) -> tuple[Window, np.ndarray] | None:
    """The stable window of (n, 11) frames and its antigen (5, 2), or None.

    Stable: every window_s slice inside it has each angle's std <= angle_threshold_deg and each
    force's std <= force_threshold_n (after spike filtering); during the grasp: the mean total
    fingertip force of each slice is >= grip_force_n, so the still open hand before the reach
    and after the release never counts. Of the stretches lasting >= min_duration_s, the
    longest is the hold of the grasp (ties: the later); `choose="last"` takes the last one.
    The antigen is the mean of the spike-filtered readings inside the window.
    """
    config = config or StableWindowConfig()
    if len(frames) < config.min_frames:
        return None
    scan = _scan(frames, config)
    ok = (scan.ratio <= 1.0) & (scan.grip >= config.grip_force_n)
    t = frames[:, 0]
    best = None
    for first, last in _runs(ok):
        duration = t[last + scan.w - 1] - t[first]
        if duration + 1e-9 < config.min_duration_s:
            continue
        if best is None or config.choose == "last" or duration >= best[2] - 1e-9:
            best = (first, last, duration)
    if best is None:
        return None
    first, last, _ = best
    end = last + scan.w - 1
    std = scan.std[first : last + 1]
    window = Window(
        start_s=float(t[first]),
        end_s=float(t[end]),
        start_index=int(first),
        end_index=int(end),
        spread_deg=float(std[:, :N_FINGERS].max()),
        spread_n=float(std[:, N_FINGERS:].max()),
    )
    mean = scan.filtered[first : end + 1].mean(axis=0)
    return window, np.column_stack([mean[:N_FINGERS], mean[N_FINGERS:]])


def find_stable_window(
    frames: np.ndarray, config: StableWindowConfig | None = None
) -> Window | None:
    """The stable window of (n, 11) frames (the rule of `stable_antigen`), or None."""
    found = stable_antigen(frames, config)
    return found[0] if found else None


def explain_no_window(frames: np.ndarray, config: StableWindowConfig | None = None) -> str:
    """Why `find_stable_window` found nothing, in words a person at the glove can act on."""
    config = config or StableWindowConfig()
    t = frames[:, 0]
    if len(frames) < config.min_frames:
        return f"too few frames: {len(frames)}, need at least {config.min_frames}"
    span = t[-1] - t[0]
    if span < config.min_duration_s:
        return (
            f"no stable window: the recording lasts {span:.2f} s, shorter than the "
            f"{config.min_duration_s:g} s stable window needed"
        )
    scan = _scan(frames, config)
    gripping = scan.grip >= config.grip_force_n
    if not gripping.any():
        return (
            f"no stable window: the hand never grips (total fingertip force peaks at "
            f"{scan.grip.max():.2f} N, needs >= {config.grip_force_n:g} N; "
            "set grip_force_n=0 for a glove without force sensors)"
        )
    ratio = np.where(gripping, scan.ratio, np.inf)
    j = int(ratio.argmin())
    rule = (
        f"angle std <= {config.angle_threshold_deg:g} deg and "
        f"force std <= {config.force_threshold_n:g} N "
        f"over {config.window_s:g} s for >= {config.min_duration_s:g} s"
    )
    if ratio[j] > 1.0:
        channel = int(scan.worst[j])
        unit = "deg" if channel < N_FINGERS else "N"
        return (
            f"no stable window ({rule}): readings never settle while gripping; the stillest "
            f"window t={t[j]:.2f}..{t[j + scan.w - 1]:.2f} s has {FIELDS[channel + 1]} std "
            f"{scan.std[j, channel]:.2f} {unit}"
        )
    longest = max(t[last + scan.w - 1] - t[first] for first, last in _runs(ratio <= 1.0))
    return (
        f"no stable window ({rule}): the longest stable stretch while gripping "
        f"lasts {longest:.2f} s"
    )


# --------------------------------------------------------------------------- extract


def extract_recording(recording: Recording, config: StableWindowConfig | None = None) -> Extraction:
    """The antigen of an in-memory recording (e.g. from the teacher or a live glove)."""
    config = config or StableWindowConfig()
    src = recording.source or "recording"
    frames = validate_frames(recording.frames, src)
    found = stable_antigen(frames, config)
    if found is None:
        raise RecordingError(src, explain_no_window(frames, config))
    window, antigen = found
    return Extraction(
        antigen=antigen,
        window=window,
        frames=len(frames),
        source=src,
        object=recording.object,
        person=recording.person,
        glove=recording.glove,
    )


def extract(
    path: str | Path,
    config: StableWindowConfig | None = None,
    mapping: ColumnMapping | dict | str | Path | None = None,
) -> Extraction:
    """The antigen the glove source publishes for a file: a JSON antigen as is, a CSV or JSONL
    recording through its stable window. `mapping`: a ColumnMapping, its dict, or its file."""
    path = Path(path)
    if isinstance(mapping, dict):
        mapping = ColumnMapping.from_dict(mapping)
    elif isinstance(mapping, (str, Path)):
        mapping = ColumnMapping.load(mapping)
    if not path.is_file():
        raise RecordingError(path, "no such file" if not path.exists() else "not a file")
    if _kind(path) == "json":
        return read_antigen_json(path)
    return extract_recording(read_recording(path, mapping), config)


def write_csv(recording: Recording, path: str | Path) -> None:
    """Write a recording as CSV with `# object/person/glove` comments; byte-stable per input."""
    lines = [f"# {k}: {getattr(recording, k)}" for k in META_KEYS if getattr(recording, k)]
    lines.append(DEFAULT_HEADER)
    for row in validate_frames(recording.frames, recording.source or str(path)) + 0.0:
        cells = [f"{row[0]:.3f}"]
        cells += [f"{v:.2f}" for v in row[1 : 1 + N_FINGERS]]
        cells += [f"{v:.3f}" for v in row[1 + N_FINGERS :]]
        lines.append(",".join(cells))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
