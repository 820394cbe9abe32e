"""The VMG30 data glove's text export, read directly (`--glove vmg30`).

One line per frame, comma-separated (tabs, semicolons or spaces are accepted too): a tick
counter in milliseconds, a time stamp in seconds, 23 calibrated sensor values 0..1000, then
two orientation quaternions (eight numbers, ignored). Right-hand layout (`Vmg30Calibration`
can move every channel):

- flex: second phalanges thumb 0, index 2, middle 4, ring 6, little 8; first phalanges 1, 3,
  5, 7, 9. A finger's flex is the mean of its two phalanges (our flex is the mean of a
  finger's joints); a channel saturated at 1000 falls back to the other phalanx alone.
- pressure: thumb..little are channels 14..18; 999 means no load, lower values more load.

Scaling (the default calibration, overridable by a JSON or TOML file): flex degrees =
value x 0.09 + 0 (0 = flat, 1000 = 90 deg, the robot's full range); force N =
(999 - value) x 0.02 (999 = 0 N, 0 = 19.98 N, the FSR range 0..20 N). A value the scaling
puts outside the physical range is a glitch frame, dropped when the hold is found.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from services.glove.recording import (
    FRAME_WIDTH,
    META_KEYS,
    Recording,
    RecordingError,
    _content_lines,
    _kind,
    _sidecar,
)
from shared.ranges import FINGERS, N_FINGERS

N_SENSORS = 23
MIN_VALUES = 2 + N_SENSORS  # tick, time, sensors; the quaternions may be cut off
_SPLIT = re.compile(r"[,;\t ]+")


def _five(value: Any, name: str, source: str) -> tuple[float, ...]:
    values = [value] * N_FINGERS if isinstance(value, (int, float)) else value
    ok = isinstance(values, (list, tuple)) and len(values) == N_FINGERS
    if not ok or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values
    ):
        raise RecordingError(
            source, f"{name} must be a number or {N_FINGERS} numbers ({', '.join(FINGERS)})"
        )
    return tuple(float(v) for v in values)


@dataclass(frozen=True)
class Vmg30Calibration:
    """VMG30 values to degrees and newtons, per finger thumb..little.

    flex deg = value * flex_deg_per_unit + flex_offset_deg (each phalanx, then their mean);
    force N = max(pressure_zero - value, 0) * pressure_n_per_unit. `flex_channels` holds each
    finger's (second, first) phalanx channel, `pressure_channels` its pressure channel.
    """

    flex_deg_per_unit: tuple[float, ...] = (0.09,) * N_FINGERS
    flex_offset_deg: tuple[float, ...] = (0.0,) * N_FINGERS
    pressure_zero: tuple[float, ...] = (999.0,) * N_FINGERS
    pressure_n_per_unit: tuple[float, ...] = (0.02,) * N_FINGERS
    saturated: float = 1000.0
    flex_channels: tuple[tuple[int, int], ...] = ((0, 1), (2, 3), (4, 5), (6, 7), (8, 9))
    pressure_channels: tuple[int, ...] = (14, 15, 16, 17, 18)
    source: str = "VMG30 default calibration"

    @classmethod
    def from_dict(cls, data: Any, source: str = "calibration") -> Vmg30Calibration:
        if not isinstance(data, dict):
            raise RecordingError(source, "a VMG30 calibration must be a JSON/TOML object")
        known = [f.name for f in fields(cls) if f.name != "source"]
        unknown = [k for k in data if k not in known]
        if unknown:
            raise RecordingError(
                source, f"unknown key(s) {', '.join(map(repr, unknown))}; use {', '.join(known)}"
            )
        values: dict[str, Any] = {"source": source}
        for key in ("flex_deg_per_unit", "flex_offset_deg", "pressure_zero", "pressure_n_per_unit"):
            if key in data:
                values[key] = _five(data[key], key, source)
        if "saturated" in data:
            values["saturated"] = _five(data["saturated"], "saturated", source)[0]
        channel = range(N_SENSORS)
        if "flex_channels" in data:
            pairs = data["flex_channels"]
            if not (
                isinstance(pairs, list)
                and len(pairs) == N_FINGERS
                and all(
                    isinstance(p, list) and len(p) == 2 and all(c in channel for c in p)
                    for p in pairs
                )
            ):
                raise RecordingError(
                    source, f"flex_channels must be {N_FINGERS} [second, first] channel pairs 0..22"
                )
            values["flex_channels"] = tuple(tuple(p) for p in pairs)
        if "pressure_channels" in data:
            chans = data["pressure_channels"]
            if not (
                isinstance(chans, list)
                and len(chans) == N_FINGERS
                and all(c in channel for c in chans)
            ):
                raise RecordingError(
                    source, f"pressure_channels must be {N_FINGERS} channels 0..22"
                )
            values["pressure_channels"] = tuple(chans)
        if any(v <= 0 for v in values.get("pressure_n_per_unit", (1,))) or any(
            v <= 0 for v in values.get("flex_deg_per_unit", (1,))
        ):
            raise RecordingError(source, "flex_deg_per_unit and pressure_n_per_unit must be > 0")
        return cls(**values)

    @classmethod
    def load(cls, path: str | Path) -> Vmg30Calibration:
        """A JSON (`.json`) or TOML (`.toml`) file with any of the fields; the rest default."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise RecordingError(path, f"cannot read calibration: {exc.strerror or exc}") from None
        try:
            data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
        except json.JSONDecodeError as exc:
            raise RecordingError(path, f"not valid JSON: {exc.msg}", exc.lineno) from None
        except tomllib.TOMLDecodeError as exc:
            raise RecordingError(path, f"not valid TOML: {exc}") from None
        return cls.from_dict(data, source=str(path))

    def to_dict(self) -> dict[str, Any]:
        return {
            "flex_deg_per_unit": list(self.flex_deg_per_unit),
            "flex_offset_deg": list(self.flex_offset_deg),
            "pressure_zero": list(self.pressure_zero),
            "pressure_n_per_unit": list(self.pressure_n_per_unit),
            "saturated": self.saturated,
            "flex_channels": [list(p) for p in self.flex_channels],
            "pressure_channels": list(self.pressure_channels),
        }

    def convert(self, sensors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensor values (n, 23) -> (angles (n, 5) deg, forces (n, 5) N), unclipped."""
        sensors = np.asarray(sensors, dtype=np.float64)
        pairs = np.array(self.flex_channels)
        raw = sensors[:, pairs]  # (n, 5, 2)
        deg = (
            raw * np.array(self.flex_deg_per_unit)[:, None]
            + np.array(self.flex_offset_deg)[:, None]
        )
        sat = raw >= self.saturated
        use = ~sat | sat.all(axis=-1, keepdims=True)  # both saturated: both count
        angles = (deg * use).sum(axis=-1) / use.sum(axis=-1)
        press = sensors[:, list(self.pressure_channels)]
        forces = np.maximum(np.array(self.pressure_zero) - press, 0.0) * np.array(
            self.pressure_n_per_unit
        )
        return angles, forces

    def values_for(self, angles: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """The inverse of `convert` (both phalanges alike; other channels 0): for tests and the
        teacher's VMG30 files."""
        angles = np.asarray(angles, dtype=np.float64)
        forces = np.asarray(forces, dtype=np.float64)
        sensors = np.zeros((len(angles), N_SENSORS))
        units = (angles - np.array(self.flex_offset_deg)) / np.array(self.flex_deg_per_unit)
        for i, (a, b) in enumerate(self.flex_channels):
            sensors[:, a] = sensors[:, b] = units[:, i]
        press = np.array(self.pressure_zero) - forces / np.array(self.pressure_n_per_unit)
        sensors[:, list(self.pressure_channels)] = press
        return sensors


DEFAULT_CALIBRATION = Vmg30Calibration()


def _calibration(calibration: Any) -> Vmg30Calibration:
    if calibration is None:
        return DEFAULT_CALIBRATION
    if isinstance(calibration, Vmg30Calibration):
        return calibration
    if isinstance(calibration, dict):
        return Vmg30Calibration.from_dict(calibration)
    return Vmg30Calibration.load(calibration)


def _cells(line: str) -> list[str]:
    return [c for c in _SPLIT.split(line.strip()) if c]


def _numbers(cells: list[str]) -> list[float] | None:
    try:
        return [float(c) for c in cells]
    except ValueError:
        return None


def looks_like_vmg30(path: str | Path) -> bool:
    """A text file whose first data line is at least 25 numbers (no header of our fields)."""
    path = Path(path)
    if _kind(path) != "csv":
        return False
    try:
        for _, line in _content_lines(path, {}):
            cells = _cells(line)
            if _numbers(cells) is not None:
                return len(cells) >= MIN_VALUES
            continue  # a header line: look at the first data line
    except RecordingError:
        return False
    return False


def read_vmg30(path: str | Path, calibration: Any = None) -> Recording:
    """A VMG30 text export as a Recording in degrees and newtons (see the module doc).

    Time is the time stamp column, from 0; where it does not increase, the tick counter.
    Every line must hold numbers only and at least 25 of them (RecordingError naming the
    line otherwise); one text header line is skipped.
    """
    path = Path(path)
    src = str(path)
    cal = _calibration(calibration)
    meta: dict[str, str] = {}
    rows: list[list[float]] = []
    lines: list[int] = []
    header = False
    for lineno, line in _content_lines(path, meta):
        cells = _cells(line)
        values = _numbers(cells)
        if values is None:
            if not rows and not header:
                header = True  # one text header line before the frames
                continue
            bad = next(c for c in cells if _numbers([c]) is None)
            raise RecordingError(src, f"{bad!r} is not a number (VMG30 values are numbers)", lineno)
        if len(values) < MIN_VALUES:
            raise RecordingError(
                src,
                f"expected a tick, a time stamp and {N_SENSORS} sensor values (then 8 quaternion "
                f"numbers), got {len(values)} values",
                lineno,
            )
        if not all(math.isfinite(v) for v in values):
            raise RecordingError(src, "a value is not a finite number", lineno)
        rows.append(values[:MIN_VALUES])
        lines.append(lineno)
    if not rows:
        raise RecordingError(src, "no frames: expected one line per frame, tick,time,23 values,...")
    data = np.array(rows)
    times = _times(src, data, lines)
    angles, forces = cal.convert(data[:, 2:])
    frames = np.column_stack([times, angles, forces]).reshape(-1, FRAME_WIDTH)
    for key, value in _sidecar(path).items():
        meta.setdefault(key, value)
    meta.setdefault("glove", "vmg30")
    return Recording(
        frames,
        source=src,
        lines=np.array(lines, dtype=np.int64),
        meta={"calibration": cal.to_dict()},
        **{k: meta.get(k) for k in META_KEYS},
    )


def _times(src: str, data: np.ndarray, lines: list[int]) -> np.ndarray:
    stamp, tick = data[:, 1], data[:, 0] / 1000.0
    for t in (stamp, tick):
        if len(t) < 2 or np.all(np.diff(t) > 0):
            return t - t[0]
    i = int(np.flatnonzero(np.diff(tick) <= 0)[0]) + 1
    raise RecordingError(
        src,
        f"time goes backwards: neither the time stamp nor the tick ({data[i, 0]:g} ms after "
        f"{data[i - 1, 0]:g} ms) increases",
        lines[i],
    )


def write_vmg30(recording: Recording, path: str | Path, calibration: Any = None) -> None:
    """A recording as a VMG30 text export (rounded to whole values, quaternions at identity)."""
    cal = _calibration(calibration)
    sensors = np.round(cal.values_for(recording.angles, recording.forces))
    out = [f"# {k}: {getattr(recording, k)}" for k in ("object", "person") if getattr(recording, k)]
    for t, row in zip(recording.t, sensors, strict=True):
        cells = [f"{round(t * 1000)}", f"{t:.3f}", *(f"{v:.0f}" for v in row)]
        cells += ["1", "0", "0", "0", "1", "0", "0", "0"]
        out.append(",".join(cells))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")
