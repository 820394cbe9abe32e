"""Trainer service: SARSA toward the repertoire's best antibody, then the grasp on the hand.

Primary response: a repertoire arrives, a hand model is fitted from the evaluator's trials,
SARSA trains on it (appendix lines 25-38), the policy drives a live hand closed-loop, the hand
lifts, and the outcome (with Q-table, best pair and trial result, line 41) goes to memory.
Secondary response: a recall hit carries the stored policy, which drives the hand at once.
Maturation (issue 21): when a secondary response fails, memory starts a new primary response of
the class under an antigen id of its own (a miss with `mature` set); its repertoire is trained
and grasped as a primary's is, and its outcome says `response: "matured"` with where it came
from (memory decides, and records, whether it replaces the class's best).
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from services.trainer.config import GraspConfig
from services.trainer.execute import grasp as run_grasp
from services.trainer.grip import GripTable, episodes_needed, learn_grip, train_grip
from services.trainer.handlink import HandError, HandLink, ObjectRefused
from services.trainer.policy import GraspPolicy
from services.trainer.td import ALGORITHMS
from services.trainer.goals import sensed_goal
from services.trainer.training import goal_from_repertoire, preshape_of, train_grasp_policy
from shared import handclient, schemas
from shared.affinity import affinity
from shared.outbox import Recent
from shared.ranges import held_cleanly
from shared.reward import RewardConfig, reward
from shared.runner import Service, add_config_args, check_numbers, config_from_flags, run_service
from shared.seeding import demonstration_seed

log = logging.getLogger("coda")

EXECUTE_ON = ("auto", "simulator", "bridge")
SIMULATOR, BRIDGE = "hand", "hand-bridge"  # the two hand roles' liveliness services


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--algorithm", choices=ALGORITHMS, default="sarsa")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--jitter",
        type=float,
        default=schemas.PLACEMENT_JITTER_M,
        help="placement jitter, metres (default %(default)s)",
    )
    parser.add_argument(
        "--grasp-deadline",
        type=float,
        default=60.0,
        help="seconds within which a grasp interrupted by a hand that stopped answering is "
        "run again on a live hand (default %(default)s)",
    )
    parser.add_argument(
        "--bridge-timeout",
        type=float,
        default=30.0,
        help="seconds a hand bridge (a real hand) may take to answer a command or a scene "
        "action, such as a `place` that waits for a person (default %(default)s; a simulator "
        "gets 5)",
    )
    parser.add_argument(
        "--execute-on",
        choices=EXECUTE_ON,
        default="auto",
        help="where the learnt grasp runs: a live hand bridge (a real hand) if there is one, "
        "else a simulator (auto); only simulators; only a bridge (default %(default)s). "
        "The grip rule's episodes always run on simulators",
    )
    add_config_args(parser, "grasp", GraspConfig)  # --grasp.squeeze.enabled false, ...
    # the task reward it trains toward (shared/reward.py): give the evaluator the same
    add_config_args(parser, "reward", RewardConfig)


def grasp_config(args: argparse.Namespace) -> GraspConfig:
    """The --grasp.* flags and the --config file's [grasp] keys as a GraspConfig; ValueError
    names a bad one (checked before the service starts)."""
    return config_from_flags(args, "grasp", GraspConfig)


def learning_curve(returns: np.ndarray, points: int = 100) -> list[float]:
    """Mean return per bin of episodes, for the report's learning-curve plot."""
    returns = np.asarray(returns, float)
    if not len(returns):
        return []
    return [float(b.mean()) for b in np.array_split(returns, min(points, len(returns)))]


def build(args: argparse.Namespace, svc: Service):
    keys = svc.keys
    config = grasp_config(args)
    reward_cfg = config_from_flags(args, "reward", RewardConfig)
    links: dict[str, HandLink] = {}
    done = Recent()  # antigens answered: a resent repertoire or recall is not grasped twice
    maturing: OrderedDict[str, dict] = OrderedDict()  # maturation antigen -> what memory said
    send = svc.hand_over("memory", [keys.stored("*")])

    def link(hand: str, kind: str = "hand simulator") -> HandLink:
        if hand not in links:
            timeout = args.bridge_timeout if kind == "hand bridge" else 5.0
            links[hand] = HandLink(svc.session, keys, hand, svc.instance, timeout=timeout)
        return links[hand]

    def live_hands(execute: bool) -> tuple[list[str], str]:
        """Live hand ids for the grasp (`execute`, by --execute-on) or for the grip episodes
        (simulators only), and what to call them in an error."""
        if not execute or args.execute_on == "simulator":
            return handclient.live_instances(svc.session, keys, SIMULATOR), "hand simulator"
        bridges = handclient.live_instances(svc.session, keys, BRIDGE)
        if bridges or args.execute_on == "bridge":
            return bridges, "hand bridge"
        return handclient.live_instances(svc.session, keys, SIMULATOR), "hand simulator"

    def on_live_hand(work, every: bool = False):
        """`work(hand)` on the first live hand that executes grasps (`every`: `work(hands)` on
        every live simulator, for the grip episodes); a hand that stops answering (killed,
        restarting, the router away) is dropped and the whole of `work` runs again on
        whichever hands are live, with backoff, until args.grasp_deadline."""
        deadline = time.monotonic() + args.grasp_deadline
        wait = 0.2
        while True:
            hands, kind = live_hands(execute=not every)
            used = hands if every else hands[:1]
            try:
                if not hands:
                    purpose = "learn the grip on" if every else "execute the grasp on"
                    raise HandError(f"no live {kind} to {purpose}")
                return work([link(h, kind) for h in used] if every else link(used[0], kind))
            except HandError as exc:
                for h in used:
                    if h in links:
                        links.pop(h).close()
                if isinstance(exc, ObjectRefused) or time.monotonic() + wait > deadline:
                    raise  # an object no hand can place is refused by every hand: at once
                log.warning("grasp: %s; trying again in %.1f s", exc, wait)
                time.sleep(wait)
                wait = min(2 * wait, 2.0)

    def grasp(policy: GraspPolicy, obj: str, antigen: np.ndarray) -> tuple[dict, dict]:
        """The grasp on a live hand (`on_live_hand`)."""
        seed = demonstration_seed(antigen, obj, purpose="grasp")  # where the object lies

        def work(hand):
            trial, run = run_grasp(policy, hand, obj, seed, args.jitter)
            return trial, run.to_dict() | {"first_cmd_t": run.first_cmd_t}

        return on_live_hand(work)

    def learn_on_hands(antibodies, pick: int, trials: list, obj: str,
                       antigen: np.ndarray) -> tuple[GripTable, dict, int]:
        """Rule `grip`: the grip table's episodes on the live hands (a batch at once, one
        episode per hand), at placements of their own, after rule grip.compare's; the table,
        what the episodes held for the outcome's stages, and the antibody kept."""
        first = demonstration_seed(antigen, obj, purpose="grip")
        own = trials[pick] if pick < len(trials) else None
        n = episodes_needed(own, config.grip)
        seeds = [(first + k) % 2**31 for k in range(n)]
        if not seeds:  # the antibody held on every placement tried: no hand needed
            table, _ = train_grip(antibodies[pick], trials, [], obj, [], args.jitter, config,
                                  args.algorithm, args.seed, own)
            log.info("grip: no episodes (the antibody held on every placement tried)")
            return table, {"grip_episodes": 0, "grip_episodes_held": [], "grip_hands": []}, pick

        def work(hands):
            table, glog, compared = learn_grip(pick, antibodies, trials, hands, obj, seeds,
                                               args.jitter, config, args.algorithm, args.seed)
            return table, glog, compared, [h.hand for h in hands]

        table, glog, compared, used = on_live_hand(work, every=True)
        log.info("grip: %d compare episodes (antibody %d kept), %d grip episodes on %s, "
                 "%d held", compared.episodes, compared.kept, len(glog.held), ", ".join(used),
                 sum(glog.held))
        return table, {"grip_episodes": len(glog.held) + compared.episodes,
                       "grip_episodes_held": glog.held, "grip_hands": used,
                       "compare_episodes": compared.episodes}, compared.kept

    def on_repertoire(msg: dict) -> None:
        t0 = time.perf_counter()
        arrived_s = time.time() - msg["t_antigen"]  # the recall, cloning and evaluation
        antigen_id = msg["antigen_id"]
        if antigen_id in done:
            return
        best_index = msg["best_index"]
        mature = maturing.pop(antigen_id, None)
        base = dict(
            antigen_id=antigen_id,
            class_id=msg["class_id"],
            response="primary" if mature is None else "matured",
            object=msg.get("object"),
            t_antigen=msg["t_antigen"],
            repertoire_size=len(msg["antibodies"]),
            repertoire_success_rate=msg["success_rate"],
            maturation=mature,
        )
        repertoire = {
            k: msg[k]
            for k in (
                "antibodies",
                "affinity",
                "expected_reward",
                "trial_success",
                "trial_damage",
                "best_index",
            )
        }

        def failed(error: str) -> None:
            """An outcome that says why no grasp ran, so the teach ends at once."""
            fields = dict(success=False, best={}, trial={"error": error}, repertoire=repertoire)
            publish(base | fields | {"latency_s": time.time() - msg["t_antigen"]})

        if best_index < 0:
            failed((msg.get("stats") or {}).get("error", "empty repertoire"))
            return
        antigen = msg["antigen"]
        sensed, pick, model = goal_from_repertoire(
            msg["antibodies"], msg["trials"], best_index, msg["expected_reward"], args.seed,
            config,
        )
        goal = msg["antibodies"][pick]

        def train_fingers():
            t1 = time.perf_counter()
            policy, tlog = train_grasp_policy(
                sensed, model, config, args.algorithm, args.seed,
                task_reward=lambda postures: reward(postures, antigen, reward_cfg),
            )
            policy.preshape = preshape_of(goal)
            return policy, tlog, time.perf_counter() - t1

        # With rule `grip` the grasp needs only the grip table, so the per-finger tables train
        # while the hand grasps, and go out with the outcome. Not beside the grip episodes:
        # those run on the trainer's Python too, and would slow by as much as they overlap.
        with ThreadPoolExecutor(1, thread_name_prefix="fingers") as pool:
            fingers, learnt, table = None, {}, None
            try:
                if config.grip.enabled:
                    table, learnt, kept = learn_on_hands(msg["antibodies"], pick, msg["trials"],
                                                         msg["object"], antigen)
                    if kept != pick:  # rule grip.compare: the hand held another one more
                        pick, goal = kept, msg["antibodies"][kept]
                        sensed = sensed_goal(goal, msg["trials"][kept], config)
                    fingers = pool.submit(train_fingers)
                else:
                    policy, tlog, t_fingers = train_fingers()
            except HandError as exc:  # no hand to learn on: the teach hears why at once
                log.error("antigen %s: grip episodes: %s", antigen_id, exc)
                failed(str(exc))
                return
            t_train = time.perf_counter() - t0
            try:
                trial, execution = grasp(table if table is not None else policy, msg["object"],
                                         antigen)
                t_grasp = time.perf_counter() - t0 - t_train
            except HandError as exc:  # the teach hears why at once, not at its timeout
                log.error("antigen %s: %s", antigen_id, exc)
                failed(str(exc))
                return
            latency = time.time() - msg["t_antigen"]
            if fingers is not None:
                policy, tlog, t_fingers = fingers.result()
                policy.grip = table
        log.info(
            "antigen %s: %s trained in %.2f s (%d TD updates; the per-finger tables %.2f s)",
            antigen_id,
            args.algorithm,
            t_train,
            tlog.td_updates,
            t_fingers,
        )
        log.info(
            "antigen %s: grasp %s after %d steps (%.2f s from demonstration)",
            antigen_id,
            "succeeded" if trial["success"] else "failed",
            execution["steps"],
            latency,
        )
        best = {
            "angles_deg": goal[:, 0].tolist(),
            "forces_n": goal[:, 1].tolist(),
            "reward": float(msg["expected_reward"][pick]),
            "affinity": float(msg["affinity"][pick]),
            "index": int(pick),  # best_index, unless its grasp wraps (grasp.choose_goal)
        }
        repertoire["best_reward"] = best["reward"]
        publish(
            base
            | dict(
                success=held_cleanly(trial),
                latency_s=latency,
                best=best,
                trial=trial,
                repertoire=repertoire,
                policy=policy.to_message(),
                execution=execution,
                stages={
                    # where the primary response's time went: the repertoire arrived after
                    # repertoire_s (evaluate_s of it in the evaluator), then training, then
                    # the grasp, lift and shake on the hand
                    "repertoire_s": arrived_s,
                    "evaluate_s": (msg.get("stats") or {}).get("evaluate_s"),
                    "train_s": t_train,
                    "grasp_s": t_grasp,
                    "finger_train_s": t_fingers,
                    "td_updates": tlog.td_updates,
                    "model": model.to_dict(),
                    "learning_curve": learning_curve(tlog.returns),
                }
                | learnt,
            )
        )

    def on_recall(msg: dict) -> None:
        if not msg["hit"] and msg.get("mature") and msg["antigen_id"] not in done:
            maturing[msg["antigen_id"]] = dict(msg["mature"])  # its repertoire comes later
            while len(maturing) > 1000:
                maturing.popitem(last=False)
        if not msg["hit"] or not msg.get("policy") or msg["antigen_id"] in done:
            return
        policy = GraspPolicy.from_message(msg["policy"])
        goal = np.asarray(msg["best"])
        summary = msg.get("summary") or {}
        try:
            trial, execution = grasp(policy, msg["object"], msg["antigen"])
        except HandError as exc:
            log.error("antigen %s: %s", msg["antigen_id"], exc)
            trial, execution = {"error": str(exc), "success": False, "damage": False}, {}
            execution["first_cmd_t"] = time.time()
        latency = execution["first_cmd_t"] - msg["t_antigen"]
        if "error" in trial:  # the grasp failed on its hand: its time is not a first command's
            log.info(
                "antigen %s: secondary response from class %s, no grasp ran",
                msg["antigen_id"],
                msg["class_id"],
            )
        else:
            log.info(
                "antigen %s: secondary response from class %s, first command after %.1f ms",
                msg["antigen_id"],
                msg["class_id"],
                latency * 1e3,
            )
        best = {
            "angles_deg": goal[:, 0].tolist(),
            "forces_n": goal[:, 1].tolist(),
            "reward": float(msg.get("best_reward") or 0.0),
            # as a primary response says it: the antibody's distance to this demonstration
            "affinity": float(affinity(goal[None], np.asarray(msg["antigen"]))[0]),
            "recall_distance": float(msg["affinity"]),
        }
        publish(
            dict(
                antigen_id=msg["antigen_id"],
                class_id=msg["class_id"],
                response="secondary",
                object=msg.get("object"),
                t_antigen=msg["t_antigen"],
                repertoire_size=int(summary.get("repertoire_size", 0)),
                repertoire_success_rate=float(summary.get("repertoire_success_rate", 0.0)),
                success=held_cleanly(trial),
                latency_s=max(latency, 0.0),
                best=best,
                trial=trial,
                execution=execution,
            )
        )

    def publish(fields: dict) -> None:
        antigen_id = fields["antigen_id"]
        done.add(antigen_id)
        send(antigen_id, keys.outcome(antigen_id), schemas.make("outcome", **fields))

    svc.subscribe(keys.repertoire("*"), "repertoire", on_repertoire)
    svc.subscribe(keys.recall("*"), "recall", on_recall)

    def close() -> None:
        for hand_link in links.values():
            hand_link.close()

    return close


def main(argv: list[str] | None = None) -> int:
    return run_service(
        "trainer",
        "CODA trainer: SARSA and closed-loop grasping",
        build,
        add_args,
        argv,
        check=check,
    )


def check(args: argparse.Namespace) -> GraspConfig:
    """The flags, before the trainer starts: ValueError names a bad one."""
    check_numbers(args, positive=("bridge_timeout", "grasp_deadline"),
                  non_negative=("jitter", "seed"))
    config_from_flags(args, "reward", RewardConfig)  # a bad --reward.* stops it here too
    return grasp_config(args)
