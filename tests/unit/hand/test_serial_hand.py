"""The real hand's serial protocol, calibration and control rule (services/hand/serial_hand.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.glove.calibration import CalibrationError
from services.hand import bridge
from services.hand.serial_hand import (
    HandCalibration,
    control_step,
    format_command,
    format_state,
    held_by_contact,
    parse_command,
    parse_state,
)


def test_command_line_round_trip_rounds_and_clips():
    line = format_command(7, np.array([10.4, 90.6, -5.0, 200.0, 45.0]))
    assert line.startswith(b"C,7,10,91,0,180,45*") and line.endswith(b"\n")
    seq, servo = parse_command(line.rstrip(b"\n"))
    assert seq == 7 and servo.tolist() == [10, 91, 0, 180, 45]


def test_state_line_round_trip_and_refusals():
    counts = [0, 100, 512, 1023, 7, 0, 0, 1, 2, 3]
    line = format_state(123456, 42, counts)
    ms, seq, got = parse_state(line.rstrip(b"\n"))
    assert (ms, seq, got.tolist()) == (123456, 42, counts)
    body = line.rstrip(b"\r\n")
    assert parse_state(body.replace(b",512,", b",513,")) is None  # checksum no longer matches
    assert parse_state(body.split(b"*")[0]) is None  # no checksum
    assert parse_state(format_state(1, 1, [1024] + counts[1:]).rstrip()) is None  # past 10 bits
    assert parse_state(format_state(1, 1, counts[:9]).rstrip()) is None  # nine channels
    assert parse_state(b"F,1," + body[2:]) is None  # a glove's frame is not a hand's


def test_calibration_maps_flex_to_servo_both_ways_round():
    cal = HandCalibration(servo_open=[0, 180, 10, 10, 10], servo_closed=[180, 0, 100, 100, 100])
    servo = cal.servo_deg(np.array([45.0, 45.0, 90.0, 0.0, 120.0]))
    np.testing.assert_allclose(servo, [90, 90, 100, 10, 100])  # 120 deg clipped to 90
    np.testing.assert_allclose(cal.flex_deg(servo), [45, 45, 90, 0, 90])
    assert format_command(1, cal.servo_deg(np.full(5, 90.0))).startswith(b"C,1,180,0,100,")


def test_calibration_file_errors_name_the_file_and_field(tmp_path):
    bad = tmp_path / "hand.json"
    bad.write_text("{")
    with pytest.raises(CalibrationError, match="hand.json:1: not valid JSON"):
        HandCalibration.load(bad)
    bad.write_text(json.dumps({"schema": "coda.glove.calibration", "v": 1}))
    with pytest.raises(CalibrationError, match="not a hand calibration"):
        HandCalibration.load(bad)
    bad.write_text(json.dumps({"schema": "coda.hand.calibration", "v": 1,
                               "servo_open": [0, 0, 0, 0, 0], "servo_closed": [0, 1, 2, 3, 4]}))
    with pytest.raises(CalibrationError, match="thumb servo_open equals servo_closed"):
        HandCalibration.load(bad)
    good = HandCalibration(servo_open=[5] * 5, servo_closed=[170] * 5)
    bad.write_text(json.dumps(good.to_dict()))
    np.testing.assert_allclose(HandCalibration.load(bad).servo_closed, 170)
    with pytest.raises(CalibrationError, match="cannot read"):
        HandCalibration.load(tmp_path / "missing.json")


def test_control_step_moves_at_most_a_step_and_stops_at_the_force_limit():
    cmd, target = np.zeros(5), np.full(5, 60.0)
    nxt = control_step(cmd, target, np.full(5, np.nan), np.zeros(5), 4.0)
    np.testing.assert_allclose(nxt, 4.0)
    limits = np.array([1.0, 1.0, 1.0, np.nan, 1.0])
    fsr = np.array([0.5, 1.0, 1.3, 5.0, 0.0])
    nxt = control_step(np.full(5, 30.0), target, limits, fsr, 4.0)
    # under the limit: closes; at it: stays; past 1.25 x: opens half a step; no limit: closes
    np.testing.assert_allclose(nxt, [34, 30, 28, 34, 34])
    # opening is never held back by a force limit
    opened = control_step(np.full(5, 30.0), np.zeros(5), np.ones(5), np.full(5, 1.1), 4.0)
    np.testing.assert_allclose(opened, 26.0)
    np.testing.assert_allclose(control_step(np.full(5, 59.0), target, limits, np.zeros(5), 4), 60)


def test_held_by_contact_needs_thumb_and_a_finger_in_every_reading():
    good = np.array([[1.0, 0.0, 0.5, 0.0, 0.0], [0.8, 0.4, 0.0, 0.0, 0.0]])
    assert held_by_contact(good, 0.3)
    slid = good.copy()
    slid[1, 0] = 0.1  # the thumb lost contact in one reading
    assert not held_by_contact(slid, 0.3)
    assert not held_by_contact(np.array([[0.0, 2.0, 2.0, 2.0, 2.0]]), 0.3)  # no opposition
    assert not held_by_contact(np.zeros((0, 5)), 0.3)


def test_bridge_flags_are_checked_before_it_starts(tmp_path):
    parser = __import__("argparse").ArgumentParser()
    bridge.add_args(parser)
    args = parser.parse_args(["--port", "/dev/null", "--speed", "0"])
    with pytest.raises(ValueError, match="--speed must be a finite number > 0"):
        bridge.check(args)
    args = parser.parse_args(["--port", "/dev/null", "--calibration", str(tmp_path / "no.json")])
    with pytest.raises(ValueError, match="no.json: cannot read"):
        bridge.check(args)


def coda(argv: list[str]) -> int:
    """A `coda` command in this process (cli.main ends the process with os._exit)."""
    from coda.cli import build_parser

    args = build_parser().parse_args(argv)
    return args.func(args)


class _Device:
    """A hand's Arduino on a pty: position counts 100 + 4 x servo degrees (but `stuck`
    fingers stay where they are), FSRs unloaded at 30 counts; 100 lines a second."""

    def __init__(self, stuck=()):
        import os
        import threading
        import tty

        self.os = os
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        self.servo, self.stuck = np.zeros(5), list(stuck)
        self.closed_fsr = 30  # FSR counts with the fingers closed: 30, nothing in the hand
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        os = self.os
        os.set_blocking(self.master, False)
        buf = bytearray()
        while not self.stop.is_set():
            try:
                buf += os.read(self.master, 4096)
            except BlockingIOError:
                pass
            while (end := buf.find(b"\n")) >= 0:
                parsed = parse_command(bytes(buf[:end]))
                del buf[: end + 1]
                if parsed is not None:
                    moving = np.ones(5, bool)
                    moving[self.stuck] = False
                    self.servo = np.where(moving, parsed[1], self.servo)
            closed = self.servo > 90  # fingers past half way press on any object there
            fsr = np.where(closed, self.closed_fsr, 30)
            counts = np.concatenate([100 + 4 * self.servo, fsr]).astype(int)
            os.write(self.master, format_state(0, 0, np.minimum(counts, 1023)))
            self.stop.wait(0.01)

    def close(self):
        self.stop.set()
        self.thread.join(2)
        self.os.close(self.master)
        self.os.close(self.slave)


def test_calibrate_hand_measures_open_closed_and_the_unloaded_fsrs(tmp_path):
    import os

    from services.glove.calibration import conductance

    device = _Device()
    try:
        out = tmp_path / "hand.json"
        code = coda(["hand", "calibrate", "--port", os.ttyname(device.slave), "--out", str(out),
                     "--servo-open", "10,170,10,10,10", "--servo-closed", "170,10,160,160,160",
                     "--settle", "0.2"])
        assert code == 0
        cal = HandCalibration.load(out)
        np.testing.assert_allclose(cal.sensors.flex_open, [140, 780, 140, 140, 140])
        np.testing.assert_allclose(cal.sensors.flex_closed, [780, 140, 740, 740, 740])
        np.testing.assert_allclose(cal.sensors.fsr_x0, conductance(np.full(5, 30)))
        np.testing.assert_allclose(device.servo, [10, 170, 10, 10, 10])  # left open
        # the bridge's reading of a half-closed hand through that calibration: 45 deg
        flex, fsr = cal.sensors.apply(np.concatenate([100 + 4 * cal.servo_deg(np.full(5, 45)),
                                                      np.full(5, 30)]))
        np.testing.assert_allclose(flex, 45.0)
        np.testing.assert_allclose(fsr, 0.0, atol=1e-9)
    finally:
        device.close()


def test_calibrate_hand_names_a_finger_whose_feedback_did_not_move(capsys, tmp_path):
    import os

    device = _Device(stuck=[2])
    try:
        code = coda(["hand", "calibrate", "--port", os.ttyname(device.slave),
                     "--out", str(tmp_path / "never-written.json"), "--settle", "0.2"])
        assert code == 2
        assert "middle: its position feedback moved 0 counts" in capsys.readouterr().err
        assert not (tmp_path / "never-written.json").exists()
    finally:
        device.close()


def test_without_a_sensors_block_feedback_reads_through_the_servo_line():
    """The sketch without feedback wires reports the commanded servo angle as counts: a
    servo mounted the other way round (180 open, 0 closed) must still read 0 deg open."""
    cal = HandCalibration(servo_open=[180] * 5, servo_closed=[0] * 5)
    for flex in (0.0, 30.0, 90.0):
        servo = cal.servo_deg(np.full(5, flex))
        counts = np.concatenate([servo / 180 * 1023, np.zeros(5)])
        np.testing.assert_allclose(cal.sensors.apply(counts)[0], flex, atol=1e-9)


def test_calibrate_refuses_a_hand_with_something_in_it_and_an_unwritable_out(capsys, tmp_path):
    import os

    device = _Device()
    try:
        port = os.ttyname(device.slave)
        code = coda(["hand", "calibrate", "--port", port, "--out", str(tmp_path / "no" / "x.json")])
        assert code == 2 and "before the hand moves" in capsys.readouterr().err
        assert device.servo.tolist() == [0] * 5  # nothing was sent
        device.closed_fsr = 300  # an object the closed fingers press on
        code = coda(["hand", "calibrate", "--port", port, "--out", str(tmp_path / "x.json"),
                     "--settle", "0.2"])
        assert code == 2 and "is something in the hand?" in capsys.readouterr().err
        assert not (tmp_path / "x.json").exists()
    finally:
        device.close()


def test_a_calibration_file_must_name_both_servo_lines_and_nothing_else(tmp_path):
    path = tmp_path / "hand.json"
    base = {"schema": "coda.hand.calibration", "v": 1}
    path.write_text(json.dumps(base))
    with pytest.raises(CalibrationError, match="servo_open must be a list of 5"):
        HandCalibration.load(path)
    path.write_text(json.dumps(base | {"servo_open": [0, 0, 0], "servo_closed": [180] * 5}))
    with pytest.raises(CalibrationError, match=r"servo_open must be a list of 5 .* \[0, 0, 0\]"):
        HandCalibration.load(path)
    path.write_text(json.dumps(base | {"servo_open": [0] * 5, "servo_closed": [180] * 5,
                                       "sensor": {}}))
    with pytest.raises(CalibrationError, match="unknown key.s. sensor "):
        HandCalibration.load(path)
