"""Closed-loop execution of a grasp policy on a hand (appendix line 42): the one controller.

Each step sends a servo command, waits for the state that answers it, and asks the policy for
the next command from the sensed flex and force. The hand is anything with the `Hand`
protocol's `command`: `HandLink` drives a hand over the bus (a simulator or a serial-bridged
InMoov), `SimHand` an in-process simulator (benchmarks), `HandModel` the fitted hinge model
(tests, `coda bench sarsa`), all through this very loop, squeeze included; `grasp` also needs
`scene` (place, lift, open: `TrialHand`). This module has no bus import;
`services.trainer.handlink` is the bus side.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from services.trainer.grip import GripTable
from services.trainer.policy import GraspPolicy
from shared.ranges import ANGLE_MAX_DEG, ANGLE_MIN_DEG, damaged

# What a lift's result may add, passed on when present: the object physics issue's fields, and
# a real hand's `judged_by` (a hand bridge judges a hold by contact: no arm lifts it).
LIFT_FIELDS = ("held", "broken", "object_force_n", "judged_by", "failure")


@runtime_checkable
class Hand(Protocol):
    """A hand the controller can drive: send one servo command (degrees, (5,)), with optional
    per-finger force limits (newtons, (5,); NaN or None: none), and return the state that
    answers it, a mapping with "flex_deg" and "fsr_n" ((5,) each)."""

    def command(
        self, angles: np.ndarray, force_limit: np.ndarray | None = None
    ) -> Mapping[str, Any]: ...


@runtime_checkable
class TrialHand(Hand, Protocol):
    """A hand a whole grasp trial runs on: `Hand`, plus scene actions ("place" with object,
    seed and jitter_m; "lift" -> success, lift_m, slip_m, peak_force_n, ...; "open") and the
    hand's id."""

    hand: str

    def scene(self, action: str, **fields: Any) -> dict: ...


@dataclass
class Execution:
    steps: int = 0
    reached: bool = False
    squeeze_steps: int = 0
    first_cmd_t: float | None = None
    peak_force_n: np.ndarray = field(default_factory=lambda: np.zeros(5))
    crossed_damage: bool = False
    final_flex_deg: list = field(default_factory=list)
    final_fsr_n: list = field(default_factory=list)
    final_cmd: np.ndarray = field(default_factory=lambda: np.zeros(5))
    moves: list = field(default_factory=list)  # rule `grip`: the grip table's moves

    def to_dict(self) -> dict:
        return {
            "steps": self.steps,
            "reached": self.reached,
            "squeeze_steps": self.squeeze_steps,
            "peak_force_n": self.peak_force_n.tolist(),
            "crossed_damage": self.crossed_damage,
            "final_flex_deg": self.final_flex_deg,
            "final_fsr_n": self.final_fsr_n,
            "grip_moves": list(self.moves),
        }


class SimHand:
    """The HandLink interface on an in-process HandSim, for benchmarks without a bus."""

    def __init__(self, sim, settle_s: float = 0.1, hand: str = "in-process"):
        self.sim, self.settle_s, self.hand = sim, settle_s, hand

    def scene(self, action: str, **fields) -> dict:
        if action == "place":
            return {
                "jitter": list(
                    self.sim.place(
                        fields["object"],
                        seed=fields.get("seed", 0),
                        jitter_m=fields.get("jitter_m", 0.0),
                    )
                )
            }
        if action == "lift":
            result = dict(self.sim.lift_test())
            result["peak_force_n"] = np.asarray(self.sim.peak_force_n, float).tolist()
            return result
        self.sim.command(np.zeros(5))
        self.sim.step(self.sim.params.steps(0.3))
        return {}

    def command(self, angles: np.ndarray, force_limit: np.ndarray | None = None) -> dict:
        self.sim.command(np.asarray(angles, float), force_limit)
        self.sim.step(self.sim.params.steps(self.settle_s))
        r = self.sim.read()
        return {"flex_deg": np.asarray(r.flex_deg, float), "fsr_n": np.asarray(r.fsr_n, float)}


def grasp(
    policy: GraspPolicy | GripTable, hand: TrialHand, obj: str, seed: int, jitter_m: float
) -> tuple[dict, Execution]:
    """Place, drive to the goal closed-loop, squeeze, hold with the target forces as limits,
    lift, open. `hand` is a TrialHand; damage is shared.ranges.damaged over the run's and the
    lift's peak forces. A GripTable alone is grasped as rule `grip` grasps (the closure, then
    its moves): it needs no per-finger table, so the trainer grasps while those still train."""
    hand.scene("place", object=obj, seed=seed, jitter_m=jitter_m)
    if isinstance(policy, GripTable):
        run = grip_execution(policy, hand)
    elif policy.grip is not None and policy.config.grip.enabled:
        run = grip_execution(policy.grip, hand)
    else:
        run = execute(policy, hand)
        squeeze(policy, hand, run)
        hand.command(run.final_cmd, policy.hold_limits)
    lifted = hand.scene("lift")
    peak = np.maximum(run.peak_force_n, lifted.get("peak_force_n", 0.0))
    trial = {
        "success": bool(lifted["success"]),
        "damage": damaged(peak),
        "lift_m": lifted["lift_m"],
        "slip_m": lifted["slip_m"],
        "peak_force_n": peak.tolist(),
        "flex_deg": run.final_flex_deg,
        "fsr_n": run.final_fsr_n,
        "hand": hand.hand,
        "seed": int(seed),
        "object": obj,
    }
    trial.update({k: lifted[k] for k in LIFT_FIELDS if k in lifted})
    if trial["damage"] and trial.get("failure") not in (None, "broken"):
        trial["failure"] = "hand damage"  # in the closure, before the lift: FAILURES' order
    hand.scene("open")
    return trial, run


def grip_execution(table, hand) -> Execution:
    """Rule `grip`: the closure to the antibody, then the grip table's greedy moves (each a
    step), the hand left holding the last command (services/trainer/grip.py)."""
    run = Execution()
    run.first_cmd_t = time.time()
    grip, path = table.run(hand, table.greedy)
    run.steps, run.reached = len(path), True
    run.peak_force_n = grip.peak_force_n
    run.moves = grip.moves
    hand.command(grip.angles, grip.limits)
    state = {"flex_deg": grip.flex_deg, "fsr_n": grip.fsr_n}
    return _ended(run, grip.angles, state)


def squeeze(policy: GraspPolicy, hand, run: Execution) -> Execution:
    """Close the fingers that `execute` left light (`GraspPolicy.squeeze`, rule `squeeze`),
    under the hold's force limits; `run` is updated in place."""
    cmd = run.final_cmd
    state = {"flex_deg": run.final_flex_deg, "fsr_n": run.final_fsr_n}
    for _ in range(policy.config.squeeze.steps):
        cmd, done = policy.squeeze(state["flex_deg"], state["fsr_n"], cmd)
        if done:
            break
        state = hand.command(cmd, policy.hold_limits)
        run.squeeze_steps += 1
        run.peak_force_n = np.maximum(run.peak_force_n, state["fsr_n"])
    return _ended(run, cmd, state)


def execute(
    policy: GraspPolicy,
    hand: Hand,
    max_steps: int | None = None,
    start_cmd: np.ndarray | None = None,
) -> Execution:
    """Drive the hand from `start_cmd` (open by default, or the antibody's preshape under rule
    `preshape`; clipped to the servo range) to the policy's goal, one sensed step at a time,
    for at most max_steps policy steps (default config.exec_max_steps). `steps` counts the
    policy's steps, the last one included (a run that starts at its goal takes 1); the peak
    force covers every state read."""
    policy.reset()
    limit = max_steps or policy.config.exec_max_steps
    run = Execution()
    run.first_cmd_t = time.time()
    if start_cmd is None and policy.config.preshape.enabled and policy.preshape is not None:
        # rule `preshape`: the antibody in one force-limited closure, then on from the flex
        # the hand senses (its servos stand there)
        shape = policy.preshape
        state = hand.command(np.clip(shape[:, 0], ANGLE_MIN_DEG, ANGLE_MAX_DEG), shape[:, 1])
        cmd = np.clip(np.asarray(state["flex_deg"], float), ANGLE_MIN_DEG, ANGLE_MAX_DEG)
    else:
        cmd = np.zeros(5) if start_cmd is None else np.asarray(start_cmd, float)
        cmd = np.clip(cmd, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        state = hand.command(cmd)
    run.peak_force_n = np.maximum(run.peak_force_n, state["fsr_n"])
    for _ in range(limit):
        cmd, done = policy.act(state["flex_deg"], state["fsr_n"], cmd)
        run.steps += 1
        if done:
            run.reached = True
            break
        state = hand.command(cmd)
        run.peak_force_n = np.maximum(run.peak_force_n, state["fsr_n"])
    return _ended(run, cmd, state)


def _ended(run: Execution, cmd: np.ndarray, state: dict) -> Execution:
    """Record where a run of commands left the hand."""
    run.final_cmd = cmd
    run.crossed_damage = damaged(run.peak_force_n)
    run.final_flex_deg = np.asarray(state["flex_deg"]).tolist()
    run.final_fsr_n = np.asarray(state["fsr_n"]).tolist()
    return run
