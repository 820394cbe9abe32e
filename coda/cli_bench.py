"""`coda bench NAME`: one subcommand per benchmark, each with only its own options; JSON plus
a Markdown table, written under runs/ unless `--results docs/RESULTS.md` asks for the
project's own tables.

Adding a benchmark is a function returning (title, data, markdown) and one decorator:

    def _memory_options(p):
        p.add_argument("--classes", type=int, default=1000, help="classes stored")

    @bench("memory", "memory store: recall and clustering", _memory_options)
    def _memory(args):
        data = bench_memory(args.classes)
        return "Memory (`coda bench memory`)", data, markdown_table(data["rows"], [...])

A long benchmark returns `lambda: its_markdown(data)` instead: the JSON is saved before the
table is drawn, so a table that fails does not lose the run.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coda.argparsing import EXIT_BAD_INPUT, count, seconds
from coda.results import RESULTS, ROOT, markdown_table, save_json, write_section
from services.trainer.td import ALGORITHMS

Options = Callable[[argparse.ArgumentParser], None]
# A benchmark's Markdown, or (for a long run) a function drawing it once the JSON is saved.
Table = str | Callable[[], str]


@dataclass(frozen=True)
class Bench:
    """One `coda bench NAME`: what it measures, its own options, the function that runs it."""

    name: str
    help: str
    run: Callable[[argparse.Namespace], tuple[str, dict, Table]]
    options: Options


BENCHES: dict[str, Bench] = {}


def bench(name: str, help: str, options: Options | None = None):
    """Register `fn(args) -> (title, data, markdown)` as `coda bench NAME`."""

    def add(fn):
        BENCHES[name] = Bench(name, help, fn, options or (lambda p: None))
        return fn

    return add


def _sim_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--trials", type=int, default=40, help="trials per measurement (default %(default)s)"
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="10 trials per measurement, the cube only (a smoke run, not a result)",
    )


@bench("sim", "hand simulator: grasp trials/s, one and two processes, over the bus", _sim_options)
def _sim(args: argparse.Namespace) -> tuple[str, dict, str]:
    from services.hand.bench import OBJECTS, bench_sim

    if args.quick:
        data = bench_sim(n=min(args.trials, 10), objects=OBJECTS[:1])
    else:
        data = bench_sim(n=args.trials)
    md = [
        "### One process",
        markdown_table(
            data["one_process"],
            [
                ("object", "object"),
                ("trials", "trials"),
                ("trials_per_s", "trials/s"),
                ("cpu_s_per_trial", "CPU s/trial"),
                ("success_rate", "success (test posture)"),
            ],
        ),
        "",
        "### Two simulator processes side by side",
        markdown_table(
            data["two_processes"],
            [
                ("object", "object"),
                ("trials", "trials"),
                ("trials_per_s", "trials/s (both)"),
                ("speedup", "speed-up vs one"),
            ],
        ),
        "",
        "### Hand service over the bus vs the same trials in-process",
        markdown_table(
            [data["service"]],
            [
                ("object", "object"),
                ("trials", "trials"),
                ("in_process_s", "in-process s"),
                ("service_s", "service s"),
                ("overhead_ratio", "ratio"),
                ("identical_results", "identical"),
            ],
        ),
    ]
    return "Hand simulator (`coda bench sim`)", data, "\n".join(md)


def _immune_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--trials",
        type=int,
        default=40,
        help="grasp trials for the one- and two-simulator rates (default %(default)s)",
    )
    p.add_argument(
        "--quick", action="store_true", help="N = 500 and 10,000 only, 10 trials (a smoke run)"
    )


@bench("immune", "immune stages: clones/s and affinity+reward evaluations/s", _immune_options)
def _immune(args: argparse.Namespace) -> tuple[str, dict, str]:
    from services.cloner.bench import bench_immune

    if args.quick:
        args.trials = min(args.trials, 10)
    data = bench_immune(n_values=(500, 10_000) if args.quick else (500, 1_000_000))
    md = markdown_table(
        data["results"],
        [
            ("n", "N"),
            ("clones_per_s", "clones/s"),
            ("evals_per_s", "affinity+reward evaluations/s"),
        ],
    )
    try:
        from services.hand.bench import trials_per_s, two_processes

        one = trials_per_s("cube:0.05", args.trials)
        two = two_processes("cube:0.05", args.trials)
        data["trials"] = {"one_simulator": one, "two_simulators": two}
        md += "\n\n" + markdown_table(
            [{"sims": 1, "tps": one["trials_per_s"]}, {"sims": 2, "tps": two["trials_per_s"]}],
            [("sims", "simulators"), ("tps", "grasp trials/s (cube)")],
        )
    except ImportError:
        pass
    return "Immune stages (`coda bench immune`)", data, md


def _sarsa_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="random seed (default %(default)s)")
    p.add_argument(
        "--quick", action="store_true", help="skip the pybullet closed-loop part (a smoke run)"
    )


@bench("sarsa", "SARSA trainer: TD updates/s, closed-loop reach and damage", _sarsa_options)
def _sarsa(args: argparse.Namespace) -> tuple[str, dict, str]:
    from services.trainer.bench import bench_sarsa

    data = bench_sarsa(seed=args.seed, sim=not args.quick)
    md = data.pop("markdown", None)
    if not md:
        md = "```json\n" + json.dumps(data, indent=2, default=str) + "\n```"
    return "SARSA trainer (`coda bench sarsa`)", data, md


# coda.bench_grasp.SPLITS, without importing the benchmark to build the parser
GRASP_SPLITS = ("dev", "test", "easy", "probe", "fragile", "delicate", "heavy")


def _grasp_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--split",
        choices=GRASP_SPLITS,
        help="dev: catalogue objects and people for tuning; test: other objects and people, "
        "never used to choose anything; easy: the first benchmark's ten objects; probe: 16 "
        "drawn objects and other people, on the dev side; fragile: 16 drawn objects that all "
        "break at 5-10 N; delicate: 16 drawn light objects that break at 2-5 N; heavy: 16 "
        "drawn objects of 0.15-0.5 kg; fragile, delicate and heavy each with other people, "
        "on the dev side (default easy; not with --demo, whose files are the cases)",
    )
    p.add_argument(
        "--persons",
        type=int,
        default=1,
        metavar="N",
        help="on dev and test, people demonstrating each object, in turn from the split's "
        "person seeds (default %(default)s)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=10,
        help="placement-jitter seeds per repertoire (default %(default)s)",
    )
    p.add_argument(
        "--repertoires",
        type=int,
        default=3,
        metavar="N",
        help="repertoire seeds per case (other clones and trials from the same "
        "demonstration; default %(default)s)",
    )
    p.add_argument(
        "--methods",
        metavar="M[,M]",
        help="methods to run, comma-separated (default all: coda, coda-no-sarsa, coda-table, raw, "
        "fixed, posture-only, retarget, random, cma-es; also ppo, from scratch, with pip install "
        "'.[rl]')",
    )
    p.add_argument(
        "--ppo-steps",
        metavar="N[,N]",
        help="ppo: environment-step budgets, multiples of 2048; the policy is executed after "
        "each and the last is its budget (default 2048,8192,32768)",
    )
    from services.evaluator.selection import SELECTION_RULES, SelectionConfig
    from services.trainer.config import RULE_GROUPS, GraspConfig

    def off_by_default(config, names):
        return ", ".join(n for n in names if not getattr(config, n).enabled)

    p.add_argument(
        "--ablate",
        metavar="RULE[,RULE]",
        help="run CODA's methods (coda, coda-table; an evaluator's group also coda-no-sarsa, "
        "whose repertoire it changes) with these rule groups switched off: the trainer's "
        f"({', '.join(RULE_GROUPS)}; docs/sarsa.md) or the evaluator's "
        f"({', '.join(SELECTION_RULES)}; docs/immune.md)",
    )
    p.add_argument(
        "--enable",
        metavar="RULE[,RULE]",
        help="run CODA's methods with these rule groups switched on, for a group off by "
        "default (the "
        f"trainer's {off_by_default(GraspConfig(), RULE_GROUPS)}; the evaluator's "
        f"{off_by_default(SelectionConfig(), SELECTION_RULES)})",
    )
    p.add_argument(
        "--algorithm",
        choices=ALGORITHMS,
        default="sarsa",
        help="how CODA's tables learn, the per-finger tables and the grip table: sarsa (Eq. 2, "
        "the chapter's) or qlearning (Eq. 1) (default %(default)s)",
    )
    from shared.reward import RewardConfig
    from services.evaluator.service import add_selection_args
    from shared.runner import add_config_alias, add_config_args

    add_config_alias(p, "--trial-budget", "selection.trial_budget", count(1),
                     "the evaluator's trial budget, confirmation included, as its --trial-budget "
                     f"(default {SelectionConfig().trial_budget}); random and cma-es get the "
                     "budget CODA then uses", metavar="N")
    # CODA's settings as the trainer and the evaluator take them, for a run that changes one
    add_config_args(p, "grasp", GraspConfig)
    add_selection_args(p)  # with the flat names of before its rule groups
    add_config_args(p, "reward", RewardConfig)
    p.add_argument(
        "--quick",
        action="store_true",
        help="easy split only: two objects (cube:0.05, sphere:0.027) and two demonstration "
        "sets (clean, noisy)",
    )
    p.add_argument(
        "--object",
        action="append",
        metavar="SPEC",
        help="an object (spec or catalogue name) to run on instead of the split's (repeatable)",
    )
    p.add_argument(
        "--demo",
        action="append",
        metavar="FILE",
        help="a glove recording (CSV/JSONL/JSON) to run instead of the synthetic people "
        "(repeatable); on its recorded object, or on --object",
    )
    p.add_argument("--sets", help="easy split: demonstration sets, comma-separated: "
                   "clean,noisy,other-person")
    p.add_argument(
        "--workers", type=count(1), default=2, help="worker processes (default %(default)s)"
    )
    p.add_argument(
        "--section",
        metavar="grasp-NAME",
        help="the RESULTS section (and JSON name) this run writes, so a run on other "
        "objects or demonstrations can sit beside the benchmark's own tables",
    )
    from services.glove.options import add_window_options

    add_window_options(p)  # how --demo files are read, as on glove extract and teach


def _coda_settings(args: argparse.Namespace) -> dict:
    """The --grasp.*, --selection.* and --reward.* flags given, as CODA's configs and as the
    table names them; ValueError names a bad one, as the trainer and the evaluator would."""
    from services.evaluator.selection import SelectionConfig
    from services.trainer.config import GraspConfig
    from shared.reward import RewardConfig
    from shared.runner import config_from_flags, show_value

    sections = ("grasp.", "selection.", "reward.")
    given = {d: v for d, v in vars(args).items() if d.startswith(sections)}
    return {
        "grasp_config": config_from_flags(args, "grasp", GraspConfig),
        "selection_config": config_from_flags(args, "selection", SelectionConfig),
        "reward_config": config_from_flags(args, "reward", RewardConfig),
        "settings": {f"--{d}": show_value(v) for d, v in sorted(given.items())},
    }


@bench("grasp", "grasp quality against the baselines, per object and demonstration", _grasp_options)
def _grasp(args: argparse.Namespace) -> tuple[str, dict, Table]:
    from coda.bench_grasp import bench_grasp, grasp_markdown
    from coda.bench_rl import MissingExtra

    from services.glove.options import read_options
    from services.glove.recording import RecordingError

    _demo_or_split(args, "grasp", ("--split", "--quick", "--sets"))
    args.split = split_of(args)
    _section(args)  # a bad --section fails before the benchmark runs, not after
    try:
        reading = read_options(args)
        data = bench_grasp(
            reading=reading,
            seeds=args.seeds,
            quick=args.quick,
            workers=args.workers,
            objects=args.object or None,
            sets=args.sets.split(",") if args.sets else None,
            demos=args.demo or None,
            repertoires=args.repertoires,
            split=args.split,
            persons=args.persons,
            methods=args.methods.split(",") if args.methods is not None else None,
            ablate=[n for n in args.ablate.split(",") if n.strip()] if args.ablate else None,
            ppo_steps=_ints(args.ppo_steps, "--ppo-steps") if args.ppo_steps else None,
            enable=[n for n in args.enable.split(",") if n.strip()] if args.enable else None,
            algorithm=args.algorithm,
            **_coda_settings(args),
        )
    except (ValueError, RecordingError, MissingExtra) as exc:  # a bad spec, flag, file, extra
        raise SystemExit(f"coda bench grasp: {exc}") from None
    title = f"Grasp quality against baselines, {args.split} split (`coda bench grasp`)"
    if args.demo:
        title = "Grasp quality on demonstration files (`coda bench grasp --demo`)"
    if args.section:
        title = f"Grasp quality: {args.section}"
    if data["methods"] == ["ppo"]:
        title = f"RL from scratch, {data['split']} split (`coda bench grasp --methods ppo`)"
    return title, data, lambda: grasp_markdown(data)


# --split has no argparse default: beside --demo a given --split is refused, and a default
# must not look given
DEFAULT_SPLIT = {"grasp": "easy", "headroom": "dev"}


def split_of(args: argparse.Namespace) -> str:
    return args.split or DEFAULT_SPLIT[args.which]


def _demo_or_split(args: argparse.Namespace, name: str, flags: tuple[str, ...]) -> None:
    """--demo files are the cases: a flag that chooses the synthetic people's cases would be
    ignored beside them, so it is refused, named."""
    given = [f for f in flags if getattr(args, f[2:].replace("-", "_"), None)]
    if args.demo and given:
        raise SystemExit(
            f"coda bench {name}: {', '.join(given)} chooses a split's cases, and --demo gives "
            "the cases itself: use one or the other"
        )


def _headroom_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--split", choices=GRASP_SPLITS,
                   help="the split whose cases are searched (default dev; not with --demo, "
                   "whose files are the cases)")
    p.add_argument("--persons", type=int, default=1, metavar="N",
                   help="people demonstrating each object (default %(default)s)")
    p.add_argument("--repertoires", type=int, default=1, metavar="N",
                   help="repertoire seeds per case (default %(default)s)")
    p.add_argument("--seeds", type=int, default=10, metavar="N",
                   help="placements per repertoire (default %(default)s)")
    p.add_argument("--workers", type=count(1), default=2, metavar="N",
                   help="processes (default %(default)s)")
    p.add_argument("--object", action="append", metavar="NAME|SPEC",
                   help="objects instead of the split's own (repeatable); with --demo, the one "
                   "object its demonstrations are grasped on")
    p.add_argument("--demo", action="append", metavar="FILE",
                   help="a glove recording (CSV/JSONL/JSON) instead of the split's people "
                   "(repeatable); on its recorded object, or on --object")
    p.add_argument("--every-antibody", action="store_true",
                   help="also command every antibody at every placement, for the best single "
                   "antibody of each repertoire chosen in hindsight (ten times the trials)")
    p.add_argument("--section", metavar="headroom-NAME",
                   help="the RESULTS section (and JSON name) this run writes, so a second run "
                   "of a split (say with --persons 4) sits beside its own table")
    from services.glove.options import add_window_options

    add_window_options(p)  # how --demo files are read, as on bench grasp


@bench(
    "headroom",
    "the most any choice of antibody and grip moves could gain over the direct command",
    _headroom_options,
)
def _headroom(args: argparse.Namespace) -> tuple[str, dict, Table]:
    from coda.bench_headroom import bench_headroom, headroom_markdown

    from services.glove.options import read_options
    from services.glove.recording import RecordingError

    _demo_or_split(args, "headroom", ("--split",))
    args.split = split_of(args)
    _section(args)  # a bad --section fails before the search runs, not after
    try:
        data = bench_headroom(args.split, args.persons, args.repertoires, args.seeds,
                              args.workers, args.object, args.demo, read_options(args),
                              args.every_antibody)
    except (ValueError, RecordingError) as exc:  # a bad split, count, spec or file
        raise SystemExit(f"coda bench headroom: {exc}") from None
    where = "demonstration files" if args.demo else f"{args.split} split"
    title = f"Headroom over the direct command, {where} (`coda bench headroom`)"
    if args.section:
        title = f"Headroom over the direct command: {args.section}"
    return title, data, lambda: headroom_markdown(data)


def _ints(text: str, flag: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"coda bench grasp: {flag} takes whole numbers, got {text!r}") from None


def _efficiency_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--splits", default="dev,test", help="splits, comma-separated (default %(default)s)"
    )
    p.add_argument(
        "--from",
        dest="source",
        default=str(ROOT / "docs" / "results"),
        metavar="DIR",
        help="where grasp-SPLIT.json and grasp-ppo-SPLIT.json are (default docs/results)",
    )


@bench(
    "efficiency",
    "sample efficiency: executed success against trials for ppo, random, cma-es and coda",
    _efficiency_options,
)
def _efficiency(args: argparse.Namespace) -> tuple[str, dict, str]:
    from coda.bench_rl import efficiency, efficiency_markdown, figure_efficiency

    try:
        data = efficiency(args.source, [s for s in args.splits.split(",") if s.strip()])
    except ValueError as exc:
        raise SystemExit(f"coda bench efficiency: {exc}") from None
    figure = args.results_path.parent / "img" / "efficiency.png"
    figure_efficiency(data, figure)
    data["figure"] = str(figure)
    md = efficiency_markdown(data, "img/efficiency.png")
    return "Sample efficiency: one demonstration against RL from scratch", data, md


def _paired_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--a",
        required=True,
        action="append",
        metavar="FILE",
        help="a grasp run's JSON; repeat it for one row per run against the same B",
    )
    p.add_argument("--b", required=True, metavar="FILE", help="the run's JSON to compare with")
    p.add_argument("--method", default="coda", help="the method in A (default %(default)s)")
    p.add_argument("--method-b", help="the method in B (default: --method)")
    p.add_argument(
        "--label-a",
        action="append",
        help="what A is, for the table, once per --a (default A, or with several runs the "
        "rule groups each ablated or enabled)",
    )
    p.add_argument("--label-b", default="B", help="what B is, for the table (default B)")
    p.add_argument(
        "--section",
        help="the RESULTS section to write, paired-NAME (default paired)",
    )


@bench(
    "paired",
    "one method of two grasp runs, paired on the cases and placements both ran",
    _paired_options,
)
def _paired(args: argparse.Namespace) -> tuple[str, dict, str]:
    from coda.bench_grasp import paired_many_markdown, paired_markdown, paired_runs, run_label

    labels = args.label_a or []
    if labels and len(labels) != len(args.a):
        raise SystemExit(
            f"coda bench paired: {len(labels)} --label-a for {len(args.a)} --a; give one each"
        )
    try:
        base = json.loads(Path(args.b).read_text())
        pairs = [
            paired_runs(json.loads(Path(f).read_text()), base, args.method, args.method_b)
            for f in args.a
        ]
    except (OSError, ValueError) as exc:  # a missing or unreadable file, runs with no overlap
        raise SystemExit(f"coda bench paired: {exc}") from None
    if len(pairs) == 1:
        label = labels[0] if labels else "A"
        title = f"Paired: {label} against {args.label_b}"
        return title, pairs[0], paired_markdown(pairs[0], label, args.label_b)
    labels = labels or [run_label(d, Path(f).stem) for d, f in zip(pairs, args.a)]
    title = f"Paired: {len(pairs)} runs against {args.label_b}"
    data = {"runs": pairs, "labels": labels}
    return title, data, paired_many_markdown(pairs, labels, args.label_b)


def _bus_row(what: str, m: dict, field: str, unit: str) -> dict:
    fmt = "{:.3f} " if unit == "ms" else "{:.1f} " if unit == "us CPU" else "{:.0f} "
    modes = ("bytes", "codec", "checked", "coda")
    row = {"what": what} | {k: fmt.format(m[k][field]) + unit for k in modes}
    row["overhead"] = f"{100 * (m['overhead_ratio'] - 1):+.0f} %"
    row["unchecked"] = f"{100 * (m['unchecked_ratio'] - 1):+.0f} %"
    row["transport"] = f"{m['transport_ratio']:.2f}x"
    return row


def _speed_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--messages", type=int, default=20000, help="messages per bus test (default %(default)s)"
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="repeats of each demonstration (secondary responses; default %(default)s)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="2,000 messages, 200 round trips and gets, the cube demonstration only",
    )


@bench("speed", "latency of a teach, and the bus's cost against raw zenoh-python", _speed_options)
def _speed(args: argparse.Namespace) -> tuple[str, dict, str]:
    from coda.bench_speed import bench_speed

    demos = sorted(glob.glob(str(ROOT / "data" / "demos" / "*-p1.csv")))
    if args.quick:
        data = bench_speed(
            demos[:1],
            messages=min(args.messages, 2000),
            gets=200,
            repeats=args.repeats,
            round_trips=200,
        )
    else:
        data = bench_speed(demos, messages=args.messages, repeats=args.repeats)
    lat, bus = data["latency"], data["bus"]
    md = [
        markdown_table(
            [
                {
                    "primary": lat["primary_median_s"],
                    "primary_ok": lat["primary_success_median_s"],
                    "secondary": lat["secondary_median_s"],
                    "secondary_max": lat["secondary_max_s"],
                    "n": f"{lat['n_primary']} / {lat['n_secondary']}",
                }
            ],
            [
                ("primary", "primary median s"),
                ("primary_ok", "primary (successful) median s"),
                ("secondary", "secondary median s"),
                ("secondary_max", "secondary max s"),
                ("n", "primary / secondary runs"),
            ],
        ),
        "",
        markdown_table(
            lat["rows"],
            [
                ("demo", "demo"),
                ("response", "response"),
                ("success", "success"),
                ("latency_s", "latency s"),
                ("repertoire_s", "repertoire arrived s"),
                ("evaluate_s", "of it, evaluator s"),
                ("train_s", "train s (the grasp waits)"),
                ("grasp_s", "grasp and lift s"),
                ("finger_train_s", "per-finger tables s (while it grasps)"),
            ],
        ),
        "",
        "### Bus cost against raw zenoh-python (same run)",
        "",
        "Each path is measured the way the system uses it, against a peer in its own process",
        "(as every service is), through one router: the closed loop's command and the state",
        "that answers it, one round trip at a time; antibody batches and hand states streamed",
        "as fast as they can be put; memory-style gets one at a time. Four ways of doing the",
        "same, all up at once and taking turns message by message (streams burst by burst,",
        "24 bursts each), so that the machine's slow spells hit every way alike; every",
        "figure is a median: microseconds per round trip, CPU microseconds per streamed message",
        "(sender and receiver), milliseconds per get. `bytes` is raw zenoh-python moving bytes",
        "nobody decodes (the transport alone); `codec` is raw zenoh-python written by hand",
        "for the same messages with the same codec, decoding what arrives and checking nothing;",
        "`checked` is that hand-written zenoh-python validating every message on arrival",
        "(`schemas.parse`), as DESIGN asks of every service; `coda` is the runner",
        "(`shared/runner.py`): every message built by `schemas.make` (validated before it",
        "leaves), decoded, validated and dispatched one handler at a time. The **overhead** is",
        "`coda` against `checked`: what the bus adds to doing the same job by hand.",
        "`coda / codec` adds what checking every message costs; `coda / bytes` adds the codec.",
        "",
        markdown_table(
            [
                _bus_row(
                    f"closed loop, cmd -> state ({bus['closed_loop']['raw_bytes']} B)",
                    bus["closed_loop"],
                    "median_us",
                    "us",
                ),
                _bus_row(
                    f"500-antibody batch stream ({bus['antibodies_500']['bytes']['bytes']} B), "
                    "per message",
                    bus["antibodies_500"],
                    "cpu_us_per_msg",
                    "us CPU",
                ),
                _bus_row(
                    f"hand_state stream ({bus['hand_state']['bytes']['bytes']} B), per message",
                    bus["hand_state"],
                    "cpu_us_per_msg",
                    "us CPU",
                ),
                _bus_row("get round trip", bus["get"], "ms_per_get", "ms"),
            ],
            [
                ("what", "path"),
                ("bytes", "bytes"),
                ("codec", "codec"),
                ("checked", "checked"),
                ("coda", "coda"),
                ("overhead", "overhead (coda / checked)"),
                ("unchecked", "coda / codec"),
                ("transport", "coda / bytes"),
            ],
        ),
        "",
        "The streams' throughput, wall clock (median burst). With the driver, the sink and the",
        "router sharing two cores it swings by tens of percent from burst to burst with the",
        "scheduler (every burst is in the JSON), which is why the stream rows above count CPU",
        "time, sender and receiver together:",
        "",
        markdown_table(
            [
                {"what": name}
                | {
                    k: f"{bus[key][k]['msgs_per_s']:.0f}"
                    for k in ("bytes", "codec", "checked", "coda")
                }
                | {"ratio": f"{100 * (bus[key]['throughput_ratio'] - 1):+.0f} %"}
                for name, key in (
                    ("500-antibody batches", "antibodies_500"),
                    ("hand states", "hand_state"),
                )
            ],
            [
                ("what", "stream, msg/s"),
                ("bytes", "bytes"),
                ("codec", "codec"),
                ("checked", "checked"),
                ("coda", "coda"),
                ("ratio", "checked / coda"),
            ],
        ),
        "",
        "### Per-stage throughput (pure logic, one process)",
        markdown_table([data["stages"]], [(k, k) for k in data["stages"]]),
    ]
    return "Speed (`coda bench speed`)", data, "\n".join(md)


def _faults_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--timeout",
        type=seconds,
        default=120.0,
        help="seconds each teach may take (default %(default)s)",
    )


@bench("faults", "kill one part in the middle of a teach and see what is lost", _faults_options)
def _faults(args: argparse.Namespace) -> tuple[str, dict, str]:
    from coda.bench_faults import bench_faults

    from coda import progress

    def log(line: str) -> None:
        progress.step(line)

    data = bench_faults(timeout=args.timeout, log=log)
    md = markdown_table(
        data["rows"],
        [
            ("fault", "fault (SIGKILL mid-teach)"),
            ("teach", "teach"),
            ("stored", "stored"),
            ("teach_s", "teach s"),
            ("recover_s", "s until live again"),
            ("restarts", "restarts"),
            ("lost", "demonstrations lost"),
            ("reason", "what the teach said"),
        ],
    )
    md = (
        "Each row: a `coda up --hands 2` of its own, one demonstration (a primary response),\n"
        "the part killed with SIGKILL as the cloner's batch comes out; `coda up` restarts it.\n"
        "*s until live again*: from the kill until a new process has its liveliness token (the\n"
        "router: until clients have it again).\n\n"
        + md
        + "\n\nFaults that outlast a teach are not in this table but in the integration tests:\n"
        "memory gone and not restarted ends the teach within 10 s naming memory, and the class\n"
        "gets its outcome once memory is back (`tests/integration/test_faults.py`); a full disk\n"
        "makes the teach return `stored: false` naming the database, and nothing stored before\n"
        "is lost (`tests/integration/test_memory_service_faults.py`)."
    )
    return "Faults during a teach (`coda bench faults`)", data, md


def _memory_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--sizes",
        default="1000,10000,100000",
        help="stored classes per measurement, comma-separated (default %(default)s)",
    )
    p.add_argument(
        "--queries", type=int, default=2000, help="recalls per size (default %(default)s)"
    )
    p.add_argument(
        "--secondary-classes",
        type=int,
        default=10_000,
        help="classes stored when timing the secondary response; 0 skips it (default %(default)s)",
    )
    p.add_argument("--seed", type=int, default=0, help="synthetic classes' seed")


@bench(
    "memory", "memory at scale: recall latency, re-clustering, secondary response", _memory_options
)
def _memory(args: argparse.Namespace) -> tuple[str, dict, str]:
    from services.memory.bench import bench_memory

    try:
        sizes = tuple(int(v) for v in args.sizes.split(","))
    except ValueError:
        raise SystemExit(
            f"coda bench memory: --sizes must be whole numbers, got {args.sizes!r}"
        ) from None
    if not sizes or min(sizes) < 1:
        raise SystemExit(f"coda bench memory: --sizes must be >= 1, got {args.sizes!r}")
    data = bench_memory(
        sizes=sizes,
        queries=args.queries,
        seed=args.seed,
        secondary_classes=args.secondary_classes or None,
    )
    md = data.pop("markdown")
    return "Memory at scale (`coda bench memory`)", data, md


def _baselines_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--placements",
        type=int,
        default=2,
        help="placements per posture and dev object (default %(default)s)",
    )
    p.add_argument(
        "--workers", type=count(1), default=2, help="worker processes (default %(default)s)"
    )


@bench("baselines", "fit the fixed, posture-only and retarget baselines on the dev split",
       _baselines_options)
def _baselines(args: argparse.Namespace) -> tuple[str, dict, str]:
    from coda.bench_baselines import fit_baselines, write_baselines

    data = fit_baselines(placements=args.placements, workers=args.workers)
    write_baselines(data)
    fixed = np.asarray(data["fixed"]["posture"])
    per_c = data["posture-only"]["dev_success_by_force"]
    md = (
        f"Fitted on the dev split only ({len(data['objects'])} objects, {args.placements} "
        "placements per posture), written to coda/baselines.json.\n\n"
        + markdown_table(
            [
                {"baseline": "fixed", "choice": f"flex {fixed[0, 0]:g} deg, thumb limit "
                 f"{fixed[0, 1]:g} N, finger limits {fixed[1, 1]:g} N",
                 "dev": f"{100 * data['fixed']['dev_success']:.1f}% of dev trials held "
                 f"(runner-up {100 * data['fixed']['runner_up_success']:.1f}%)"},
                {"baseline": "posture-only", "choice": f"every force limit "
                 f"{data['posture-only']['force_n']:g} N",
                 "dev": ", ".join(f"{k} N: {100 * v:.0f}%" for k, v in per_c.items())},
                {"baseline": "retarget", "choice": "per-finger least squares, "
                 f"{data['retarget']['pairs']} dev demonstrations",
                 "dev": "flex gains " + " ".join(
                     f"{g[0]:.2f}" for g in data["retarget"]["gain"])},
            ],
            [("baseline", "baseline"), ("choice", "chosen on dev"), ("dev", "dev figures")],
        )
    )
    return "Baselines fitted on dev (`coda bench baselines`)", data, md


def _custom(args: argparse.Namespace) -> bool:
    return bool(args.which == "grasp" and (args.object or args.demo or args.sets))


def _section(args: argparse.Namespace) -> str:
    """The RESULTS section a run rewrites: its own one for a run over several repertoires, or
    the one --section names (a grasp run on other objects or demonstrations)."""
    name = getattr(args, "section", None)
    own = {f"grasp-{split}" for split in ("dev", "test", "easy")}
    if args.which == "paired":
        if name is None or re.fullmatch(r"paired-[a-z0-9][a-z0-9-]*", name):
            return name or "paired"
        raise SystemExit(
            f"coda bench paired: --section must be paired-NAME (lower-case letters, digits, "
            f"dashes); got {name!r}"
        )
    if name is None:
        if args.which == "grasp" and not _custom(args):
            return f"grasp-{split_of(args)}"
        if args.which == "headroom":
            return "headroom-demo" if args.demo else f"headroom-{split_of(args)}"
        return args.which
    if args.which == "headroom":
        own = {f"headroom-{split}" for split in (*GRASP_SPLITS, "demo")}
        if re.fullmatch(r"headroom-[a-z0-9][a-z0-9-]*", name) and name not in own:
            return name
        raise SystemExit(
            f"coda bench headroom: --section must be headroom-NAME (lower-case letters, "
            f"digits, dashes), not one of its own {', '.join(sorted(own))}; got {name!r}"
        )
    if not re.fullmatch(r"grasp-[a-z0-9][a-z0-9-]*", name) or name in own:
        raise SystemExit(
            f"coda bench grasp: --section must be grasp-NAME (lower-case letters, digits, "
            f"dashes), not one of the benchmark's own {', '.join(sorted(own))}; got {name!r}"
        )
    return name


def _results_path(args: argparse.Namespace) -> Path:
    """--results FILE, or a RESULTS.md of this run's own under runs/ (the project's
    docs/RESULTS.md is written only when asked for by name)."""
    if args.results:
        return Path(args.results)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"bench-{args.which}-{stamp}" / "RESULTS.md"


def _check_output(which: str, flag: str, path: Path) -> None:
    """Refuse an output path the run could not write, before the run rather than after it."""
    if path.is_dir():
        raise SystemExit(f"coda bench {which}: {flag} {path} is a directory; give a file name")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise SystemExit(f"coda bench {which}: {flag} {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SystemExit(f"coda bench {which}: {flag} {path}: {parent} is not writable")


def _run(args: argparse.Namespace) -> int:
    from coda import progress

    results = _results_path(args)
    args.results_path = results  # where a benchmark's figures go: beside its RESULTS file
    what = "quick run" if getattr(args, "quick", False) else "full run"
    try:
        section = _section(args)  # a bad --section fails before the benchmark runs, not after
        _check_output(args.which, "--results", results)
        default_json = results.parent / "results" / f"{section}.json"
        _check_output(args.which, "--json", Path(args.json or default_json))
        with progress.job(f"bench {args.which}"):
            title, data, md = BENCHES[args.which].run(args)
    except SystemExit as exc:
        if isinstance(exc.code, str):  # a refusal of its input, named: exit 2 as every command
            print(exc.code, file=sys.stderr)
            raise SystemExit(EXIT_BAD_INPUT) from None
        raise
    if getattr(args, "quick", False):
        title += " (quick run)"
        data["quick"] = True
    json_path = args.json or str(default_json)
    if callable(md):  # a long run's table is drawn only once its figures are safe on disk
        saved = save_json(section, data, json_path, results)
        try:
            md = md()
        except Exception as exc:  # noqa: BLE001 - any failure of the table, named below
            raise SystemExit(
                f"coda bench {args.which}: the run finished but its table failed "
                f"({type(exc).__name__}: {exc}); its figures are saved in {saved}, and "
                f"{results} is left as it was"
            ) from exc
    out = write_section(section, title, md, data, json_path, results=results)
    print(md)
    print(f"\ncoda bench {args.which} ({what}): JSON {out}; section {section!r} of {results}")
    if results.resolve() != RESULTS.resolve():
        print(
            "(the project's docs/RESULTS.md is left as it was; "
            "--results docs/RESULTS.md writes there)",
            file=sys.stderr,
        )
    return 0


def _common_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--json",
        metavar="FILE",
        help="where the JSON goes (default: results/NAME.json beside the Markdown)",
    )
    p.add_argument(
        "--results",
        metavar="FILE",
        help="the Markdown file whose section this run rewrites (default: "
        "runs/bench-NAME-TIME/RESULTS.md; the project's tables: --results docs/RESULTS.md)",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bench",
        help="benchmarks: JSON and a Markdown table, under runs/ unless --results says where",
        description="One subcommand per benchmark, each with its own options (coda bench NAME "
        "--help). Output goes to runs/bench-NAME-TIME/ unless --results FILE is given; the "
        "project's figures are regenerated with --results docs/RESULTS.md.",
    )
    sub = p.add_subparsers(dest="which", required=True, metavar="NAME")
    for b in BENCHES.values():
        q = sub.add_parser(b.name, help=b.help, description=b.help)
        b.options(q)
        _common_options(q)
        q.set_defaults(func=_run)
