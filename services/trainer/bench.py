"""Benchmark of the SARSA stage: speed, learning and closed-loop figures; `coda bench sarsa`.

Three parts, all seeded:
* cliff: Sutton & Barto's cliff walk (the chapter's SARSA-vs-Q-learning argument, section 3):
  greedy path length, whether it walks the cliff edge, online return, TD updates/s.
* models: hand models fitted (`fit_hand_model`) from synthetic grasp trials of two hinge
  hands (stiff, and soft like services/hand's simulator); per model and algorithm the
  training time per antigen, TD updates/s, damage crossings during learning (shielded
  training, the default, and unshielded, where Eq. 1 and Eq. 2 differ), steps to goal, and
  closed-loop reach rate on hands that differ from the fit (contact +-5 deg, stiffness +-30 %).
* sim (optional, pybullet): models fitted from real grasp trials on the project's simulated
  hand around a demonstration, then the policy run closed-loop on that hand from random
  start commands (the acceptance protocol) and, from the open hand, grasped and lifted.
Pure logic, no bus. Wall times are time.perf_counter.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from services.trainer.config import GraspConfig
from services.trainer.execute import execute
from services.trainer.handmodel import HandModel, fit_hand_model
from services.trainer.td import ALGORITHMS, TDConfig, greedy_path, train
from services.trainer.training import train_grasp_policy
from shared.ranges import DAMAGE_FORCE_N, damaged, held_cleanly
from shared.schemas import PLACEMENT_JITTER_M
# Synthetic hands (contact deg, stiffness N/deg, compliance) and a goal for each.
HANDS = {
    "stiff": (HandModel([35, 45, 48, 47, 44], [0.3, 0.25, 0.22, 0.25, 0.2], 0.05),
              np.array([[40, 3.0], [55, 2.0], [58, 2.5], [50, 1.5], [30, 0.0]])),
    "soft": (HandModel([25, 28, 28, 28, 26], [0.17, 0.045, 0.04, 0.045, 0.05], 0.3),
             np.array([[60, 4.0], [55, 1.2], [55, 1.2], [55, 1.2], [55, 1.0]])),
}
SIM_OBJECTS = ("cube:0.05", "cylinder:0.025x0.06", "sphere:0.027", "hexprism:0.028x0.05")
SIM_DEMO = np.array([[60, 4.0], [55, 1.2], [55, 1.2], [55, 1.2], [55, 1.0]])


def bench_cliff(seeds=(0, 1, 2), episodes: int = 500) -> list[dict[str, Any]]:
    """SARSA and Q-learning on CliffWalking, epsilon 0.1 fixed, mu 0.5, gamma 1."""
    import gymnasium as gym

    name = "CliffWalking-v1" if "CliffWalking-v1" in gym.registry else "CliffWalking-v0"
    edge = {2 * 12 + c for c in range(1, 11)}
    rows = []
    for algorithm in ALGORITHMS:
        for seed in seeds:
            env = gym.make(name)
            cfg = TDConfig(mu=0.5, gamma=1.0, epsilon=0.1, episodes=episodes, max_steps=2000,
                           seed=seed)
            log = train(env, cfg, algorithm)
            path = greedy_path(env, log.agent, max_steps=200)
            rows.append({
                "algorithm": algorithm, "seed": seed, "path_steps": path.length,
                "path_reaches_goal": path.terminated,
                "path_on_cliff_edge": bool(edge & set(path.states)),
                "mean_return_last100": float(log.returns[-100:].mean()),
                "td_updates": log.td_updates, "updates_per_s": log.updates_per_s,
            })
    return rows


def _synthetic_trials(truth: HandModel, goal: np.ndarray, n: int, rng) -> list[dict]:
    """Evaluator-like trials: the goal's angles scattered by 8 deg, no force limits."""
    out = []
    for _ in range(n):
        cmd = np.clip(goal[:, 0] + rng.normal(0, 8, 5), 0, 90)
        flex, force = truth.step(cmd)
        out.append({"posture": np.stack([cmd, np.full(5, np.nan)], 1), "flex_deg": flex,
                    "fsr_n": force})
    return out


def _closed_loop_on_models(policy, model: HandModel, runs: int, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    reached, steps, damage, peak = [], [], 0, 0.0
    t0 = time.perf_counter()
    n_steps = 0
    for _ in range(runs):
        hand = model.perturbed(rng, contact_jitter_deg=5.0, stiffness_jitter=0.3)
        limit = np.minimum(90.0, hand.contact_deg + 0.8 * DAMAGE_FORCE_N / hand.stiffness)
        out = execute(policy, hand, start_cmd=rng.uniform(0.0, limit))
        reached.append(out.reached)
        n_steps += out.steps
        if out.reached:
            steps.append(out.steps - 1)  # moves to the goal: the last step finds it reached
        damage += int(damaged(out.peak_force_n))
        peak = max(peak, float(np.max(out.peak_force_n / DAMAGE_FORCE_N)))
    wall = time.perf_counter() - t0
    return {"runs": runs, "reach_rate": float(np.mean(reached)),
            "mean_steps_to_goal": float(np.mean(steps)) if steps else None,
            "damage_runs": damage, "peak_force_of_damage": peak,
            "act_per_s": n_steps / wall if wall > 0 else None}


def _train_row(name: str, model: HandModel, goal: np.ndarray, algorithm: str, seed: int,
               runs: int) -> dict[str, Any]:
    policy, log = train_grasp_policy(goal, model, algorithm=algorithm, seed=seed)
    unshielded = replace(GraspConfig(), shield=replace(GraspConfig().shield, in_training=False))
    _, raw = train_grasp_policy(goal, model, unshielded,
                                algorithm=algorithm, seed=seed)
    return {
        "model": name, "algorithm": algorithm,
        "contact_deg": model.contact_deg.round(2).tolist(),
        "stiffness_n_per_deg": model.stiffness.round(4).tolist(),
        "train_s": log.wall_time_s, "td_updates": log.td_updates,
        "updates_per_s": log.updates_per_s, "episodes": log.episodes,
        "table_entries": log.extra["table_entries"],
        "train_steps_to_goal": log.extra["mean_steps_to_goal"],
        "damage_crossings_learning": log.counters["damage"],
        "damage_crossings_learning_unshielded": raw.counters["damage"],
        "damage_rate_learning_unshielded": raw.extra["damage_rate"],
        "closed_loop": _closed_loop_on_models(policy, model, runs, seed + 1000),
    }, policy


def bench_models(seed: int = 0, runs: int = 200, trials: int = 16) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    rows = []
    for name, (truth, goal) in HANDS.items():
        truth = HandModel(truth.contact_deg, truth.stiffness, truth.compliance, 0.5, 0.05,
                          seed=seed)
        fitted = fit_hand_model(_synthetic_trials(truth, goal, trials, rng), seed=seed)
        for algorithm in ALGORITHMS:
            row, _ = _train_row(f"{name} (fitted, {trials} trials)", fitted, goal, algorithm,
                                seed, runs)
            row["fit_error_contact_deg"] = float(np.max(np.abs(
                fitted.contact_deg - truth.contact_deg)[fitted.contact_deg < 90]))
            rows.append(row)
    return rows


def bench_sim(seed: int = 0, trials: int = 16, runs: int = 50, lifts: int = 6,
              settle_s: float = 0.1, objects=SIM_OBJECTS) -> list[dict[str, Any]]:
    """Fit from pybullet grasp trials around SIM_DEMO, then run the policy on that hand.

    Per object and algorithm: `runs` closed-loop executions (`execute` on a `SimHand`) from
    seeded random start commands (0-25 deg, short of contact) on placements jittered by 5 mm,
    the trainer issue's acceptance protocol; and `lifts` full grasps from the open hand
    (`grasp`: execute, hold at the target forces, lift and shake).
    """
    from services.hand.sim import HandSim
    from services.trainer.execute import SimHand, grasp
    from shared.reward import RewardConfig, reward

    rng = np.random.default_rng(seed)
    rows = []
    with HandSim() as sim:
        hand = SimHand(sim, settle_s=settle_s)
        for obj in objects:
            t0 = time.perf_counter()
            results = []
            for j in range(trials):
                posture = SIM_DEMO + np.c_[rng.normal(0, 8, 5), rng.normal(0, 0.5, 5)]
                posture = np.clip(posture, [0, 0], [90, 20])
                results.append(sim.trial(obj, posture, seed=seed + j, jitter_m=PLACEMENT_JITTER_M))
            trial_s = time.perf_counter() - t0
            dicts = [{"posture": r.posture, "flex_deg": r.flex_deg, "fsr_n": r.fsr_n}
                     for r in results]
            model = fit_hand_model(dicts, seed=seed)
            ok = [r for r in results if held_cleanly(r.to_dict())]
            pool = ok or results
            scores = reward(np.array([r.posture for r in pool]), SIM_DEMO, RewardConfig())
            goal = pool[int(np.argmax(scores))].posture
            for algorithm in ALGORITHMS:
                row, policy = _train_row(f"sim {obj}", model, goal, algorithm, seed, 200)
                starts = np.random.default_rng(seed + 11)
                execs = []
                for r in range(runs):
                    sim.place(obj, seed=seed + 100 + r, jitter_m=PLACEMENT_JITTER_M)
                    execs.append(execute(policy, hand, start_cmd=starts.uniform(0, 25, 5)))
                grasps = [grasp(policy, hand, obj, seed + 500 + r, PLACEMENT_JITTER_M)
                          for r in range(lifts)]
                steps = [e.steps for e in execs if e.reached]
                row.update({
                    "object": obj, "trials": trials, "trial_s": trial_s,
                    "trial_success_rate": float(np.mean([r.success for r in results])),
                    "goal": goal.round(2).tolist(), "target": policy.target.round(2).tolist(),
                    "sim_runs": runs,
                    "sim_reach_rate": float(np.mean([e.reached for e in execs])),
                    "sim_median_steps": float(np.median(steps)) if steps else None,
                    "sim_damage_runs": int(sum(e.crossed_damage for e in execs)),
                    "sim_peak_force_n": float(max(e.peak_force_n.max() for e in execs)),
                    "sim_lifts": lifts,
                    "sim_lift_rate": float(np.mean([t["success"] for t, _ in grasps])),
                    "sim_lift_reach_rate": float(np.mean([e.reached for _, e in grasps])),
                    "sim_lift_damage": int(sum(t["damage"] for t, _ in grasps)),
                })
                rows.append(row)
    return rows


def bench_sarsa(seed: int = 0, sim: bool = True) -> dict[str, Any]:
    """All three parts; JSON-ready. `sim=False` skips the pybullet part (a few seconds)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {"seed": seed, "config": GraspConfig().to_dict()}
    from coda.progress import step

    step("SARSA on the cliff-walking check", total=3 if sim else 2)
    out["cliff"] = bench_cliff()
    step("training and closed loop on fitted hand models")
    out["models"] = bench_models(seed)
    if sim:
        step(f"closed loop on the pybullet hand ({', '.join(SIM_OBJECTS)})")
        try:
            out["sim"] = bench_sim(seed)
        except ImportError as exc:  # pybullet missing: the other parts still stand
            out["sim"] = {"skipped": str(exc)}
    rows = out["models"] + (out.get("sim") if isinstance(out.get("sim"), list) else [])
    out["summary"] = {
        alg: {
            "train_s_mean": float(np.mean([r["train_s"] for r in rows
                                           if r["algorithm"] == alg])),
            "updates_per_s_mean": float(np.mean([r["updates_per_s"] for r in rows
                                                 if r["algorithm"] == alg])),
            "reach_rate_min": float(min(r["closed_loop"]["reach_rate"] for r in rows
                                        if r["algorithm"] == alg)),
            "damage_crossings_learning_unshielded": int(sum(
                r["damage_crossings_learning_unshielded"] for r in rows
                if r["algorithm"] == alg)),
        }
        for alg in ALGORITHMS
    }
    out["wall_s"] = time.perf_counter() - t0
    out["markdown"] = bench_markdown(out)
    return out


def bench_markdown(result: dict[str, Any]) -> str:
    """The figures as Markdown tables."""
    lines = ["| cliff | seed | greedy steps | on cliff edge | return (last 100) | updates/s |",
             "|---|---|---|---|---|---|"]
    for r in result["cliff"]:
        lines.append(f"| {r['algorithm']} | {r['seed']} | {r['path_steps']} | "
                     f"{'yes' if r['path_on_cliff_edge'] else 'no'} | "
                     f"{r['mean_return_last100']:.1f} | {r['updates_per_s']:,.0f} |")
    lines += ["", ("| model | algorithm | train s | TD updates | updates/s | damage in learning "
                   "(unshielded) | closed-loop reach | steps | damage runs |"),
              "|---|---|---|---|---|---|---|---|---|"]
    rows = result["models"] + (result["sim"] if isinstance(result.get("sim"), list) else [])
    for r in rows:
        cl = r["closed_loop"]
        steps = f"{cl['mean_steps_to_goal']:.1f}" if cl["mean_steps_to_goal"] else "-"
        damage = (f"{r['damage_crossings_learning']} "
                  f"({r['damage_crossings_learning_unshielded']})")
        lines.append(f"| {r['model']} | {r['algorithm']} | {r['train_s']:.2f} | "
                     f"{r['td_updates']:,} | {r['updates_per_s']:,.0f} | {damage} | "
                     f"{cl['reach_rate']:.1%} | {steps} | {cl['damage_runs']} |")
    sim_rows = result["sim"] if isinstance(result.get("sim"), list) else []
    if sim_rows:
        lines += ["", ("| pybullet hand | algorithm | trial success | runs | reach | median "
                       "steps | peak N | damage runs | lifted (from open) |"),
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in sim_rows:
            steps = f"{r['sim_median_steps']:.0f}" if r["sim_median_steps"] else "-"
            lines.append(f"| {r['object']} | {r['algorithm']} | {r['trial_success_rate']:.0%} | "
                         f"{r['sim_runs']} | {r['sim_reach_rate']:.1%} | {steps} | "
                         f"{r['sim_peak_force_n']:.2f} | {r['sim_damage_runs']} | "
                         f"{r['sim_lift_rate']:.0%} of {r['sim_lifts']} |")
    return "\n".join(lines)
