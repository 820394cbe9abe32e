"""Glove calibration: raw Arduino ADC counts (0..1023, 10-bit) to degrees and newtons.

Flex sensors: a flex sensor in a voltage divider reads close to linearly in its bend, so two
points per finger suffice: the open hand (0 deg) and a closed fist (`fist_angle_deg`).

Force-sensing resistors: each FSR sits between +5 V and the ADC pin, with a fixed resistor R_m
from the pin to ground, so counts = 1023 * R_m / (R_m + R_fsr) and the ratio
x = counts / (1023 - counts) = R_m / R_fsr is the FSR's conductance in units of 1/R_m.
An FSR's conductance grows about in proportion to force (the datasheets' "roughly linear
conductance" region, 0.2..20 N), so force = a * (x - x0)^b with b near 1; x0 is the unloaded
reading taken with the hand open, a and b are fitted in log-log from known weights placed on
the fingertip (one weight: b = 1). Readings outside the posture range saturate at its edges,
as the sensors themselves do.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shared.ranges import (
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    FINGERS,
    FORCE_MAX_N,
    FORCE_MIN_N,
    N_FINGERS,
)

SCHEMA = "coda.glove.calibration"
VERSION = 1
ADC_MAX = 1023
N_CHANNELS = 2 * N_FINGERS  # five flex sensors, then five FSRs
GRAVITY = 9.80665
DEFAULT_WEIGHTS_N = (0.1 * GRAVITY, 0.2 * GRAVITY, 0.5 * GRAVITY)  # 100 g, 200 g, 500 g
MIN_FLEX_SPAN = 30  # counts between open hand and fist below which a sensor is not working
MAX_WOBBLE = 40  # counts of spread (10th..90th percentile) that still count as holding still
_FIELDS = ("flex_open", "flex_closed", "fist_angle_deg", "fsr_a", "fsr_b", "fsr_x0")


class CalibrationError(ValueError):
    """A calibration that cannot be made or read; the message says which finger or file."""


def conductance(counts: np.ndarray) -> np.ndarray:
    """FSR conductance ratio x = R_m / R_fsr from divider counts (1023 clipped to 1022)."""
    c = np.clip(np.asarray(counts, dtype=np.float64), 0.0, ADC_MAX - 1.0)
    return c / (ADC_MAX - c)


@dataclass(frozen=True, eq=False)
class Calibration:
    """Per finger: flex counts at 0 deg and at fist_angle_deg; FSR force = a*(x - x0)^b."""

    flex_open: np.ndarray
    flex_closed: np.ndarray
    fist_angle_deg: np.ndarray
    fsr_a: np.ndarray
    fsr_b: np.ndarray
    fsr_x0: np.ndarray
    glove: str | None = None
    person: str | None = None

    def __post_init__(self):
        for name in _FIELDS:
            value = np.broadcast_to(np.asarray(getattr(self, name), dtype=np.float64), (N_FINGERS,))
            if not np.all(np.isfinite(value)):
                raise CalibrationError(f"calibration {name} must be finite, got {value.tolist()}")
            object.__setattr__(self, name, value.copy())
        span = np.abs(self.flex_closed - self.flex_open)
        if np.any(span < 1.0):
            finger = FINGERS[int(span.argmin())]
            raise CalibrationError(f"calibration: {finger} flex open and fist counts are equal")
        if np.any(self.fist_angle_deg <= 0) or np.any(self.fsr_a <= 0) or np.any(self.fsr_b <= 0):
            raise CalibrationError("calibration: fist_angle_deg, fsr_a and fsr_b must be positive")
        if np.any(self.fsr_x0 < 0):
            raise CalibrationError("calibration: fsr_x0 must be >= 0")

    @classmethod
    def nominal(cls) -> Calibration:
        """An uncalibrated glove's best guess: flex 200 (open) to 700 counts (90 deg), FSR with
        R_m = 10 kOhm and an FSR-402-like 10 kOhm at 1 N (force = x)."""
        return cls(
            flex_open=np.full(N_FINGERS, 200.0),
            flex_closed=np.full(N_FINGERS, 700.0),
            fist_angle_deg=np.full(N_FINGERS, 90.0),
            fsr_a=np.ones(N_FINGERS),
            fsr_b=np.ones(N_FINGERS),
            fsr_x0=np.zeros(N_FINGERS),
        )

    def apply(self, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Counts (..., 10), flex then FSR channels -> (angles (..., 5) deg, forces (..., 5) N)."""
        counts = np.asarray(counts, dtype=np.float64)
        if counts.shape[-1:] != (N_CHANNELS,):
            raise CalibrationError(
                f"counts must have {N_CHANNELS} channels last, got {counts.shape}"
            )
        flex, fsr = counts[..., :N_FINGERS], counts[..., N_FINGERS:]
        frac = (flex - self.flex_open) / (self.flex_closed - self.flex_open)
        angles = np.clip(frac * self.fist_angle_deg, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        load = np.maximum(conductance(fsr) - self.fsr_x0, 0.0)
        forces = np.clip(self.fsr_a * load**self.fsr_b, FORCE_MIN_N, FORCE_MAX_N)
        return angles, forces

    def counts_for(self, angles: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """The inverse of `apply` (unrounded counts (..., 10)): for simulated gloves and tests."""
        angles = np.asarray(angles, dtype=np.float64)
        forces = np.asarray(forces, dtype=np.float64)
        flex = self.flex_open + angles / self.fist_angle_deg * (self.flex_closed - self.flex_open)
        x = self.fsr_x0 + (np.maximum(forces, 0.0) / self.fsr_a) ** (1.0 / self.fsr_b)
        fsr = ADC_MAX * x / (1.0 + x)
        return np.concatenate([flex, fsr], axis=-1)

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {"schema": SCHEMA, "v": VERSION}
        data.update({name: getattr(self, name).tolist() for name in _FIELDS})
        data.update(glove=self.glove, person=self.person)
        return data

    @classmethod
    def from_dict(cls, data: Any, source: str = "calibration") -> Calibration:
        if not isinstance(data, dict):
            raise CalibrationError(f"{source}: a calibration must be a JSON object")
        if data.get("schema") != SCHEMA:
            raise CalibrationError(f"{source}: schema {data.get('schema')!r} is not {SCHEMA!r}")
        if data.get("v") != VERSION:
            raise CalibrationError(
                f"{source}: version {data.get('v')!r} is not supported (want {VERSION})"
            )
        missing = [name for name in _FIELDS if name not in data]
        if missing:
            raise CalibrationError(f"{source}: missing {', '.join(missing)}")
        values = {}
        for name in _FIELDS:
            value = data[name]
            ok = isinstance(value, list) and len(value) == N_FINGERS
            if not ok or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
            ):
                raise CalibrationError(f"{source}: {name} must be a list of {N_FINGERS} numbers")
            values[name] = np.array(value, dtype=np.float64)
        try:
            return cls(**values, glove=data.get("glove"), person=data.get("person"))
        except CalibrationError as exc:
            raise CalibrationError(f"{source}: {exc}") from None

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        return cls.from_dict(read_json(path), source=str(path))


def read_json(path: str | Path) -> Any:
    """A calibration file's JSON (a glove's or a hand's); CalibrationError names the file, and
    the line of a JSON error."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None


def fit_fsr(counts: Sequence[float], weights_n: Sequence[float], x0: float) -> tuple[float, float]:
    """(a, b) of force = a * (x - x0)^b through known-weight readings, least squares in log-log.

    One weight fixes b = 1. Raises CalibrationError if the sensor did not respond or the fit is
    implausible (b outside 0.3..3: a loose sensor or weights placed off the pad).
    """
    x = conductance(np.asarray(counts, dtype=np.float64)) - x0
    w = np.asarray(weights_n, dtype=np.float64)
    for xi, wi in zip(x, w, strict=True):
        if xi <= 1e-6:
            raise CalibrationError(f"the FSR did not respond to {wi:g} N (reads as unloaded)")
    if len(w) == 1:
        return float(w[0] / x[0]), 1.0
    if np.ptp(np.log(x)) < 1e-3:
        raise CalibrationError("the FSR read the same for every weight")
    b, log_a = np.polyfit(np.log(x), np.log(w), 1)
    if not 0.3 <= b <= 3.0:
        raise CalibrationError(f"implausible FSR curve (exponent {b:.2f}); re-seat the weights")
    return float(math.exp(log_a)), float(b)


def calibrate(
    read_frames: Callable[[], np.ndarray],
    prompt: Callable[[str], str],
    known_weights_n: Sequence[float] = DEFAULT_WEIGHTS_N,
    fist_angle_deg: float = 90.0,
    glove: str | None = None,
    person: str | None = None,
    retries: int = 3,
) -> Calibration:
    """Walk the wearer through open hand, closed fist and known weights on each fingertip.

    `read_frames()` returns the raw counts (n, 10) of a few seconds of holding still;
    `prompt(text)` shows an instruction and waits (answer `q` to abort). A step whose readings
    wobble or make no sense is asked again up to `retries` times, then CalibrationError.
    """
    weights = sorted(float(w) for w in known_weights_n)
    if not weights or weights[0] <= 0:
        raise CalibrationError("known_weights_n must be positive weights in newtons")

    def step(
        text: str, check: Callable[[np.ndarray], str | None], channels: list[int]
    ) -> np.ndarray:
        problem = None
        for _ in range(retries):
            answer = prompt(f"{problem}; try again. {text}" if problem else text)
            if answer.strip().lower() in ("q", "quit", "abort"):
                raise CalibrationError("calibration aborted")
            counts = _checked_counts(read_frames())
            spread = np.percentile(counts, 90, axis=0) - np.percentile(counts, 10, axis=0)
            worst = max(channels, key=lambda c: spread[c])
            median = np.median(counts, axis=0)
            if spread[worst] > MAX_WOBBLE:
                problem = (
                    f"the {_channel_name(worst)} moved by {spread[worst]:.0f} counts; hold still"
                )
            else:
                problem = check(median)
            if problem is None:
                return median
        raise CalibrationError(f"calibration failed: {problem}")

    flex = list(range(N_FINGERS))
    rest = step(
        "Open your hand flat, fingers straight, touching nothing. Press Enter to record.",
        lambda m: None,
        list(range(N_CHANNELS)),
    )
    flex_open = rest[:N_FINGERS]
    fsr_x0 = conductance(rest[N_FINGERS:])

    def fist_ok(m: np.ndarray) -> str | None:
        span = np.abs(m[:N_FINGERS] - flex_open)
        i = int(span.argmin())
        if span[i] < MIN_FLEX_SPAN:
            return f"the {FINGERS[i]} flex sensor barely changed ({span[i]:.0f} counts); check it"
        return None

    fist = step(
        f"Close your hand into a tight fist (counts as {fist_angle_deg:g} deg). Press Enter.",
        fist_ok,
        flex,
    )
    fsr_a, fsr_b = np.ones(N_FINGERS), np.ones(N_FINGERS)
    for i, finger in enumerate(FINGERS):
        channel = N_FINGERS + i
        readings: list[float] = []
        for w in weights:
            previous = readings[-1] if readings else None
            m = step(
                f"Rest the {w:g} N weight ({w / GRAVITY * 1000:.0f} g) on the {finger} fingertip "
                "sensor, hand palm up and still. Press Enter.",
                _load_check(finger, channel, float(fsr_x0[i]), previous, w),
                [channel],
            )
            readings.append(float(m[channel]))
        try:
            fsr_a[i], fsr_b[i] = fit_fsr(readings, weights, float(fsr_x0[i]))
        except CalibrationError as exc:
            raise CalibrationError(f"calibration failed: {finger}: {exc}") from None
    return Calibration(
        flex_open=flex_open,
        flex_closed=fist[:N_FINGERS],
        fist_angle_deg=np.full(N_FINGERS, float(fist_angle_deg)),
        fsr_a=fsr_a,
        fsr_b=fsr_b,
        fsr_x0=fsr_x0,
        glove=glove,
        person=person,
    )


def _load_check(finger: str, channel: int, x0: float, previous: float | None, weight: float):
    """The check of one known-weight step: the FSR responds, and more than to a lighter one."""

    def check(median: np.ndarray) -> str | None:
        if conductance(median[channel]) <= x0 + 1e-3:
            return f"the {finger} FSR did not respond to {weight:g} N"
        if previous is not None and median[channel] <= previous:
            return f"the {finger} FSR read less for {weight:g} N than for the lighter weight"
        return None

    return check


def _checked_counts(counts: Any) -> np.ndarray:
    counts = np.asarray(counts, dtype=np.float64)
    if counts.ndim != 2 or counts.shape[1] != N_CHANNELS or len(counts) < 3:
        raise CalibrationError(
            f"read_frames must return (n >= 3, {N_CHANNELS}) counts, got {counts.shape}"
        )
    if not np.all(np.isfinite(counts)) or counts.min() < 0 or counts.max() > ADC_MAX:
        raise CalibrationError(f"counts must lie in 0..{ADC_MAX}")
    return counts


def _channel_name(channel: int) -> str:
    kind = "flex sensor" if channel < N_FINGERS else "FSR"
    return f"{FINGERS[channel % N_FINGERS]} {kind}"
