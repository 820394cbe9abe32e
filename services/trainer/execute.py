"""Closed-loop execution of a grasp policy on a hand (appendix line 42).

Each step sends a servo command, waits for the state that answers it, and asks the policy for
the next command from the sensed flex and force. The hand is a small object with `command` and
`scene`: `HandLink` drives a hand over the bus (a simulator or a serial-bridged InMoov),
`SimHand` an in-process simulator (benchmarks), through the very same loop.
"""

from __future__ import annotations

import queue
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from services.trainer.grasp import GraspPolicy
from shared import codec, schemas
from shared.keys import Keys
from shared.ranges import DAMAGE_FORCE_N


class HandError(RuntimeError):
    """The hand did not answer in time."""


@dataclass
class Execution:
    steps: int = 0
    reached: bool = False
    first_cmd_t: float | None = None
    peak_force_n: np.ndarray = field(default_factory=lambda: np.zeros(5))
    crossed_damage: bool = False
    final_flex_deg: list = field(default_factory=list)
    final_fsr_n: list = field(default_factory=list)
    final_cmd: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def to_dict(self) -> dict:
        return {
            "steps": self.steps,
            "reached": self.reached,
            "peak_force_n": self.peak_force_n.tolist(),
            "crossed_damage": self.crossed_damage,
            "final_flex_deg": self.final_flex_deg,
            "final_fsr_n": self.final_fsr_n,
        }


class HandLink:
    """Commands, states and scene queries for one hand id."""

    def __init__(
        self, session: zenoh.Session, keys: Keys, hand: str, sender: str, timeout: float = 5.0
    ):
        self.session, self.keys, self.hand, self.sender = session, keys, hand, sender
        self.timeout = timeout
        self.states: queue.Queue = queue.Queue()
        self.seq = int(time.time() * 1000) % 1_000_000_000
        self._sub = session.declare_subscriber(keys.hand_state(hand), self._on_state)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            self.states.put_nowait(schemas.parse(sample.payload.to_bytes(), "hand_state"))
        except schemas.MessageError:
            pass

    def close(self) -> None:
        self._sub.undeclare()

    def scene(self, action: str, **fields) -> dict:
        request = schemas.make("scene", action=action, **fields)
        for reply in self.session.get(
            self.keys.hand_scene(self.hand), payload=codec.encode(request), timeout=self.timeout
        ):
            if reply.ok is not None:
                return schemas.parse(reply.ok.payload.to_bytes(), "scene_reply")["result"]
            raise HandError(
                f"hand {self.hand} refused {action}: "
                f"{codec.decode(reply.err.payload.to_bytes()).get('reason')}"
            )
        raise HandError(f"hand {self.hand} gave no reply to {action} within {self.timeout} s")

    def command(self, angles: np.ndarray, force_limit: np.ndarray | None = None) -> dict:
        """Send one command and return the state that answers it."""
        self.seq += 1
        msg = schemas.make(
            "hand_cmd",
            seq=self.seq,
            angles_deg=np.asarray(angles, float),
            force_limit_n=force_limit,
            sender=self.sender,
        )
        self.session.put(
            self.keys.hand_cmd(self.hand),
            codec.encode(msg),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise HandError(
                    f"hand {self.hand} sent no state for command {self.seq} within {self.timeout} s"
                )
            try:
                state = self.states.get(timeout=left)
            except queue.Empty:
                continue
            if state["cmd_seq"] == self.seq:
                return state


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


def grasp(policy: GraspPolicy, hand, obj: str, seed: int, jitter_m: float) -> tuple[dict, Execution]:
    """Place, drive to the goal closed-loop, hold with the target forces as limits, lift, open."""
    hand.scene("place", object=obj, seed=seed, jitter_m=jitter_m)
    run = execute(policy, hand)
    hand.command(run.final_cmd, np.asarray(policy.target)[:, 1])
    lifted = hand.scene("lift")
    peak = np.maximum(run.peak_force_n, lifted.get("peak_force_n", 0.0))
    trial = {
        "success": bool(lifted["success"]),
        "damage": bool(np.any(peak > DAMAGE_FORCE_N)),
        "lift_m": lifted["lift_m"],
        "slip_m": lifted["slip_m"],
        "peak_force_n": peak.tolist(),
        "flex_deg": run.final_flex_deg,
        "fsr_n": run.final_fsr_n,
        "hand": hand.hand,
        "seed": int(seed),
        "object": obj,
    }
    hand.scene("open")
    return trial, run


def execute(policy: GraspPolicy, hand: HandLink, max_steps: int | None = None) -> Execution:
    """Drive the hand from open to the policy's goal, one sensed step at a time."""
    policy.reset()
    limit = max_steps or policy.config.exec_max_steps
    run = Execution()
    cmd = np.zeros(5)
    run.first_cmd_t = time.time()
    state = hand.command(cmd)
    for _ in range(limit):
        flex, fsr = state["flex_deg"], state["fsr_n"]
        run.peak_force_n = np.maximum(run.peak_force_n, fsr)
        cmd, done = policy.act(flex, fsr, cmd)
        run.steps += 1
        if done:
            run.reached = True
            break
        state = hand.command(cmd)
    run.final_cmd = cmd
    run.crossed_damage = bool(np.any(run.peak_force_n > DAMAGE_FORCE_N))
    run.final_flex_deg = np.asarray(state["flex_deg"]).tolist()
    run.final_fsr_n = np.asarray(state["fsr_n"]).tolist()
    return run
