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
from dataclasses import dataclass, field, replace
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
    is_number,
)

ANGLE_FIELDS = tuple(f"{f}_deg" for f in FINGERS)
FORCE_FIELDS = tuple(f"{f}_n" for f in FINGERS)
FIELDS = ("t", *ANGLE_FIELDS, *FORCE_FIELDS)
DEFAULT_HEADER = ",".join(FIELDS)
META_KEYS = ("object", "person", "glove")
FRAME_WIDTH = len(FIELDS)  # time + 5 angles + 5 forces

# Keys a JSON antigen may carry besides the posture and META_KEYS: what `Extraction.to_dict`
# adds, so that `coda glove extract --json` output is itself a valid antigen file.
_JSON_INFO_KEYS = (
    "schema",
    "v",
    "window",
    "frames",
    "source",
    "note",
    "rest_s",
    "contact_s",
    "baseline",
    "dropped_frames",
    "why",
)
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
    """Glove frames (n, 11): time in s, five angles in deg, five forces in N, FIELDS order.

    `lines`, when read from a file, is each frame's line number there, so that a dropped
    glitch frame can be named by its line.
    """

    frames: np.ndarray
    source: str = ""
    object: str | None = None
    person: str | None = None
    glove: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    lines: np.ndarray | None = None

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


# Each window option's command-line flag: errors and explanations name the flag, which is
# what a person at the glove types (`services.glove.options` defines the flags).
FLAGS = {
    "window_s": "--window",
    "angle_threshold_deg": "--threshold",
    "force_threshold_n": "--force-threshold",
    "min_duration_s": "--min-duration",
    "grip_force_n": "--grip-force",
    "light_grip_n": "--light-grip",
    "rest_s": "--rest",
    "leave_deg": "--leave",
    "max_drift_deg_s": "--max-drift",
    "max_bad_share": "--max-bad",
    "choose": "--choose",
}
CHOICES = ("longest", "last", "first")


@dataclass(frozen=True)
class StableWindowConfig:
    """How the hold is found in a recording (`find_hold`); each field has its flag in FLAGS.

    Defaults suit a 50-100 Hz glove and a human hold: tremor and sensor noise give a windowed
    std well under 1 deg and 0.1 N, closing the hand gives several degrees; a hold drifts at
    most a few degrees per second, a reach moves tens of degrees per second.
    """

    window_s: float = 0.3  # the sliding window the spread and drift are judged over
    angle_threshold_deg: float = 1.5  # max detrended std of each angle
    force_threshold_n: float = 0.3  # max detrended std of each force (or force_rel x it)
    force_rel: float = 0.12  # ... a force's allowed std grows with its level
    min_duration_s: float = 0.5
    grip_force_n: float = 0.8  # a finger's force rise above its rest baseline: contact
    light_grip_n: float = 0.4  # no hold at grip_force_n: a finger's rise this large
    # at the reach (over the force as the hand left rest) is a light grasp; 0: off
    rest_s: float = 0.3  # the start of the recording that is the rest baseline; 0: none
    leave_deg: float = 3.0  # flex this far from the rest posture has left it
    max_drift_deg_s: float = 12.0  # a hold drifts slower than this; a reach moves faster
    max_drift_n_s: float = 3.0  # ... forces (or drift_rel x the level per second)
    drift_rel: float = 0.6
    hold_share: float = 0.3  # the hold carries at least this share of its contact's peak force
    max_bad_share: float = 0.2  # glitch frames allowed, of all frames and of the window's
    spike_kernel: int = 5
    spike_deg: float = 8.0  # a sample this far from its running median is a spike
    spike_n: float = 1.0  # ... (plus 30 % of the force's level)
    min_frames: int = 10
    choose: str = "longest"

    def __post_init__(self):
        def fail(name: str, want: str, value) -> None:
            raise ValueError(f"{FLAGS.get(name, name)} must be {want}, got {value!r}")

        for name in (
            "window_s",
            "angle_threshold_deg",
            "force_threshold_n",
            "min_duration_s",
            "leave_deg",
            "max_drift_deg_s",
            "max_drift_n_s",
            "spike_deg",
            "spike_n",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                fail(name, "a positive number", value)
        for name in ("grip_force_n", "light_grip_n", "rest_s", "force_rel", "drift_rel",
                     "hold_share"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                fail(name, "a number >= 0", value)
        if not (math.isfinite(self.max_bad_share) and 0 <= self.max_bad_share < 1):
            fail(
                "max_bad_share", "a share from 0 to below 1 (e.g. 0.1 for 10 %)", self.max_bad_share
            )
        if self.spike_kernel < 1 or self.spike_kernel % 2 == 0:
            fail("spike_kernel", "odd and >= 1", self.spike_kernel)
        if self.min_frames < 3:
            fail("min_frames", ">= 3", self.min_frames)
        if self.choose not in CHOICES:
            fail("choose", " or ".join(CHOICES), self.choose)


@dataclass(frozen=True)
class Window:
    """The stable window: frames start_index..end_index inclusive, times start_s..end_s.

    spread_deg and spread_n are the largest windowed (detrended) std met inside it.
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
class Hold:
    """What `find_hold` found: the phases of the grasp, the window and its antigen, and why.

    rest_s: the still start before the hand moves; contact_s: the contact phase the window
    lies in (forces above the rest baseline); baseline: the rest posture (5, 2);
    dropped: indices of the glitch frames left out (out of range or isolated spikes).
    """

    window: Window
    antigen: np.ndarray
    rest_s: tuple[float, float] | None
    contact_s: tuple[float, float]
    baseline: np.ndarray
    dropped: np.ndarray
    why: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "rest_s": list(self.rest_s) if self.rest_s else None,
            "contact_s": list(self.contact_s),
            "baseline": {
                "angles_deg": [round(float(a), 3) for a in self.baseline[:, 0]],
                "forces_n": [round(float(f), 4) for f in self.baseline[:, 1]],
            },
            "dropped_frames": int(len(self.dropped)),
            "why": self.why,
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
    hold: Hold | None = None

    @property
    def dropped_frames(self) -> int:
        return 0 if self.hold is None else int(len(self.hold.dropped))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able, and itself a valid JSON antigen file (angles_deg, forces_n at the top)."""
        data = {
            "schema": "coda.glove.extraction",
            "v": 2,
            "angles_deg": [float(a) for a in self.antigen[:, 0]],
            "forces_n": [float(f) for f in self.antigen[:, 1]],
            "object": self.object,
            "person": self.person,
            "glove": self.glove,
            "source": self.source,
            "frames": self.frames,
            "window": self.window.to_dict() if self.window else None,
        }
        if self.hold is not None:
            data.update(self.hold.to_dict())
        return data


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
    delimiter: str | None = None  # None: a tab in a .tsv file or a tab-only header, else ","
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
        if self.delimiter is not None and (
            not isinstance(self.delimiter, str) or len(self.delimiter) != 1
        ):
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
            delimiter=data.get("delimiter"),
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
_LO = np.array([_LIMITS[f][0] for f in FIELDS[1:]])
_HI = np.array([_LIMITS[f][1] for f in FIELDS[1:]])


def _check_frame(path: str, line: int | None, values: np.ndarray, last_t: float | None) -> None:
    """Finite, and later than the previous frame; else RecordingError at `line`.

    A value outside the physical range is not a fault of the file: it is a glitch frame, left
    out (and counted) when the hold is found (`find_hold`).
    """
    for name, value in zip(FIELDS, values, strict=True):
        if not math.isfinite(value):
            raise RecordingError(path, f"{name} is {value} (not a finite number)", line)
    if last_t is not None and values[0] <= last_t:
        raise RecordingError(
            path, f"time {values[0]:g} s is not after the previous frame's {last_t:g} s", line
        )


def out_of_range(frame: np.ndarray) -> str | None:
    """What is outside the physical range in one (11,) frame, or None."""
    for name, value in zip(FIELDS[1:], frame[1:], strict=True):
        lo, hi, unit = _LIMITS[name]
        if not lo <= value <= hi:
            return f"{name} = {value:g} {unit} is outside {lo:g}..{hi:g} {unit}"
    return None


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
    lines: list[int] = []
    last_t = None
    delimiter = mapping.delimiter
    for lineno, line in _content_lines(path, meta):
        if delimiter is None:  # tab-separated where the file says so, else commas
            tabbed = path.suffix.lower() == ".tsv" or ("\t" in line and "," not in line)
            delimiter = "\t" if tabbed else ","
        cells = [c.strip() for c in next(csv.reader([line], delimiter=delimiter))]
        if header is None:
            header = cells
            picks = _header_picks(src, lineno, header, wanted, mapping, delimiter)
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
        lines.append(lineno)
    if header is None:
        raise RecordingError(src, f"no header line; expected e.g. {DEFAULT_HEADER}")
    return _recording(path, rows, meta, lines)


def _header_picks(src, lineno, header, wanted, mapping, delimiter) -> list[int | None]:
    """For each header column the FIELDS slot it fills, or None for an ignored column."""
    if all(is_number(c) for c in header):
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
        elif not name:
            raise RecordingError(
                src,
                f"empty column name (column {len(picks) + 1} of {len(header)}): a delimiter "
                "at the end of the header, or two in a row?",
                lineno,
            )
        else:
            split_on = next((d for d in (";", "\t", ",") if d in name and d != delimiter), None)
            hint = (
                f"; the header holds {split_on!r} but is split on {delimiter!r}: a mapping "
                f"file with \"delimiter\": {json.dumps(split_on)} reads it"
                if split_on
                else ""
            )
            raise RecordingError(
                src,
                f"unknown column {name!r}; expected {', '.join(wanted)} "
                f"(map another glove's columns with a mapping file){hint}",
                lineno,
            )
    missing = [name for name in wanted if name not in seen]
    if missing:
        raise RecordingError(src, f"missing column(s) {', '.join(missing)}", lineno)
    return picks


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
    lines: list[int] = []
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
        lines.append(lineno)
    return _recording(path, rows, meta, lines)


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


def _recording(
    path: Path, rows: list[np.ndarray], meta: dict[str, str], lines: list[int]
) -> Recording:
    for key, value in _sidecar(path).items():
        meta.setdefault(key, value)
    frames = np.array(rows, dtype=np.float64).reshape(-1, FRAME_WIDTH)
    return Recording(
        frames,
        source=str(path),
        lines=np.array(lines, dtype=np.int64),
        **{k: meta.get(k) for k in META_KEYS},
    )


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


# --------------------------------------------------------------------------- the hold


class NoHold(ValueError):
    """No hold in these frames; the message says what was seen and which flag relaxes it."""


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (first, last) index pairs of the True runs in `mask`."""
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def _bridge(mask: np.ndarray, gap: int) -> np.ndarray:
    """`mask` with False gaps of at most `gap` samples between True runs filled in."""
    out = mask.copy()
    runs = _runs(mask)
    for (_, a_last), (b_first, _) in zip(runs, runs[1:], strict=False):
        if b_first - a_last - 1 <= gap:
            out[a_last + 1 : b_first] = True
    return out


def glitch_frames(frames: np.ndarray, config: StableWindowConfig | None = None) -> np.ndarray:
    """Boolean mask of the frames to drop: a value outside the physical range (a flex of 108
    deg where the range is 0..90), or an isolated spike on any channel (a sample further than
    spike_deg / spike_n from the running median of its neighbours, which a loose connector
    gives and a hand cannot)."""
    config = config or StableWindowConfig()
    readings = frames[:, 1:]
    bad = np.any((readings < _LO - 1e-9) | (readings > _HI + 1e-9), axis=1)
    good = np.flatnonzero(~bad)
    k = min(config.spike_kernel, len(good) - (len(good) % 2 == 0))
    if k >= 3:
        kept = readings[good]
        med = median_filter(kept, size=(k, 1), mode="nearest")
        limit = np.r_[[config.spike_deg] * N_FINGERS, [config.spike_n] * N_FINGERS]
        limit = limit + np.r_[[0.0] * N_FINGERS, [0.3] * N_FINGERS] * np.abs(med)
        spike = np.any(np.abs(kept - med) > limit, axis=1)
        bad[good[spike]] = True
    return bad


@dataclass(frozen=True)
class _Scan:
    """Per sliding window (start j covers kept frames j..j+w-1): detrended spread, drift and
    level, measured on the spike-filtered readings."""

    w: int
    filtered: np.ndarray  # (n, 10)
    std: np.ndarray  # (m, 10) residual std after a linear fit
    slope: np.ndarray  # (m, 10) per second
    level: np.ndarray  # (m, 10) mean


def _scan(t: np.ndarray, readings: np.ndarray, config: StableWindowConfig) -> _Scan:
    """A linear fit per channel and window: its residual std is the spread (so a slow drift
    does not count against a hold), its slope the drift (so a smooth reach, which a short
    window also sees as a line, does)."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    w = min(len(t), max(3, round(config.window_s / dt) + 1))
    k = min(config.spike_kernel, len(t) - (len(t) % 2 == 0))
    filtered = median_filter(readings, size=(k, 1), mode="nearest") if k > 1 else readings
    x = sliding_window_view(filtered, w, axis=0)  # (m, 10, w)
    tw = sliding_window_view(t, w)[:, None, :]  # (m, 1, w)
    tc = tw - tw.mean(axis=-1, keepdims=True)
    level = x.mean(axis=-1)
    xc = x - level[..., None]
    stt = (tc**2).sum(axis=-1)
    slope = (tc * xc).sum(axis=-1) / np.maximum(stt, 1e-12)
    resid = xc - slope[..., None] * tc
    return _Scan(w, filtered, resid.std(axis=-1), slope, level)


def _rest(t, filtered, config):
    """The rest baseline (5, 2) from the start of the recording: the median over rest_s."""
    if config.rest_s <= 0:
        return None
    if t[0] + config.rest_s >= t[-1]:
        raise NoHold(
            f"{FLAGS['rest_s']} {config.rest_s:g} s is as long as the recording "
            f"({t[-1] - t[0]:.2f} s): the rest is the still start before the reach"
        )
    n = max(3, int(np.searchsorted(t, t[0] + config.rest_s, side="right")))
    base = np.median(filtered[:n], axis=0)
    return np.column_stack([base[:N_FINGERS], base[N_FINGERS:]])


def _fmt_fingers(values: np.ndarray, unit: str, digits: int = 2, every: bool = False) -> str:
    """`thumb 0.50, index 0.05 N`: the fingers above zero (`every`: all five, since a baseline
    of zero is a reading too), or `0 N on every finger`."""
    if not np.any(np.round(values, digits) > 0):
        return f"0 {unit} on every finger"
    shown = [
        f"{FINGERS[i]} {values[i]:.{digits}f}" for i in range(N_FINGERS) if every or values[i] > 0
    ]
    return ", ".join(shown) + f" {unit}"


def find_hold(frames: np.ndarray, config: StableWindowConfig | None = None) -> Hold:
    """The hold of a grasp in (n, 11) frames, found as a person would find it (`_find_hold`).

    A light grasp (a fragile object, held below grip_force_n) is found as well: where no
    hold is found at grip_force_n and some finger's force rose by at least light_grip_n over
    what it read as the hand left its rest posture, contact is taken at half the largest
    rise above rest instead. Measured from the reach, not from the rest, so that a pressure
    baseline that drifts through a long take is no grasp. Otherwise the first refusal stands.
    """
    config = config or StableWindowConfig()
    seen: dict[str, float] = {}
    try:
        return _find_hold(frames, config, config.grip_force_n, seen)
    except NoHold:
        light, contact = seen.get("reach_rise_n", 0.0), 0.5 * seen.get("rest_rise_n", 0.0)
        if not (0 < config.light_grip_n <= light and contact < config.grip_force_n):
            raise
        try:
            hold = _find_hold(frames, config, contact, {})
        except NoHold:
            pass
        else:
            return replace(hold, why=(
                f"a light grasp: no hold at {FLAGS['grip_force_n']} "
                f"{config.grip_force_n:g} N, a finger rose {light:.2f} N at the reach (at least "
                f"{FLAGS['light_grip_n']} {config.light_grip_n:g} N), so contact is a rise "
                f"of {contact:.2f} N; " + hold.why))
        raise


def _find_hold(frames: np.ndarray, config: StableWindowConfig, contact_n: float,
               seen: dict[str, float]) -> Hold:
    """The hold of a grasp in (n, 11) frames, contact at `contact_n` (`seen` gets the largest
    rises, for `find_hold`'s light grasp).

    1. Glitch frames (`glitch_frames`) are left out; more than max_bad_share of them refuses.
    2. Rest: the median of the first rest_s is the rest baseline (a real glove's pressure
       sensors read a little at rest: the VMG30's thumb 0.5..1.3 N).
    3. Contact: a fingertip force rises above its rest baseline by grip_force_n, after the
       flex has left the rest posture by leave_deg. No contact: refused, saying what was seen.
    4. The window: inside a contact phase, the stretch where every window_s slice is still
       after removing its linear trend (angle std <= angle_threshold_deg, force std <=
       force_threshold_n or force_rel of its level), drifts slower than max_drift_deg_s (a
       reach is fast), and carries at least hold_share of the phase's peak force. Of those
       lasting min_duration_s, the longest (or `choose` last, first); gaps of one window_s
       are bridged. The antigen is the mean of the spike-filtered readings inside it.

    Raises NoHold whose message names the flags that relax the rule.
    """
    frames = np.asarray(frames, dtype=np.float64)
    n_all = len(frames)
    if n_all < config.min_frames:
        raise NoHold(f"too few frames: {n_all}, need at least {config.min_frames}")
    bad = glitch_frames(frames, config)
    dropped = np.flatnonzero(bad)
    if len(dropped) > config.max_bad_share * n_all:
        raise NoHold(
            f"{len(dropped)} of {n_all} frames ({100 * len(dropped) / n_all:.0f} %) are glitches "
            f"(outside the physical range or isolated spikes), more than {FLAGS['max_bad_share']} "
            f"{config.max_bad_share:g}"
        )
    keep = np.flatnonzero(~bad)
    t = frames[keep, 0]
    if len(keep) < config.min_frames:
        raise NoHold(f"too few good frames: {len(keep)}, need at least {config.min_frames}")
    span = t[-1] - t[0]
    if span < config.min_duration_s:
        raise NoHold(
            f"no stable window: the recording lasts {span:.2f} s, shorter than the "
            f"{config.min_duration_s:g} s hold needed ({FLAGS['min_duration_s']})"
        )
    scan = _scan(t, frames[keep, 1:], config)
    filt = scan.filtered
    base = _rest(t, filt, config)
    base_a = base[:, 0] if base is not None else None
    base_f = base[:, 1] if base is not None else np.zeros(N_FINGERS)
    rise = np.clip(filt[:, N_FINGERS:] - base_f, 0.0, None)
    total = rise.max(axis=1)  # the most loaded finger: a drift shared by all is no grasp
    if base_a is not None:
        leave = np.abs(filt[:, :N_FINGERS] - base_a).max(axis=1)
        moved_at = np.flatnonzero(leave > config.leave_deg)
        first_move = int(moved_at[0]) if len(moved_at) else None
    else:
        leave, first_move = np.zeros(len(t)), 0
    if first_move is not None and base is not None:
        after = filt[first_move:, N_FINGERS:]
        at_reach = np.median(filt[max(0, first_move - scan.w):first_move + 1, N_FINGERS:], axis=0)
        seen["reach_rise_n"] = float(np.percentile((after - at_reach).max(axis=1), 95))
        seen["rest_rise_n"] = float(np.percentile(total[first_move:], 95))
    if config.grip_force_n > 0:
        loaded = total >= contact_n
    else:  # a glove without force sensors: contact is the flex leaving the rest posture
        loaded = leave > config.leave_deg if base_a is not None else np.ones(len(t), bool)
    top = int(np.unravel_index(rise.argmax(), rise.shape)[1])
    where = (
        f"the rest baseline ({_fmt_fingers(base_f, 'N', every=True)} over the first "
        f"{config.rest_s:g} s, {FLAGS['rest_s']})"
        if base is not None
        else "zero"
    )
    if base is not None and not loaded.any() and config.grip_force_n > 0:
        fall = base_f - filt[:, N_FINGERS:].min(axis=0)  # a grip let go of, not a rest
        if fall.max() >= config.grip_force_n:
            raise NoHold(
                f"no grasp found, and the take seems to start mid-grasp: over the first "
                f"{config.rest_s:g} s ({FLAGS['rest_s']}) the forces already read "
                f"{_fmt_fingers(base_f, 'N', every=True)}, and later fall by up to "
                f"{fall.max():.2f} N ({FINGERS[int(fall.argmax())]}), so what the reader took "
                f"for the rest is a grip; pass {FLAGS['rest_s']} 0 if the recording has no "
                "rest (forces then count from zero)"
            )
    reach_rise = seen.get("reach_rise_n")  # what find_hold's light grasp compares
    if not loaded.any() or first_move is None:
        seen = (
            f"forces never rise above {where} by {config.grip_force_n:g} N "
            + (
                f"(the most is {FINGERS[top]} {total.max():.2f} N)"
                if round(float(total.max()), 2) > 0
                else "(no finger's force rises at all)"
            )
            if not loaded.any()
            else f"forces rise up to {total.max():.2f} N above {where}"
        )
        flexed = (
            f"flex never leaves the rest posture by more than {config.leave_deg:g} deg "
            f"(the most is {leave.max():.1f} deg)"
            if first_move is None
            else f"flex leaves the rest posture by up to {leave.max():.0f} deg"
        )
        relax = (
            f"lower {FLAGS['grip_force_n']} (0 for a glove without force sensors)"
            if not loaded.any()
            else f"lower {FLAGS['leave_deg']}"
        )
        light = math.floor(100 * reach_rise) / 100 if reach_rise else 0.0
        if not loaded.any() and 0 < light < config.light_grip_n:  # a fragile object's take
            relax += (f", or {FLAGS['light_grip_n']} {light:.2f} or less for a light grasp "
                      f"(the most a finger rose at the reach; now {config.light_grip_n:g} N)")
        raise NoHold(f"no grasp: {seen}; {flexed}; {relax} if this is a grasp")
    loaded[: first_move or 0] = False
    gap = max(1, round(0.1 / max(float(np.median(np.diff(t))), 1e-6)))
    phases = _runs(_bridge(loaded, gap))
    if not phases:
        raise NoHold(
            f"no grasp: forces rise above {where} only before the flex leaves the rest "
            f"posture; lower {FLAGS['leave_deg']} or {FLAGS['rest_s']} if this is a grasp"
        )
    w, m = scan.w, len(scan.std)
    std, slope, level = scan.std, scan.slope, scan.level
    f_level = np.abs(level[:, N_FINGERS:])
    wtotal = sliding_window_view(total, w).mean(axis=-1)

    def search(loosen: float = 1.0):
        """Candidate stretches (first, last window start, duration, phase) at thresholds x
        `loosen`, and which windows inside a contact phase were still at all."""
        f_thr = np.maximum(config.force_threshold_n, config.force_rel * f_level) * loosen
        still_a = (std[:, :N_FINGERS] <= config.angle_threshold_deg * loosen) & (
            np.abs(slope[:, :N_FINGERS]) <= config.max_drift_deg_s
        )
        still_f = (std[:, N_FINGERS:] <= f_thr) & (
            np.abs(slope[:, N_FINGERS:])
            <= np.maximum(config.max_drift_n_s, config.drift_rel * f_level)
        )
        still = still_a.all(axis=1) & still_f.all(axis=1)
        found, ok_any = [], np.zeros(m, bool)
        for p0, p1 in phases:
            inside = np.zeros(m, bool)
            if p1 - w + 1 >= p0:
                inside[p0 : p1 - w + 2] = True
            peak = float(np.percentile(total[p0 : p1 + 1], 95))
            floor = max(contact_n, config.hold_share * peak)
            ok = inside & still & (wtotal >= floor)
            ok_any |= inside & still
            bridged = _bridge(ok, max(1, w - 1)) & inside
            for first, last in _runs(bridged):
                found.append((first, last, t[last + w - 1] - t[first], (p0, p1)))
        return found, ok_any

    candidates, ok_any = search(1.0)
    long_enough = [c for c in candidates if c[2] + 1e-9 >= config.min_duration_s]
    rule = (
        f"angle std <= {config.angle_threshold_deg:g} deg ({FLAGS['angle_threshold_deg']}), "
        f"force std <= {config.force_threshold_n:g} N ({FLAGS['force_threshold_n']}) after "
        f"removing the drift, drift <= {config.max_drift_deg_s:g} deg/s "
        f"({FLAGS['max_drift_deg_s']}), for >= {config.min_duration_s:g} s "
        f"({FLAGS['min_duration_s']})"
    )
    contact_text = ", ".join(f"{t[a]:.2f}..{t[b]:.2f} s" for a, b in phases)
    if not long_enough:
        if not ok_any.any():
            inside_any = np.zeros(m, bool)
            for p0, p1 in phases:
                if p1 - w + 1 >= p0:
                    inside_any[p0 : p1 - w + 2] = True
            if not inside_any.any():
                raise NoHold(
                    f"no stable window ({rule}): the contact ({contact_text}) is shorter than "
                    f"one {config.window_s:g} s window"
                )
            thresholds = np.concatenate(
                [
                    np.full((m, N_FINGERS), config.angle_threshold_deg),
                    np.maximum(config.force_threshold_n, config.force_rel * f_level),
                ],
                axis=1,
            )
            ratio = np.where(inside_any, (std / thresholds).max(axis=1), np.inf)
            j = int(ratio.argmin())
            ch = int((std[j] / thresholds[j]).argmax())
            unit = "deg" if ch < N_FINGERS else "N"
            raise NoHold(
                f"no stable window ({rule}): readings never settle during contact "
                f"({contact_text}); the stillest window t={t[j]:.2f}..{t[j + w - 1]:.2f} s has "
                f"{FIELDS[ch + 1]} std {std[j, ch]:.2f} {unit}, drift {slope[j, ch]:.1f} {unit}/s"
            )
        longest = max((c[2] for c in candidates), default=0.0)
        raise NoHold(
            f"no stable window ({rule}): the longest stable stretch during contact "
            f"({contact_text}) lasts {longest:.2f} s"
        )
    if config.choose == "last":
        first, last, _, phase = max(long_enough, key=lambda c: c[0])
    elif config.choose == "first":
        first, last, _, phase = min(long_enough, key=lambda c: c[0])
    else:  # ties: the later
        first, last, _, phase = max(long_enough, key=lambda c: (round(c[2], 6), c[0]))
    end = last + w - 1
    start_i, end_i = int(keep[first]), int(keep[end])
    in_window = int(((dropped >= start_i) & (dropped <= end_i)).sum())
    count = end_i - start_i + 1
    if in_window > config.max_bad_share * count:
        raise NoHold(
            f"the hold t={t[first]:.2f}..{t[end]:.2f} s has {in_window} glitch frames of "
            f"{count}, more than {FLAGS['max_bad_share']} {config.max_bad_share:g}"
        )
    window = Window(
        start_s=float(t[first]),
        end_s=float(t[end]),
        start_index=start_i,
        end_index=end_i,
        spread_deg=float(std[first : last + 1, :N_FINGERS].max()),
        spread_n=float(std[first : last + 1, N_FINGERS:].max()),
    )
    mean = filt[first : end + 1].mean(axis=0)
    antigen = np.column_stack([mean[:N_FINGERS], mean[N_FINGERS:]])
    p0, p1 = phase
    rest_s = (float(t[0]), float(t[first_move])) if base is not None else None
    peak_rise = rise[p0 : p1 + 1].max(axis=0)
    why = (
        (
            f"rest {rest_s[0]:.2f}..{rest_s[1]:.2f} s at {where}; "
            if rest_s
            else "no rest phase (--rest 0): forces count from zero; "
        )
        + f"contact {t[p0]:.2f}..{t[p1]:.2f} s ("
        + (
            f"force rises {_fmt_fingers(peak_rise, 'N', 1)} above rest"
            if np.any(np.round(peak_rise, 1) > 0)
            else "no force rises above rest: contact is the flex leaving the rest posture"
        )
        + f"); hold {window.start_s:.2f}..{window.end_s:.2f} s: the "
        + f"{config.choose} stretch in contact with {rule}"
        + (f"; {len(dropped)} glitch frame(s) dropped" if len(dropped) else "")
    )
    return Hold(
        window=window,
        antigen=antigen,
        rest_s=rest_s,
        contact_s=(float(t[p0]), float(t[p1])),
        baseline=base if base is not None else np.zeros((N_FINGERS, 2)),
        dropped=dropped,
        why=why,
    )


def stable_antigen(
    frames: np.ndarray, config: StableWindowConfig | None = None
) -> tuple[Window, np.ndarray] | None:
    """The hold's window of (n, 11) frames and its antigen (5, 2), or None (`find_hold`)."""
    try:
        hold = find_hold(frames, config)
    except NoHold:
        return None
    return hold.window, hold.antigen


def find_stable_window(
    frames: np.ndarray, config: StableWindowConfig | None = None
) -> Window | None:
    """The hold's window of (n, 11) frames (the rule of `find_hold`), or None."""
    found = stable_antigen(frames, config)
    return found[0] if found else None


def explain_no_window(frames: np.ndarray, config: StableWindowConfig | None = None) -> str:
    """Why `find_hold` found nothing, in words a person at the glove can act on."""
    try:
        find_hold(frames, config)
    except NoHold as exc:
        return str(exc)
    return "a hold was found"


# --------------------------------------------------------------------------- extract


def _glitch_note(recording: Recording, dropped: np.ndarray) -> str:
    """`dropped 2 glitch frames (line 57: middle_deg = 108 deg is outside 0..90 deg; ...)`."""
    shown = []
    for i in dropped[:3]:
        what = out_of_range(recording.frames[i]) or "an isolated spike"
        where = (
            f"line {int(recording.lines[i])}"
            if recording.lines is not None and len(recording.lines) == len(recording)
            else f"frame {int(i)}"
        )
        shown.append(f"{where}: {what}")
    more = f"; and {len(dropped) - 3} more" if len(dropped) > 3 else ""
    return f"dropped {len(dropped)} glitch frame(s) ({'; '.join(shown)}{more})"


SLOW_FRAME_S = 1.0  # a glove sampling slower than once a second is a clock in other units


def extract_recording(
    recording: Recording, config: StableWindowConfig | None = None, warn=None
) -> Extraction:
    """The antigen of an in-memory recording (e.g. from the teacher or a live glove).

    `warn(text)` is told about dropped glitch frames (the CLI prints it on stderr).
    """
    config = config or StableWindowConfig()
    src = recording.source or "recording"
    frames = validate_frames(recording.frames, src)
    step = float(np.median(np.diff(frames[:, 0]))) if len(frames) > 1 else 0.0
    if step > SLOW_FRAME_S and warn is not None:  # every threshold of the reader is in seconds
        warn(f"{src}: frames come every {step:g} s (median): is t in milliseconds? a column "
             "mapping's scale {\"t\": 0.001} converts it")
    try:
        hold = find_hold(frames, config)
    except NoHold as exc:
        raise RecordingError(src, str(exc)) from None
    if len(hold.dropped) and warn is not None:
        warn(f"{src}: {_glitch_note(recording, hold.dropped)}")
    return Extraction(
        antigen=hold.antigen,
        window=hold.window,
        frames=len(frames),
        source=src,
        object=recording.object,
        person=recording.person,
        glove=recording.glove,
        hold=hold,
    )


GLOVES = ("auto", "coda", "vmg30")


def extract(
    path: str | Path,
    config: StableWindowConfig | None = None,
    mapping: ColumnMapping | dict | str | Path | None = None,
    *,
    glove: str | None = None,
    calibration: Any = None,
    object: str | None = None,
    warn=None,
) -> Extraction:
    """The antigen the glove source publishes for a file: a JSON antigen as is, a recording
    through its hold (`find_hold`).

    `mapping`: a ColumnMapping, its dict, or its file (this project's CSV/JSONL layout
    otherwise). `glove`: "coda" (this project's CSV/JSONL), "vmg30" (a VMG30 text export,
    `services.glove.vmg30`, read with `calibration`: a `Vmg30Calibration`, its dict or file),
    or None/"auto": a VMG30 export is recognised by its shape. `object` overrides the object
    the file names. `warn(text)` hears about dropped glitch frames.
    """
    from services.glove import vmg30

    path = Path(path)
    glove = glove or "auto"
    if glove not in GLOVES:
        raise RecordingError(path, f"--glove {glove!r}: use one of {', '.join(GLOVES)}")
    if isinstance(mapping, dict):
        mapping = ColumnMapping.from_dict(mapping)
    elif isinstance(mapping, (str, Path)):
        mapping = ColumnMapping.load(mapping)
    if not path.is_file():
        raise RecordingError(path, "no such file" if not path.exists() else "not a file")
    if glove == "vmg30" or (glove == "auto" and mapping is None and vmg30.looks_like_vmg30(path)):
        if mapping is not None:
            raise RecordingError(path, "--mapping is for CSV/JSONL layouts, not --glove vmg30")
        ex = extract_recording(vmg30.read_vmg30(path, calibration), config, warn)
    elif _kind(path) == "json":
        ex = read_antigen_json(path)
    else:
        ex = extract_recording(read_recording(path, mapping), config, warn)
    if object:
        return replace(ex, object=object)
    if ex.object:  # refused here, naming the file, not by a service that cannot name it
        from shared.objects import ObjectSpecError, parse_object_spec

        try:
            parse_object_spec(ex.object)
        except ObjectSpecError as exc:
            raise RecordingError(path, f"the object it names: {exc}") from None
    return ex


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
