"""The glove source as a process: a serial glove on a pseudo-terminal (standing in for the
Arduino) becomes one antigen on the bus; a file replay through `coda glove replay` too."""

from __future__ import annotations

import os
import queue
import threading
import time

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
        import subprocess
        import sys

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
        assert bad.returncode != 0 and "README.md" in bad.stderr
