"""The goal the policy drives to: which antibody, as the hand sensed it, reconciled with the model.

`choose_goal` picks the antibody to train on (rule `wrap`), `sensed_goal` turns it into the
state the hand reached with it (rule `sensed_goal`), and `make_goal_spec` reconciles that with
the fitted hand (force or angle goal per finger, rules `goal_caps` and `balance`) and builds the
per-finger bins and moves around it. docs/sarsa.md, *The grasp MDP*.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.ranges import (
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    DAMAGE_FORCE_N,
    LOWER,
    N_FINGERS,
    UPPER,
    held_cleanly,
)

from .config import GraspConfig
from .handmodel import HandModel, _as5

@dataclass(frozen=True)
class GoalSpec:
    """The goal as the hand can sense it, plus the per-finger bins and moves built around it."""

    goal: np.ndarray  # (5, 2) the antibody as given
    target: np.ndarray  # (5, 2) reachable flex/force targets under the model
    contact: np.ndarray  # (5,) bool: force goal (True) or angle goal (False)
    flex_edges: np.ndarray  # (5, n_flex_bins - 1) absolute degrees
    force_edges: np.ndarray  # (5, n_force_bins - 1) absolute newtons
    deltas: np.ndarray  # (5, n_actions) servo moves in degrees
    shield_k: np.ndarray  # (5,) N/deg assumed by the shield
    safe_n: np.ndarray  # (5,) force the shield keeps below
    contact_deg: np.ndarray  # (5,) the model's contact angles the flex bins assume
    flex_per_n: np.ndarray  # (5,) model flex creep past contact per newton (compliance / k)


def sensed_goal(goal: np.ndarray, trial: dict[str, Any] | None,
                cfg: GraspConfig | None = None) -> np.ndarray:
    """The antibody as the hand sensed it on the trials it passed: median flex and force.

    An antibody is a servo command with force limits; what made it a good grasp is the state
    the hand reached with it (the servo overshoots a force limit, the object settles the
    flex), so that is what the policy should drive the hand to. The readings are the trial's
    own if it passed and its passed confirmations (`confirm_readings`); with none, or with
    the rule `sensed_goal` off in `cfg`, the goal is the antibody as given.
    """
    g = np.asarray(goal, dtype=np.float64)
    if cfg is not None and not cfg.sensed_goal.enabled:
        return g.copy()
    readings = []
    if held_cleanly(trial) and "flex_deg" in trial:
        readings.append((trial["flex_deg"], trial["fsr_n"]))
    for r in (trial or {}).get("confirm_readings") or []:
        readings.append((r["flex_deg"], r["fsr_n"]))
    rows = []
    for flex, fsr in readings:
        row = np.column_stack([_as5(flex), _as5(fsr)])
        if np.all(np.isfinite(row)):
            rows.append(row)
    if not rows:
        return g.copy()
    return np.clip(np.median(rows, axis=0), LOWER, UPPER)


def wrapped_fingers(sensed: np.ndarray, model: HandModel, cfg: GraspConfig) -> np.ndarray:
    """(5,) bool: force-goal fingers whose sensed flex lies more than wrap.gap_deg beyond where
    the fitted hinge says a finger pressing with that force settles.

    Such a grasp wrapped the fingers round an object pulled deeper into the hand (a 3 cm ball
    touched at 27 deg of flex, held at 58 deg). The policy, trained on the hinge, presses
    where the fingertips first touch and never pulls the object in.
    """
    spec = make_goal_spec(sensed, model, cfg)
    return spec.contact & (np.asarray(sensed)[:, 0] - spec.target[:, 0] > cfg.wrap.gap_deg)


def choose_goal(antibodies, trials: list, best_index: int, expected_reward, model: HandModel,
                cfg: GraspConfig) -> int:
    """The antibody to train on (rule `wrap`): the repertoire's best, unless more than
    wrap.allowed_fingers of its fingers are wrapped (`wrapped_fingers`); then the passed
    antibody of highest expected reward that is not, if any. With the rule off, the best.

    One wrapped finger is left alone by default: on a thin cylinder a single finger's fit can
    be that far off and the grasp still holds. With rule `grip` on, only if wrap.with_grip.
    """
    if not cfg.wrap.enabled or (cfg.grip.enabled and not cfg.wrap.with_grip):
        return best_index

    def sensed(i: int) -> np.ndarray:
        return sensed_goal(np.asarray(antibodies[i], dtype=np.float64),
                           trials[i] if i < len(trials) else None, cfg)

    def wrapped(i: int) -> bool:
        return int(wrapped_fingers(sensed(i), model, cfg).sum()) > cfg.wrap.allowed_fingers

    if best_index < 0 or not wrapped(best_index):
        return best_index
    passed = [i for i, t in enumerate(trials[: len(antibodies)]) if held_cleanly(t)]
    reward_of = np.asarray(expected_reward, dtype=np.float64)
    for i in sorted(passed, key=lambda i: -reward_of[i]):
        if i != best_index and not wrapped(i):
            return i
    return best_index



def make_goal_spec(goal: np.ndarray, model: HandModel, cfg: GraspConfig) -> GoalSpec:
    """Reconcile the antibody with the model and build bins and moves around it.

    A finger whose goal force is at least touch_force_n and whose model contact angle can be
    reached becomes a force goal: target force = goal force (rule `goal_caps`: capped at
    safe_n - damage_margin_n so the band stays clear of damage, and at what the servo range
    can produce; rule `balance`: the thumb at its share of the fingers' forces), target flex =
    where the model says it settles. Otherwise it is an angle goal kept free_margin_deg short
    of the model's contact angle.
    """
    g = np.asarray(goal, dtype=np.float64)
    if g.shape != (N_FINGERS, 2) or not np.all(np.isfinite(g)):
        raise ValueError(f"goal must be a finite (5, 2) posture, got shape {g.shape}")
    c, k, comp = model.contact_deg, model.stiffness, model.compliance
    safe = cfg.safe_fraction * DAMAGE_FORCE_N
    caps = cfg.goal_caps
    if caps.enabled:
        f_goal = np.clip(g[:, 1], 0.0, np.maximum(safe - caps.damage_margin_n,
                                                  cfg.touch_force_n))
        # What the servo range can produce on most of the hands trained on (the model softened
        # and its contact delayed by part of the training jitter); a softer hand may stop short.
        k_q = k * (1.0 - caps.reach_jitter_fraction * cfg.stiffness_jitter)
        c_q = c + caps.reach_jitter_fraction * cfg.contact_jitter_deg
        f_goal = np.minimum(f_goal, k_q * np.maximum(0.0, ANGLE_MAX_DEG - c_q) - cfg.tol_force_n)
    else:
        f_goal = np.maximum(g[:, 1], 0.0)
    contact = (f_goal >= cfg.touch_force_n) & (c < ANGLE_MAX_DEG)
    # The thumb presses against the four fingers: it cannot build more force than they push
    # back, so a thumb goal above their share is never met (it rolls or slides the object).
    opposing = float(np.sum(np.where(contact[1:], f_goal[1:], 0.0)))
    if cfg.balance.enabled and contact[0] and opposing > 0:
        f_goal[0] = max(min(f_goal[0], cfg.balance.fraction * opposing), cfg.touch_force_n)
    flex_contact = c + comp * f_goal / k
    flex_free = np.clip(np.minimum(g[:, 0], c - cfg.free_margin_deg), ANGLE_MIN_DEG,
                        ANGLE_MAX_DEG)
    target = np.stack([np.where(contact, flex_contact, flex_free),
                       np.where(contact, f_goal, 0.0)], axis=1)
    flex_edges = target[:, :1] + np.asarray(cfg.flex_edges_deg)[None, :]
    t = cfg.touch_force_n
    near = safe[:, None]
    rel = np.asarray(cfg.force_edges_n)
    touch = np.full((N_FINGERS, 1), t)
    force_contact = np.concatenate([touch, target[:, 1:2] + rel[None, :], near], axis=1)
    free_steps = np.asarray(cfg.free_force_edges_n, dtype=np.float64)[: len(rel)]
    free_rel = np.concatenate([np.full(len(rel) - len(free_steps), t), free_steps])
    force_free = np.concatenate([touch, np.broadcast_to(free_rel, (N_FINGERS, len(rel))), near],
                                axis=1)
    force_edges = np.where(contact[:, None], force_contact, force_free)
    force_edges = np.maximum.accumulate(np.clip(force_edges, t, near), axis=1)
    lo, hi = cfg.fine_step_bounds_deg
    fine = np.where(contact, np.clip(cfg.fine_force_n / k, lo, hi), hi)
    big = np.full(N_FINGERS, cfg.big_step_deg)
    mid_n = np.minimum(cfg.mid_force_n, cfg.mid_force_fraction * target[:, 1])
    mid = np.clip(mid_n / k, fine, big)
    deltas = np.stack([-big, -mid, -fine, fine, mid, big], axis=1)
    shield_k = k * (1.0 + cfg.shield.stiffness_margin)
    return GoalSpec(g.copy(), target, contact, flex_edges, force_edges, deltas, shield_k, safe,
                    c.copy(), comp / k)
