"""Training: SARSA (Eq. 2) or Q-learning (Eq. 1) on the fitted hand model, appendix lines 25-38.

`train_grasp_policy` runs the per-finger episodes side by side as lanes of one numpy step;
`train_on_repertoire` is what the trainer service and `coda bench grasp` call: fit the hand to
the evaluator's trials, choose the antibody, train on it as the hand sensed it.
docs/sarsa.md, *Training*.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from shared.ranges import ANGLE_MAX_DEG, ANGLE_MIN_DEG, DAMAGE_FORCE_N, N_FINGERS, damaged

from .config import GraspConfig
from .goals import choose_goal, make_goal_spec, sensed_goal
from .handmodel import DEFAULT_CONTACT_DEG, HandModel, _hinge, fit_hand_model, trial_rows
from .policy import GraspPolicy, _discretise, _reached, _remember, _shield
from .td import TrainingLog, make_agent

TaskReward = Callable[[np.ndarray], np.ndarray]


def default_task_reward(postures: np.ndarray) -> np.ndarray:
    """Task reward of postures (..., 5, 2): rises with closure and force, falls sharply past damage.

    A stand-in for shared.reward (chapter section 7) so the trainer runs on its own; mean
    over fingers of 0.5 * angle/90 + 0.5 * min(force, D)/D - 5 * excess/D, so about [0, 1]
    for safe postures.
    """
    p = np.asarray(postures, dtype=np.float64)
    closure = p[..., 0] / ANGLE_MAX_DEG
    force = p[..., 1]
    per = 0.5 * closure + 0.5 * np.minimum(force, DAMAGE_FORCE_N) / DAMAGE_FORCE_N
    per = per - 5.0 * np.maximum(0.0, force - DAMAGE_FORCE_N) / DAMAGE_FORCE_N
    return per.mean(axis=-1)


def train_grasp_policy(goal: np.ndarray, model: HandModel, config: GraspConfig | None = None,
                       algorithm: str = "sarsa", seed: int | None = None,
                       task_reward: TaskReward | None = None) -> tuple[GraspPolicy, TrainingLog]:
    """Train the per-finger tables on the fitted model (appendix lines 25-38).

    `config.parallel` episodes per finger run side by side as lanes of one numpy step, each
    lane drawing a random start command (line 27) and its own jittered contact angle and
    stiffness; every lane step is one TD update (Eq. 2, or Eq. 1 for "qlearning"). Training
    stops after config.td.episodes episodes per finger. `task_reward` maps postures (..., 5, 2)
    to (...) (e.g. shared.reward with the antigen bound); per finger it is scored on the goal
    posture with that finger's row replaced by its reading.
    """
    cfg = config if config is not None else GraspConfig()
    if seed is not None:
        cfg = replace(cfg, td=replace(cfg.td, seed=int(seed)))  # the message records it
    td = cfg.td
    task = task_reward if task_reward is not None else default_task_reward
    rng = np.random.default_rng(td.seed)
    spec = make_goal_spec(goal, model, cfg)
    n_s, n_a = cfg.n_states, cfg.n_actions
    agent = make_agent(algorithm, N_FINGERS * n_s, n_a, td, rng)

    lanes = N_FINGERS * cfg.parallel
    finger = np.repeat(np.arange(N_FINGERS), cfg.parallel)
    rows = np.arange(lanes)
    fe, te = spec.flex_edges[finger], spec.force_edges[finger]
    deltas, target, contact = spec.deltas[finger], spec.target[finger], spec.contact[finger]
    damage = DAMAGE_FORCE_N[finger]
    comp = model.compliance[finger]
    task0 = float(np.asarray(task(spec.target[None]))[0])
    base_posture = np.broadcast_to(spec.target, (lanes, N_FINGERS, 2))

    c = np.empty(lanes)
    k = np.empty(lanes)
    cmd = np.empty(lanes)

    def reset(idx: np.ndarray) -> None:
        m = len(idx)
        f = finger[idx]
        c0 = model.contact_deg[f]
        cj = c0 + rng.uniform(-cfg.contact_jitter_deg, cfg.contact_jitter_deg, m)
        c[idx] = np.where(c0 >= DEFAULT_CONTACT_DEG, c0, np.clip(cj, 1.0, ANGLE_MAX_DEG - 1))
        k[idx] = model.stiffness[f] * (1 + rng.uniform(-cfg.stiffness_jitter,
                                                       cfg.stiffness_jitter, m))
        limit = np.minimum(ANGLE_MAX_DEG, c[idx] + DAMAGE_FORCE_N[f] / k[idx])
        cmd[idx] = rng.uniform(ANGLE_MIN_DEG, limit)  # line 27: a random (undamaged) state

    def sense(u: np.ndarray, idx=slice(None)) -> tuple[np.ndarray, np.ndarray]:
        flex, force = _hinge(u, c[idx], k[idx], comp[idx])
        n = flex.shape
        if model.flex_noise_deg > 0:
            flex = np.clip(flex + rng.normal(0, model.flex_noise_deg, n), 0, ANGLE_MAX_DEG)
        if model.force_noise_n > 0:
            force = np.maximum(force + rng.normal(0, model.force_noise_n, n), 0.0)
        return flex, force

    c_nom = spec.contact_deg[finger]
    touched = np.zeros(lanes, dtype=bool)
    shift = np.zeros(lanes)
    reset(rows)
    flex, force = sense(cmd)
    fpn = spec.flex_per_n[finger]
    estimate = cfg.contact_estimate.enabled
    touched, shift = _remember(touched, shift, flex, force, contact, c_nom, fpn,
                               cfg.touch_force_n, estimate)
    s = finger * n_s + _discretise(flex, force, touched, shift, fe, te)
    ep_done = np.zeros(N_FINGERS, dtype=np.int64)
    a = agent.act_batch(s, td.epsilon_at(ep_done[finger]))
    steps = np.zeros(lanes, dtype=np.int64)
    ret = np.zeros(lanes)
    out_returns, out_steps, out_goal = [], [], []
    n_damage = 0
    total = td.episodes * N_FINGERS
    t0 = time.perf_counter()
    start_updates = agent.updates
    while ep_done.sum() < total:
        delta = deltas[rows, a]
        if cfg.shield.in_training:
            delta = _shield(delta, flex, force, cmd, spec.shield_k[finger], spec.safe_n[finger],
                            cfg.touch_force_n)
        cmd = np.clip(cmd + delta, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        flex, force = sense(cmd)
        touched, shift = _remember(touched, shift, flex, force, contact, c_nom, fpn,
                                   cfg.touch_force_n, estimate)
        hurt = damaged(force, damage, per_finger=True)
        at_goal = _reached(flex, force, target, contact, cfg) & ~hurt
        posture = base_posture.copy()
        posture[rows, finger, 0] = flex
        posture[rows, finger, 1] = force
        e_a = (flex - target[:, 0]) / cfg.sigma_angle_deg
        e_f = (force - target[:, 1]) / cfg.sigma_force_n
        sim = np.exp(-0.5 * (e_a * e_a + e_f * e_f))
        r = (cfg.w_sim * (sim - 1.0) + cfg.w_task * (np.asarray(task(posture)) - task0)
             - cfg.step_cost + cfg.goal_bonus * at_goal - cfg.damage_penalty * hurt)
        s2 = finger * n_s + _discretise(flex, force, touched, shift, fe, te)
        steps += 1
        ret += r
        terminal = hurt | at_goal
        ended = terminal | (steps >= td.max_steps)
        a2 = agent.act_batch(s2, td.epsilon_at(ep_done[finger]))
        agent.mu = td.mu_at(ep_done.mean())
        agent.update_batch(s, a, r, s2, a2, terminal)
        if ended.any():
            idx = np.flatnonzero(ended)
            n_damage += int(hurt.sum())
            out_returns.append(ret[idx].copy())
            out_steps.append(steps[idx].copy())
            out_goal.append(at_goal[idx].copy())
            np.add.at(ep_done, finger[idx], 1)
            reset(idx)
            fl, fo = sense(cmd[idx], idx)
            flex[idx], force[idx] = fl, fo
            touched[idx], shift[idx] = _remember(
                np.zeros(len(idx), dtype=bool), np.zeros(len(idx)), fl, fo, contact[idx],
                c_nom[idx], fpn[idx], cfg.touch_force_n, estimate)
            s2[idx] = finger[idx] * n_s + _discretise(fl, fo, touched[idx], shift[idx],
                                                      fe[idx], te[idx])
            a2[idx] = agent.act_batch(s2[idx], td.epsilon_at(ep_done[finger[idx]]))
            steps[idx] = 0
            ret[idx] = 0.0
        s, a = s2, a2
    wall = time.perf_counter() - t0
    returns = np.concatenate(out_returns)
    ep_steps = np.concatenate(out_steps)
    goal_hit = np.concatenate(out_goal)
    q = agent.q.reshape(N_FINGERS, n_s, n_a)
    policy = GraspPolicy(q, spec, cfg, agent.name, model.to_dict())
    counters = {"goal": int(goal_hit.sum()), "damage": n_damage,
                "truncated": int(len(goal_hit) - goal_hit.sum() - n_damage)}
    extra = {
        "goal_rate": float(goal_hit.mean()),
        "mean_steps_to_goal": float(ep_steps[goal_hit].mean()) if goal_hit.any() else 0.0,
        "damage_rate": n_damage / len(goal_hit),
        "table_entries": int(q.size),
    }
    log = TrainingLog(agent.name, returns, ep_steps, agent.updates - start_updates,
                      len(goal_hit), wall, counters, extra, agent)
    return policy, log


def goal_from_repertoire(antibodies, trials: list, best_index: int, expected_reward,
                         seed: int = 0, config: GraspConfig | None = None):
    """Fit the hand to the repertoire's trials, choose the antibody (`choose_goal`) and read
    it as the hand sensed it. Returns (goal (5, 2), the antibody's index, the fitted model)."""
    cfg = config if config is not None else GraspConfig()
    model = fit_hand_model(trial_rows(trials), cfg.touch_force_n, seed=seed, config=cfg.fit)
    pick = choose_goal(antibodies, trials, best_index, expected_reward, model, cfg)
    goal = sensed_goal(antibodies[pick], trials[pick] if pick < len(trials) else None, cfg)
    return goal, pick, model


def preshape_of(antibody) -> np.ndarray | None:
    """The antibody as rule `preshape` commands it, or None when any value is not finite (a
    NaN force limit, none, would not load back from the policy message)."""
    a = np.asarray(antibody, dtype=np.float64)
    return a if a.shape == (N_FINGERS, 2) and np.all(np.isfinite(a)) else None


def train_on_repertoire(antibodies, trials: list, best_index: int, expected_reward,
                        algorithm: str = "sarsa", seed: int = 0,
                        task_reward: TaskReward | None = None,
                        config: GraspConfig | None = None):
    """Appendix lines 25-38 from a repertoire: fit the hand to its trials, choose the antibody
    (`choose_goal`) and train on it as the hand sensed it. Returns (policy, training log,
    the antibody's index, the fitted model); the trainer service and `coda bench grasp`
    both train this way."""
    cfg = config if config is not None else GraspConfig()
    goal, pick, model = goal_from_repertoire(antibodies, trials, best_index, expected_reward,
                                             seed, cfg)
    policy, log = train_grasp_policy(goal, model, cfg, algorithm, seed, task_reward=task_reward)
    policy.preshape = preshape_of(antibodies[pick])
    return policy, log, pick, model


# The hand-written table's move per force bin of a force-goal finger (free, far under ...
# goal band ... near damage) and per flex bin of an angle-goal finger (far short ... past).
# Action indices as ACTION_NAMES: 0-2 open big/mid/fine, 3-5 close fine/mid/big.
_TABLE_FORCE_MOVE = (5, 4, 4, 3, 3, 3, 2, 2, 1, 0)
_TABLE_FLEX_MOVE = (5, 5, 5, 4, 3, 3, 2, 1, 0, 0)


def hand_written_policy(goal: np.ndarray, model: HandModel, config: GraspConfig | None = None,
                        preshape: np.ndarray | None = None) -> GraspPolicy:
    """The comparison the learnt tables must beat (issue 16): the same goal, bins, moves and
    run-time rules, with each finger's table written by hand, not learnt: a force-goal finger
    closes while its force is under the goal band (big while free, mid far under, fine near)
    and opens over it; an angle-goal finger closes short of its goal flex and opens past it,
    and opens a fine step when it touches. Q is one-hot on the chosen move; `preshape`: the
    antibody, for rule `preshape` (kept as `preshape_of` keeps it)."""
    cfg = config if config is not None else GraspConfig()
    spec = make_goal_spec(goal, model, cfg)
    n_tb, n_fb = cfg.n_force_bins, cfg.n_flex_bins
    if (n_tb, n_fb) != (len(_TABLE_FORCE_MOVE), len(_TABLE_FLEX_MOVE)):
        raise ValueError(f"the hand-written table is written for {len(_TABLE_FLEX_MOVE)} flex "
                         f"and {len(_TABLE_FORCE_MOVE)} force bins, got {n_fb} and {n_tb}")
    s = np.arange(cfg.n_states)
    fb, tb = (s // 2) // n_tb, (s // 2) % n_tb
    force_move = np.asarray(_TABLE_FORCE_MOVE)[tb]
    force_move = np.where((tb == 0) & (fb >= 4), 3, force_move)  # free near or past: fine
    flex_move = np.where(tb > 0, 2, np.asarray(_TABLE_FLEX_MOVE)[fb])
    q = np.zeros((N_FINGERS, cfg.n_states, cfg.n_actions), dtype=np.float32)
    for f in range(N_FINGERS):
        q[f, s, force_move if spec.contact[f] else flex_move] = 1.0
    shape = None if preshape is None else preshape_of(preshape)
    return GraspPolicy(q, spec, cfg, "table", model.to_dict(), preshape=shape)
