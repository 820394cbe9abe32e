"""`make demo`: start everything locally, teach the shipped demonstrations, repeat one (the
secondary response), print and save the outcomes, stop. Prints each stage as it happens."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from coda.launcher import UpProcess

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ["cube-p1.csv", "hexprism-p1.csv", "sphere-p1.csv", "cylinder-p1.csv"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m coda.demo",
        description="make demo: start everything locally, teach the shipped demonstrations, "
        "repeat the first (a secondary response), save outcomes, logs and a report, stop.",
    )
    parser.add_argument("--run-dir", default=None, help="where results go (default runs/demo-TIME)")
    parser.add_argument(
        "--hands", type=int, default=2, help="hand simulators to start (default %(default)s)"
    )
    parser.add_argument("--verbose", action="store_true", help="show every service log line")
    args = parser.parse_args(argv)
    run_dir = Path(args.run_dir or ROOT / "runs" / time.strftime("demo-%Y%m%d-%H%M%S"))
    run_dir.mkdir(parents=True, exist_ok=True)
    log_path = run_dir / "services.log"

    def echo(line: str) -> None:
        if line.startswith("coda up:") or args.verbose:
            print(line.rstrip(), flush=True)

    up = UpProcess(f"demo-{os.getpid()}", run_dir / "data", args.hands, log_path, echo)
    print(
        f"demo: starting router and six services on {up.endpoint} (prefix {up.prefix})", flush=True
    )
    try:
        up.wait_ready(90)
    except RuntimeError:
        print(f"demo: services did not come up; see {log_path}", file=sys.stderr)
        return 1

    from coda.client import Client, outcome_view
    from coda.report import save_record
    from services.glove.recording import extract

    outcomes = []
    plan = [(d, "first demonstration") for d in DEMOS] + [(DEMOS[0], "repeat of the cube")]
    code = 0
    try:
        with Client(up.bus()) as client:
            t_start = time.monotonic()
            for index, (demo, why) in enumerate(plan):
                ex = extract(ROOT / "data" / "demos" / demo)
                elapsed = time.monotonic() - t_start
                eta = f", about {elapsed / index * (len(plan) - index):.0f} s left" if index else ""
                print(
                    f"\n== [{index + 1}/{len(plan)}, {elapsed:.0f} s so far{eta}] "
                    f"teach {demo} ({why}): object {ex.object}, antigen angles "
                    + ", ".join(f"{a:.0f}" for a in ex.antigen[:, 0])
                    + " deg",
                    flush=True,
                )

                events: dict = {}

                t_teach = time.monotonic()

                def on_event(kind: str, msg: dict, t_teach=t_teach) -> None:
                    events[kind] = msg
                    took = time.monotonic() - t_teach
                    print(f"   {took:5.1f} s  " + describe(kind, msg), flush=True)

                def on_quiet(kind, msg, quiet_s, trouble=None, t_teach=t_teach) -> None:
                    took = time.monotonic() - t_teach
                    line = describe_wait(kind, msg, quiet_s, trouble)
                    print(f"   {took:5.1f} s  {line}", flush=True)

                msg = client.teach(
                    ex.antigen,
                    ex.object,
                    timeout=180,
                    on_event=on_event,
                    on_quiet=on_quiet,
                    person=ex.person,
                    source=demo,
                )
                view = outcome_view(msg) | {"demo": demo}
                save_record(run_dir, index, demo, events, msg, person=ex.person)
                outcomes.append(view)
                print(
                    f"   => response {view['response']}, success {view['success']}, "
                    f"latency {view['latency_s']:.3f} s, repertoire {view['repertoire_size']} "
                    f"({100 * view['repertoire_success_rate']:.0f}% pass)",
                    flush=True,
                )
    except Exception as exc:  # report, then stop the services cleanly
        print(f"demo: {type(exc).__name__}: {exc}", file=sys.stderr)
        code = 1
    finally:
        up.stop()
    (run_dir / "outcomes.json").write_text(json.dumps(outcomes, indent=2))
    print(
        f"\ndemo: {len(outcomes)} outcomes saved to {run_dir / 'outcomes.json'}; "
        f"service logs in {log_path}"
    )
    if outcomes:
        print("\n| demo | response | success | latency s | repertoire | pass rate |")
        print("|---|---|---|---|---|---|")
        for o in outcomes:
            print(
                f"| {o['demo']} | {o['response']} | {o['success']} | {o['latency_s']:.3f} | "
                f"{o['repertoire_size']} | {100 * o['repertoire_success_rate']:.0f}% |"
            )
    if outcomes:
        from coda.report import report

        print("demo: drawing the report (figures and grasp renders) ...", flush=True)
        written = report(run_dir)
        print(f"demo: report written to {run_dir}: {', '.join(p.name for p in written)}")
        print(f"demo: open {run_dir / 'index.html'} to see it")
    return code


def describe(kind: str, msg: dict) -> str:
    if kind == "antigen":
        return f"glove     published antigen {msg['antigen_id']}"
    if kind == "recall":
        if msg["hit"]:
            return (
                f"memory    recalled class {msg['class_id']} (affinity distance "
                f"{msg['affinity']:.2f}, Eq. 4; 0 is an identical repeat)"
            )
        if msg.get("resumes"):
            return (
                f"memory    class {msg['class_id']} matched but cannot answer "
                f"({msg['resumes']}): its primary response runs again"
            )
        return f"memory    no match: new class {msg['class_id']}"
    if kind == "antibodies":
        return f"cloner    cloned {len(msg['antibodies'])} antibodies"
    if kind == "repertoire":
        return (
            f"evaluator repertoire of {len(msg['antibodies'])}: "
            f"{100 * msg['success_rate']:.0f}% pass the grasp trial "
            f"({msg['trials_used']} trials, {msg['generations']} generations)"
        )
    line = f"trainer   {msg['response']} response, grasp "
    if msg["success"]:
        return line + "succeeded"
    trial = msg.get("trial") or {}
    why = trial.get("error") or trial.get("failure")  # no grasp ran, or how the one that ran failed
    return line + (f"failed: {why}" if why else "failed")


def awaited(kind: str | None, msg: dict | None) -> str:
    """What a teach waits for after its last message `kind` (None: nothing came yet), so that
    a long wait (a grasp retried on a silent hand) names the stage it sits in."""
    if kind in (None, "antigen"):
        # memory answers a take that matches a class whose primary response still runs only
        # once that primary ends (coalescing), which takes as long as a primary response
        return "memory's recall (or a running primary response of the class it matches)"
    if kind == "recall":
        if (msg or {}).get("hit"):
            return "the trainer's secondary response (the grasp on the hand)"
        return "the cloner's antibodies"
    if kind == "antibodies":
        return "the evaluator's repertoire (its grasp trials)"
    if kind == "repertoire":
        return "the trainer's outcome (training, then the grasp on the hand)"
    return "memory's acknowledgement that it stored the outcome"


def describe_wait(
    kind: str | None, msg: dict | None, quiet_s: float, trouble: str | None = None
) -> str:
    """The waiting line; `trouble` (LiveWatch.trouble: no router, a service not live) says
    what already looks wrong before the teach gives up on it."""
    line = f"teach     still waiting for {awaited(kind, msg)}: nothing new for {quiet_s:.0f} s"
    return f"{line}; {trouble}" if trouble else line


if __name__ == "__main__":
    sys.exit(main())
