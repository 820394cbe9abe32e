"""`coda sim`: one grasp trial, a snapshot, or whether any closure holds an object; no bus."""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from shared.objects import ObjectSpecError, parse_object_spec
from shared.ranges import (
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    FINGERS,
    FORCE_MAX_N,
    FORCE_MIN_N,
    N_FINGERS,
)
from shared.schemas import MAX_JITTER_M, PLACEMENT_JITTER_M  # the trial request's limit, default

DEFAULT_OBJECT = "cube:0.05"
RANGES = {
    "angles": (ANGLE_MIN_DEG, ANGLE_MAX_DEG, "deg", "angle"),
    "forces": (FORCE_MIN_N, FORCE_MAX_N, "N", "force limit"),
}


class PostureError(ValueError):
    """Posture text that is not A1,..,A5[:F1,..,F5]."""


def parse_posture(text: str) -> np.ndarray:
    """'A1,..,A5' -> (5,) angles; 'A1,..,A5:F1,..,F5' -> (5, 2) [angle, force].

    A value outside the servo or force range (shared/ranges.py) is an error naming the finger,
    the value and the range: nothing is clamped behind the user's back."""
    parts = text.strip().split(":")
    if len(parts) > 2:
        raise PostureError(f"posture {text!r}: expected A1,..,A5[:F1,..,F5] (one ':' at most)")
    rows = []
    for part, what in zip(parts, ("angles", "forces")):
        items = [s.strip() for s in part.split(",")]
        if not part.strip():
            where = "no forces after ':'" if what == "forces" else "no angles"
            leave = " or leave out the ':'" if what == "forces" else ""
            raise PostureError(
                f"posture {text!r}: {where}; give {N_FINGERS} ({', '.join(FINGERS)}){leave}"
            )
        if len(items) != N_FINGERS:
            raise PostureError(
                f"posture {text!r}: {what} need {N_FINGERS} comma-separated numbers "
                f"({', '.join(FINGERS)}), got {len(items)}"
            )
        try:
            values = [float(s) for s in items]
        except ValueError:
            raise PostureError(f"posture {text!r}: {what} must be numbers") from None
        if not all(np.isfinite(values)):
            raise PostureError(f"posture {text!r}: {what} must be finite")
        lo, hi, unit, name = RANGES[what]
        for finger, value in zip(FINGERS, values):
            if not lo <= value <= hi:
                raise PostureError(
                    f"posture {text!r}: {finger} {name} {value:g} {unit} is outside the range "
                    f"{lo:g}..{hi:g} {unit}"
                )
        rows.append(values)
    if len(rows) == 1:
        return np.array(rows[0])
    return np.column_stack(rows)


def _inputs(args) -> tuple:
    try:
        spec = parse_object_spec(args.object)
        posture = parse_posture(args.posture)
        if args.seed < 0:
            raise PostureError(f"--seed must be 0 or more, got {args.seed}")
        jitter = getattr(args, "jitter", 0.0)
        if not 0.0 <= jitter <= MAX_JITTER_M:
            raise PostureError(f"--jitter {jitter:g} m is outside the range 0..{MAX_JITTER_M:g} m")
        png = getattr(args, "png", None)
        if png is not None:
            folder = os.path.dirname(os.path.abspath(png))
            if not os.path.isdir(folder):
                raise PostureError(f"--png {png}: no such directory {folder}")
            if not png.lower().endswith(".png"):
                raise PostureError(f"--png {png}: the file name must end in .png")
    except (ObjectSpecError, PostureError) as exc:
        print(f"coda sim {args.sim_command}: {exc}", file=sys.stderr)
        return None
    return spec, posture


def _table(result: dict) -> str:
    head = (
        f"object {result['object']}  seed {result['seed']}  "
        f"success {'yes' if result['success'] else 'no'}  "
        f"held {'yes' if result.get('held') else 'no'}  "
        f"broken {'YES' if result.get('broken') else 'no'}  "
        f"damage {'YES' if result['damage'] else 'no'}"
        + (f"  failed: {result['failure']}" if result.get("failure") else "")
    )
    motion = (
        f"lift {result['lift_m']:.3f} m  slip {result['slip_m']:.3f} m  "
        f"palm {result['palm_force_n']:.2f} N"
    )
    lines = [
        head,
        motion,
        f"{'finger':8s} {'flex deg':>9s} {'fsr N':>7s} {'peak N':>7s} {'on object N':>12s}",
    ]
    on_object = result.get("object_force_n") or [0.0] * len(FINGERS)
    for i, name in enumerate(FINGERS):
        lines.append(
            f"{name:8s} {result['flex_deg'][i]:9.1f} {result['fsr_n'][i]:7.2f} "
            f"{result['peak_force_n'][i]:7.2f} {on_object[i]:12.2f}"
        )
    return "\n".join(lines)


def run_trial(args) -> int:
    """One grasp trial; prints the TrialResult as JSON or a short table."""
    inputs = _inputs(args)
    if inputs is None:
        return 2
    from services.hand.sim import HandSim

    spec, posture = inputs
    try:
        with HandSim() as sim:
            result = sim.trial(spec, posture, seed=args.seed, jitter_m=args.jitter).to_dict()
    except ObjectSpecError as exc:
        print(f"coda sim trial: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result) if args.json else _table(result))
    return 0


def run_snapshot(args) -> int:
    """Render the closed grasp (or the lifted one) to a PNG."""
    inputs = _inputs(args)
    if inputs is None:
        return 2
    import services.hand.sim  # noqa: F401  (first: it imports pybullet without its banner)
    from services.hand.snapshot import snapshot

    spec, posture = inputs
    try:
        path = snapshot(spec, posture, args.png, seed=args.seed, lifted=args.lifted, view=args.view)
    except ObjectSpecError as exc:
        print(f"coda sim snapshot: {exc}", file=sys.stderr)
        return 2
    print(path)
    print(
        f"rendered {spec} at posture {args.posture}, seed {args.seed}, "
        f"{'after the lift' if args.lifted else 'closed, before the lift'}, {args.view} view",
        file=sys.stderr,
    )
    return 0


def _verdict(data: dict) -> str:
    best, seeds = data["best"], data["seeds"]
    posture = np.asarray(best["posture"])
    closed = [i for i in range(1, N_FINGERS) if posture[i, 0] > 0]
    what = (
        f"{best['shape']}: thumb {posture[0, 0]:g} deg, "
        f"{'/'.join(FINGERS[i] for i in closed)} {posture[closed[0], 0]:g} deg, limits "
        f"{posture[closed[0], 1]:g} N (thumb {posture[0, 1]:g} N)"
    )
    if best["success"]:
        return (f"held cleanly by {data['held_cleanly_somewhere']:.0%} of the closures; best "
                f"{what}, {best['success']}/{seeds} placements")
    if data["held_at_all"]:
        return ("no closure of the grid holds it cleanly: it is held only while crushing it or "
                f"damaging the hand (the nearest: {what}, held at {best['held']}/{seeds} "
                "placements); a finer search may still find a clean hold")
    return ("no closure of the grid lifts it: probably beyond what this hand can lift (the grid "
            "is coarse: docs/hand.md, Strength)")


def run_reach(args) -> int:
    """Whether any closure of a fixed grid holds the object: the hand's limit, not a method's."""
    try:
        spec = parse_object_spec(args.object)
        if args.seeds < 1:
            raise PostureError(f"--seeds must be 1 or more, got {args.seeds}")
    except (ObjectSpecError, PostureError) as exc:
        print(f"coda sim reach: {exc}", file=sys.stderr)
        return 2
    from services.hand.reach import reach
    from services.hand.sim import HandSim

    try:
        with HandSim() as sim:
            data = reach(sim, spec, args.seeds)
    except ObjectSpecError as exc:
        print(f"coda sim reach: {exc}", file=sys.stderr)
        return 2
    data["object"] = args.object
    if args.json:
        print(json.dumps(data))
        return 0
    print(f"object {args.object}: {data['closures']} closures x {data['seeds']} placements")
    print(f"held at all {data['held_at_all']:.0%}, cleanly somewhere "
          f"{data['held_cleanly_somewhere']:.0%}, cleanly everywhere "
          f"{data['held_cleanly_everywhere']:.0%}")
    print(_verdict(data))
    return 0


def run_objects(args) -> int:
    """The catalogue: every everyday object by name, with its physics and its split."""
    from shared.objects import catalogue_entries, format_spec

    rows = []
    for name, (spec, entry) in catalogue_entries().items():
        rows.append({
            "name": name,
            "spec": format_spec(spec),
            "mass_kg": spec.mass,
            "friction": spec.friction,
            "break_n": spec.break_n,
            "grasp": spec.grasp,
            "split": entry["split"],
            "source": entry["source"],
        })
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(
        f"{'name':14s} {'split':5s} {'grasp':8s} {'mass kg':>7s} {'mu':>5s} {'break N':>7s}  spec"
    )
    for r in rows:
        brk = "-" if r["break_n"] is None else f"{r['break_n']:g}"
        print(
            f"{r['name']:14s} {r['split']:5s} {r['grasp']:8s} {r['mass_kg']:7.3f} "
            f"{r['friction']:5.2f} {brk:>7s}  {r['spec'].split(',')[0]}"
        )
    return 0


def register(subparsers) -> None:
    """Add `sim trial`, `sim snapshot`, `sim reach` and `sim objects` to the `coda` parser."""
    sim = subparsers.add_parser(
        "sim", help="hand simulator: one grasp trial, a snapshot, what it can hold, the object "
        "catalogue"
    )
    sub = sim.add_subparsers(dest="sim_command", required=True)
    posture_help = (
        f"A1,..,A5[:F1,..,F5]: flex angles in degrees ({ANGLE_MIN_DEG:g}..{ANGLE_MAX_DEG:g}, "
        f"thumb..little), optionally ':' and force limits in newtons "
        f"({FORCE_MIN_N:g}..{FORCE_MAX_N:g}); a value outside its range is an error"
    )

    trial = sub.add_parser("trial", help="run one grasp trial and print the result")
    trial.add_argument("--object", default=DEFAULT_OBJECT,
                       help="object NAME or SPEC (default %(default)s)")
    trial.add_argument("--posture", required=True, help=posture_help)
    trial.add_argument(
        "--seed", type=int, default=0, help="placement jitter seed, 0 or more (default 0)"
    )
    trial.add_argument(
        "--jitter",
        type=float,
        default=PLACEMENT_JITTER_M,
        help=f"placement jitter in metres, 0..{MAX_JITTER_M:g} (default %(default)g)",
    )
    trial.add_argument("--json", action="store_true", help="print the result as JSON")
    trial.set_defaults(func=run_trial)

    snap = sub.add_parser("snapshot", help="render a grasp to a PNG (headless TinyRenderer)")
    snap.add_argument("--object", default=DEFAULT_OBJECT,
                      help="object NAME or SPEC (default %(default)s)")
    snap.add_argument("--posture", required=True, help=posture_help)
    snap.add_argument(
        "--seed", type=int, default=0, help="placement jitter seed, 0 or more (default 0)"
    )
    snap.add_argument("--png", required=True, help="output PNG file; its directory must exist")
    snap.add_argument("--lifted", action="store_true", help="render after the lift test")
    snap.add_argument(
        "--view",
        choices=("side", "front", "below"),
        default="side",
        help="camera direction (default %(default)s)",
    )
    snap.set_defaults(func=run_snapshot)

    reach = sub.add_parser(
        "reach",
        help="whether any closure of a fixed grid holds an object: the hand's limit, not a "
        "method's",
    )
    reach.add_argument("--object", default=DEFAULT_OBJECT,
                       help="object NAME or SPEC (default %(default)s)")
    reach.add_argument("--seeds", type=int, default=2,
                       help="placements per closure, 1 or more (default %(default)s)")
    reach.add_argument("--json", action="store_true", help="print every closure's counts")
    reach.set_defaults(func=run_reach)

    objects = sub.add_parser(
        "objects", help="list the catalogue of everyday objects (usable as --object NAME)"
    )
    objects.add_argument("--json", action="store_true", help="print the catalogue as JSON")
    objects.set_defaults(func=run_objects)


def main(argv=None) -> int:
    """Stand-alone entry for manual testing: `python -m coda.cli_sim sim trial ...`."""
    from coda.argparsing import CodaParser

    parser = CodaParser(prog="coda")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
