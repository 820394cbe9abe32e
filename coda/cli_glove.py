"""`coda glove ...`: read a recording's antigen, make a synthetic one, calibrate a serial glove.

`register(subparsers)` adds the `glove` command and returns its own subparsers, so that the
bus-side `glove replay` can be added beside `extract` and `calibrate`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from coda.argparsing import EXIT_BAD_INPUT, spec_text
from services.glove.calibration import DEFAULT_WEIGHTS_N, CalibrationError, calibrate
from services.glove.options import add_window_options, object_flag, read_options
from services.glove.options import read_demo as options_read_demo
from services.glove.recording import Extraction, RecordingError
from services.glove.serial_glove import DEFAULT_BAUD, GloveTimeout, SerialGlove
from shared.ranges import FINGERS

READ_SECONDS = 3.0


def register(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Add `glove extract` and `glove calibrate`; return the glove command's subparsers."""
    glove = subparsers.add_parser("glove", help="glove recordings, antigens and calibration")
    sub = glove.add_subparsers(dest="glove_command", required=True)

    ext = sub.add_parser(
        "extract",
        help="print the antigen the glove source would publish for a recording",
        description="A JSON antigen is read as is; a CSV or JSONL recording gives the mean of "
        "its stable window (readings steady while gripping).",
    )
    ext.add_argument("file", metavar="FILE", help="JSON antigen, CSV or JSONL recording")
    ext.add_argument("--json", action="store_true", help="print the extraction as JSON")
    ext.add_argument(
        "--object", metavar="SPEC", type=spec_text,
        help="the object grasped (written into the antigen)"
    )
    add_window_options(ext)
    ext.set_defaults(func=run_extract)

    syn = sub.add_parser(
        "synth",
        help="write one synthetic demonstration (CSV) from the teacher",
        description="A seeded person grasps the object as people do: the grasp type and the "
        "force follow the object; the recording has a rest, a reach, a drifting hold and "
        "sometimes a release. `coda glove extract FILE` reads it back to the hold.",
    )
    syn.add_argument("--object", required=True, metavar="NAME|SPEC", help="object name or spec")
    syn.add_argument("--person", required=True, type=int, metavar="SEED", help="person seed")
    syn.add_argument(
        "--out", required=True, metavar="FILE", help="CSV recording to write (.csv or .txt)"
    )
    syn.add_argument(
        "--seed", type=int, default=0, metavar="N", help="demonstration seed (default 0)"
    )
    syn.add_argument(
        "--format",
        choices=("coda", "vmg30"),
        default="coda",
        help="this project's CSV (default) or a VMG30 text export",
    )
    syn.set_defaults(func=run_synth)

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


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr)


def read_demo(args: argparse.Namespace, path: str) -> tuple[Extraction, str]:
    """A demonstration file read as `coda teach` reads DEMO (`options.read_demo`), its
    glitch frames warned about on stderr; the extraction and its object's spec."""
    ex = options_read_demo(args, path, warn=_warn)
    return ex, ex.object


def run_extract(args: argparse.Namespace) -> int:
    try:
        options = read_options(args)
        extraction = options.extract(args.file, object=args.object, warn=_warn)
        if args.object:
            object_flag("--object", args.object)  # checked as teach and replay check it
    except (RecordingError, ValueError) as exc:
        print(f"coda glove extract: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(extraction.to_dict(), indent=2))
    else:
        print(describe(extraction))
    return 0


READ_AS = {  # suffixes services.glove.recording reads as something synth does not write
    ".json": "a JSON antigen",
    ".jsonl": "JSON lines",
    ".ndjson": "JSON lines",
    ".tsv": "tab-separated text",
}


def _refused_by_hand(spec) -> str | None:
    """Why the simulated hand would refuse to place `spec` (too wide for it), or None."""
    from services.hand.sim import HandSim
    from shared.objects import ObjectSpecError

    sim = HandSim()
    try:
        sim.place(spec)
    except ObjectSpecError as exc:
        return str(exc)
    finally:
        sim.close()
    return None


def run_synth(args: argparse.Namespace) -> int:
    from services.glove.recording import write_csv
    from services.glove.teacher import Person, demonstrate
    from services.glove.vmg30 import write_vmg30
    from shared.objects import ObjectSpecError, parse_object_spec, read_file_size
    from shared.ranges import int_at_least

    try:
        spec = parse_object_spec(args.object)
        unsized = None
        if spec.shape in ("mesh", "urdf"):  # the teacher sizes its grasp from the file
            unsized = read_file_size(spec)[1]
    except ObjectSpecError as exc:
        print(f"coda glove synth: --object: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for flag, value in (("--person", args.person), ("--seed", args.seed)):
        try:
            int_at_least(flag, value, 0)
        except ValueError as exc:
            print(f"coda glove synth: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    read_as = READ_AS.get(Path(args.out).suffix.lower())
    if read_as:  # the readers choose by suffix: such a file would not be read back as written
        print(
            f"coda glove synth: --out {args.out}: synth writes comma-separated text, which "
            f"a {Path(args.out).suffix} file is not read as (it is read as {read_as}); "
            "name it .csv (or .txt)",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    if unsized:
        print(f"coda glove synth: warning: {unsized}; the grasp is sized from the scale alone "
              f"({spec.scale:g} m across)", file=sys.stderr)
    refused = _refused_by_hand(spec)
    if refused:  # a person may still demonstrate it, for another hand: said, not refused
        print(f"coda glove synth: warning: the simulated hand refuses this object ({refused}); "
              "a teach of the recording fails with that reason", file=sys.stderr)
    person = Person.from_seed(args.person)
    rec = demonstrate(spec, person, seed=args.seed)
    try:
        (write_vmg30 if args.format == "vmg30" else write_csv)(rec, args.out)
    except OSError as exc:
        print(f"coda glove synth: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    unread = _read_back(args.out, args.format)
    if unread:
        print(f"coda glove synth: warning: {unread}", file=sys.stderr)
    hold = rec.meta["hold_glove"]
    print(
        f"wrote {args.out}: {spec} by {person.name} (seed {args.seed}), "
        f"{len(rec)} frames at {person.rate_hz:g} Hz; "
        f"{rec.meta['grasp']} grasp, hold "
        + ", ".join(f"{a:.0f}" for a in hold[:, 0])
        + " deg, "
        + ", ".join(f"{f:.1f}" for f in hold[:, 1])
        + " N as the glove reads it (its pressure sensors read a little at rest); the person "
        f"pressed at most {float(np.max(rec.meta['peak_pressed_n'])):.2f} N"
    )
    return 0


def _read_back(path: str, fmt: str) -> str | None:
    """Why `coda glove extract` (and a teach) would find no hold in a recording synth wrote,
    with the flag that reads it, or None when the defaults read it. A person holding an
    object that breaks below a newton presses less than a hold is found at by default."""
    from services.glove.recording import RecordingError, StableWindowConfig, extract

    glove = "vmg30" if fmt == "vmg30" else "coda"
    try:
        extract(path, glove=glove)
        return None
    except RecordingError as exc:
        refusal = str(exc)
    for light in (0.2, 0.1, 0.05):
        try:
            extract(path, StableWindowConfig(light_grip_n=light), glove=glove)
        except RecordingError:
            continue
        return (f"{refusal}; it is read back with --light-grip {light:g} (give that flag to "
                "`coda glove extract`, `coda teach` and `coda bench grasp --demo`)")
    return f"{refusal}; the recording is not read back as a grasp with any light grip"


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
    hold = extraction.hold
    if w is None:
        lines.append("JSON antigen (no frames)")
    else:
        if hold is not None:
            lines.append(hold.why)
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
