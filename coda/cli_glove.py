"""`coda glove ...`: read a recording's antigen, calibrate a serial glove.

`register(subparsers)` adds the `glove` command and returns its own subparsers, so that the
bus-side `glove replay` can be added beside `extract` and `calibrate`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from services.glove.calibration import DEFAULT_WEIGHTS_N, CalibrationError, calibrate
from services.glove.recording import (
    ColumnMapping,
    Extraction,
    RecordingError,
    StableWindowConfig,
    extract,
)
from services.glove.serial_glove import DEFAULT_BAUD, GloveTimeout, SerialGlove
from shared.ranges import FINGERS

EXIT_BAD_INPUT = 2
READ_SECONDS = 3.0


def register(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Add `glove extract` and `glove calibrate`; return the glove command's subparsers."""
    glove = subparsers.add_parser("glove", help="glove recordings, antigens and calibration")
    sub = glove.add_subparsers(dest="glove_command", required=True)
    defaults = StableWindowConfig()

    ext = sub.add_parser(
        "extract",
        help="print the antigen the glove source would publish for a recording",
        description="A JSON antigen is read as is; a CSV or JSONL recording gives the mean of "
        "its stable window (readings steady while gripping).",
    )
    ext.add_argument("file", metavar="FILE", help="JSON antigen, CSV or JSONL recording")
    ext.add_argument("--json", action="store_true", help="print the extraction as JSON")
    ext.add_argument("--mapping", metavar="MAP.json", help="column mapping for another glove")
    ext.add_argument(
        "--threshold",
        type=float,
        default=defaults.angle_threshold_deg,
        metavar="DEG",
        help="max std of each angle within a window (default %(default)g deg)",
    )
    ext.add_argument(
        "--force-threshold",
        type=float,
        default=defaults.force_threshold_n,
        metavar="N",
        help="max std of each force within a window (default %(default)g N)",
    )
    ext.add_argument(
        "--min-duration",
        type=float,
        default=defaults.min_duration_s,
        metavar="S",
        help="how long the readings must stay stable (default %(default)g s)",
    )
    ext.add_argument(
        "--grip-force",
        type=float,
        default=defaults.grip_force_n,
        metavar="N",
        help="min total fingertip force that counts as gripping; 0 for a glove without "
        "force sensors (default %(default)g N)",
    )
    ext.set_defaults(func=run_extract)

    cal = sub.add_parser(
        "calibrate",
        help="guided calibration of a serial glove (open hand, fist, known weights)",
    )
    cal.add_argument("--port", required=True, metavar="DEV", help="serial device or pyserial URL")
    cal.add_argument(
        "--baud", type=int, default=DEFAULT_BAUD, help="serial baud rate (default %(default)s)"
    )
    cal.add_argument("--out", required=True, metavar="FILE", help="calibration JSON to write")
    cal.add_argument(
        "--weights",
        default=",".join(f"{w:.3f}" for w in DEFAULT_WEIGHTS_N),
        metavar="N,N,..",
        help="known weights in newtons (default 100, 200, 500 g)",
    )
    cal.add_argument(
        "--fist-angle",
        type=float,
        default=90.0,
        metavar="DEG",
        help="flex angle a closed fist counts as (default %(default)g deg)",
    )
    cal.add_argument(
        "--seconds",
        type=float,
        default=READ_SECONDS,
        metavar="S",
        help="how long each step records (default %(default)g s)",
    )
    cal.add_argument("--glove", help="glove id stored in the calibration")
    cal.add_argument("--person", help="person id stored in the calibration")
    cal.set_defaults(func=run_calibrate)
    return sub


def run_extract(args: argparse.Namespace) -> int:
    try:
        config = StableWindowConfig(
            angle_threshold_deg=args.threshold,
            force_threshold_n=args.force_threshold,
            min_duration_s=args.min_duration,
            grip_force_n=args.grip_force,
        )
    except ValueError as exc:
        print(f"coda glove extract: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        mapping = ColumnMapping.load(args.mapping) if args.mapping else None
        extraction = extract(args.file, config, mapping)
    except RecordingError as exc:
        print(f"coda glove extract: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(extraction.to_dict(), indent=2))
    else:
        print(describe(extraction))
    return 0


def describe(extraction: Extraction) -> str:
    """The antigen as a small table, with where it came from."""
    about = ", ".join(
        f"{k} {v}"
        for k, v in (
            ("object", extraction.object),
            ("person", extraction.person),
            ("glove", extraction.glove),
        )
        if v
    )
    lines = [f"{extraction.source}" + (f" ({about})" if about else "")]
    w = extraction.window
    if w is None:
        lines.append("JSON antigen (no frames)")
    else:
        lines.append(
            f"stable window {w.start_s:.2f}..{w.end_s:.2f} s ({w.duration_s:.2f} s), "
            f"frames {w.start_index}..{w.end_index} of {extraction.frames}; "
            f"spread <= {w.spread_deg:.2f} deg, {w.spread_n:.3f} N"
        )
    lines.append(f"{'finger':<8}{'angle_deg':>10}{'force_n':>9}")
    for finger, (angle, force) in zip(FINGERS, extraction.antigen, strict=True):
        lines.append(f"{finger:<8}{angle:>10.2f}{force:>9.3f}")
    return "\n".join(lines)


def run_calibrate(args: argparse.Namespace) -> int:
    try:
        weights = [float(w) for w in args.weights.split(",") if w.strip()]
    except ValueError:
        print(f"coda glove calibrate: --weights {args.weights!r}: not numbers", file=sys.stderr)
        return EXIT_BAD_INPUT
    glove = SerialGlove(args.port, args.baud, reconnect_s=0.5)
    frames = glove.frames(idle_timeout_s=10.0)

    def read_frames() -> np.ndarray:
        counts = []
        glove.discard_pending()
        until = time.monotonic() + args.seconds
        print(f"  recording {args.seconds:g} s ...", flush=True)
        for frame in frames:
            counts.append(frame.counts)
            if time.monotonic() >= until:
                break
        return np.array(counts, dtype=np.float64)

    try:
        print(f"waiting for the glove on {args.port} ...", flush=True)
        next(frames)
        calibration = calibrate(
            read_frames,
            input,
            known_weights_n=weights,
            fist_angle_deg=args.fist_angle,
            glove=args.glove,
            person=args.person,
        )
    except (CalibrationError, GloveTimeout) as exc:
        print(f"coda glove calibrate: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (KeyboardInterrupt, EOFError):
        print("\ncoda glove calibrate: aborted", file=sys.stderr)
        return 1
    finally:
        frames.close()
    calibration.save(args.out)
    print(f"calibration written to {args.out}")
    return 0
