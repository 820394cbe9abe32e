"""Evaluator service: affinity filter, reward, and grasp trials on the live hands -> repertoire.

Adapter around services.evaluator.selection. Several evaluators may run: each batch is owned
by one of them (services.evaluator.sharing); the others keep it until its repertoire appears,
and take it over if the owner's liveliness token goes away first. A maturation (a batch with
`mature` set: memory improving a class in the background) gives way to a primary response:
before each generation's trials it looks whether a batch that is not a maturation waits
behind it, and if one does it is set aside and run again from its start once that batch has
its repertoire (same seeds, so the same trials), since a person waits on a primary response
and nobody waits on a maturation.
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from services.evaluator.selection import SelectionConfig, select
from services.evaluator.sharing import owner
from shared import handclient, schemas
from shared.outbox import Recent
from shared.ranges import held_cleanly
from shared.reward import RewardConfig
from shared.runner import (
    Service,
    add_config_alias,
    add_config_args,
    check_numbers,
    config_from_flags,
    run_service,
    setting_converter,
    setting_metavar,
)

log = logging.getLogger("coda")


class SetAside(Exception):
    """A maturation stopped between generations for a primary response waiting behind it."""


def add_args(parser: argparse.ArgumentParser) -> None:
    d = SelectionConfig()
    # The evaluator's first flags, kept: each is one SelectionConfig field, the same setting as
    # --selection.<field> (and a `[selection]` key or its own name in --config)
    for flag, field, kind, text in (
        ("--affinity-threshold", "affinity_threshold", float, ""),
        ("--top-k", "top_k", int, "trials per generation "),
        ("--trial-budget", "trial_budget", int, ""),
        ("--generations", "max_generations", int, ""),
        ("--patience", "patience", int, ""),
        ("--robust-radius", "robust_radius", float, "Eq. 4 units "),
    ):
        add_config_alias(parser, flag, f"selection.{field}", kind,
                         f"{text}(default {getattr(d, field)})")
    add_config_alias(parser, "--closure-step", "selection.closure_drift.step_deg", float,
                     f"degrees (default {d.closure_drift.step_deg})")
    add_config_alias(
        parser,
        "--confirm-rounds",
        "selection.confirmation.rounds",
        _rounds,
        "confirmation: K candidates on N fresh placements per round "
        f"(default {','.join(f'{k}x{n}' for k, n in d.confirmation.rounds)}; 'none': no "
        "rounds)",
        metavar="KxN,...",
    )
    parser.add_argument(
        "--jitter",
        type=float,
        default=schemas.PLACEMENT_JITTER_M,
        help="placement jitter, metres (default %(default)s)",
    )
    parser.add_argument(
        "--trial-timeout", type=float, default=120.0, help="seconds one hand may take per get"
    )
    parser.add_argument(
        "--yield-to-primary",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="set a running maturation aside when a primary response's batch waits behind it "
        "(default on)",
    )
    parser.add_argument(
        "--batch-deadline",
        type=float,
        default=150.0,
        help="seconds from a batch's arrival within which its trials are retried over the "
        "live hands (a hand restarting, a router outage); past it the batch gets an empty "
        "repertoire naming why (default %(default)s)",
    )
    add_selection_args(parser)
    # the task reward (shared/reward.py): give the trainer the same, it trains toward it too
    add_config_args(parser, "reward", RewardConfig)


# the flat settings of before the rule groups, kept as flags (docs/RESULTS.md's commands use
# them): name -> (the group's field it sets, what else a value sets)
_FLAT = {
    "closure_step_deg": ("closure_drift.step_deg", None),
    "drift_levels": ("closure_drift.levels", None),
    "confirm_rounds": ("confirmation.rounds", None),
    "release_on_break": ("release_on_break.enabled", None),
    "squeeze_on_drop": ("squeeze_on_drop.enabled", None),
    "squeeze_short_only": ("squeeze_on_drop.short_only", None),
    "affinity_growth": ("affinity_growth.factor", None),
    # the factor 1 was "off": a factor over 1 also switches the group on
    "suppression_growth": ("suppression_growth.factor",
                           lambda v: {"selection.suppression_growth.enabled": v > 1}),
    "stop_when_all_pass": ("stop_when_all_pass.enabled", None),
    "best_from_pool": ("best_from_pool.enabled", None),
}


def add_selection_args(parser: argparse.ArgumentParser) -> None:
    """--selection.* for every SelectionConfig field and rule group (--selection.NAME.enabled),
    and the flat flags of before the groups, each the same setting as the field it names."""
    import typing

    add_config_args(parser, "selection", SelectionConfig)
    for flat, (field, implies) in _FLAT.items():
        group, name = field.split(".")
        hint = typing.get_type_hints(type(getattr(SelectionConfig(), group)))[name]
        flag = f"--selection.{flat}"
        add_config_alias(
            parser, flag, f"selection.{field}",
            _rounds if field == "confirmation.rounds" else setting_converter(hint, flag),
            f"--selection.{field}, as it was named before the rule groups"
            + (" (over 1 it also switches the group on)" if implies else ""),
            implies=implies, metavar=setting_metavar(hint),
        )


def _rounds(text) -> tuple[tuple[int, int], ...]:
    """`8x1,4x2` (or `none`) from a flag; a file's native list of pairs as it is."""
    if isinstance(text, (bool, int, float)):  # a file's `confirm_rounds = 8`
        raise argparse.ArgumentTypeError(
            f"confirm rounds must look like 8x1,4x2 or [[8, 1], [4, 2]], got {text!r}"
        )
    if isinstance(text, (list, tuple)):
        try:
            rounds = tuple(tuple(int(v) for v in r) for r in text)
        except (TypeError, ValueError):
            rounds = ((),)
        text = str(text)
    elif text.strip().lower() in ("", "none", "off"):
        return ()
    else:
        try:
            rounds = tuple(
                tuple(int(v) for v in part.lower().split("x")) for part in text.split(",")
            )
        except ValueError:
            rounds = ((),)
    if any(len(r) != 2 or min(r) < 1 for r in rounds):
        raise argparse.ArgumentTypeError(
            f"confirm rounds must look like 8x1,4x2 (candidates x placements, each >= 1), "
            f"got {text!r}"
        )
    return rounds


_rounds.native = True  # type: ignore[attr-defined]  # a file's list of pairs as it is


def selection_config(args: argparse.Namespace) -> SelectionConfig:
    """The flags as a SelectionConfig: defaults, then the --config file, then the flags
    (--selection.* and the short ones); ValueError names a bad one (checked before starting)."""
    check_numbers(args, positive=("trial_timeout", "batch_deadline"), non_negative=("jitter",))
    config_from_flags(args, "reward", RewardConfig)  # a bad --reward.* stops it here too
    return config_from_flags(args, "selection", SelectionConfig)


def build(args: argparse.Namespace, svc: Service):
    config = selection_config(args)
    reward_cfg = config_from_flags(args, "reward", RewardConfig)
    pending: dict[str, dict] = {}
    live: set[str] = set()
    done = Recent()  # batches whose repertoire went out: a resent batch is not run twice
    arrived: dict[str, float] = {}  # batch -> when it came (a set-aside one keeps its deadline)
    set_aside: dict[str, int] = {}  # maturation -> times it gave way
    send = svc.hand_over("trainer", [svc.keys.outcome("*")])

    def mine(antigen_id: str) -> bool:
        return owner(antigen_id, sorted(live | {svc.instance})) == svc.instance

    def primary_waiting() -> bool:
        return any(
            not m.get("mature") and m["antigen_id"] not in done and mine(m["antigen_id"])
            for m in svc.queued("antibodies")
        )

    def evaluate(msg: dict) -> None:
        antigen_id = msg["antigen_id"]
        if not msg.get("object"):
            raise schemas.MessageError(
                f"antibodies.object: antigen {antigen_id} names no object, "
                "so no grasp trial can confirm it"
            )
        counter = [0]
        t0 = time.perf_counter()
        deadline = arrived.get(antigen_id, time.monotonic()) + args.batch_deadline
        yields = bool(msg.get("mature")) and args.yield_to_primary

        def run_trials(postures: np.ndarray) -> list[dict]:
            if yields and primary_waiting():
                raise SetAside
            seeds = msg["seed"] + counter[0] + np.arange(len(postures))
            counter[0] += len(postures)
            results = handclient.run_trials(
                svc.session,
                svc.keys,
                msg["object"],
                postures,
                seeds,
                args.jitter,
                args.trial_timeout,
                deadline_s=max(deadline - time.monotonic(), 0.0),
            )
            ok = sum(held_cleanly(r) for r in results)
            log.info("antigen %s: %d trials, %d passed", antigen_id, len(results), ok)
            return results

        try:
            rep = select(
                msg["antigen"],
                msg["antibodies"],
                run_trials,
                config,
                reward_cfg,
                np.random.default_rng(msg["seed"]),
            )
        except handclient.TrialError as exc:
            # the teach hears why at once (an empty repertoire's outcome) rather than time out
            log.error("antigen %s: %s", antigen_id, exc)
            send(antigen_id, svc.keys.repertoire(antigen_id), _empty(msg, svc.instance, str(exc)))
            return
        dt = time.perf_counter() - t0
        log.info(
            "antigen %s: repertoire of %d, success rate %.0f%%, %d generations, %d trials, %.2f s",
            antigen_id,
            len(rep.antibodies),
            100 * rep.success_rate,
            rep.generations,
            rep.trials_used,
            dt,
        )
        send(
            antigen_id,
            svc.keys.repertoire(antigen_id),
            schemas.make(
                "repertoire",
                antigen_id=antigen_id,
                class_id=msg["class_id"],
                antigen=msg["antigen"],
                t_antigen=msg["t_antigen"],
                object=msg["object"],
                antibodies=rep.antibodies,
                affinity=rep.affinity,
                expected_reward=rep.expected_reward,
                trial_success=rep.trial_success,
                trial_damage=rep.trial_damage,
                trials=[_plain(r) for r in rep.trial_results],
                best_index=int(rep.best_index),
                success_rate=float(rep.success_rate),
                generations=int(rep.generations),
                trials_used=int(rep.trials_used),
                stats={
                    "evaluator": svc.instance,
                    "evaluate_s": dt,
                    "history": rep.history,
                    "clones": int(len(msg["antibodies"])),
                    "set_aside": set_aside.get(antigen_id, 0),
                },
            ),
        )

    def consider(antigen_id: str) -> None:
        msg = pending.get(antigen_id)
        if msg is None or not mine(antigen_id):
            return
        try:
            evaluate(msg)
        except SetAside:
            set_aside[antigen_id] = set_aside.get(antigen_id, 0) + 1
            log.info("antigen %s: maturation set aside for a primary response", antigen_id)
            svc.call_soon(lambda: consider(antigen_id))  # queued behind that batch
            return
        except BaseException:
            forget(antigen_id)
            raise
        forget(antigen_id)

    def forget(antigen_id: str) -> None:
        """Its repertoire went out (or it cannot have one): never run it again."""
        pending.pop(antigen_id, None)
        arrived.pop(antigen_id, None)
        set_aside.pop(antigen_id, None)
        done.add(antigen_id)

    def on_batch(msg: dict) -> None:
        if msg["antigen_id"] in done:
            return
        pending[msg["antigen_id"]] = msg
        arrived.setdefault(msg["antigen_id"], time.monotonic())
        consider(msg["antigen_id"])

    def on_repertoire(msg: dict) -> None:
        forget(msg["antigen_id"])  # another evaluator ran it

    def on_alive(instance: str, alive: bool) -> None:
        (live.add if alive else live.discard)(instance)
        if not alive:
            for antigen_id in list(pending):
                consider(antigen_id)

    svc.watch_alive("evaluator", on_alive)
    # on the worker: a batch that comes during a long selection waits where it can be seen
    svc.subscribe(svc.keys.antibodies("*"), "antibodies", on_batch, inline=False)
    svc.subscribe(svc.keys.repertoire("*"), "repertoire", on_repertoire)


def _empty(msg: dict, instance: str, error: str) -> dict:
    """The repertoire of a batch no hand could try: nothing passed, and why."""
    none = np.zeros(0)
    return schemas.make(
        "repertoire",
        antigen_id=msg["antigen_id"],
        class_id=msg["class_id"],
        antigen=msg["antigen"],
        t_antigen=msg["t_antigen"],
        object=msg["object"],
        antibodies=np.zeros((0, 5, 2)),
        affinity=none,
        expected_reward=none,
        trial_success=np.zeros(0, bool),
        trial_damage=np.zeros(0, bool),
        trials=[],
        best_index=-1,
        success_rate=0.0,
        generations=0,
        trials_used=0,
        stats={"evaluator": instance, "error": error},
    )


def _plain(result: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in result.items()}


def main(argv: list[str] | None = None) -> int:
    return run_service(
        "evaluator",
        "CODA evaluator: affinity, reward and trial selection",
        build,
        add_args,
        argv,
        check=selection_config,
    )
