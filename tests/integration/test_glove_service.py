"""The glove source as a process: a serial glove on a pseudo-terminal (standing in for the
Arduino) becomes one antigen on the bus; a file replay through `coda glove replay` too."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np
import zenoh

from services.glove.calibration import Calibration
from services.glove.serial_glove import format_line
from shared import schemas


def _arduino(fd: int, hold: np.ndarray, stop: threading.Event) -> None:
    """Open hand, closing, a steady hold, with a garbled line and a half line at the start."""
    cal = Calibration.nominal()
    os.write(fd, b"7,12,33*1F\r\n")  # the tail of a line sent before the port opened
    t = 0
    while not stop.is_set() and t < 8000:
        s = min(1.0, max(0.0, (t - 500) / 1000))
        angles = hold[:, 0] * s
        forces = hold[:, 1] * (s >= 1.0)
        counts = np.rint(cal.counts_for(angles, forces)).astype(int)
        os.write(fd, format_line(t, counts))
        if t == 1500:
            os.write(fd, b"F,1500,garbage,line*00\r\n")
        t += 10
        time.sleep(0.002)


def test_serial_glove_on_a_pty_publishes_one_antigen(procs):
    master, slave = os.openpty()
    hold = np.array([[20.0, 2.5], [40, 1.5], [35, 1.2], [35, 1.0], [45, 0.6]])
    bus = procs.bus()
    got: queue.Queue = queue.Queue()
    stop = threading.Event()
    with zenoh.open(bus.zenoh_config()) as session:
        session.declare_subscriber(
            bus.keys.antigens(), lambda s: got.put(schemas.parse(s.payload.to_bytes(), "antigen"))
        )
        procs.service(
            "glove",
            "glove-serial",
            "--port",
            os.ttyname(slave),
            "--object",
            "cube:0.05",
            "--rearm",
            "30",
        )
        deadline = time.monotonic() + 30
        while not list(session.liveliness().get(bus.keys.alive_all("glove"), timeout=1)):
            assert time.monotonic() < deadline, procs.log("glove-serial")
        writer = threading.Thread(target=_arduino, args=(master, hold, stop), daemon=True)
        writer.start()
        msg = got.get(timeout=30)
        stop.set()
    assert msg["glove"] == "glove-serial" and msg["seq"] == 0 and msg["object"] == "cube:0.05"
    np.testing.assert_allclose(msg["posture"][:, 0], hold[:, 0], atol=1.0)
    np.testing.assert_allclose(msg["posture"][:, 1], hold[:, 1], atol=0.15)
    assert got.empty()
    assert procs.stop("glove-serial") == 0
    os.close(master)
    os.close(slave)


def test_glove_replay_into_a_running_system(procs):
    procs.service("glove", "glove-1")
    bus = procs.bus()
    got: queue.Queue = queue.Queue()
    with zenoh.open(bus.zenoh_config()) as session:
        session.declare_subscriber(
            bus.keys.antigens(), lambda s: got.put(schemas.parse(s.payload.to_bytes(), "antigen"))
        )
        deadline = time.monotonic() + 30
        while not list(session.liveliness().get(bus.keys.alive_all("glove"), timeout=1)):
            assert time.monotonic() < deadline
        env = {**os.environ, "CODA_PREFIX": bus.prefix, "CODA_CONNECT": bus.connect[0]}
        done = subprocess.run(
            [sys.executable, "-m", "coda.cli", "glove", "replay", "data/demos/sphere-p2.csv"],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr
        msg = got.get(timeout=10)
        assert msg["antigen_id"] in done.stdout and msg["object"] == "sphere:0.027"
        bad = subprocess.run(
            [sys.executable, "-m", "coda.cli", "glove", "replay", "data/demos/README.md"],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert bad.returncode == 2 and "README.md" in bad.stderr
        assert msg.get("person") == "p2"  # the file's person, as coda teach sends it
        text = open("data/demos/cube-p1.csv").read()
        noobj = procs.tmp / "noobj.csv"
        noobj.write_text("".join(x for x in text.splitlines(True) if not x.startswith("# obj")))
        unnamed = subprocess.run(
            [sys.executable, "-m", "coda.cli", "glove", "replay", str(noobj)],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert unnamed.returncode == 2 and "names no object; pass --object SPEC" in unnamed.stderr
        time.sleep(1.0)
        assert got.empty()  # nothing published: no class of no object


def _take(fd: int, hold: np.ndarray, forces: bool = True, t0: int = 0) -> int:
    """One take on the pty: rest 1 s, close over 0.5 s, hold 2 s, open, rest 2 s; returns
    the next frame's ms."""
    cal = Calibration.nominal()
    rest = np.full(5, 10.0)
    for k in range(550):
        t = k * 10
        s = min(1.0, max(0.0, (t - 1000) / 500)) - min(1.0, max(0.0, (t - 3500) / 300))
        angles = rest + (hold[:, 0] - rest) * s
        press = hold[:, 1] * s**3 if forces else np.zeros(5)
        counts = np.rint(cal.counts_for(angles, press)).astype(int)
        try:
            os.write(fd, format_line(t0 + t, counts))
        except OSError:  # unplugged
            return t0 + t
        time.sleep(0.002)
    return t0 + 5500


class Pty:
    """A pseudo-terminal behind a fixed path, unplugged and plugged back as a USB glove is."""

    def __init__(self, link: Path):
        self.link = link
        self.plug()

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tmp = self.link.with_suffix(".new")
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        os.close(self.master)
        os.close(self.slave)


def _antigens(session, bus) -> queue.Queue:
    got: queue.Queue = queue.Queue()
    session.declare_subscriber(
        bus.keys.antigens(), lambda s: got.put(schemas.parse(s.payload.to_bytes(), "antigen"))
    )
    return got


def _wait_live(session, bus, procs, name) -> None:
    deadline = time.monotonic() + 30
    while not list(session.liveliness().get(bus.keys.alive_all("glove"), timeout=1)):
        assert time.monotonic() < deadline, procs.log(name)


HOLD = np.array([[30.0, 2.5], [45, 1.5], [40, 1.2], [40, 1.0], [50, 0.6]])


def test_a_glove_unplugged_during_rearm_is_read_again_once_back(procs, tmp_path):
    """The flush after --rearm met the vanished port with termios.error, which killed the
    reader for good while the service stayed live; now it reopens the port."""
    pty = Pty(tmp_path / "ttyGLOVE")
    bus = procs.bus()
    with zenoh.open(bus.zenoh_config()) as session:
        got = _antigens(session, bus)
        procs.service("glove", "glove-replug", "--port", str(pty.link), "--object",
                      "cube:0.05", "--rearm", "2")
        _wait_live(session, bus, procs, "glove-replug")
        stop = threading.Event()
        writer = threading.Thread(target=lambda: stop.wait(0.5) or _take(pty.master, HOLD))
        writer.start()
        first = got.get(timeout=30)
        pty.unplug()  # within --rearm: the reader is parked until its flush
        writer.join(10)
        time.sleep(3.0)  # --rearm passes; the flush meets the vanished port
        pty.plug()
        deadline = time.monotonic() + 20
        while "open" not in procs.log("glove-replug").split("disconnected")[-1]:
            assert time.monotonic() < deadline, procs.log("glove-replug")
            time.sleep(0.1)
        time.sleep(0.3)
        _take(pty.master, HOLD)
        second = got.get(timeout=30)
    assert (first["seq"], second["seq"]) == (0, 1), procs.log("glove-replug")
    np.testing.assert_allclose(second["posture"], first["posture"], atol=1.5)
    assert "Traceback" not in procs.log("glove-replug")
    assert procs.stop("glove-replug") == 0
    pty.unplug()


def test_the_serial_glove_takes_the_reading_flags_and_says_why_a_take_failed(procs, tmp_path):
    """A glove without force sensors: by default each take is refused, and said so while
    the service runs (it was said only at exit); `--grip-force 0`, which the refusal names
    and the service now takes, reads it."""
    pty = Pty(tmp_path / "ttyGLOVE")
    bus = procs.bus()
    with zenoh.open(bus.zenoh_config()) as session:
        got = _antigens(session, bus)
        procs.service("glove", "glove-noforce", "--port", str(pty.link), "--object", "cube:0.05")
        _wait_live(session, bus, procs, "glove-noforce")
        time.sleep(0.5)
        _take(pty.master, HOLD, forces=False)
        deadline = time.monotonic() + 10
        while "gave no antigen" not in procs.log("glove-noforce"):
            assert time.monotonic() < deadline, procs.log("glove-noforce")
            time.sleep(0.1)
        assert "lower --grip-force (0 for a glove without force sensors)" in procs.log(
            "glove-noforce")
        assert got.empty()
        assert procs.stop("glove-noforce") == 0
        procs.service("glove", "glove-grip0", "--port", str(pty.link), "--object", "cube:0.05",
                      "--grip-force", "0")
        _wait_live(session, bus, procs, "glove-grip0")
        time.sleep(1.0)
        _take(pty.master, HOLD, forces=False)
        msg = got.get(timeout=30)
    assert msg["glove"] == "glove-grip0" and msg["object"] == "cube:0.05"
    np.testing.assert_allclose(msg["posture"][:, 0], HOLD[:, 0], atol=1.5)
    assert procs.stop("glove-grip0") == 0
    pty.unplug()


BROKEN_READER = """
import sys
import services.glove.serial_glove as serial_glove

def frames(self, stop=None, idle_timeout_s=None):
    raise RuntimeError("a bug in the reader")
    yield

serial_glove.SerialGlove.frames = frames
from services.glove.service import main
main(sys.argv[1:])
"""


def test_a_serial_reader_that_dies_takes_the_service_down_with_exit_1(procs):
    """A reader gone for good must not leave a service that looks live: exit 1, so that
    `coda up` restarts it."""
    argv = [sys.executable, "-c", BROKEN_READER, "--prefix", procs.prefix, "--connect",
            procs.endpoint, "--id", "glove-broken", "--port", "/dev/null", "--object",
            "cube:0.05"]
    proc = procs.start("glove-broken", argv)
    assert proc.wait(30) == 1, procs.log("glove-broken")
    log = procs.log("glove-broken")
    assert "the serial glove reader failed; exiting to be restarted" in log
    assert "a bug in the reader" in log
