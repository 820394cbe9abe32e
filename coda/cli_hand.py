"""`coda hand calibrate` (the sensors' calibration of a real hand on a serial port) and
`coda hand serve` (its bridge onto the bus)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from coda.argparsing import EXIT_BAD_INPUT
from services.glove.calibration import CalibrationError
from services.hand.serial_hand import DEFAULT_BAUD, SerialHand, calibrate_hand
from shared.ranges import FINGERS, N_FINGERS


def register(subparsers: argparse._SubParsersAction) -> None:
    hand = subparsers.add_parser("hand", help="a real hand on a serial port (docs/hand.md)")
    sub = hand.add_subparsers(dest="hand_command", required=True)
    cal = sub.add_parser(
        "calibrate",
        help="measure a real hand's position feedback and unloaded FSRs (the hand empty)",
        description="Opens every finger to --servo-open, then closes it to --servo-closed, "
        "and writes the calibration the hand bridge reads with --calibration FILE. Nothing "
        "may be in the hand: it closes fully.",
    )
    cal.add_argument("--port", required=True, metavar="DEV", help="serial device or pyserial URL")
    cal.add_argument("--baud", type=int, default=DEFAULT_BAUD, help="default %(default)s")
    cal.add_argument("--out", required=True, metavar="FILE", help="calibration JSON to write")
    cal.add_argument(
        "--servo-open", default="0,0,0,0,0", metavar="DEG,..",
        help="servo angles (0..180) of straight fingers, thumb to little (default %(default)s)",
    )
    cal.add_argument(
        "--servo-closed", default="180,180,180,180,180", metavar="DEG,..",
        help="servo angles of fingers curled 90 deg (default %(default)s)",
    )
    cal.add_argument(
        "--settle", type=float, default=1.5, metavar="S",
        help="seconds for the fingers to get there before reading (default %(default)g)",
    )
    cal.set_defaults(func=run_calibrate)
    srv = sub.add_parser(
        "serve",
        help="run the hand bridge: a real hand on a serial port, on the bus",
        description="Runs the hand bridge in this process (python -m services.hand.bridge); "
        "every flag after serve goes to it, e.g. coda hand serve --port /dev/ttyACM0 "
        "(`coda hand serve -- --help` lists them; docs/hand.md, *A real hand*)",
    )
    srv.add_argument("service_args", nargs=argparse.REMAINDER)
    srv.set_defaults(func=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    from services.hand.bridge import main as bridge_main

    return bridge_main([a for a in args.service_args if a != "--"])


def _angles(text: str, flag: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ValueError(f"{flag} {text!r}: not numbers") from None
    if len(values) != N_FINGERS:
        raise ValueError(f"{flag} {text!r}: {len(values)} angles, want {N_FINGERS}")
    return values


def run_calibrate(args: argparse.Namespace) -> int:
    who = "coda hand calibrate"
    try:
        servo_open = _angles(args.servo_open, "--servo-open")
        servo_closed = _angles(args.servo_closed, "--servo-closed")
    except ValueError as exc:
        print(f"{who}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out_dir = Path(args.out).resolve().parent
    if not out_dir.is_dir() or not os.access(out_dir, os.W_OK):
        print(f"{who}: --out {args.out}: {out_dir} is not a directory this user may write "
              "(checked before the hand moves)", file=sys.stderr)
        return EXIT_BAD_INPUT
    hand = SerialHand(args.port, args.baud).start()
    try:
        print(f"{who}: the hand on {args.port} opens, then closes fully: keep it empty",
              flush=True)
        calibration = calibrate_hand(hand, servo_open, servo_closed, settle_s=args.settle)
    except CalibrationError as exc:  # also a bad --servo-* pair, as a ValueError subclass
        print(f"{who}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"\n{who}: aborted", file=sys.stderr)
        return 1
    finally:
        hand.close()
    calibration.save(args.out)
    s = calibration.sensors
    for i, finger in enumerate(FINGERS):
        print(f"  {finger:<7} position {s.flex_open[i]:6.0f} -> {s.flex_closed[i]:6.0f} counts,"
              f" FSR x0 {s.fsr_x0[i]:.3f}")
    print(f"calibration written to {args.out}; run the bridge with --calibration {args.out}")
    return 0
