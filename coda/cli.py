"""The `coda` command: the product's surface (DESIGN §5). Subcommands live in cli_*.py."""

from __future__ import annotations

import argparse
import json
import os
import sys

from coda.argparsing import EXIT_BAD_INPUT, count, seconds, spec_text
from shared.bus import BusError, add_bus_args, add_zenoh_args, config_from_args

EXIT_BROKEN_PIPE = 141  # what a shell reports for a writer killed by SIGPIPE (128 + 13)
EXIT_INTERRUPTED = 130  # what a shell reports for a command stopped by Ctrl-C (128 + 2)


def _teach(args: argparse.Namespace) -> int:
    who = getattr(args, "command_name", "coda teach")  # `coda glove replay --wait` comes here
    from coda.cli_glove import read_demo
    from coda.client import Client, ClientError, outcome_view
    from services.glove.recording import RecordingError
    from shared import schemas

    try:  # as `coda glove replay` reads its FILE (`replay --wait` comes here)
        ex, spec = read_demo(args, args.demo)
    except (RecordingError, ValueError) as exc:  # ObjectSpecError is a ValueError
        print(f"{who}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    import time

    from coda.demo import describe, describe_wait

    progress = sys.stderr if args.json else sys.stdout
    live = None
    if args.view:
        from coda.view import LiveView, ViewError, open_recording

        try:
            live = LiveView(open_recording(args.rrd, args.viewer_url), camera=args.camera)
        except ViewError as exc:
            print(f"{who}: {exc}", file=sys.stderr)
            return 2
    elif args.rrd or args.viewer_url or args.camera:
        print(f"{who}: --rrd, --viewer-url and --camera go with --view", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    print(
        f"teach {os.path.basename(args.demo)} on {spec}: waiting for memory, cloner, evaluator "
        f"and trainer (at most {args.timeout:g} s)",
        file=progress,
        flush=True,
    )

    sent: list[str] = []  # the antigen id, once the glove source took the demonstration

    def on_event(kind: str, msg: dict) -> None:
        if kind == "antigen":
            sent.append(msg["antigen_id"])
        print(f"{time.monotonic() - t0:6.1f} s  {describe(kind, msg)}", file=progress, flush=True)
        if live is not None and kind in ("recall", "antibodies", "repertoire", "outcome"):
            live.handle(kind, msg)

    def on_quiet(kind: str | None, msg: dict | None, quiet_s: float, trouble=None) -> None:
        line = describe_wait(kind, msg, quiet_s, trouble)
        print(f"{time.monotonic() - t0:6.1f} s  {line}", file=progress, flush=True)

    subs = []
    try:
        with Client(config_from_args(args)) as client:
            if live is not None:
                subs = _view_hand_states(client, live)
            msg = client.teach(
                ex.antigen,
                spec,
                timeout=args.timeout,
                on_event=on_event,
                on_quiet=on_quiet,
                person=ex.person,
                source=os.path.basename(args.demo),
                recorded_with=ex.glove,
            )
            for sub in subs:
                sub.undeclare()
    except (BusError, ClientError) as exc:
        print(f"{who}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # Ctrl-C: only this command stops, not the demonstration
        if sent:
            print(
                f"{who}: interrupted; the demonstration was already sent as antigen {sent[0]} "
                "and the system goes on with it: `coda query "
                f"'memory/stored?antigen={sent[0]}'` shows its outcome",
                file=sys.stderr,
            )
        else:  # the glove source may have taken it and not yet answered
            print(f"{who}: interrupted before the glove source said it took the demonstration "
                  "(it may not have been sent; `coda query memory/classes` shows what memory "
                  "holds)", file=sys.stderr)
        return EXIT_INTERRUPTED
    except schemas.MessageError as exc:  # the request itself: a label the bus refuses
        print(f"{who}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        if live is not None:
            live.close()
            print(
                f"view: logged {live.summary()} to {args.rrd or args.viewer_url or 'the viewer'}",
                file=progress,
            )
    view = outcome_view(msg)
    best = view.get("best")
    if isinstance(best, dict) and "affinity" in best:
        best["affinity_distance"] = best["affinity"]  # Eq. 4 is a distance: 0 = identical
    if args.json:
        print(json.dumps(view, indent=2))
    elif view.get("response") is None:  # memory could not even record the demonstration
        print(f"not stored: {view.get('stored_reason')}")
    else:
        best = view.get("best", {})
        print(
            f"response {view['response']}  success {view['success']}  class {view['class_id']}  "
            f"latency {view['latency_s']:.3f} s  repertoire {view['repertoire_size']} "
            f"({100 * view['repertoire_success_rate']:.0f}% pass)  "
            + ("stored" if view.get("stored") else f"NOT stored: {view.get('stored_reason')}")
        )
        trial = view.get("trial") or {}
        if trial.get("error"):  # no grasp ran: say why (an empty repertoire's reason, a hand)
            print(f"no grasp: {trial['error']}")
        elif trial.get("failure"):  # it ran and failed: how (not lifted, dropped in a shake)
            print(f"grasp failed: {trial['failure']}")
        if view.get("maturing"):
            print(
                f"memory is maturing class {view['class_id']} (antigen {view['maturing']}): a "
                "new primary response runs in the background; `coda query "
                f"'memory/stored?antigen={view['maturing']}'` shows its outcome"
            )
        if best:
            print(
                "best angles "
                + ", ".join(f"{a:.1f}" for a in best["angles_deg"])
                + " deg; forces "
                + ", ".join(f"{f:.2f}" for f in best["forces_n"])
                + " N"
            )
    return 0 if msg["success"] else 1


def _view_hand_states(client, live) -> list:
    """Hand states into the live view while a teach runs (its other messages come as events:
    the view is handed them in the order the teach sees them)."""
    import threading

    from shared import schemas
    from shared.keys import ANY

    lock = threading.Lock()

    def on_state(sample) -> None:
        try:
            msg = schemas.parse(sample.payload.to_bytes(), "hand_state")
        except schemas.MessageError:
            return
        with lock:
            live.hand_state(msg)

    return [client.session.declare_subscriber(client.keys.hand_state(ANY), on_state)]


def _replay(args: argparse.Namespace) -> int:
    """`coda glove replay`: what `coda teach` does, without waiting unless asked; the file is
    read as teach reads it (`cli_glove.read_demo`), so the two refuse the same files."""
    if args.wait:
        args.demo, args.command_name = args.file, "coda glove replay"
        return _teach(args)
    from coda.cli_glove import read_demo
    from coda.client import Client, ClientError
    from services.glove.recording import RecordingError
    from shared import codec, schemas
    from shared.handclient import live_instances

    try:
        ex, spec = read_demo(args, args.file)
    except (RecordingError, ValueError) as exc:
        print(f"coda glove replay: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        with Client(config_from_args(args)) as client:
            gloves = live_instances(client.session, client.keys, "glove")
            if not gloves:
                raise ClientError("no live glove source; is `coda up` running with this --prefix?")
            meta = {
                "person": ex.person,
                "source": os.path.basename(args.file),
                "recorded_with": ex.glove,
            }
            request = schemas.make(
                "demo_request",
                posture=ex.antigen,
                object=spec,
                **{k: v for k, v in meta.items() if v},
            )
            reply = client.query(client.keys.glove_demo(gloves[0]), payload=codec.encode(request))[
                0
            ]
    except (BusError, ClientError, schemas.MessageError) as exc:
        print(f"coda glove replay: {exc}", file=sys.stderr)
        return 1
    if not reply["ok"]:
        print(f"coda glove replay: refused: {reply['value'].get('reason')}", file=sys.stderr)
        return 1
    print(
        json.dumps(reply["value"])
        if args.json
        else f"published antigen {reply['value']['antigen_id']}"
    )
    return 0


def _serve_glove(args: argparse.Namespace) -> int:
    from services.glove.service import main as glove_main

    rest = [a for a in args.service_args if a != "--"]
    return glove_main(rest)


def _query(args: argparse.Namespace) -> int:
    import zenoh

    from coda.client import Client, ClientError
    from shared.bus import zenoh_reason
    from shared.codec import to_jsonable

    selector = args.selector
    if not selector.startswith(args.prefix + "/"):
        selector = f"{args.prefix}/{selector}"
    try:  # before connecting: `memory/`, `a//b` or `sta*` is not a key expression
        zenoh.KeyExpr(selector.partition("?")[0])
    except zenoh.ZError as exc:
        print(f"coda query: invalid selector {selector!r}: {zenoh_reason(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        with Client(config_from_args(args)) as client:
            replies = client.query(selector, timeout=args.timeout)
    except (BusError, ClientError) as exc:
        print(f"coda query: {exc}", file=sys.stderr)
        return 1
    replies = to_jsonable(replies)
    if args.json:
        print(json.dumps(replies, indent=2))
    else:
        for r in replies:
            print(f"{r['key'] or '(error)'}: {json.dumps(r['value'])}")
    return 0 if all(r["ok"] for r in replies) else 1


def _errors(args: argparse.Namespace) -> int:
    """`coda errors`: the services' refusals (`error` messages), one line each."""
    import queue
    import time

    from coda.client import Client
    from shared import schemas

    seen: queue.Queue = queue.Queue()
    deadline = None if args.duration is None else time.monotonic() + args.duration
    shown = 0
    try:
        with Client(config_from_args(args)) as client:

            def on_error(sample) -> None:
                try:
                    seen.put(schemas.parse(sample.payload.to_bytes(), "error"))
                except schemas.MessageError:
                    pass  # not a service's report: nothing to show

            client.session.declare_subscriber(client.keys.errors_all(), on_error)
            print(f"coda errors: watching {client.keys.errors_all()}", file=sys.stderr, flush=True)
            while (args.count is None or shown < args.count) and (
                deadline is None or time.monotonic() < deadline
            ):
                try:
                    msg = seen.get(timeout=0.2)
                except queue.Empty:
                    continue
                shown += 1
                try:
                    at = time.strftime("%H:%M:%S", time.localtime(msg["t"]))
                except (OverflowError, OSError, ValueError):  # any client may put a report
                    at = "?"
                if args.json:
                    print(json.dumps({k: msg.get(k) for k in ("service", "key", "reason", "t")}))
                else:
                    print(f"{at} {msg['service']} refused {msg.get('key') or '?'}: {msg['reason']}")
                sys.stdout.flush()
    except BusError as exc:
        print(f"coda errors: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    return 0


def _up(args: argparse.Namespace) -> int:
    from coda.launcher import up

    return up(args)


def _router(args: argparse.Namespace) -> int:
    from coda.launcher import router

    return router(args)


def build_parser() -> argparse.ArgumentParser:
    from coda import cli_bench, cli_glove, cli_hand, cli_sim, report, view
    from coda.argparsing import CodaParser
    from coda.view import add_view_args as view_args

    parser = CodaParser(prog="coda", description="CODA one-shot grasp learning")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "up",
        help="start and supervise the router and the six services locally",
        description="Starts the router and the six services as child processes and supervises "
        "them: a child that exits is restarted with backoff, children die with this process "
        "however it dies, and `coda query supervisor/status` shows pids, states and restarts. "
        "Ctrl-C or SIGTERM stops all (services first, router last).",
    )
    p.add_argument(
        "--prefix",
        default=os.environ.get("CODA_PREFIX", "coda"),
        help="key prefix (env CODA_PREFIX, default %(default)s)",
    )
    p.add_argument(
        "--listen",
        default=os.environ.get("CODA_LISTEN", "tcp/127.0.0.1:7447"),
        help="router endpoint (env CODA_LISTEN, default %(default)s)",
    )
    p.add_argument(
        "--data-dir",
        default=os.environ.get("CODA_DATA_DIR", ".coda"),
        help="memory store directory (env CODA_DATA_DIR, default %(default)s)",
    )
    p.add_argument(
        "--hands",
        type=count(0),
        default=1,
        help="hand simulators (default %(default)s; 0: none here, the hands run on another host "
        "connected to this router)",
    )
    p.add_argument(
        "--hand-port",
        action="append",
        metavar="PORT",
        help="a real hand on this serial port, run as a hand bridge (docs/hand.md, *A real "
        "hand*; repeatable): it executes the learnt grasps, the simulators still run the trials",
    )
    p.add_argument(
        "--evaluators",
        type=count(0),
        default=1,
        help="evaluators (default %(default)s; 0: none here, as --hands 0)",
    )
    p.add_argument(
        "--service-config",
        action="append",
        metavar="SERVICE=FILE",
        help="a settings file (JSON or TOML, the service's own --config) for every instance "
        "of SERVICE, repeatable: e.g. trainer=trainer.toml with [grasp.grip] episodes = 6",
    )
    p.add_argument(
        "--ready-timeout",
        type=float,
        default=60.0,
        help="seconds for every service to become live (default %(default)s)",
    )
    p.add_argument("--no-router", action="store_true", help="use a router that is already running")
    p.add_argument(
        "--view",
        action="store_true",
        help="also run `coda view` once ready: the hand, clones, repertoire, rewards and "
        "learning curve in a Rerun viewer (or --rrd FILE)",
    )
    p.add_argument(
        "--rrd", metavar="FILE", help="with --view: save the recording to FILE, no display needed"
    )
    p.add_argument(
        "--secure",
        action="store_true",
        help="the secure profile (deploy/secure/README.md): a Zenoh user per process, "
        "passwords and access control written owner-only to DATA_DIR/secure; clients log in "
        "with --zenoh-config DATA_DIR/secure/client.json5",
    )
    add_zenoh_args(p)
    restart = p.add_argument_group("restart policy (a child that exits after ready)")
    restart.add_argument(
        "--backoff-initial",
        type=float,
        default=0.5,
        help="seconds before the first restart; doubles on each quick one (default %(default)s)",
    )
    restart.add_argument(
        "--backoff-max", type=float, default=10.0, help="backoff cap in s (default %(default)s)"
    )
    restart.add_argument(
        "--stable-after",
        type=float,
        default=30.0,
        help="a child that ran this long resets its backoff (default %(default)s s)",
    )
    restart.add_argument(
        "--restart-limit",
        type=int,
        default=5,
        help="give up on a child after more restarts than this ... (default %(default)s)",
    )
    restart.add_argument(
        "--restart-window",
        type=float,
        default=60.0,
        help="... within this many seconds (default %(default)s)",
    )
    p.set_defaults(func=_up)

    p = sub.add_parser(
        "router",
        help="run a Zenoh router (a Python session in router mode)",
        description="A Zenoh router (there is no zenohd on PyPI). A busy --listen port is one "
        "line on stderr and exit code 3.",
    )
    p.add_argument(
        "--listen",
        default=os.environ.get("CODA_LISTEN", "tcp/127.0.0.1:7447"),
        help="endpoint to listen on (env CODA_LISTEN, default %(default)s)",
    )
    p.add_argument("--connect", action="append", help="other routers to connect to")
    p.add_argument("--prefix", default=os.environ.get("CODA_PREFIX", "coda"))
    add_zenoh_args(p)
    p.set_defaults(func=_router)

    p = sub.add_parser(
        "teach",
        help="teach one demonstration to a running system",
        description="Hands DEMO to the running system's glove source and waits for its "
        "outcome, printing each stage as it happens; --view also shows them in Rerun.",
    )
    p.add_argument("demo", metavar="DEMO", help="JSON antigen, or CSV/JSONL glove recording")
    p.add_argument("--object", metavar="SPEC", type=spec_text,
                   help="object spec (default: the one in DEMO)")
    p.add_argument(
        "--timeout",
        type=seconds,
        default=180.0,
        metavar="S",
        help="seconds to wait for the outcome (default %(default)g)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the outcome as JSON on stdout (the stages go to stderr)",
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="show this teach live in Rerun: the hand, clones, repertoire, rewards, learning",
    )
    view_args(p, "with --view: ")
    from services.glove.options import add_window_options

    add_window_options(p)
    add_bus_args(p)
    p.set_defaults(func=_teach)

    p = sub.add_parser("query", help="a Zenoh get on a running system; replies as JSON")
    p.add_argument(
        "selector",
        metavar="SELECTOR",
        help="key expression below the prefix, with parameters after '?' separated by '&' or "
        "';', e.g. memory/classes or 'memory/match?angles=40,50,50,50,50&forces=2,1,1,1,1'",
    )
    p.add_argument(
        "--timeout",
        type=seconds,
        default=5.0,
        metavar="S",
        help="seconds to wait for replies (default %(default)g)",
    )
    p.add_argument("--json", action="store_true", help="print the replies as one JSON list")
    add_bus_args(p)
    p.set_defaults(func=_query)
    p = sub.add_parser(
        "errors",
        help="what the running services refuse, as it happens (<prefix>/errors/*)",
        description="Prints each message, query or demonstration a service refused, with "
        "the service, the key it came on and why, until --count of them or --duration s "
        "(else Ctrl-C). Under --secure, log in as the client user.",
    )
    p.add_argument("--count", type=count(1), metavar="N", help="stop after N refusals")
    p.add_argument("--duration", type=seconds, metavar="S", help="stop after S seconds")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    add_bus_args(p)
    p.set_defaults(func=_errors)
    view.register(sub)

    cli_sim.register(sub)
    cli_hand.register(sub)
    cli_bench.register(sub)
    report.register(sub)
    glove = cli_glove.register(sub)
    p = glove.add_parser(
        "replay",
        help="replay a recording into a running system (one antigen)",
        description="Hands FILE to the running system's glove source as one antigen, read "
        "and checked as `coda teach` reads its DEMO (the same reading flags, an object "
        "required); returns once it is published, or with --wait prints the outcome.",
    )
    p.add_argument("file", metavar="FILE", help="JSON antigen, CSV or JSONL recording")
    p.add_argument("--object", metavar="SPEC", type=spec_text,
                   help="object spec (default: the one in FILE)")
    p.add_argument("--wait", action="store_true", help="wait for the outcome and print it")
    p.add_argument(
        "--timeout",
        type=seconds,
        default=180.0,
        metavar="S",
        help="with --wait: seconds to wait for the outcome (default %(default)g)",
    )
    p.add_argument("--json", action="store_true", help="print the reply (or outcome) as JSON")
    p.set_defaults(view=False, rrd=None, viewer_url=None, camera=False)
    from services.glove.options import add_window_options

    add_window_options(p)  # FILE is read as `coda teach` reads DEMO
    add_bus_args(p)
    p.set_defaults(func=_replay)
    p = glove.add_parser(
        "serve",
        help="run a glove source: a serial glove, a file or the teacher",
        description="Runs the glove service in this process (python -m "
        "services.glove); every flag after serve goes to it, e.g. "
        "coda glove serve --port /dev/ttyACM0 --object cube:0.05 "
        "(`coda glove serve -- --help` lists them; docs/glove.md, *Your own glove*)",
    )
    p.add_argument("service_args", nargs=argparse.REMAINDER)
    p.set_defaults(func=_serve_glove)
    return parser


PASS_THROUGH = (("glove", "serve"), ("hand", "serve"))  # their flags are a service's own


def pass_through(argv: list[str]) -> list[str]:
    """`coda hand serve --port P` as `coda hand serve -- --port P`: argparse hands a
    REMAINDER nothing that starts with a dash, and would call the service's flags unknown.
    `-h`/`--help` right after the command stay coda's (they say where the flags go)."""
    for words in PASS_THROUGH:
        n = len(words)
        if tuple(argv[:n]) == words and len(argv) > n and argv[n] not in ("--", "-h", "--help"):
            return [*argv[:n], "--", *argv[n:]]
    return argv


# what a newcomer types that belongs elsewhere: (command, token) -> where it goes
ELSEWHERE = {
    ("up", "--config"): "a service's settings file goes with --service-config SERVICE=FILE",
    ("view", None): "coda view records with --rrd FILE; open a saved recording with "
    ".venv/bin/rerun FILE",
}


def _subcommand(parser: argparse.ArgumentParser, argv: list[str]):
    """The deepest subcommand parser that `argv` names (`coda bench grasp`), and its path."""
    path = []
    for token in argv:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            break
        if token in subs[0].choices:
            parser = subs[0].choices[token]
            path.append(token)
    return parser, path


def unknown_arguments(parser: argparse.ArgumentParser, argv: list[str], extras: list[str]):
    """Refuse flags a subcommand does not take with that subcommand's usage, the closest of
    its flags and, for a few common slips, where the thing belongs (never the top usage)."""
    import difflib

    sub, path = _subcommand(parser, argv)
    flags = [o for a in sub._actions for o in a.option_strings]
    hints = []
    command = path[0] if path else None
    for token in extras:
        name = token.split("=", 1)[0]
        where = ELSEWHERE.get((command, name)) or ELSEWHERE.get((command, None))
        close = difflib.get_close_matches(name, flags, n=1, cutoff=0.6)
        if where:
            hints.append(where)
        elif token.startswith("-") and close:
            hints.append(f"{token}: did you mean {close[0]}?")
    sub.error(f"unrecognized arguments: {' '.join(extras)}"
              + "".join(f"\n  {h}" for h in dict.fromkeys(hints)))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = pass_through(sys.argv[1:] if argv is None else list(argv))
    args, extras = parser.parse_known_args(argv)
    if extras:
        unknown_arguments(parser, argv, extras)
    try:
        code = args.func(args)
        sys.stdout.flush()
    except BrokenPipeError:  # `coda sim objects | head`: the reader had all it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = EXIT_BROKEN_PIPE
    except KeyboardInterrupt:  # Ctrl-C in a command with nothing of its own to say: one line
        print(f"coda {args.command}: interrupted", file=sys.stderr)
        code = EXIT_INTERRUPTED
    if code == EXIT_INTERRUPTED:
        # what the interrupted frames held (a benchmark's worker pool and its semaphores) is
        # let go before the exit, which runs no finalizers: else the resource tracker warns
        # of "leaked semaphore objects" after the one line
        import gc

        gc.collect()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    main()
