"""A serial data glove: an Arduino streaming raw ADC counts, one line per frame.

Line format (ASCII, one frame, 100 Hz at 115200 baud is about 6.5 kB/s):

    F,<ms>,<f0>,<f1>,<f2>,<f3>,<f4>,<r0>,<r1>,<r2>,<r3>,<r4>*<CK>\\r\\n

`ms` is the Arduino's millis() (decimal, 0..2^32-1); f0..f4 the flex sensors and r0..r4 the
FSRs of thumb, index, middle, ring, little, as analogRead() counts 0..1023 (decimal, no sign,
no spaces); CK is the XOR of every byte from `F` up to, not including, `*`, as two hex digits
(NMEA style). `\\r` is optional. Anything else is garbled and dropped: the line cut in half
when the port opens mid-stream, noise, two lines run together, a wrong checksum.

The device clock restarts when the Arduino resets (opening the port toggles DTR) and wraps
after 49 days; frame times are kept increasing across both by continuing from the last frame.
"""

from __future__ import annotations

import errno
import logging
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace

import numpy as np
import serial

try:  # pyserial's POSIX port flushes with termios, whose error is not an OSError
    from termios import error as _TermiosError
except ImportError:  # Windows
    _TermiosError = OSError

from services.glove.calibration import ADC_MAX, Calibration
from services.glove.recording import (
    Extraction,
    NoHold,
    RecordingError,
    StableWindowConfig,
    explain_no_window,
    find_hold,
    stable_antigen,
)
from shared.ranges import N_FINGERS

log = logging.getLogger(__name__)

DEFAULT_BAUD = 115200
MAX_LINE = 128  # a valid line is at most 66 bytes; longer without a newline is noise
_LINE = re.compile(rb"F,(\d{1,10})((?:,\d{1,4}){10})(?:\*([0-9A-Fa-f]{2}))?")
# What a port that went away raises: reading it, or flushing it (tcflush on a vanished pty or
# USB device raises termios.error EIO)
PORT_GONE = (serial.SerialException, OSError, _TermiosError)


_ERRNO = re.compile(r"\[Errno (\d+)\] ([^:]+)")
_HINTS = {  # what a user can do about the usual causes
    errno.ENOENT: "no such port; is the {device} plugged in?",
    errno.ENODEV: "no such device; is the {device} plugged in?",
    errno.ENXIO: "no such device; is the {device} plugged in?",
    errno.EACCES: "permission denied; on Linux, add yourself to the dialout group",
    errno.EBUSY: "the port is in use by another program",
    errno.EAGAIN: "the port is in use by another program",
    errno.EIO: "input/output error: the device went away",
}


def port_trouble(exc: BaseException, device: str = "glove") -> str:
    """One short reason for a port error. pyserial nests the OS error in its own message and
    repeats the port's path twice; termios.error is a bare (errno, text) pair."""
    code, text = getattr(exc, "errno", None), str(exc)
    if isinstance(exc, _TermiosError) and len(exc.args) == 2:
        code, text = exc.args
    found = _ERRNO.findall(text)
    if found:  # the innermost OS error
        code, text = int(found[-1][0]), found[-1][1].strip()
    if "returned no data" in text:  # pyserial's read of a port whose device is gone
        return "the device went away"
    hint = _HINTS.get(code) if isinstance(code, int) else None
    return hint.format(device=device) if hint else str(text)


class GloveTimeout(TimeoutError):
    """No valid frame for longer than the caller allowed (glove off, cable out, wrong port)."""


def checksum(body: bytes) -> int:
    """XOR of the bytes of a line before its `*`."""
    ck = 0
    for b in body:
        ck ^= b
    return ck


def format_line(ms: int, counts: Iterable[int]) -> bytes:
    """The line the glove firmware sends for one frame (what the docs' sketch prints)."""
    body = f"F,{int(ms)}," + ",".join(str(int(c)) for c in counts)
    return f"{body}*{checksum(body.encode()):02X}\r\n".encode()


def parse_line(line: bytes, require_checksum: bool = True) -> tuple[int, np.ndarray] | None:
    """(ms, counts (10,)) of one line without its newline, or None if it is not a valid frame."""
    match = _LINE.fullmatch(line.rstrip(b"\r"))
    if match is None:
        return None
    ms_text, values, ck = match.groups()
    if ck is None:
        if require_checksum:
            return None
    elif int(ck, 16) != checksum(line[: line.index(b"*")]):
        return None
    counts = np.array([int(v) for v in values[1:].split(b",")], dtype=np.int64)
    ms = int(ms_text)
    if counts.max() > ADC_MAX or ms >= 2**32:
        return None
    return ms, counts


@dataclass(frozen=True, eq=False)
class GloveFrame:
    """One calibrated frame: time in s, angles (5,) deg, forces (5,) N, and its raw counts."""

    t: float
    angles: np.ndarray
    forces: np.ndarray
    counts: np.ndarray
    ms: int

    def row(self) -> np.ndarray:
        """The frame as a recording row (11,): t, angles, forces."""
        return np.concatenate([[self.t], self.angles, self.forces])


@dataclass
class GloveStats:
    """What the reader has seen: frames passed on and lines dropped, by reason."""

    frames: int = 0
    partial: int = 0  # the cut first line after (re)opening, or a line cut by a disconnect
    garbled: int = 0  # any other invalid line
    opens: int = 0
    disconnects: int = 0


class SerialGlove:
    """Reads calibrated frames from a glove on `port` (a device path or a pyserial URL).

    A disconnect (SerialException, the device vanishing, even while its buffer is flushed)
    closes the port and retries opening it every `reconnect_s` until it is back; every valid
    line received is passed on, no invalid one is. `connected` is set while the port is open.
    """

    def __init__(
        self,
        port: str,
        baud: int = DEFAULT_BAUD,
        calibration: Calibration | None = None,
        reconnect_s: float = 0.5,
        read_timeout_s: float = 0.05,
        require_checksum: bool = True,
        open_port: Callable[[], serial.SerialBase] | None = None,
    ):
        self.port = port
        self.baud = baud
        self.calibration = calibration or Calibration.nominal()
        self.reconnect_s = reconnect_s
        self.read_timeout_s = read_timeout_s
        self.require_checksum = require_checksum
        self._open_port = open_port or self._default_open
        self.stats = GloveStats()
        self.connected = threading.Event()
        self._discard = threading.Event()
        self._offset_s = 0.0
        self._last_t: float | None = None
        self._period_s = 0.01

    def _default_open(self) -> serial.SerialBase:
        return serial.serial_for_url(self.port, baudrate=self.baud, timeout=self.read_timeout_s)

    def discard_pending(self) -> None:
        """Drop what is buffered but not yet read (stale frames while a prompt waited)."""
        self._discard.set()

    def __iter__(self) -> Iterator[GloveFrame]:
        return self.frames()

    def run(self, callback: Callable[[GloveFrame], None], stop: threading.Event) -> None:
        """Callback form: call `callback(frame)` for every frame until `stop` is set."""
        for frame in self.frames(stop):
            callback(frame)

    def frames(
        self, stop: threading.Event | None = None, idle_timeout_s: float | None = None
    ) -> Iterator[GloveFrame]:
        """Yield frames until `stop` is set; GloveTimeout after `idle_timeout_s` without one."""
        stop = stop or threading.Event()
        port = None
        buf = bytearray()
        first = discarding = False
        last_frame = time.monotonic()
        try:
            while not stop.is_set():
                if idle_timeout_s is not None and time.monotonic() - last_frame > idle_timeout_s:
                    raise GloveTimeout(f"{self.port}: no valid frame for {idle_timeout_s:g} s")
                if port is None:
                    port = self._connect(stop, last_frame, idle_timeout_s)
                    if port is None:
                        return
                    buf.clear()
                    first, discarding = True, False
                    continue
                try:
                    if self._discard.is_set():
                        self._discard.clear()
                        port.reset_input_buffer()
                        buf.clear()
                        first, discarding = True, False
                    chunk = port.read(max(1, port.in_waiting))
                except PORT_GONE as exc:
                    log.warning(
                        "%s: disconnected (%s); reopening every %g s",
                        self.port,
                        port_trouble(exc),
                        self.reconnect_s,
                    )
                    self._close(port)
                    port = None
                    self.stats.disconnects += 1
                    if buf and not discarding:
                        self.stats.partial += 1
                    continue
                buf += chunk
                while not self._discard.is_set() and (end := buf.find(b"\n")) >= 0:
                    line = bytes(buf[:end])
                    del buf[: end + 1]
                    if discarding:
                        discarding = False
                        continue
                    frame = self._frame(line)
                    if frame is None:
                        if first:
                            self.stats.partial += 1
                        else:
                            self.stats.garbled += 1
                    first = False
                    if frame is not None:
                        self.stats.frames += 1
                        yield frame
                        last_frame = time.monotonic()  # time the caller held us is not idle
                if len(buf) > MAX_LINE:
                    self.stats.garbled += 1
                    buf.clear()
                    discarding = True
        finally:
            if port is not None:
                self._close(port)

    def _connect(self, stop: threading.Event, last_frame: float, idle_timeout_s: float | None):
        """Open the port, retrying every reconnect_s until it opens (None: stop was set)."""
        warned = False
        while True:
            try:
                port = self._open_port()
            except (*PORT_GONE, ValueError) as exc:
                if not warned:
                    log.warning(
                        "%s: cannot open (%s); retrying every %g s",
                        self.port,
                        port_trouble(exc),
                        self.reconnect_s,
                    )
                    warned = True
                idle = time.monotonic() - last_frame
                if idle_timeout_s is not None and idle > idle_timeout_s:
                    raise GloveTimeout(f"{self.port}: cannot open: {port_trouble(exc)}") from None
                if stop.wait(self.reconnect_s):
                    return None
                continue
            self.stats.opens += 1
            self.connected.set()
            log.info("%s: open", self.port)
            return port

    def _close(self, port) -> None:
        self.connected.clear()
        try:
            port.close()
        except PORT_GONE:
            pass

    def _frame(self, line: bytes) -> GloveFrame | None:
        parsed = parse_line(line, self.require_checksum)
        if parsed is None:
            return None
        ms, counts = parsed
        angles, forces = self.calibration.apply(counts.astype(np.float64))
        return GloveFrame(self._time(ms), angles, forces, counts, ms)

    def _time(self, ms: int) -> float:
        """Device time in s, kept increasing across Arduino resets and millis() wrap-around."""
        t = ms / 1000.0 + self._offset_s
        if self._last_t is not None:
            step = t - self._last_t
            if step <= 0:
                self._offset_s += self._last_t + self._period_s - t
                t = self._last_t + self._period_s
            elif step < 1.0:
                self._period_s = step
        self._last_t = t
        return t


class _Takes:
    """Splits a live stream into takes, so that one that gave no antigen can be told: a take
    starts when some finger closes leave_deg past the rest posture (the median of the scanned
    frames' first rest_s; closing only, so that a hand opening after a hold the capture began
    in is no take), and ends once the flex has been back for `settle_s`, or after `max_s`."""

    def __init__(self, config: StableWindowConfig, max_s: float):
        self.config = config
        self.rest_win = config.rest_s or config.window_s
        self.settle_s = max(1.0, self.rest_win)
        self.max_s = max_s
        self.frames: list[np.ndarray] | None = None  # the take so far, from the scan's start
        self.first = 0  # stream index of frames[0]
        self.ref: np.ndarray | None = None
        self.start_s = 0.0  # when the hand left the rest posture
        self.back_since: float | None = None

    def add(self, row: np.ndarray) -> None:
        if self.frames is not None:
            self.frames.append(row)

    def check(self, arr: np.ndarray, first: int) -> np.ndarray | None:
        """At a scan of `arr` (stream index `first` onwards): the frames of a take that has
        just ended, or None."""
        now = arr[-1, 0]
        k = self.config.spike_kernel
        flex = np.median(arr[-k:, 1 : 1 + N_FINGERS], axis=0)
        if self.frames is None:
            rest = arr[arr[:, 0] <= arr[0, 0] + self.rest_win, 1 : 1 + N_FINGERS]
            ref = np.median(rest, axis=0)
            if (flex - ref).max() > self.config.leave_deg:
                self.frames, self.first, self.ref, self.back_since = list(arr), first, ref, None
                self.start_s = now
            return None
        if np.abs(flex - self.ref).max() > self.config.leave_deg:
            self.back_since = None
        elif self.back_since is None:
            self.back_since = now
        ended = self.back_since is not None and now - self.back_since >= self.settle_s
        if not ended and now - self.frames[0][0] < self.max_s:
            return None
        take, self.frames = np.array(self.frames), None
        return take


def capture_antigen(
    frames: Iterable[GloveFrame],
    config: StableWindowConfig | None = None,
    source: str = "glove",
    timeout_s: float | None = None,
    object: str | None = None,
    person: str | None = None,
    glove: str | None = None,
    check_s: float = 0.05,
    on_refused: Callable[[str], None] | None = None,
    max_take_s: float = 30.0,
) -> Extraction:
    """Collect live frames until the readings stay stable during the grasp (the chapter's
    protocol), and return that window's antigen: the first stretch that meets the recording
    module's rule (`stable_antigen`) for min_duration_s.

    The last few seconds are scanned every `check_s` of glove time, enough for any stretch to
    be seen when it first reaches min_duration_s; window indices count from the capture's
    first frame. With `on_refused`, each take (hand off its rest posture and back, `_Takes`)
    that gave no antigen is read whole as a file would be: its hold is returned if the scan
    missed it (a reach slower than the scanned seconds), else on_refused(why) is called and
    the capture goes on.
    `timeout_s` is in glove time; RecordingError if it passes or the frames end first.
    """
    config = config or StableWindowConfig()
    span_s = 2 * (config.min_duration_s + config.window_s) + 1.0
    rows: deque[np.ndarray] = deque()
    takes = _Takes(config, max_take_s) if on_refused is not None else None
    dropped = 0
    t0 = checked = None
    for frame in frames:
        row = frame.row()
        t0 = row[0] if t0 is None else t0
        rows.append(row)
        if takes is not None:
            takes.add(row)
        while row[0] - rows[0][0] > span_s:
            rows.popleft()
            dropped += 1
        if checked is not None and row[0] - checked < check_s:
            continue
        checked = row[0]
        arr = np.array(rows)
        found = stable_antigen(arr, config)
        if found is not None:
            window, antigen = found
            return Extraction(
                antigen=antigen,
                window=replace(
                    window,
                    start_index=window.start_index + dropped,
                    end_index=window.end_index + dropped,
                ),
                frames=dropped + len(rows),
                source=source,
                object=object,
                person=person,
                glove=glove,
            )
        take = takes.check(arr, dropped) if takes is not None else None
        if take is not None:
            try:
                hold = find_hold(take, config)
            except NoHold as exc:
                off = (takes.back_since or take[-1, 0]) - takes.start_s
                on_refused(f"a take ({off:.1f} s off the rest posture) gave no antigen: {exc}")
            else:
                first = takes.first
                return Extraction(
                    antigen=hold.antigen,
                    window=replace(
                        hold.window,
                        start_index=hold.window.start_index + first,
                        end_index=hold.window.end_index + first,
                    ),
                    frames=dropped + len(rows),
                    source=source,
                    object=object,
                    person=person,
                    glove=glove,
                )
            while len(rows) > 1 and rows[-1][0] - rows[0][0] > takes.settle_s:
                rows.popleft()  # the next take's rest is what came after this one
                dropped += 1
        if timeout_s is not None and row[0] - t0 > timeout_s:
            raise RecordingError(
                source, f"no stable window within {timeout_s:g} s: {explain_no_window(arr, config)}"
            )
    why = explain_no_window(np.array(rows), config) if rows else "no frames"
    raise RecordingError(source, f"the glove stream ended before a stable window: {why}")
