"""Glove source service: publishes each antigen once, with a unique id and a sequence number.

Sources: a recording replayed from a file (`--file`), an Arduino glove on a serial port
(`--port`, with `--calibration`), the synthetic teacher (`--teacher SPEC`), and always the
`glove/<id>/demo` queryable through which `coda teach` hands in a demonstration. The file,
the serial glove and the teacher read their takes with the same flags as `coda glove
extract` (`services.glove.options`). Every flag is checked before the service starts.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
import uuid

import numpy as np

from services.glove.options import add_window_options, object_flag, read_demo, window_config
from services.glove.recording import RecordingError, extract_recording
from shared import schemas
from shared.ranges import int_at_least
from shared.runner import Service, as_given, run_service

log = logging.getLogger("coda")
PROG = "python -m services.glove"
EXIT_READER_FAILED = 1  # the serial reader died: exit so that `coda up` restarts the service
EXIT_GRACE_S = 3.0  # how long a failed reader waits for the clean stop before forcing the exit


def add_args(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group()
    src.add_argument(
        "--file",
        metavar="FILE",
        help="publish this demonstration once (JSON antigen, CSV, JSONL or VMG30 recording, "
        "read as `coda glove extract` reads it)",
    )
    src.add_argument(
        "--port",
        metavar="DEV",
        help="read an Arduino glove on this serial port or pyserial URL: one antigen per "
        "stable grasp",
    )
    src.add_argument("--teacher", metavar="SPEC", help="demonstrate this object synthetically")
    parser.add_argument(
        "--object",
        metavar="SPEC",
        help="the object grasped: needed with --port, and with a --file that names none "
        "(it replaces the file's)",
    )
    parser.add_argument(
        "--calibration",
        metavar="FILE",
        help="with --port: the glove's calibration (`coda glove calibrate --out`; default "
        "nominal); with --file: a VMG30 scaling",
    )
    parser.add_argument(
        "--baud", type=int, default=115200, help="with --port: baud rate (default %(default)s)"
    )
    parser.add_argument(
        "--rearm",
        type=float,
        default=3.0,
        help="seconds after a serial antigen before the next grasp is captured "
        "(default %(default)g)",
    )
    parser.add_argument("--person", type=int, default=1, help="teacher's person seed")
    add_window_options(parser, calibration=False, flat=True)


class GloveSource:
    """Numbers antigens and publishes them; one instance per glove id."""

    def __init__(self, svc: Service, glove: str):
        self.svc, self.glove, self.seq = svc, glove, 0
        self._lock = threading.Lock()
        # kept until memory answers (a recall) or says it could not record it (stored)
        self._send = svc.hand_over("memory", [svc.keys.recall("*"), svc.keys.stored("*")])

    def publish(self, posture: np.ndarray, object_spec: str | None, **meta) -> dict:
        with self._lock:
            seq = self.seq
            self.seq += 1
        antigen_id = f"{self.glove}-{uuid.uuid4().hex[:8]}-{seq}"
        msg = schemas.make(
            "antigen",
            antigen_id=antigen_id,
            glove=self.glove,
            seq=seq,
            posture=np.asarray(posture, float),
            t=time.time(),
            object=object_spec,
            **{k: v for k, v in meta.items() if v is not None},
        )
        self._send(antigen_id, self.svc.keys.antigen(self.glove, seq), msg)
        log.info("antigen %s published (object %s)", antigen_id, object_spec)
        return msg


def build(args: argparse.Namespace, svc: Service):
    source = GloveSource(svc, svc.instance)

    def on_demo(req: dict) -> dict:
        if not req.get("object"):  # memory would keep it as a class of no object
            raise schemas.MessageError("demo_request: no object; name what was grasped")
        msg = source.publish(
            req["posture"],
            req.get("object"),
            person=req.get("person"),
            source=req.get("source"),
            recorded_with=req.get("recorded_with"),
            window=req.get("window"),
        )
        return schemas.make(
            "demo_reply",
            antigen_id=msg["antigen_id"],
            glove=source.glove,
            seq=msg["seq"],
            t=msg["t"],
        )

    svc.queryable(svc.keys.glove_demo(source.glove), "demo_request", on_demo)

    def once(fn):
        fired = []

        def run() -> None:
            if not fired:
                fired.append(True)
                fn()

        return run

    if args.file:
        ex, warnings = args.glove_take  # read by _check, before the service started
        for text in warnings:
            log.warning("%s", text)

        def replay() -> None:
            source.publish(
                ex.antigen,
                ex.object,
                person=ex.person,
                source=ex.source,
                recorded_with=ex.glove,
                window=ex.window.to_dict() if ex.window else None,
            )

        svc.every(0.5, once(replay))
    elif args.teacher:
        from services.glove.teacher import Person, demonstrate

        spec, config = args.glove_take

        def teach() -> None:
            rec = demonstrate(spec, Person.from_seed(args.person), seed=args.person)
            ex = extract_recording(rec, config)
            source.publish(ex.antigen, str(spec), person=f"p{args.person}", source="teacher")

        svc.every(0.5, once(teach))
    elif args.port:
        failed = threading.Event()
        threading.Thread(
            target=serial_reader, args=(args, svc, source, failed), daemon=True, name="serial-glove"
        ).start()

        def teardown() -> None:
            if failed.is_set():
                _exit(EXIT_READER_FAILED)

        return teardown
    return None


def _exit(code: int) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def serial_reader(
    args: argparse.Namespace, svc: Service, source: GloveSource, failed: threading.Event
) -> None:
    """`serial_loop`, and if it dies, the process with it (exit 1): a glove source whose reader
    is gone would stay live and publish nothing, and `coda up` restarts a service that exits."""
    try:
        serial_loop(args, svc, source)
    except Exception:
        log.exception("%s: the serial glove reader failed; exiting to be restarted", args.port)
        failed.set()
        svc.stop()  # the clean stop exits EXIT_READER_FAILED through the teardown ...
        time.sleep(EXIT_GRACE_S)
        _exit(EXIT_READER_FAILED)  # ... unless a handler holds it up


def serial_loop(args: argparse.Namespace, svc: Service, source: GloveSource) -> None:
    """One antigen per stable grasp; after each, wait `--rearm` seconds for the hand to open.
    A take that gave no antigen is logged with why as soon as the hand is back at rest."""
    from services.glove.serial_glove import SerialGlove, capture_antigen

    calibration, config = args.glove_take
    glove = SerialGlove(args.port, args.baud, calibration)
    frames = glove.frames(stop=svc.stop_event)

    def refused(why: str) -> None:
        log.warning("%s: %s", args.port, why)

    while not svc.stop_event.is_set():
        try:
            ex = capture_antigen(
                frames, config, source=args.port, object=args.object, on_refused=refused
            )
        except RecordingError:
            if svc.stop_event.is_set():  # stopping ends the frames; the take cut short is moot
                return
            raise
        source.publish(
            ex.antigen,
            args.object,
            source=args.port,
            window=ex.window.to_dict() if ex.window else None,
        )
        svc.stop_event.wait(args.rearm)
        glove.discard_pending()


def _prepare(args: argparse.Namespace) -> None:
    """Check every flag and read what the source needs (`args.glove_take`); ValueError with
    one line naming the flag or file, before anything starts."""
    int_at_least("--person", args.person, 0)
    int_at_least("--baud", args.baud, 1)
    if not args.rearm >= 0:
        raise ValueError(f"--rearm must be a number >= 0, got {args.rearm:g}")
    config = window_config(args)
    if args.object is not None and not (args.port or args.file):
        raise ValueError("--object goes with --port or --file (--teacher SPEC names its object)")
    if not args.file:
        if args.calibration and not args.port:
            raise ValueError("--calibration goes with --port or --file")
        for flag, given in (("--glove", args.glove != "auto"), ("--mapping", args.mapping)):
            if given:
                raise ValueError(f"{flag} is for reading a --file")
    if args.file:
        warnings: list[str] = []
        args.glove_take = (read_demo(args, args.file, warn=warnings.append), warnings)
    elif args.teacher:
        from shared.objects import parse_object_spec

        args.glove_take = (parse_object_spec(object_flag("--teacher", args.teacher)), config)
    elif args.port:
        from services.glove.calibration import Calibration

        if not args.object:
            raise ValueError("--port needs --object SPEC: a live glove cannot say what it grasps")
        args.object = object_flag("--object", args.object)
        calibration = Calibration.load(args.calibration) if args.calibration else None
        args.glove_take = (calibration, config)


def _check(args: argparse.Namespace) -> None:
    try:
        _prepare(args)
    except ValueError as exc:  # RecordingError, CalibrationError and ObjectSpecError too
        print(f"{PROG}: error: {as_given(args, str(exc))}", file=sys.stderr)
        raise SystemExit(2) from None


def main(argv: list[str] | None = None) -> int:
    return run_service("glove", "CODA glove source", build, add_args, argv, check=_check)
