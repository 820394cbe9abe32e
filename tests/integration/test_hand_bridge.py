"""The hand bridge as a process, with a pseudo-terminal standing in for the hand's Arduino:
servo commands and readings over the bus, force limits held by the fingertip FSRs, the scene,
and the roles: beside `coda up`'s simulator the bridge executes the learnt grasp, while
every trial of the evaluator still runs on the simulator."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import tty

import numpy as np
import zenoh
from conftest import ROOT, System

from services.glove.calibration import ADC_MAX
from services.hand.bridge import SERVICE
from services.hand.serial_hand import format_state, parse_command
from services.trainer.handlink import HandLink
from shared import handclient
from shared.bus import BusConfig

CONTACT_DEG = np.array([35.0, 45.0, 45.0, 50.0, 55.0])  # flex where each finger meets the object
STIFFNESS_N_PER_DEG = 0.1  # fingertip force per degree commanded past contact


class Arduino:
    """The sketch of docs/hand.md on a pty, with a hand holding an object: each finger
    moves toward its command at 300 deg/s of flex, stops where it meets the object, and
    presses in proportion to how far its command is past that (nominal calibration:
    servo = 2 x flex, counts = flex / 90 x 1023, FSR force = x)."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        self.commands: list[tuple[int, np.ndarray]] = []
        self.seq, self.cmd, self.pos = 0, np.zeros(5), np.zeros(5)
        self.stop = threading.Event()
        self.mute = threading.Event()  # set: the hand sends nothing more (a sketch that hung)
        self.thread = threading.Thread(target=self._run, daemon=True)

    @property
    def path(self) -> str:
        return os.ttyname(self.slave)

    def __enter__(self) -> Arduino:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5)
        os.close(self.master)
        os.close(self.slave)

    def reset(self) -> None:
        """As opening the port resets an Arduino: the servos home, no command applied."""
        self.seq, self.cmd = 0, np.zeros(5)

    def force(self) -> np.ndarray:
        return STIFFNESS_N_PER_DEG * np.maximum(self.cmd - CONTACT_DEG, 0.0)

    def _run(self) -> None:
        os.set_blocking(self.master, False)
        buf, t0 = bytearray(), time.monotonic()
        os.write(self.master, b"0,512*3F\r\n")  # the tail of a line from before the port opened
        while not self.stop.is_set():
            try:
                buf += os.read(self.master, 4096)
            except BlockingIOError:
                pass
            while (end := buf.find(b"\n")) >= 0:
                parsed = parse_command(bytes(buf[:end]))
                del buf[: end + 1]
                if parsed is not None:
                    self.seq, servo = parsed
                    self.cmd = servo / 2.0
                    self.commands.append((self.seq, self.cmd.copy()))
            goal = np.minimum(self.cmd, CONTACT_DEG)  # a finger stops where it meets the object
            self.pos += np.clip(goal - self.pos, -6.0, 6.0)  # 300 deg/s at 50 Hz
            x = np.where(self.pos >= CONTACT_DEG - 0.5, self.force(), 0.0)
            counts = np.concatenate([self.pos / 90.0 * ADC_MAX, ADC_MAX * x / (1.0 + x)])
            ms = int((time.monotonic() - t0) * 1000)
            if not self.mute.is_set():
                os.write(self.master, format_state(ms, self.seq, np.rint(counts).astype(int)))
            time.sleep(0.02)


def _wait_alive(session, bus, service: str, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ids = handclient.live_instances(session, bus.keys, service, timeout=1.0)
        if ids:
            return ids[0]
        time.sleep(0.2)
    raise AssertionError(f"no live {service} within {timeout:g} s")


def test_bridge_drives_the_hand_under_force_limits(procs):
    with Arduino() as hand:
        procs.service("hand.bridge", "bridge-1", "--port", hand.path)
        bus = procs.bus()
        with zenoh.open(bus.zenoh_config()) as session:
            _wait_alive(session, bus, SERVICE)
            link = HandLink(session, bus.keys, "bridge-1", "test")
            try:
                free = link.command(np.array([20.0, 20, 20, 20, 20]))
                np.testing.assert_allclose(free["flex_deg"], 20.0, atol=2.0)
                assert np.all(free["fsr_n"] < 0.05)

                # no limit: every finger is commanded to 70 and presses past contact
                pressed = link.command(np.full(5, 70.0))
                np.testing.assert_allclose(hand.cmd, 70.0, atol=0.5)
                np.testing.assert_allclose(pressed["flex_deg"], CONTACT_DEG, atol=2.0)
                assert np.all(pressed["fsr_n"] > 1.0)

                # a 0.8 N limit: the FSRs stop each finger near it, short of the 70 commanded
                link.command(np.full(5, 20.0))
                limited = link.command(np.full(5, 70.0), np.full(5, 0.8))
                most = 0.8 * 1.25 + 0.4  # the limit, and what a reading 20 ms late adds
                assert np.all(limited["fsr_n"] <= most), limited["fsr_n"]
                assert np.all(limited["fsr_n"] >= 0.4), limited["fsr_n"]
                # stopped short of the 70 commanded, no further past contact than `most`
                # presses (the little finger, meeting the object at 55, may go to 69 on a
                # busy machine, whose readings arrive later)
                past = CONTACT_DEG + most / STIFFNESS_N_PER_DEG
                assert np.all(hand.cmd < np.minimum(past, 70.0 - 0.5)), hand.cmd

                # the hand resets (servos home, seq 0): the bridge sends its command again
                link.command(np.full(5, 25.0))
                hand.reset()
                time.sleep(0.1)
                again = link.command(np.full(5, 25.0))
                np.testing.assert_allclose(hand.cmd, 25.0, atol=0.5)
                np.testing.assert_allclose(again["flex_deg"], 25.0, atol=2.0)

                link.command(np.full(5, 70.0), np.full(5, 0.8))
                link.scene("place", object="cube:0.05")
                held = link.scene("lift")
                assert held["held"] and held["success"] and held["judged_by"] == "contact"
                link.scene("open")
                np.testing.assert_allclose(hand.cmd, 0.0, atol=0.5)
                assert not link.scene("lift")["held"]  # an open hand holds nothing
            finally:
                link.close()
    assert procs.stop("bridge-1") == 0, procs.log("bridge-1")


def test_a_bridge_whose_hand_is_silent_does_not_start(procs):
    """A hand that sends nothing (wrong port, sketch not running): the bridge exits before it
    declares itself live, naming the port, so `coda up` fails at once, not a teach later."""
    master, slave = os.openpty()
    try:
        proc = procs.service("hand.bridge", "bridge-quiet", "--port", os.ttyname(slave),
                             "--startup-timeout", "1")
        assert proc.wait(30) == 4
        log = procs.log("bridge-quiet")
        assert "no reading from the hand on " + os.ttyname(slave) in log, log
        assert "ready as" not in log
    finally:
        os.close(master)
        os.close(slave)


def test_a_teach_executes_on_the_bridge_and_trials_stay_on_the_simulator(tmp_path):
    """`coda up --secure --hand-port PTY`: the bridge is one more supervised child with a
    user of its own role, and the access control lets the teach through."""
    with Arduino() as hand:
        up = System(tmp_path, extra=["--secure", "--hand-port", hand.path]).start()
        try:
            client = up.data_dir / "secure" / "client.json5"
            bus = BusConfig(connect=[up.endpoint], prefix=up.prefix, zenoh_file=str(client))
            with zenoh.open(bus.zenoh_config()) as session:
                assert handclient.live_instances(session, bus.keys, SERVICE) == ["hand-bridge"]
                assert handclient.live_instances(session, bus.keys, "hand") == ["hand"]
            env = {**os.environ, "CODA_PREFIX": up.prefix, "CODA_CONNECT": up.endpoint,
                   "CODA_ZENOH_CONFIG": str(client)}
            done = subprocess.run(
                [sys.executable, "-m", "coda.cli", "teach", "data/demos/cube.json", "--json"],
                cwd=ROOT, env=env, capture_output=True, text=True, timeout=180,
            )
            assert done.returncode in (0, 1), done.stderr + up.log()
            out = json.loads(done.stdout)
            assert out["trial"]["hand"] == "hand-bridge", out
            assert out["trial"]["judged_by"] == "contact"
            assert hand.commands, "the bridge sent the hand no command"
            assert out["repertoire_size"] > 0  # the evaluator's trials, on the simulator
            assert out["stages"]["grip_hands"] == ["hand"]
            assert "denied" not in up.log(), up.log()
        finally:
            code = up.stop()
    assert code == 0, up.log()


def test_a_teach_whose_bridge_does_not_answer_fails_naming_the_port(tmp_path):
    """The bridge is live but its hand has gone silent: every scene action is refused with
    the port's trouble, there is no fallback to the simulator, and the outcome says why once
    --grasp-deadline has passed."""
    with Arduino() as hand:
        up = System(tmp_path, extra=["--hand-port", hand.path])
        up.trainer_config.write_text("grasp-deadline = 3\n" + up.trainer_config.read_text())
        try:
            up.start()
            hand.mute.set()
            out = up.teach("data/demos/cube.json")
            assert out["success"] is False
            error = out["trial"]["error"]
            assert "'hand-bridge' refused place" in error and "sent no reading" in error, out
            assert hand.path in error
        finally:
            code = up.stop()
    assert code == 0, up.log()
