"""Policy mechanics: per-finger state, the shield, the rules that act at run time, GraspPolicy.

* Factorised table. Each finger has its own table; its state is (flex bin, force bin,
  touched-since-reset), flex binned around the finger's goal flex read relative to where the
  sensors place the object (rule `contact_estimate`: a contact estimate that follows the
  touching finger and is pushed ahead by a free one, so the state is one the model can produce
  even when the real contact angle is not the fitted one), force binned around its goal force,
  and its actions are six servo moves (open/close by a big, a mid and a fine step). Default
  bins: 10 flex x 10 force x 2 = 200 states x 6 actions per finger, Q of shape (5, 200, 6) =
  6000 values; a joint table would need 200**5 states.
* A shield (rule `shield`) caps every closing move so that, under the fitted model with the
  stiffness inflated by a margin, one step cannot push the fingertip force past
  `safe_fraction` of the damage threshold (shared.ranges.DAMAGE_FORCE_N).
* `GraspPolicy.act` is one closed-loop step (rules `cycle_damping`, `push_floor`);
  `GraspPolicy.squeeze` one step of the squeeze before the hold (rule `squeeze`). The loop
  itself is services/trainer/execute.py:execute, the same for the live and the model hand.
docs/sarsa.md, *Closed-loop execution*.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shared.ranges import ANGLE_MAX_DEG, ANGLE_MIN_DEG, N_FINGERS

from .config import N_ACTIONS, GraspConfig
from .goals import GoalSpec
from .grip import GripTable
from .handmodel import _as5

SCHEMA = "coda.grasp_policy"
VERSION = 1

ACTION_NAMES = ("open_big", "open_mid", "open_fine", "close_fine", "close_mid", "close_big")
assert len(ACTION_NAMES) == N_ACTIONS
_N_DIR = 3  # moves per direction
_LEVEL = np.array([2, 1, 0, 0, 1, 2])  # size of each move: fine 0, mid 1, big 2
_MAX_LEVEL = 2


def _remember(touched, shift, flex, force, contact, contact_deg, flex_per_n, touch_n,
              estimate: bool = True):
    """Update the per-finger memory: touched since reset, and where the object is believed to be.

    A force goal's flex bins are read relative to a contact estimate (shift = estimated
    contact angle - model contact angle) that starts at the model's contact angle and is then
    kept from the sensors, not from the fit. While the finger touches, the estimate is the
    flex less the model's creep for the force read (the object can move as the other fingers
    push, so it is re-read at every touching step); while it is free, the object lies beyond
    the flex the finger has reached, so the estimate is never below that flex. The state is
    therefore always one the hinge model can produce (free below contact, or touching at
    contact plus creep), whatever the real contact angle is: a finger that has not touched
    at the fitted angle reads "just short of contact" and keeps closing, one that backed off
    knows how far the object is. With `estimate` off (rule `contact_estimate`) the shift
    stays where it is (0 from reset): flex is read against the fitted contact angle.
    """
    touching = force >= touch_n
    if not estimate:
        return touched | touching, shift
    seen = np.where(touching, flex - flex_per_n * force, np.maximum(contact_deg + shift, flex))
    shift = np.where(contact, seen - contact_deg, shift)
    return touched | touching, shift


def _discretise(flex, force, touched, shift, flex_edges, force_edges) -> np.ndarray:
    """Per-row state index (flex_bin * n_force_bins + force_bin) * 2 + touched (edges per row)."""
    fb = ((flex - shift)[:, None] > flex_edges).sum(1)
    tb = (force[:, None] >= force_edges).sum(1)
    return (fb * (force_edges.shape[1] + 1) + tb) * 2 + np.asarray(touched, dtype=np.int64)


def _reached(flex, force, target, contact, cfg: GraspConfig) -> np.ndarray:
    touching = force >= cfg.touch_force_n
    at_force = touching & (np.abs(force - target[:, 1]) <= cfg.tol_force_n)
    at_angle = ~touching & (np.abs(flex - target[:, 0]) <= cfg.tol_angle_deg)
    return np.where(contact, at_force, at_angle)


def _shield(delta, flex, force, cmd, shield_k, safe_n, touch_n) -> np.ndarray:
    """Cap closing moves so the worst-case force after the step stays below safe_n.

    In contact the force grows by at most shield_k * delta; free, the finger could touch at
    its present flex, so the force after is at most shield_k * (cmd + delta - flex). Above
    safe_n the cap is negative, which opens the finger.
    """
    in_contact = force >= touch_n
    cap = np.where(in_contact, (safe_n - force) / shield_k,
                   safe_n / shield_k - np.maximum(0.0, cmd - flex))
    return np.minimum(delta, cap)


def _pushed_floor(nxt, cmd, flex, force, safe_n, cfg: GraspConfig) -> np.ndarray:
    """Keep a touching finger from opening more than push_floor.margin_deg below its flex.

    Its command already below its flex means the object, pushed by the other fingers, is
    pressing the finger open: on the hinge model the force is zero there whatever the command,
    so opening further cannot lower it and only lets the object go. The model never produces
    this state, so training is unaffected; at or past the safe force the shield's opening wins.
    With the rule `push_floor` off, `nxt` as it is.
    """
    if not cfg.push_floor.enabled:
        return nxt
    pushed = (force >= cfg.touch_force_n) & (force < safe_n)
    floor = np.minimum(cmd, flex - cfg.push_floor.margin_deg)
    return np.where(pushed, np.maximum(nxt, floor), nxt)


def _posture(value, name: str) -> np.ndarray:
    """A finite (5, 2) posture (flex, force limit) as float64; ValueError names `name`."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (N_FINGERS, 2) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite with shape (5, 2)")
    return a


class GraspPolicy:
    """Trained per-finger Q tables plus the goal, bins and moves they were trained on.

    `act` is one closed-loop step: sensed flex and force in, next servo command out. A finger
    at its goal holds; the others take the greedy move of their table, capped by the shield.
    """

    def __init__(self, q: np.ndarray, spec: GoalSpec, config: GraspConfig,
                 algorithm: str = "sarsa", model: dict[str, Any] | None = None,
                 shield: bool | None = None, preshape: np.ndarray | None = None,
                 grip=None) -> None:
        q = np.asarray(q, dtype=np.float32)
        if q.shape != (N_FINGERS, config.n_states, config.n_actions):
            raise ValueError(f"Q has shape {q.shape}, expected "
                             f"{(N_FINGERS, config.n_states, config.n_actions)}")
        if not np.all(np.isfinite(q)):
            raise ValueError("Q must be finite")
        self.q = q
        self.spec = spec
        self.config = config
        self.algorithm = algorithm
        self.model = model
        self.shield = config.shield.enabled if shield is None else bool(shield)
        # the antibody as commanded (flex, force limit), for rule `preshape`; None: not known
        self.preshape = None if preshape is None else _posture(preshape, "preshape")
        # the grip table learnt on the hand (rule `grip`, services/trainer/grip.py); None: none
        self.grip = grip
        self.reset()

    def reset(self) -> None:
        """Forget the grasp so far (touches, visited states); call before each new grasp."""
        self._touched = np.zeros(N_FINGERS, dtype=bool)
        self._shift = np.zeros(N_FINGERS)
        self._visited = np.zeros((N_FINGERS, self.config.n_states), dtype=bool)
        self._last_state = np.full(N_FINGERS, -1)
        self._ceiling = np.full(N_FINGERS, _MAX_LEVEL)
        self._pressing = self.spec.contact.copy()
        self._last_force: np.ndarray | None = None
        self._last_flex = self._last_cmd = np.zeros(N_FINGERS)

    def _damp(self, states: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Cycle damping: a finger that re-enters a state it left earlier in this grasp moves
        by one size smaller from then on (big -> mid -> fine), same direction.

        The table is a memoryless policy trained on a family of hands; on one particular hand
        the move it picks can overshoot and come back (close big, open big, ...). A fine move
        cannot jump the force band (fine_force_n is below its width), so damping ends cycles.
        """
        f = np.arange(N_FINGERS)
        entered = states != self._last_state
        again = entered & self._visited[f, states]
        self._ceiling = np.where(again, np.maximum(self._ceiling - 1, 0), self._ceiling)
        self._visited[f, states] = True
        self._last_state = states
        level = np.minimum(_LEVEL[a], self._ceiling)
        return np.where(a < _N_DIR, _N_DIR - 1 - level, _N_DIR + level)

    @property
    def goal(self) -> np.ndarray:
        return self.spec.goal

    @property
    def target(self) -> np.ndarray:
        return self.spec.target

    def state(self, flex_deg: np.ndarray, fsr_n: np.ndarray) -> np.ndarray:
        """Per-finger state indices (5,) of a sensed hand given the memory so far (no update)."""
        s = self.spec
        flex, force = _as5(flex_deg), _as5(fsr_n)
        touched, shift = _remember(self._touched, self._shift, flex, force, s.contact,
                                   s.contact_deg, s.flex_per_n, self.config.touch_force_n,
                                   self.config.contact_estimate.enabled)
        return _discretise(flex, force, touched, shift, s.flex_edges, s.force_edges)

    def reached(self, flex_deg: np.ndarray, fsr_n: np.ndarray) -> np.ndarray:
        """(5,) bool: which fingers are at their goal within tolerance."""
        return _reached(_as5(flex_deg), _as5(fsr_n), self.spec.target, self.spec.contact,
                        self.config)

    def act(self, flex_deg: np.ndarray, fsr_n: np.ndarray,
            current_cmd: np.ndarray) -> tuple[np.ndarray, bool]:
        """Next servo command (5,) from the sensed state, and whether every finger is at goal.

        The state includes whether each finger has touched the object since `reset` and where,
        which the policy remembers between calls (so call `reset` before a new grasp).
        """
        flex, force, cmd = _as5(flex_deg), _as5(fsr_n), _as5(current_cmd)
        s = self.spec
        self._touched, self._shift = _remember(self._touched, self._shift, flex, force,
                                               s.contact, s.contact_deg, s.flex_per_n,
                                               self.config.touch_force_n,
                                               self.config.contact_estimate.enabled)
        states = _discretise(flex, force, self._touched, self._shift, s.flex_edges,
                             s.force_edges)
        a = np.argmax(self.q[np.arange(N_FINGERS), states], axis=1)
        if self.config.cycle_damping.enabled:
            a = self._damp(states, a)
        delta = s.deltas[np.arange(N_FINGERS), a]
        at_goal = _reached(flex, force, s.target, s.contact, self.config)
        delta = np.where(at_goal, 0.0, delta)
        if self.shield:
            delta = _shield(delta, flex, force, cmd, s.shield_k, s.safe_n,
                            self.config.touch_force_n)
        nxt = _pushed_floor(cmd + delta, cmd, flex, force, s.safe_n, self.config)
        return np.clip(nxt, ANGLE_MIN_DEG, ANGLE_MAX_DEG), bool(at_goal.all())

    def squeeze(self, flex_deg: np.ndarray, fsr_n: np.ndarray,
                current_cmd: np.ndarray) -> tuple[np.ndarray, bool]:
        """After the loop of `act`: the next command that closes contact fingers still short of the
        inner half of their force band, and whether none is (call with the target forces as the
        servo's force limits, `hold_limits`). Rule `squeeze`: off, nothing to do (done).

        `act` stops anywhere within +-tol_force_n; a finger that stopped at the low edge holds
        too lightly for some objects (a hexagonal prism slips out at 0.45 N of a 0.85 N goal).
        Fine moves under the force limit cannot overshoot far. A finger whose force drops while
        pressing has slid along the object, and one whose flex advances further than its servo
        moved has pushed the object (a small cube turns in the grasp): either is left where it
        is.
        """
        flex, force, cmd = _as5(flex_deg), _as5(fsr_n), _as5(current_cmd)
        cfg, s, rule = self.config, self.spec, self.config.squeeze
        if not rule.enabled:
            return cmd, True
        if self._last_force is not None:
            self._pressing &= ~(force < self._last_force - rule.slip_drop_n)
            # a finger on a held object flexes less than its servo moves; more, and it moved it
            gave_way = flex - self._last_flex > cmd - self._last_cmd + rule.give_way_deg
            self._pressing &= ~gave_way
        self._last_force, self._last_flex, self._last_cmd = force, flex, cmd
        short = self._pressing & (force < s.target[:, 1] - rule.below_n)
        if not short.any():
            return cmd, True
        delta = np.where(short, s.deltas[:, _N_DIR], 0.0)  # close_fine
        if self.shield:
            delta = _shield(delta, flex, force, cmd, s.shield_k, s.safe_n, cfg.touch_force_n)
        return np.clip(cmd + delta, ANGLE_MIN_DEG, ANGLE_MAX_DEG), False

    @property
    def hold_limits(self) -> np.ndarray:
        """(5,) force limits to hold the grasp with: the target forces."""
        return self.spec.target[:, 1].copy()

    def to_message(self) -> dict[str, Any]:
        """Plain values and numpy arrays (the bus codec packs the arrays as raw bytes)."""
        s = self.spec
        msg = {
            "schema": SCHEMA, "v": VERSION, "algorithm": self.algorithm,
            "q": self.q, "goal": s.goal, "target": s.target, "contact": s.contact,
            "flex_edges": s.flex_edges, "force_edges": s.force_edges, "deltas": s.deltas,
            "shield_k": s.shield_k, "safe_n": s.safe_n, "contact_deg": s.contact_deg,
            "flex_per_n": s.flex_per_n,
            "shield": self.shield,
            "action_names": list(ACTION_NAMES), "config": self.config.to_dict(),
        }
        if self.model is not None:
            msg["model"] = dict(self.model)
        if self.preshape is not None:
            msg["preshape"] = self.preshape
        if self.grip is not None:
            grip = self.grip.to_message()
            msg["grip_q"], msg["grip_antibody"] = grip["q"], grip["antibody"]
        return msg

    @classmethod
    def from_message(cls, d: dict[str, Any]) -> GraspPolicy:
        if d.get("schema") != SCHEMA or d.get("v") != VERSION:
            raise ValueError(f"not a {SCHEMA} v{VERSION} message")
        cfg = GraspConfig.from_dict(d["config"])
        arr = {k: np.asarray(d[k], dtype=np.float64) for k in
               ("goal", "target", "flex_edges", "force_edges", "deltas", "shield_k", "safe_n",
                "contact_deg", "flex_per_n")}
        shapes = {"goal": (N_FINGERS, 2), "target": (N_FINGERS, 2),
                  "flex_edges": (N_FINGERS, cfg.n_flex_bins - 1),
                  "force_edges": (N_FINGERS, cfg.n_force_bins - 1),
                  "deltas": (N_FINGERS, cfg.n_actions), "shield_k": (N_FINGERS,),
                  "safe_n": (N_FINGERS,), "contact_deg": (N_FINGERS,),
                  "flex_per_n": (N_FINGERS,)}
        for k, shape in shapes.items():
            if arr[k].shape != shape or not np.all(np.isfinite(arr[k])):
                raise ValueError(f"{k} must be finite with shape {shape}")
        contact = np.asarray(d["contact"], dtype=bool).reshape(N_FINGERS)
        spec = GoalSpec(arr["goal"], arr["target"], contact, arr["flex_edges"],
                        arr["force_edges"], arr["deltas"], arr["shield_k"], arr["safe_n"],
                        arr["contact_deg"], arr["flex_per_n"])
        model = d.get("model")
        grip = None
        if d.get("grip_q") is not None:
            grip = GripTable.from_message({"q": d["grip_q"], "antibody": d["grip_antibody"]}, cfg)
        return cls(np.asarray(d["q"], dtype=np.float32), spec, cfg, str(d["algorithm"]),
                   dict(model) if model is not None else None, bool(d.get("shield", True)),
                   d.get("preshape"), grip)
