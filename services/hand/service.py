"""Hand simulator service: servo commands in, sensor state out, grasp trials on request.

Two pybullet worlds per process: the live hand that the trainer drives step by step over
`hand/<id>/cmd` and `hand/<id>/state` (its scene placed and lifted through `hand/<id>/scene`),
and a trial world that answers batches on `hand/<id>/trial` without disturbing the live one.
A real hand's bridge (services/hand/bridge.py) serves the same cmd/state/scene keys, but no
trials, under a liveliness service of its own (docs/hand.md, *A real hand*).
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np

from services.hand.objects import restrict_object_files
from services.hand.sim import HandSim
from services.hand.states import StateSender
from shared import schemas
from shared.objects import ObjectSpecError, parse_object_spec
from shared.runner import Service, check_numbers, run_service

log = logging.getLogger("coda")


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=20.0, help="state messages per second")
    parser.add_argument(
        "--settle",
        type=float,
        default=0.1,
        help="simulated seconds stepped after each command before the state reply",
    )
    parser.add_argument(
        "--objects-dir",
        action="append",
        metavar="DIR",
        help="open mesh: and urdf: files only under DIR (repeatable) and pybullet_data; "
        "`coda up --secure` gives DATA_DIR/objects (default: any file)",
    )


def build(args: argparse.Namespace, svc: Service):
    hand_id = svc.instance
    if args.objects_dir:
        restrict_object_files(args.objects_dir)
        for folder in args.objects_dir:
            if not os.path.isdir(folder):
                log.warning("--objects-dir %s does not exist (yet): until it does, mesh: and "
                            "urdf: files open only from pybullet_data", folder)
    live = HandSim()
    trials = HandSim()
    state = StateSender(svc, hand_id)
    keys = svc.keys

    def publish_state() -> None:
        r = live.read()
        state.send(time.time(), r.flex_deg, r.fsr_n, r.palm_force_n, r.stalled)

    def on_cmd(msg: dict) -> None:
        live.command(msg["angles_deg"], msg.get("force_limit_n"), msg.get("wrist_deg", 0.0))
        live.step(live.params.steps(msg.get("settle_s", args.settle)))
        state.cmd_seq = msg["seq"]
        publish_state()

    def tick() -> None:
        live.step(live.params.steps(1.0 / args.rate))
        publish_state()

    def on_trial(msg: dict) -> dict:
        if len(msg["postures"]) > schemas.MAX_TRIALS_PER_REQUEST:
            raise schemas.MessageError(
                f"trial_request.postures: {len(msg['postures'])} trials in one request (at most "
                f"{schemas.MAX_TRIALS_PER_REQUEST}; split the batch)"
            )
        if len(msg["seeds"]) != len(msg["postures"]):
            raise schemas.MessageError(
                f"trial_request.seeds: {len(msg['seeds'])} seeds for "
                f"{len(msg['postures'])} postures"
            )
        t0 = time.perf_counter()
        try:
            results = trials.trials(msg["object"], msg["postures"], msg["seeds"], msg["jitter_m"])
        except ObjectSpecError as exc:
            raise schemas.MessageError(
                f"trial_request.object: {exc}", schemas.MessageError.OBJECT
            ) from None
        except ValueError as exc:
            raise schemas.MessageError(f"trial_request.object: {exc}") from None
        log.info(
            "ran %d trials on %s in %.2f s", len(results), msg["object"], time.perf_counter() - t0
        )
        return schemas.make("trial_reply", hand=hand_id, results=[r.to_dict() for r in results])

    def on_scene(msg: dict) -> dict:
        action = msg["action"]
        result: dict = {}
        try:
            if action == "place":
                if not msg.get("object"):
                    raise ValueError("scene.object: place needs an object spec")
                spec = parse_object_spec(msg["object"])
                jitter = live.place(
                    spec, seed=msg.get("seed", 0), jitter_m=msg.get("jitter_m", 0.0)
                )
                state.object = str(spec)
                result = {"jitter": list(jitter)}
            elif action == "lift":
                result = dict(live.lift_test())
                result["peak_force_n"] = np.asarray(live.peak_force_n, float).tolist()
            elif action == "open":
                live.command(np.zeros(5))
                live.step(live.params.steps(0.3))
        except ObjectSpecError as exc:
            raise schemas.MessageError(str(exc), schemas.MessageError.OBJECT) from None
        except ValueError as exc:
            raise schemas.MessageError(str(exc)) from None
        state.cmd_seq = -1
        reply = schemas.make("scene_reply", hand=hand_id, action=action, result=result)
        publish_state()  # the scene's new state (cmd_seq -1: it answers no command)
        return reply

    svc.subscribe(keys.hand_cmd(hand_id), "hand_cmd", on_cmd)
    svc.queryable(keys.hand_trial(hand_id), "trial_request", on_trial)
    svc.queryable(keys.hand_scene(hand_id), "scene", on_scene)
    svc.every(1.0 / args.rate, tick)

    def close() -> None:
        live.close()
        trials.close()

    return close


def check(args: argparse.Namespace) -> None:
    """The flags, before the simulator starts: a rate of 0 or nan would stop or spin its state
    timer. An --objects-dir that is a file is refused; one not made yet is allowed (`coda up
    --secure` names DATA_DIR/objects whether or not it exists), and build() says so."""
    check_numbers(args, positive=("rate",), non_negative=("settle",))
    for folder in args.objects_dir or ():
        if os.path.exists(folder) and not os.path.isdir(folder):
            raise ValueError(f"--objects-dir {folder}: not a directory")


def main(argv: list[str] | None = None) -> int:
    return run_service("hand", "CODA hand simulator (pybullet)", build, add_args, argv,
                       check=check)
