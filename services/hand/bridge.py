"""Hand bridge service: a real hand (services/hand/serial_hand.py) on the hand's keys.

It serves what the trainer's closed loop uses, `hand/<id>/cmd` in and `hand/<id>/state` out,
and `hand/<id>/scene`, under a liveliness token of its own service, `hand-bridge`, not
`hand`: the evaluator sends its trial batches only to `hand` instances (simulators), and the
trainer executes the grasp on a live bridge when there is one (its `--execute-on`). A physical
hand cannot run 48 seeded placements per demonstration; it executes the one grasp learnt.

Scene actions, with a person in place of the simulator's table and arm: `place` waits
--place-wait seconds (say, for the person to put the object in the open hand) and answers;
`lift` holds the grasp --hold seconds and judges it held if the thumb and a finger kept
pressing (services.hand.serial_hand.held_by_contact), since no arm lifts it; `open` opens.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time

import numpy as np

from services.hand.serial_hand import (
    DEFAULT_BAUD,
    HandCalibration,
    SerialHand,
    control_step,
    held_by_contact,
)
from services.hand.states import StateSender
from shared import handclient, schemas
from shared.ranges import N_FINGERS, damaged
from shared.runner import Service, check_numbers, run_service

log = logging.getLogger("coda")

SERVICE = "hand-bridge"


class BridgeError(schemas.MessageError):
    """The hand gave no reading: the reply names the port's trouble."""


def add_args(parser: argparse.ArgumentParser) -> None:
    def number(flag: str, default: float, text: str) -> None:
        parser.add_argument(flag, type=float, default=default,
                            help=f"{text} (default %(default)s)")

    parser.add_argument("--port", required=True, help="serial device or pyserial URL of the hand")
    parser.add_argument("--baud", type=int, default=DEFAULT_BAUD, help="default %(default)s")
    parser.add_argument(
        "--calibration", metavar="FILE", help="hand calibration JSON (`coda hand calibrate`; "
        "default: servo 0..180 over 0..90 deg of flex, nominal FSRs)"
    )
    number("--rate", 20.0, "state messages per second while idle")
    number("--control-hz", 50.0, "servo updates per second while moving")
    number("--speed", 180.0, "finger speed while moving, flex deg/s")
    number("--settle", 0.2, "seconds waited after a move, before the state that answers it")
    number("--move-timeout", 3.0, "seconds a move may take before it is answered where it stands")
    number("--place-wait", 0.0,
           "seconds `place` waits before answering (for a person to place the object)")
    number("--hold", 1.0, "seconds `lift` holds the grasp")
    number("--contact", 0.3,
           "newtons the thumb and a finger must keep pressing through `lift` to count as held")
    number("--startup-timeout", 5.0,
           "seconds the hand has to send its first reading before the bridge gives up")
    number("--reading-timeout", 1.0,
           "seconds without a reading from the hand before a command or scene is refused")


def check(args: argparse.Namespace) -> None:
    check_numbers(
        args,
        positive=("rate", "control_hz", "speed", "move_timeout", "reading_timeout",
                  "startup_timeout"),
        non_negative=("settle", "place_wait", "hold", "contact"),
    )
    if args.calibration:
        HandCalibration.load(args.calibration)  # CalibrationError is a ValueError


class Bridge:
    """The hand's command, limits and peak force, moved one control tick at a time."""

    def __init__(self, hand: SerialHand, args: argparse.Namespace):
        self.hand, self.args = hand, args
        self.command = np.zeros(N_FINGERS)  # flex degrees sent
        self.target = np.zeros(N_FINGERS)
        self.limits = np.full(N_FINGERS, np.nan)
        self.peak_force_n = np.zeros(N_FINGERS)
        self.seq = 0
        self.lock = threading.Lock()

    def reading(self, after: float | None = None):
        """The first reading after monotonic time `after` (default: any at most
        --reading-timeout old); BridgeError names the port's trouble if none comes."""
        timeout = self.args.reading_timeout
        if after is None:
            after = time.monotonic() - timeout
        r = self.hand.wait(after, timeout)
        if r is None:
            why = self.hand.trouble or "no reading"
            raise BridgeError(
                f"hand on {self.hand.port} sent no reading for {timeout:g} s ({why})"
            )
        self.peak_force_n = np.maximum(self.peak_force_n, r.fsr_n)
        return r

    def move(self, target: np.ndarray, limits: np.ndarray | None, settle_s: float):
        """Step toward target under the force limits until it is reached, every finger still
        due to move is held back by its limit, or move_timeout; then settle."""
        a = self.args
        with self.lock:
            self.target = np.asarray(target, float)
            self.limits = np.full(N_FINGERS, np.nan) if limits is None else np.asarray(limits)
            step, period = a.speed / a.control_hz, 1.0 / a.control_hz
            deadline = time.monotonic() + a.move_timeout
            r = self.reading()
            if r.seq != self.seq:  # the hand reset, or a line was lost: where it should be
                self._send(self.command)
            while time.monotonic() < deadline:
                nxt = control_step(self.command, self.target, self.limits, r.fsr_n, step)
                if np.allclose(nxt, self.command):
                    break
                self._send(nxt)
                t = time.monotonic()
                time.sleep(period)
                r = self.reading(t)
            for _ in range(2):  # the state that answers: the hand must have taken the command
                t = time.monotonic()
                time.sleep(settle_s)
                r = self.reading(t)
                if r.seq == self.seq:
                    return r
                self._send(self.command)
            raise BridgeError(
                f"hand on {self.hand.port} did not take command {self.seq} (it reports "
                f"{r.seq}): is the sketch of docs/hand.md running?"
            )

    def hold(self) -> None:
        """A tick while still: a finger pressed past its limit backs off (the object creeps)."""
        with self.lock:
            r = self.hand.fresh(self.args.reading_timeout)
            if r is None:  # nothing to act on: the command stays as it was
                return
            self.peak_force_n = np.maximum(self.peak_force_n, r.fsr_n)
            step = self.args.speed / self.args.control_hz
            nxt = control_step(self.command, self.command, self.limits, r.fsr_n, step)
            if not np.allclose(nxt, self.command):
                self._send(nxt)

    def _send(self, flex: np.ndarray) -> None:
        self.seq = self.seq % (2**31 - 2) + 1
        if not self.hand.send(self.seq, flex):
            raise BridgeError(
                f"hand on {self.hand.port}: cannot send ({self.hand.trouble or 'not open'})"
            )
        self.command = flex


def build(args: argparse.Namespace, svc: Service):
    hand_id = svc.instance
    if hand_id in handclient.live_instances(svc.session, svc.keys, "hand", timeout=1.0):
        log.error("hand-bridge: a hand simulator is live as %s: its keys are hand/%s/*; give "
                  "the bridge another --id", hand_id, hand_id)
        raise SystemExit(4)
    calibration = HandCalibration.load(args.calibration) if args.calibration else None
    hand = SerialHand(args.port, args.baud, calibration).start()
    first = hand.wait(0.0, args.startup_timeout)
    if first is None:  # not ready: `coda up` says so at once, rather than a teach later
        log.error("hand-bridge: no reading from the hand on %s within %g s (%s); it must run "
                  "the sketch of docs/hand.md", args.port, args.startup_timeout,
                  hand.trouble or "no data")
        hand.close()
        raise SystemExit(4)
    log.info("%s: the hand answers; calibration %s", args.port,
             args.calibration or "nominal (no --calibration)")
    bridge = Bridge(hand, args)
    state = StateSender(svc, hand_id)
    keys = svc.keys

    def publish_state(r) -> None:
        stalled = np.abs(r.flex_deg - bridge.command) > 15.0  # held back, or a servo stuck
        state.send(r.t, r.flex_deg, r.fsr_n, 0.0, stalled)  # 0: the InMoov has no palm sensor

    def on_cmd(msg: dict) -> None:
        if msg.get("wrist_deg"):
            log.warning("hand_cmd %d: wrist_deg ignored (the bridge drives five servos)",
                        msg["seq"])
        r = bridge.move(msg["angles_deg"], msg.get("force_limit_n"),
                        msg.get("settle_s", args.settle))
        state.cmd_seq = msg["seq"]
        publish_state(r)

    def tick() -> None:
        bridge.hold()
        r = hand.fresh(args.reading_timeout)
        if r is not None:
            publish_state(r)

    def on_scene(msg: dict) -> dict:
        action = msg["action"]
        result: dict = {}
        if action == "place":
            if not msg.get("object"):
                raise schemas.MessageError("scene.object: place needs an object spec")
            bridge.reading()  # a hand that does not answer is refused before anyone waits
            log.info("place %s in the open hand (%g s)", msg["object"], args.place_wait)
            time.sleep(args.place_wait)
            bridge.peak_force_n = np.zeros(N_FINGERS)
            state.object = msg["object"]
            result = {"jitter": [0.0, 0.0, 0.0]}
        elif action == "lift":
            t0 = time.monotonic()
            fsr = [bridge.reading().fsr_n]
            while time.monotonic() - t0 < args.hold:
                t = time.monotonic()
                fsr.append(bridge.reading(t).fsr_n)
                bridge.hold()  # the force limits hold while the grasp is judged
                time.sleep(max(0.0, 1.0 / args.control_hz - (time.monotonic() - t)))
            held = held_by_contact(np.array(fsr), args.contact)
            damage = damaged(bridge.peak_force_n)
            result = {
                "success": held and not damage,
                "held": held,
                "damage": damage,
                "lift_m": 0.0,  # no arm: the grasp is held in place, not lifted
                "slip_m": 0.0,
                "in_hand": held,
                "judged_by": "contact",
                "peak_force_n": bridge.peak_force_n.tolist(),
            }
        elif action == "open":
            bridge.move(np.zeros(N_FINGERS), None, args.settle)
        state.cmd_seq = -1
        reply = schemas.make("scene_reply", hand=hand_id, action=action, result=result)
        r = hand.fresh(args.reading_timeout)
        if r is not None:
            publish_state(r)
        return reply

    svc.subscribe(keys.hand_cmd(hand_id), "hand_cmd", on_cmd, inline=False)
    svc.queryable(keys.hand_scene(hand_id), "scene", on_scene)
    svc.every(1.0 / args.rate, tick)
    return hand.close


def main(argv: list[str] | None = None) -> int:
    return run_service(
        SERVICE, "CODA hand bridge: a real hand on a serial port", build, add_args, argv,
        check=check, module="hand.bridge",
    )


if __name__ == "__main__":
    sys.exit(main())
