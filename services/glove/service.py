"""Glove source service: publishes each antigen once, with a unique id and a sequence number.

Sources: a recording replayed from a file (`--file`), an Arduino glove on a serial port
(`--port`, with `--calibration`), the synthetic teacher (`--teacher SPEC`), and always the
`glove/<id>/demo` queryable through which `coda teach` hands in a demonstration.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
import uuid

import numpy as np

from services.glove.recording import RecordingError, extract, extract_recording
from shared import schemas
from shared.ranges import int_at_least
from shared.runner import Service, run_service

log = logging.getLogger("coda")


def add_args(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--file", help="replay this recording (JSON antigen, CSV or JSONL) once")
    src.add_argument("--port", help="read an Arduino glove on this serial port")
    src.add_argument("--teacher", metavar="SPEC", help="demonstrate this object synthetically")
    parser.add_argument("--object", help="object spec to attach to antigens from --port/--file")
    parser.add_argument("--calibration", help="calibration file for --port")
    parser.add_argument("--baud", type=int, default=115200)
    parser.add_argument(
        "--rearm",
        type=float,
        default=3.0,
        help="seconds after a serial antigen before the next grasp is captured",
    )
    parser.add_argument("--person", type=int, default=1, help="teacher's person seed")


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
        msg = source.publish(
            req["posture"],
            req.get("object"),
            person=req.get("person"),
            source=req.get("source"),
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

        def replay() -> None:
            try:
                ex = extract(args.file)
            except RecordingError as exc:
                log.error("%s", exc)
                return
            source.publish(
                ex.antigen,
                args.object or ex.object,
                person=ex.person,
                source=ex.source,
                window=ex.window.to_dict() if ex.window else None,
            )

        svc.every(0.5, once(replay))
    elif args.teacher:
        from services.glove.teacher import Person, demonstrate
        from shared.objects import parse_object_spec

        def teach() -> None:
            spec = parse_object_spec(args.teacher)
            rec = demonstrate(spec, Person.from_seed(args.person), seed=args.person)
            ex = extract_recording(rec)
            source.publish(ex.antigen, str(spec), person=f"p{args.person}", source="teacher")

        svc.every(0.5, once(teach))
    elif args.port:
        threading.Thread(
            target=serial_loop, args=(args, svc, source), daemon=True, name="serial-glove"
        ).start()


def serial_loop(args: argparse.Namespace, svc: Service, source: GloveSource) -> None:
    """One antigen per stable grasp; after each, wait `--rearm` seconds for the hand to open."""
    from services.glove.calibration import Calibration
    from services.glove.serial_glove import SerialGlove, capture_antigen

    calibration = Calibration.load(args.calibration) if args.calibration else None
    glove = SerialGlove(args.port, args.baud, calibration)
    frames = glove.frames(stop=svc.stop_event)
    while not svc.stop_event.is_set():
        try:
            ex = capture_antigen(frames, source=args.port, object=args.object)
        except RecordingError as exc:
            log.warning("%s", exc)
            continue
        source.publish(
            ex.antigen,
            args.object,
            source=args.port,
            window=ex.window.to_dict() if ex.window else None,
        )
        svc.stop_event.wait(args.rearm)
        glove.discard_pending()


def _check(args) -> None:
    int_at_least("--person", args.person, 0)


def main(argv: list[str] | None = None) -> int:
    return run_service("glove", "CODA glove source", build, add_args, argv, check=_check)
