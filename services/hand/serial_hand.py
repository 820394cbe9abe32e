"""A real hand on a serial link: an Arduino that drives five finger servos (an InMoov hand)
and reads back their positions and the fingertip FSRs. No bus import: the bridge service
(services/hand/bridge.py) puts it on the hand's keys.

Lines (ASCII, framed as the serial glove's: an NMEA-style XOR checksum, `\\r` optional):

    host -> hand:  C,<seq>,<s0>,<s1>,<s2>,<s3>,<s4>*<CK>\\n
    hand -> host:  H,<ms>,<seq>,<p0>,<p1>,<p2>,<p3>,<p4>,<r0>,<r1>,<r2>,<r3>,<r4>*<CK>\\r\\n

s0..s4 are servo angles in whole degrees (0..180) for thumb, index, middle, ring, little;
`seq` numbers the command (1..2^31-1, 0 before the first). The hand streams H lines (50 Hz
in the sketch, docs/hand.md): `ms` its millis(), `seq` the last command it applied, p0..p4
the servos' position feedback and r0..r4 the FSRs, as analogRead() counts 0..1023. A servo
without a feedback wire is reported by the sketch at its commanded angle mapped to counts,
so its flex reads the command and only its FSR tells it met the object.

Counts become degrees and newtons with the glove's calibration (services/glove/calibration.py:
a feedback pot reads linearly in its angle, an FSR in a divider as the glove's); flex degrees
become servo degrees by a line per finger (`servo_open` at 0 deg of flex, `servo_closed` at
90), which may run backwards, as an InMoov servo mounted the other way round does.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import serial

from services.glove.calibration import (
    ADC_MAX,
    MIN_FLEX_SPAN,
    Calibration,
    CalibrationError,
    conductance,
    read_json,
)
from services.glove.serial_glove import MAX_LINE, PORT_GONE, checksum, port_trouble
from shared.ranges import ANGLE_MAX_DEG, ANGLE_MIN_DEG, FINGERS, N_FINGERS

log = logging.getLogger(__name__)

SCHEMA = "coda.hand.calibration"
VERSION = 1
DEFAULT_BAUD = 115200
SERVO_MAX_DEG = 180
MAX_SEQ = 2**31 - 1
EMPTY_HAND_N = 0.3  # what an FSR may read closed on nothing (calibrate_hand)
_STATE = re.compile(rb"H,(\d{1,10}),(\d{1,10})((?:,\d{1,4}){10})\*([0-9A-Fa-f]{2})")


def format_command(seq: int, servo_deg: np.ndarray) -> bytes:
    """The line the host sends: servo angles rounded to whole degrees, clipped to 0..180."""
    angles = np.clip(np.rint(np.asarray(servo_deg, float)), 0, SERVO_MAX_DEG).astype(int)
    body = f"C,{int(seq)}," + ",".join(str(a) for a in angles)
    return f"{body}*{checksum(body.encode()):02X}\n".encode()


def parse_command(line: bytes) -> tuple[int, np.ndarray] | None:
    """(seq, servo degrees (5,)) of a command line, or None: what the sketch accepts."""
    m = re.fullmatch(rb"C,(\d{1,10})((?:,\d{1,3}){5})\*([0-9A-Fa-f]{2})", line.rstrip(b"\r"))
    if m is None or int(m.group(3), 16) != checksum(line[: line.index(b"*")]):
        return None
    angles = np.array([int(v) for v in m.group(2)[1:].split(b",")])
    if angles.max() > SERVO_MAX_DEG or int(m.group(1)) > MAX_SEQ:
        return None
    return int(m.group(1)), angles


def format_state(ms: int, seq: int, counts) -> bytes:
    """The line the sketch sends (tests and docs): position counts, then FSR counts."""
    body = f"H,{int(ms)},{int(seq)}," + ",".join(str(int(c)) for c in counts)
    return f"{body}*{checksum(body.encode()):02X}\r\n".encode()


def parse_state(line: bytes) -> tuple[int, int, np.ndarray] | None:
    """(ms, seq, counts (10,)) of one state line without its newline, or None if garbled."""
    m = _STATE.fullmatch(line.rstrip(b"\r"))
    if m is None or int(m.group(4), 16) != checksum(line[: line.index(b"*")]):
        return None
    counts = np.array([int(v) for v in m.group(3)[1:].split(b",")], dtype=np.int64)
    ms, seq = int(m.group(1)), int(m.group(2))
    if counts.max() > ADC_MAX or ms >= 2**32 or seq > MAX_SEQ:
        return None
    return ms, seq, counts


@dataclass(frozen=True, eq=False)
class HandCalibration:
    """Servo degrees at 0 and 90 deg of flex per finger, and the sensors' calibration."""

    servo_open: np.ndarray = field(default_factory=lambda: np.zeros(N_FINGERS))
    servo_closed: np.ndarray = field(default_factory=lambda: np.full(N_FINGERS, 180.0))
    sensors: Calibration | None = None  # None: nominal_sensors of this servo line

    def __post_init__(self):
        for name in ("servo_open", "servo_closed"):
            value = np.broadcast_to(np.asarray(getattr(self, name), float), (N_FINGERS,)).copy()
            if not np.all(np.isfinite(value)) or value.min() < 0 or value.max() > SERVO_MAX_DEG:
                raise CalibrationError(f"hand calibration {name}: 5 servo angles in 0..180")
            object.__setattr__(self, name, value)
        same = np.abs(self.servo_closed - self.servo_open) < 1.0
        if same.any():
            finger = FINGERS[int(np.argmax(same))]
            raise CalibrationError(f"hand calibration: {finger} servo_open equals servo_closed")
        if self.sensors is None:
            object.__setattr__(self, "sensors", nominal_sensors(self.servo_open, self.servo_closed))

    def servo_deg(self, flex_deg: np.ndarray) -> np.ndarray:
        frac = np.clip(np.asarray(flex_deg, float), ANGLE_MIN_DEG, ANGLE_MAX_DEG) / ANGLE_MAX_DEG
        return self.servo_open + frac * (self.servo_closed - self.servo_open)

    def flex_deg(self, servo_deg: np.ndarray) -> np.ndarray:
        frac = (np.asarray(servo_deg, float) - self.servo_open) / (
            self.servo_closed - self.servo_open
        )
        return np.clip(frac * ANGLE_MAX_DEG, ANGLE_MIN_DEG, ANGLE_MAX_DEG)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "v": VERSION,
            "servo_open": self.servo_open.tolist(),
            "servo_closed": self.servo_closed.tolist(),
            "sensors": self.sensors.to_dict(),
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> HandCalibration:
        """A calibration file; CalibrationError names the file and the key at fault."""
        data = read_json(path)
        if not isinstance(data, dict) or data.get("schema") != SCHEMA:
            raise CalibrationError(f"{path}: not a hand calibration (schema {SCHEMA!r})")
        if data.get("v") != VERSION:
            raise CalibrationError(f"{path}: version {data.get('v')!r} (want {VERSION})")
        unknown = sorted(set(data) - {"schema", "v", "servo_open", "servo_closed", "sensors"})
        if unknown:
            raise CalibrationError(f"{path}: unknown key(s) {', '.join(unknown)} (keys: "
                                   "servo_open, servo_closed, sensors)")
        angles = {}
        for key in ("servo_open", "servo_closed"):
            value = data.get(key)
            if not (isinstance(value, list) and len(value) == N_FINGERS and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
            )):
                raise CalibrationError(
                    f"{path}: {key} must be a list of {N_FINGERS} servo angles (0..180), "
                    f"thumb to little, got {value!r}"[:300]
                )
            angles[key] = value
        sensors = None
        if "sensors" in data:  # its errors name the file and "sensors" already
            sensors = Calibration.from_dict(data["sensors"], source=f"{path}: sensors")
        try:
            return cls(**angles, sensors=sensors)
        except CalibrationError as exc:
            raise CalibrationError(f"{path}: {exc}") from None


def nominal_sensors(servo_open, servo_closed) -> Calibration:
    """What the sketch reports without a feedback wire, its commanded servo angle on
    0..1023 counts (0..180 deg), read through the servo line (so a servo mounted the other
    way round reads the right way), and FSRs as the glove's nominal ones."""
    nominal = Calibration.nominal()
    counts = float(ADC_MAX) / SERVO_MAX_DEG
    return Calibration(
        flex_open=np.asarray(servo_open, float) * counts,
        flex_closed=np.asarray(servo_closed, float) * counts,
        fist_angle_deg=np.full(N_FINGERS, ANGLE_MAX_DEG),
        fsr_a=nominal.fsr_a,
        fsr_b=nominal.fsr_b,
        fsr_x0=nominal.fsr_x0,
    )


def control_step(
    command: np.ndarray,
    target: np.ndarray,
    limits: np.ndarray,
    fsr_n: np.ndarray,
    step_deg: float,
) -> np.ndarray:
    """One control tick in flex degrees: each finger moves toward its target by at most
    step_deg, but a finger pressing at its force limit closes no further, and one pressing
    past 1.25 x its limit opens by half a step. A real servo has no force limit of its own;
    the fingertip FSR stands in for the compliant servo the simulator models (NaN: none)."""
    command, target = np.asarray(command, float), np.asarray(target, float)
    limits = np.asarray(limits, float)
    move = np.clip(target - command, -step_deg, step_deg)
    pressing = np.where(np.isnan(limits), False, fsr_n >= limits)
    move = np.where(pressing & (move > 0), 0.0, move)
    over = np.where(np.isnan(limits), False, fsr_n > 1.25 * limits)
    move = np.where(over, -step_deg / 2, move)
    return np.clip(command + move, ANGLE_MIN_DEG, ANGLE_MAX_DEG)


def held_by_contact(fsr_n: np.ndarray, contact_n: float) -> bool:
    """The grasp held through a hold without an arm to lift it: in every reading the thumb
    and at least one finger pressed at least contact_n (opposition kept, nothing slid out)."""
    fsr = np.asarray(fsr_n, float).reshape(-1, N_FINGERS)
    if not len(fsr):
        return False
    thumb = fsr[:, 0] >= contact_n
    finger = (fsr[:, 1:] >= contact_n).any(axis=1)
    return bool((thumb & finger).all())


@dataclass
class HandReading:
    t: float  # host wall clock when the line arrived (time.time), for the bus
    mono: float  # the same instant on the monotonic clock, for waiting
    ms: int
    seq: int
    flex_deg: np.ndarray
    fsr_n: np.ndarray
    counts: np.ndarray  # as the hand sent them: position counts, then FSR counts


class SerialHand:
    """The port, its reader thread and the latest reading. A port that goes away (or takes
    no more bytes for `write_timeout_s`) is closed and reopened every reconnect_s; until a
    reading arrives again, `fresh` gives nothing and `wait` times out, so the bridge can say
    the hand stopped answering. The last command is sent again every `keepalive_s` without a
    new one, so the sketch's watchdog (docs/hand.md) opens the hand only when the host is
    gone, and a hand that reset takes the command up again."""

    def __init__(
        self,
        port: str,
        baud: int = DEFAULT_BAUD,
        calibration: HandCalibration | None = None,
        reconnect_s: float = 0.5,
        write_timeout_s: float = 0.2,
        keepalive_s: float = 0.5,
    ):
        self.port, self.baud, self.reconnect_s = port, baud, reconnect_s
        self.write_timeout_s, self.keepalive_s = write_timeout_s, keepalive_s
        self.calibration = calibration or HandCalibration()
        self.latest: HandReading | None = None
        self.garbled = 0
        self.trouble: str | None = None  # why the port is closed, while it is
        self._serial: serial.SerialBase | None = None
        self._last_line: bytes | None = None
        self._last_sent = 0.0
        self._new = threading.Condition()
        self._write = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read_loop, name="serial-hand", daemon=True)

    def start(self) -> SerialHand:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._drop(self._serial)

    def send(self, seq: int, flex_deg: np.ndarray) -> bool:
        """Command the servos to these flex angles; False while the port is closed or the
        write failed (`trouble` says why)."""
        line = format_command(seq, self.calibration.servo_deg(flex_deg))
        with self._write:
            self._last_line = line
            return self._put(line)

    def _put(self, line: bytes) -> bool:
        port = self._serial
        if port is None:
            return False
        try:
            port.write(line)
            self._last_sent = time.monotonic()
            return True
        except PORT_GONE as exc:  # SerialTimeoutException too: a device that stopped reading
            self.trouble = port_trouble(exc, "hand")
            log.warning("%s: write failed (%s); reopening", self.port, self.trouble)
            self._serial = None  # the reader closes it and opens the port again
            return False

    def fresh(self, max_age_s: float) -> HandReading | None:
        """The latest reading if it is at most max_age_s old."""
        r = self.latest
        return r if r is not None and time.monotonic() - r.mono <= max_age_s else None

    def wait(self, after: float, timeout: float) -> HandReading | None:
        """The first reading that arrived after monotonic time `after`, or None within
        timeout."""
        deadline = time.monotonic() + timeout
        with self._new:
            while self.latest is None or self.latest.mono <= after:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._new.wait(left)
            return self.latest

    def _drop(self, port) -> None:
        """Close `port`, which is then no longer the open one."""
        with self._write:
            if self._serial is port:
                self._serial = None
        if port is not None:
            try:
                port.close()
            except PORT_GONE:
                pass

    def _open(self):
        try:
            return serial.serial_for_url(
                self.port, baudrate=self.baud, timeout=0.05,
                write_timeout=self.write_timeout_s, exclusive=True,
            )
        except TypeError:  # a URL handler (socket://, loop://) without `exclusive`
            return serial.serial_for_url(
                self.port, baudrate=self.baud, timeout=0.05, write_timeout=self.write_timeout_s
            )

    def _read_loop(self) -> None:
        buf = bytearray()
        warned, port, dropping = None, None, False
        while not self._stop.is_set():
            if port is None or self._serial is not port:
                if port is not None:  # a write found it gone: close it, wait, open again
                    self._drop(port)
                    port = None
                    self._stop.wait(self.reconnect_s)
                    continue
                try:
                    port = self._open()
                except (*PORT_GONE, ValueError) as exc:
                    port = None
                    trouble = port_trouble(exc, "hand")
                    if trouble != warned:
                        log.warning("%s: cannot open (%s); retrying every %g s",
                                    self.port, trouble, self.reconnect_s)
                        warned = trouble
                    self.trouble = trouble
                    self._stop.wait(self.reconnect_s)
                    continue
                with self._write:
                    self._serial = port
                    if self._last_line is not None:  # a reopened port: the command again
                        self._put(self._last_line)
                self.trouble, warned, dropping = None, None, True
                buf.clear()
                log.info("%s: open", self.port)
            try:
                chunk = port.read(max(1, port.in_waiting))
            except PORT_GONE as exc:
                self.trouble = port_trouble(exc, "hand")
                log.warning("%s: disconnected (%s); reopening every %g s",
                            self.port, self.trouble, self.reconnect_s)
                self._drop(port)
                port = None
                continue
            buf += chunk
            while (end := buf.find(b"\n")) >= 0:
                line = bytes(buf[:end])
                del buf[: end + 1]
                if dropping:  # the rest of a line cut when the port opened, or noise
                    dropping = False
                    continue
                try:
                    self._line(line)
                except Exception:  # never let one line stop the reader
                    log.exception("%s: a line the reader could not take: %r", self.port, line)
            if len(buf) > MAX_LINE:
                self.garbled += 1
                buf.clear()
                dropping = True
            with self._write:
                if (self._last_line is not None
                        and time.monotonic() - self._last_sent > self.keepalive_s):
                    self._put(self._last_line)
        self._drop(port)

    def _line(self, line: bytes) -> None:
        parsed = parse_state(line)
        if parsed is None:
            self.garbled += line.strip() != b""
            return
        ms, seq, counts = parsed
        flex, fsr = self.calibration.sensors.apply(counts.astype(np.float64))
        with self._new:
            self.latest = HandReading(time.time(), time.monotonic(), ms, seq, flex, fsr, counts)
            self._new.notify_all()


def calibrate_hand(
    hand: SerialHand,
    servo_open: np.ndarray,
    servo_closed: np.ndarray,
    settle_s: float = 1.5,
    seconds: float = 0.5,
    timeout_s: float = 5.0,
) -> HandCalibration:
    """Measure the sensors' calibration of an empty hand: its position counts with every
    finger at servo_open (0 deg of flex) and at servo_closed (90 deg), and each FSR's unloaded
    reading (x0) with the hand open. The FSRs' gain stays the glove's nominal one (force = x
    above x0): a weight on a fingertip of a hand is not as easy to place as on a glove's, and
    the grasp's force limits are the demonstration's own readings of the same kind of FSR.
    The hand is left open. CalibrationError names a finger whose feedback did not move."""
    guess = HandCalibration(servo_open, servo_closed)
    hand.calibration = guess

    def hold_at(flex: float, seq: int) -> np.ndarray:
        if not hand.send(seq, np.full(N_FINGERS, flex)):
            raise CalibrationError(f"{hand.port}: cannot send ({hand.trouble or 'not open'})")
        time.sleep(settle_s)
        t0, rows = time.monotonic(), []
        while time.monotonic() - t0 < seconds or not rows:
            r = hand.wait(rows[-1][0] if rows else t0, timeout_s)
            if r is None:
                raise CalibrationError(
                    f"{hand.port}: no reading for {timeout_s:g} s ({hand.trouble or 'no data'})"
                )
            rows.append((r.mono, r.counts))
        return np.median(np.array([c for _, c in rows], float), axis=0)

    if hand.wait(0.0, timeout_s) is None:
        raise CalibrationError(f"{hand.port}: no reading for {timeout_s:g} s "
                               f"({hand.trouble or 'is the sketch running?'})")
    opened = hold_at(ANGLE_MIN_DEG, 1)
    closed = hold_at(ANGLE_MAX_DEG, 2)
    hand.send(3, np.zeros(N_FINGERS))
    span = np.abs(closed[:N_FINGERS] - opened[:N_FINGERS])
    if span.min() < MIN_FLEX_SPAN:
        finger = FINGERS[int(span.argmin())]
        raise CalibrationError(
            f"{finger}: its position feedback moved {span.min():.0f} counts between open and "
            f"closed (at least {MIN_FLEX_SPAN}): is the servo's wiper wired, or did the "
            "finger not move?"
        )
    x0 = conductance(opened[N_FINGERS:])
    pressed = conductance(closed[N_FINGERS:]) - x0  # newtons, with the nominal FSR gain
    if pressed.max() > EMPTY_HAND_N:
        finger = FINGERS[int(pressed.argmax())]
        raise CalibrationError(
            f"{finger}: its FSR read {pressed.max():.2f} N more closed than open (at most "
            f"{EMPTY_HAND_N:g}): is something in the hand? Calibrate it empty"
        )
    nominal = Calibration.nominal()
    sensors = Calibration(
        flex_open=opened[:N_FINGERS],
        flex_closed=closed[:N_FINGERS],
        fist_angle_deg=np.full(N_FINGERS, ANGLE_MAX_DEG),
        fsr_a=nominal.fsr_a,
        fsr_b=nominal.fsr_b,
        fsr_x0=x0,
    )
    return HandCalibration(guess.servo_open, guess.servo_closed, sensors)
