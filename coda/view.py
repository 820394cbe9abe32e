"""`coda view`: watch a running system learn, in Rerun (a live viewer or a saved .rrd file).

`coda view` is a subscriber like any other on the bus: it logs what it sees, as it happens,
under these entity paths (`<finger>` is thumb..little, `<hand>` a hand simulator's id):

- `hand/<hand>/flex_deg/<finger>`, `hand/<hand>/fsr_n/<finger>` — the hand's joints and
  fingertip forces, from `<p>/hand/<hand>/state` (timelines `time` and `hand_seq`);
- `antigen/<finger>` — the demonstration, one point (angle deg, force N) per finger;
- `clones/<finger>` — the cloner's batch from `<p>/antibodies/<antigen>`;
- `repertoire/passed/<finger>` and `repertoire/failed/<finger>` — the evaluator's repertoire from
  `<p>/repertoire/<antigen>`, split by the grasp trial; `repertoire/success_rate`;
- `rewards/expected` — the repertoire's expected rewards (a bar chart), `rewards/best`;
- `best/<finger>` — the antibody the trainer drove the hand to;
- `sarsa/learning_curve` — the trainer's SARSA learning curve from `<p>/outcome/<antigen>`
  (mean return per bin of training episodes, on the `sarsa_bin` timeline), `outcome/success`;
- `recall/affinity_distance` — memory's answer: Eq. 4 distance to the nearest class (0 for
  an identical repeat);
- `hand/camera` — with `--camera`, a render of the best posture's grasp (headless
  TinyRenderer, run here, not on the bus);
- `log` — one line per event, as `coda teach` prints it.

Every demonstration advances the `teach` timeline. `--rrd FILE` saves instead of showing, so
it works without a display; `rerun FILE` opens the file later.
"""

from __future__ import annotations

import argparse
import os
import queue
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from shared.ranges import ANGLE, FINGERS, FORCE

APP_ID = "coda"
WATCHED = ("recall", "antibodies", "repertoire", "outcome")
GREEN, ORANGE, BLUE, RED = (40, 160, 60), (230, 120, 20), (70, 120, 200), (210, 30, 30)


class ViewError(RuntimeError):
    """The view cannot be opened (no viewer to show it in, a missing directory)."""


def open_recording(rrd: str | None = None, viewer_url: str | None = None, spawn: bool = True):
    """A Rerun recording stream that saves to `rrd`, or streams to a viewer (the one at
    `viewer_url`, or one spawned here)."""
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=f"coda-view-{os.getpid()}-{time.time_ns()}")
    if rrd:
        folder = Path(rrd).resolve().parent
        if not folder.is_dir():
            raise ViewError(f"--rrd {rrd}: no such directory {folder}")
        if Path(rrd).exists():  # said, not refused: `coda up --view` restarts its view child
            print(f"view: --rrd {rrd} exists; this recording replaces it", file=sys.stderr)
        rec.save(rrd)
    elif viewer_url:
        rec.connect_grpc(viewer_url)
    elif spawn:
        try:
            rec.spawn()
        except Exception as exc:  # no viewer binary or no display
            raise ViewError(
                f"could not start a Rerun viewer ({exc}); save to a file with --rrd FILE "
                "and open it with `rerun FILE` where there is a display"
            ) from None
    return rec


class LiveView:
    """Turns bus messages into Rerun entities; plain values in, no bus here (testable)."""

    def __init__(self, rec, camera: bool = False):
        self.rec = rec
        self.camera = camera
        self.teach = -1
        self.antigens: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._sim = None

    # -- helpers
    def _at(self, antigen_id: str | None = None) -> None:
        if antigen_id is not None and antigen_id not in self.antigens:
            self.teach += 1
            self.antigens[antigen_id] = self.teach
        self.rec.set_time("time", timestamp=time.time())
        self.rec.set_time("teach", sequence=max(self.antigens.get(antigen_id, self.teach), 0))

    def _count(self, kind: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1

    def _text(self, line: str, level: str = "INFO") -> None:
        import rerun as rr

        self.rec.log("log", rr.TextLog(line, level=level))

    def _postures(self, path: str, batch: np.ndarray, color, radius: float = 0.6) -> None:
        import rerun as rr

        batch = np.asarray(batch, float).reshape(-1, len(FINGERS), 2)
        for f, finger in enumerate(FINGERS):
            pts = np.column_stack([batch[:, f, ANGLE], batch[:, f, FORCE]])
            self.rec.log(f"{path}/{finger}", rr.Points2D(pts, colors=color, radii=radius))

    # -- one method per message family
    def hand_state(self, msg: dict) -> None:
        import rerun as rr

        self._count("hand_state")
        self.rec.set_time("time", timestamp=float(msg["t"]))
        self.rec.set_time("hand_seq", sequence=int(msg["seq"]))
        hand = msg["hand"]
        for f, finger in enumerate(FINGERS):
            self.rec.log(f"hand/{hand}/flex_deg/{finger}", rr.Scalars(float(msg["flex_deg"][f])))
            self.rec.log(f"hand/{hand}/fsr_n/{finger}", rr.Scalars(float(msg["fsr_n"][f])))

    def recall(self, msg: dict) -> None:
        import rerun as rr

        self._count("recall")
        self._at(msg["antigen_id"])
        self._postures("antigen", np.asarray(msg["antigen"])[None], RED, radius=1.5)
        if msg.get("affinity") is not None:  # absent: memory had no class to compare with
            self.rec.log("recall/affinity_distance", rr.Scalars(float(msg["affinity"])))
        if msg["hit"]:
            self._text(
                f"memory recalled class {msg['class_id']} "
                f"(affinity distance {msg['affinity']:.2f}; 0 is an identical repeat)"
            )
        elif msg.get("resumes"):
            self._text(
                f"memory: class {msg['class_id']} matched but cannot answer "
                f"({msg['resumes']}); its primary response runs again"
            )
        else:
            self._text(f"memory: no class near enough, new class {msg['class_id']}")

    def antibodies(self, msg: dict) -> None:
        self._count("antibodies")
        self._at(msg["antigen_id"])
        self._postures("clones", msg["antibodies"], BLUE, radius=0.3)
        self._postures("antigen", np.asarray(msg["antigen"])[None], RED, radius=1.5)
        self._text(f"cloner cloned {len(msg['antibodies'])} antibodies")

    def repertoire(self, msg: dict) -> None:
        import rerun as rr

        self._count("repertoire")
        self._at(msg["antigen_id"])
        batch = np.asarray(msg["antibodies"], float)
        ok = np.asarray(msg["trial_success"], bool) & ~np.asarray(msg["trial_damage"], bool)
        self._postures("repertoire/passed", batch[ok], GREEN, radius=0.8)
        self._postures("repertoire/failed", batch[~ok], ORANGE, radius=0.8)
        rewards = np.asarray(msg["expected_reward"], float)
        if len(rewards):
            self.rec.log("rewards/expected", rr.BarChart(np.sort(rewards)[::-1]))
            self.rec.log("rewards/best", rr.Scalars(float(rewards.max())))
        self.rec.log("repertoire/success_rate", rr.Scalars(float(msg["success_rate"])))
        self._text(
            f"evaluator repertoire of {len(batch)}: {100 * msg['success_rate']:.0f}% pass the "
            f"grasp trial ({msg['trials_used']} trials, {msg['generations']} generations)"
        )

    def outcome(self, msg: dict) -> None:
        import rerun as rr

        self._count("outcome")
        self._at(msg["antigen_id"])
        best = msg.get("best") or {}
        self.rec.log("outcome/success", rr.Scalars(1.0 if msg["success"] else 0.0))
        self.rec.log("outcome/latency_s", rr.Scalars(float(msg["latency_s"])))
        curve = (msg.get("stages") or {}).get("learning_curve") or []
        for i, value in enumerate(curve):
            self.rec.set_time("sarsa_bin", sequence=i)
            self.rec.log("sarsa/learning_curve", rr.Scalars(float(value)))
        self.rec.reset_time()
        self._at(msg["antigen_id"])
        if best:
            posture = np.column_stack([best["angles_deg"], best["forces_n"]])
            self._postures("best", posture[None], GREEN, radius=1.5)
            if self.camera:
                self._camera(msg.get("object"), posture)
        self._text(
            f"trainer {msg['response']} response, grasp "
            f"{'succeeded' if msg['success'] else 'failed'} after {msg['latency_s']:.2f} s",
            level="INFO" if msg["success"] else "WARN",
        )

    def _camera(self, obj: str | None, posture: np.ndarray) -> None:
        import rerun as rr

        if not obj:
            return
        import services.hand.sim as hand_sim  # first: it imports pybullet without its banner
        from services.hand.snapshot import render

        if self._sim is None:
            self._sim = hand_sim.HandSim()
        self._sim.place(obj, seed=0)
        self._sim.grasp(posture)
        self.rec.log("hand/camera", rr.Image(render(self._sim, width=320, height=240)))

    def handle(self, kind: str, msg: dict) -> None:
        getattr(self, kind)(msg)

    def close(self) -> None:
        if self._sim is not None:
            self._sim.close()
        self.rec.flush()

    def summary(self) -> str:
        if not self.counts:
            return "nothing seen"
        return ", ".join(f"{n} {kind}" for kind, n in sorted(self.counts.items()))


def subscribe(session, keys, sink: queue.Queue, hands: bool = True) -> list:
    """Subscribers that parse every watched message and put (kind, msg) on `sink`."""
    from shared import schemas
    from shared.keys import ANY

    subs = []
    kinds = [(k, getattr(keys, k)(ANY)) for k in WATCHED]
    if hands:
        kinds.append(("hand_state", keys.hand_state(ANY)))
    for kind, key in kinds:

        def on_sample(sample, kind=kind) -> None:
            try:
                sink.put((kind, schemas.parse(sample.payload.to_bytes(), kind)))
            except schemas.MessageError:
                pass  # the services report bad messages; the view only shows good ones

        subs.append(session.declare_subscriber(key, on_sample))
    return subs


def recording_contents(path: str | Path) -> dict[str, dict[str, list]]:
    """What a saved .rrd holds: {entity path: {component column: values, one per row}}.

    Rows of an entity are concatenated over chunks in file order; time columns are left
    out. Used by the tests to check what `coda view` logged."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(str(path)).store().stream():
        batch = chunk.to_record_batch()
        cols = out.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if name.startswith("rerun.controls") or name in chunk.timeline_names:
                continue
            cols.setdefault(name, []).extend(batch.column(name).to_pylist())
    return out


def run(args: argparse.Namespace) -> int:
    """`coda view`: subscribe to a running system and log what it sees until Ctrl-C,
    --duration or --outcomes."""
    from coda.client import Client, ClientError
    from shared.bus import BusError, config_from_args

    try:
        rec = open_recording(args.rrd, args.viewer_url)
    except ViewError as exc:
        print(f"coda view: {exc}", file=sys.stderr)
        return 2
    view = LiveView(rec, camera=args.camera)
    events: queue.Queue = queue.Queue()
    where = args.rrd or args.viewer_url or "a Rerun viewer"
    outcomes = 0
    try:
        with Client(config_from_args(args)) as client:
            subs = subscribe(client.session, client.keys, events, hands=not args.no_hand)
            print(
                f"coda view: watching {client.keys.prefix}/** "
                f"(hand states, antibodies, repertoires, recalls, outcomes) into {where}; "
                + (f"for {args.duration:g} s" if args.duration else "Ctrl-C stops"),
                file=sys.stderr,
                flush=True,
            )
            deadline = time.monotonic() + args.duration if args.duration else None
            # `coda up --view` stops its children with SIGTERM: end as Ctrl-C does, saving it all
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, signal.default_int_handler)
            try:
                while deadline is None or time.monotonic() < deadline:
                    try:
                        kind, msg = events.get(timeout=0.2)
                    except queue.Empty:
                        continue
                    view.handle(kind, msg)
                    if kind == "outcome":
                        outcomes += 1
                        if args.outcomes and outcomes >= args.outcomes:
                            break
            except KeyboardInterrupt:
                pass
            for sub in subs:
                sub.undeclare()
    except (BusError, ClientError) as exc:
        print(f"coda view: {exc}", file=sys.stderr)
        return 1
    finally:
        view.close()
    print(f"coda view: logged {view.summary()} to {where}")
    return 0


def add_view_args(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """--rrd, --viewer-url and --camera (for `coda view` and `coda teach --view`)."""
    p.add_argument(
        "--rrd",
        metavar="FILE",
        help=f"{prefix}save the recording to FILE (no display needed; open it with `rerun FILE`)"
        " instead of showing it in a Rerun viewer",
    )
    p.add_argument(
        "--viewer-url",
        metavar="URL",
        help="stream to a Rerun viewer already running at this gRPC URL "
        "(e.g. rerun+http://127.0.0.1:9876/proxy) instead of starting one",
    )
    p.add_argument(
        "--camera",
        action="store_true",
        help="also render each outcome's best grasp here (pybullet, headless) as hand/camera",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    from shared.bus import add_bus_args

    p = subparsers.add_parser(
        "view",
        help="live view of a running system in Rerun (or a saved .rrd)",
        description="Subscribes to a running system (`coda up`) and logs, as they happen, the "
        "hand's joints and fingertip forces, the clones and repertoire per finger, rewards, "
        "memory's recalls and the SARSA learning curve, to a Rerun viewer or to --rrd FILE. "
        "Start it before `coda teach`; it sees only what is published while it runs.",
    )
    add_view_args(p)
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="stop after S seconds (default: run until Ctrl-C)",
    )
    p.add_argument(
        "--outcomes",
        type=int,
        metavar="N",
        help="stop after N outcomes (teaches answered)",
    )
    p.add_argument("--no-hand", action="store_true", help="leave out the hand's state stream")
    add_bus_args(p)
    p.set_defaults(func=run)
