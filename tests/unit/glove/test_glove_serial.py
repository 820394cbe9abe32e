"""The serial glove end to end through pseudo-terminals standing in for the Arduino."""

from __future__ import annotations

import errno
import os
import termios
import threading
import time
import tty

import numpy as np
import pytest
import serial

from services.glove.calibration import Calibration
from services.glove.recording import RecordingError, StableWindowConfig
from services.glove.serial_glove import (
    port_trouble,
    GloveFrame,
    GloveTimeout,
    SerialGlove,
    capture_antigen,
    checksum,
    format_line,
    parse_line,
)
from services.glove.teacher import Person, demonstrate

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")


def wait_for(condition, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def test_line_format_and_strict_parsing():
    line = format_line(1234, [0, 1, 22, 333, 1023, 5, 6, 7, 8, 9])
    assert line.endswith(b"\r\n")
    body = line[: line.index(b"*")]
    assert body == b"F,1234,0,1,22,333,1023,5,6,7,8,9"
    assert line.rstrip()[-2:] == f"{checksum(body):02X}".encode()
    ms, counts = parse_line(line.rstrip(b"\n"))
    assert ms == 1234 and counts.tolist() == [0, 1, 22, 333, 1023, 5, 6, 7, 8, 9]
    good = line.rstrip(b"\r\n")
    assert parse_line(good.lower()) is None  # 'f,' is not a frame
    for bad in (
        good[:-1] + (b"0" if good[-1:] != b"0" else b"1"),  # checksum
        good[5:],  # the cut first line
        b"F,1234,1,2,3,4,5,6,7,8,9*00",  # nine values
        b"F,1234,1,2,3,4,5,6,7,8,9,1024"
        + b"*"
        + f"{checksum(b'F,1234,1,2,3,4,5,6,7,8,9,1024'):02X}".encode(),
        b"F,1234,1,2,3,4,5,6,7,8,9,-1*00",
        b"F,1234,1,2,3,4,5, 6,7,8,9,10*00",
        good + good,  # two lines run together
        b"",
        b"\xff\xfe\x00junk",
    ):
        assert parse_line(bad) is None, bad
    no_ck = b"F,1,1,2,3,4,5,6,7,8,9,10"
    assert parse_line(no_ck) is None and parse_line(no_ck, require_checksum=False)[0] == 1


class FakeArduino:
    """Writes to the master side of a pty; `link` (a symlink) is the port the reader opens."""

    def __init__(self, link):
        self.link = link
        self.master = None
        self.sent: list[int] = []  # ms of every valid frame written
        self.garbled = 0
        self.plug()

    def plug(self):
        master, slave = os.openpty()
        tty.setraw(slave)  # the reader sets raw mode too; no echo before it opens
        self.master, self.slave = master, slave
        tmp = self.link + ".new"
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link)

    def unplug(self):
        os.close(self.master)
        os.close(self.slave)

    def frame(self, ms, counts):
        os.write(self.master, format_line(ms, counts))
        self.sent.append(ms)

    def junk(self, data: bytes):
        os.write(self.master, data)
        self.garbled += 1


def counts_for(i):
    return [(100 + 7 * i + 13 * c) % 1024 for c in range(10)]


def test_pty_half_line_garbage_disconnect_reconnect(tmp_path):
    link = str(tmp_path / "ttyGLOVE")
    arduino = FakeArduino(link)
    glove = SerialGlove(link, 115200, Calibration.nominal(), reconnect_s=0.02)
    stop = threading.Event()
    got_live: list[GloveFrame] = []
    reader = threading.Thread(
        target=lambda: [got_live.append(f) for f in glove.frames(stop)], daemon=True
    )
    reader.start()
    try:
        assert wait_for(glove.connected.is_set)
        ms = 0

        def burst(n):
            nonlocal ms
            for _ in range(n):
                ms += 10
                arduino.frame(ms, counts_for(ms))

        os.write(arduino.master, format_line(5, counts_for(5))[9:])  # the half line at start
        burst(20)
        arduino.junk(b"F,999001,1,2,3,4,5,6,7,8,9,10*00\r\n")  # wrong checksum
        burst(5)
        arduino.junk(b"\xff\x00\xfe noise\n")
        arduino.junk(format_line(999002, counts_for(1))[:20] + b"\n")  # cut short
        burst(5)
        arduino.junk(b"x" * 300 + b"\n")  # runaway line
        arduino.junk(b"F,999003,1,2,3,4,5,6,7,8,9,10\r\n")  # no checksum
        burst(10)
        assert wait_for(lambda: len(got_live) == len(arduino.sent))

        # disconnect mid-line: the device vanishes, then comes back on a new pty
        os.write(arduino.master, format_line(999004, counts_for(2))[:15])
        arduino.unplug()
        assert wait_for(lambda: glove.stats.disconnects == 1)
        time.sleep(0.1)  # a few failed reopen attempts against the dead path
        arduino.plug()
        assert wait_for(lambda: glove.stats.opens == 2)
        os.write(arduino.master, format_line(999005, counts_for(3))[12:])  # half line again
        ms = 0  # the Arduino reset on reconnect: millis() restarts
        burst(15)
        arduino.junk(b"F,999006,1,2,3,4,5,6,7,8,9,10*ZZ\r\n")
        burst(15)
        assert wait_for(lambda: len(got_live) == len(arduino.sent))
    finally:
        stop.set()
        reader.join(5)
        arduino.unplug()
    assert not reader.is_alive()
    assert [f.ms for f in got_live] == arduino.sent  # nothing valid lost, in order
    assert all(f.ms < 999000 for f in got_live)  # nothing invalid passed
    stats = glove.stats
    assert stats.frames == len(arduino.sent) == 70
    assert stats.garbled == arduino.garbled == 6
    # two half lines at open; the line cut by the disconnect counts only if its bytes were
    # read before the pty closed (the kernel may discard them)
    assert stats.partial in (2, 3)
    assert stats.disconnects == 1 and stats.opens == 2
    times = np.array([f.t for f in got_live])
    assert np.all(np.diff(times) > 0)  # kept increasing across the Arduino's reset
    for f in got_live:
        angles, forces = Calibration.nominal().apply(np.array(counts_for(f.ms), dtype=float))
        np.testing.assert_array_equal(f.angles, angles)
        np.testing.assert_array_equal(f.forces, forces)


def test_idle_timeout_when_no_port(tmp_path, caplog):
    glove = SerialGlove(str(tmp_path / "absent"), reconnect_s=0.02)
    with pytest.raises(GloveTimeout, match="cannot open: no such port; is the glove plugged in"):
        next(glove.frames(idle_timeout_s=0.2))
    said = [r.getMessage() for r in caplog.records if "cannot open" in r.getMessage()]
    assert said == [f"{tmp_path / 'absent'}: cannot open (no such port; is the glove plugged "
                    "in?); retrying every 0.02 s"]  # once, the path once, no Errno


@pytest.mark.parametrize(
    "exc, said",
    [  # as pyserial 3.5 and termios raise them
        (serial.SerialException(2, "could not open port /dev/x: [Errno 2] No such file or "
                                   "directory: '/dev/x'"),
         "no such port; is the glove plugged in?"),
        (serial.SerialException(13, "could not open port /dev/x: [Errno 13] Permission denied: "
                                    "'/dev/x'"), "permission denied; on Linux, add yourself to "
                                                 "the dialout group"),
        (serial.SerialException(11, "Could not exclusively lock port /dev/x: [Errno 11] "
                                    "Resource temporarily unavailable"),
         "the port is in use by another program"),
        (serial.SerialException("read failed: [Errno 5] Input/output error"),
         "input/output error: the device went away"),
        (serial.SerialException("device reports readiness to read but returned no data (device "
                                "disconnected or multiple access on port?)"),
         "the device went away"),
        (termios.error(5, "Input/output error"), "input/output error: the device went away"),
        (OSError(errno.ELOOP, "Too many levels of symbolic links"),
         "Too many levels of symbolic links"),
        (ValueError("Not a valid baudrate: -5"), "Not a valid baudrate: -5"),
    ],
)
def test_a_port_error_is_one_short_reason(exc, said):
    assert port_trouble(exc) == said


def test_time_the_caller_holds_a_frame_is_not_idle(tmp_path):
    link = str(tmp_path / "ttyGLOVE")
    arduino = FakeArduino(link)
    glove = SerialGlove(link, reconnect_s=0.02)
    frames = glove.frames(idle_timeout_s=0.2)

    def plug_in_and_send():
        wait_for(glove.connected.is_set)
        arduino.frame(10, counts_for(1))
        arduino.frame(20, counts_for(2))

    threading.Thread(target=plug_in_and_send, daemon=True).start()
    try:
        assert next(frames).ms == 10
        time.sleep(0.4)  # a person reading a prompt
        assert next(frames).ms == 20
        with pytest.raises(GloveTimeout, match="no valid frame for 0.2 s"):
            next(frames)
    finally:
        frames.close()
        arduino.unplug()


def test_stop_while_waiting_for_the_port(tmp_path):
    glove = SerialGlove(str(tmp_path / "absent"), reconnect_s=0.02)
    stop = threading.Event()
    threading.Timer(0.1, stop.set).start()
    assert list(glove.frames(stop)) == []


def test_live_capture_of_a_demonstration_through_a_pty(tmp_path):
    """A teacher's demonstration streamed as raw counts: the live antigen matches the file's."""
    cal = Calibration.nominal()
    person = Person.from_seed(2)
    rec = demonstrate("cube:0.05", person, seed=7, release=False)
    counts = np.round(cal.counts_for(rec.angles, rec.forces)).astype(int)
    link = str(tmp_path / "ttyGLOVE")
    arduino = FakeArduino(link)
    glove = SerialGlove(link, calibration=cal, reconnect_s=0.02)
    stop = threading.Event()
    result = {}

    def capture():
        result["ex"] = capture_antigen(glove.frames(stop), source=link, object="cube:0.05")

    reader = threading.Thread(target=capture, daemon=True)
    reader.start()
    try:
        assert wait_for(glove.connected.is_set)
        for t, c in zip(rec.t, counts, strict=True):
            arduino.frame(round(t * 1000), c)
        assert wait_for(lambda: "ex" in result, timeout=10)
    finally:
        stop.set()
        reader.join(5)
        arduino.unplug()
    ex = result["ex"]
    hold = rec.meta["hold_glove"]
    assert np.abs(ex.antigen[:, 0] - hold[:, 0]).max() < 1.5
    assert np.abs(ex.antigen[:, 1] - hold[:, 1]).max() < 0.2
    assert ex.window.duration_s >= StableWindowConfig().min_duration_s
    assert ex.window.start_s >= rec.meta["phases_s"]["close"]
    assert ex.object == "cube:0.05" and ex.source == link


def test_capture_reports_no_stable_window():
    frames = (
        GloveFrame(i / 100, np.full(5, 10.0 + (i % 40)), np.full(5, 1.0), np.zeros(10), i * 10)
        for i in range(300)
    )
    with pytest.raises(RecordingError, match="ended before a stable window"):
        capture_antigen(frames, source="glove0")
    frames = (
        GloveFrame(i / 100, np.full(5, 10.0 + (i % 40)), np.full(5, 1.0), np.zeros(10), i * 10)
        for i in range(10_000)
    )
    with pytest.raises(RecordingError, match="no stable window within 1 s"):
        capture_antigen(frames, source="glove0", timeout_s=1.0)


def test_cli_calibrate_through_a_pty(tmp_path, monkeypatch, capsys):
    """`coda glove calibrate` against a streaming fake glove that follows the prompts."""
    import argparse

    from coda.cli_glove import register

    truth = Calibration(
        flex_open=[180, 210, 195, 230, 170],
        flex_closed=[640, 760, 700, 690, 610],
        fist_angle_deg=[90] * 5,
        fsr_a=[1.3, 0.9, 1.1, 1.0, 1.2],
        fsr_b=[1.1, 0.95, 1.05, 1.2, 0.9],
        fsr_x0=[0.01, 0.02, 0.0, 0.015, 0.01],
    )
    fingers = ("thumb", "index", "middle", "ring", "little")
    pose = {"angles": np.zeros(5), "forces": np.zeros(5)}

    def answer(text):
        pose["angles"] = np.full(5, 90.0 if "fist" in text else 0.0)
        pose["forces"] = np.zeros(5)
        if "weight" in text:
            finger = next(f for f in fingers if f" {f} " in text)
            pose["forces"][fingers.index(finger)] = float(text.split("Rest the ")[1].split(" N")[0])
        time.sleep(0.05)  # stale frames pile up while the person reads
        return ""

    link = str(tmp_path / "ttyGLOVE")
    arduino = FakeArduino(link)
    stop = threading.Event()

    def stream():
        ms = 0
        while not stop.is_set():
            ms += 10
            counts = np.round(truth.counts_for(pose["angles"], pose["forces"])).astype(int)
            try:
                arduino.frame(ms, counts)
            except OSError:
                return
            time.sleep(0.005)

    writer = threading.Thread(target=stream, daemon=True)
    writer.start()
    monkeypatch.setattr("builtins.input", answer)
    out = tmp_path / "cal.json"
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command", required=True))
    argv = ["glove", "calibrate", "--port", link, "--out", str(out), "--weights", "1,5"]
    args = parser.parse_args([*argv, "--seconds", "0.15"])
    try:
        code = args.func(args)
    finally:
        stop.set()
        writer.join(2)
        arduino.unplug()
    assert code == 0, capsys.readouterr().err
    cal = Calibration.load(out)
    angles = np.array([[10, 30, 50, 70, 85.0]])
    forces = np.array([[0.5, 1.0, 2.0, 3.0, 4.0]])
    a, f = cal.apply(np.round(truth.counts_for(angles, forces)))
    assert np.abs(a - angles).max() < 1.0
    assert np.all(np.abs(f - forces) < 0.1 + 0.1 * forces)


def test_a_port_gone_while_its_buffer_is_flushed_is_reopened(tmp_path):
    """Unplugged while the service waits out --rearm: the flush that follows (tcflush, which
    raises termios.error, not an OSError) is a disconnect like any other, and the reader
    reopens the port once it is back instead of dying."""
    link = str(tmp_path / "ttyGLOVE")
    arduino = FakeArduino(link)
    glove = SerialGlove(link, reconnect_s=0.02)
    frames = glove.frames(idle_timeout_s=5.0)
    got = {}

    def plug_in_and_send():
        wait_for(glove.connected.is_set)
        arduino.frame(10, counts_for(1))

    threading.Thread(target=plug_in_and_send, daemon=True).start()
    try:
        assert next(frames).ms == 10
        arduino.unplug()  # the generator is parked at its yield, as during --rearm
        glove.discard_pending()
        reader = threading.Thread(target=lambda: got.setdefault("frame", next(frames)))
        reader.start()
        assert wait_for(lambda: glove.stats.disconnects == 1)
        arduino.plug()
        assert wait_for(lambda: glove.stats.opens == 2)
        time.sleep(0.05)  # the reopened port flushes what came before it opened
        arduino.frame(20, counts_for(2))
        reader.join(5)
        assert got["frame"].ms == 20
    finally:
        frames.close()
        arduino.unplug()


def takes(*kinds, rate=100.0):
    """Frames of several takes in a row: each a rest, a close, a 2.5 s hold, a release.
    `force` holds press (thumb 3 N), `none` ones read no force (a glove without FSRs)."""
    rest = np.array([12.0, 15, 14, 13, 16])
    grip = np.array([35.0, 45, 45, 40, 50])
    press = np.array([3.0, 1.2, 1.0, 0.8, 0.5])
    rng = np.random.default_rng(0)
    t, out = 0.0, []
    for kind in kinds:
        for ph in np.arange(0, 6.0, 1 / rate):
            if ph < 2:
                s = 0.0
            elif ph < 2.5:
                x = (ph - 2) / 0.5
                s = 10 * x**3 - 15 * x**4 + 6 * x**5
            elif ph < 5:
                s = 1.0
            else:
                s = max(0.0, 1 - (ph - 5) / 0.3)
            angles = rest + s * (grip - rest) + rng.normal(0, 0.2, 5)
            forces = np.clip(0.05 + s**3 * press + rng.normal(0, 0.02, 5), 0, None)
            if kind == "none":
                forces = np.zeros(5)
            out.append(GloveFrame(t, angles, forces, np.zeros(10), round(t * 1000)))
            t += 1 / rate
    return out


def test_live_capture_says_why_each_take_gave_no_antigen():
    """Each take that gave no antigen is told as soon as the hand is back at rest (it was told
    only when the stream ended), with the flag that relaxes it; the capture goes on."""
    refused = []
    ex = capture_antigen(iter(takes("none", "none", "force")), on_refused=refused.append)
    assert len(refused) == 2
    for why in refused:
        assert "s off the rest posture) gave no antigen: no grasp" in why
        assert "lower --grip-force (0 for a glove without force sensors)" in why
    assert 12.0 + 2.0 <= ex.window.start_s < 12.0 + 5.0  # the third take's hold
    np.testing.assert_allclose(ex.antigen[:, 1], [3.05, 1.25, 1.05, 0.85, 0.55], atol=0.1)
    # --grip-force 0, as the refusal says: the first take gives the antigen
    refused.clear()
    config = StableWindowConfig(grip_force_n=0.0)
    ex = capture_antigen(iter(takes("none", "none")), config, on_refused=refused.append)
    assert refused == [] and ex.window.start_s < 5.0


def test_a_hand_opening_after_a_hold_the_capture_began_in_is_no_take():
    """The capture after --rearm may begin while the hand still holds: opening it is no
    take to refuse (only closing past the rest posture starts one)."""
    frames = takes("force")[300:]  # from inside the hold
    refused = []
    with pytest.raises(RecordingError, match="ended before a stable window"):
        capture_antigen(iter(frames), on_refused=refused.append)
    assert refused == []
