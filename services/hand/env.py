"""Gymnasium view of the hand: close the five finger servos on an object, then lift; the grasp
trial (`HandSim.lift_test`) decides the episode.

`HandGraspEnv`'s docstring is the reference (Gymnasium's sections, as `cartpole.py` has them);
docs/hand.md, *Gymnasium environment*, summarises it. `make_hand_grasp_env` is the registered
entry point of `coda/HandGrasp-v0` (see `services.hand.register_envs`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ClosedEnvironmentError, ResetNeeded

from shared.objects import ObjectSpec, ObjectSpecError
from shared.ranges import (
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    DAMAGE_FORCE_N,
    FORCE_MAX_N,
    N_FINGERS,
    damaged,
)
from shared.schemas import MAX_JITTER_M, PLACEMENT_JITTER_M

from .model import HandParams
from .objects import as_spec
from .sim import HandSim

N_ACTIONS = N_FINGERS + 1  # five servo moves, then the lift signal
LIFT = N_FINGERS  # index of the lift signal in the action
CONTACT_N = 0.1  # a finger whose FSR reads at least this touches the object
FORCE_MARGIN = 0.6  # the force term starts at this fraction of the damage / break force
ACTION_TOL = 1e-6  # float32 round-off allowed past the action bounds
ACTION_NAMES = ("thumb move", "index move", "middle move", "ring move", "little move", "lift")
RESET_OPTIONS = ("object", "placement_seed")


class HandGraspEnv(gym.Env):
    """Close the simulated InMoov hand on one object, then lift it through the grasp trial.

    ## Description

    A generated InMoov-style hand (pybullet, headless) hangs open over an object placed on a
    table with seeded jitter. The agent closes the hand by incremental servo moves, one per
    finger, and decides when to lift. Lifting runs the project's grasp trial
    (`HandSim.lift_test`, docs/hand.md *The grasp trial*): the arm raises the hand 80 mm, holds
    1 s, shakes it sideways and vertically, and judges the grasp. It succeeds when the object
    was held through all of that (`held`), was not crushed (`broken`: some finger's contact
    force on the object past the object's `break=N`) and the hand was not damaged (`damage`:
    some fingertip force past `shared.ranges.DAMAGE_FORCE_N`, thumb 9 N, fingers 6 N). The
    episode is one grasp: the reward is the trial's outcome, with potential-based shaping
    during the closing steps.

    ## Action Space

    `Box(-1, 1, (6,), float32)`:

    | Num | Action                                                   | Min | Max |
    |-----|----------------------------------------------------------|-----|-----|
    | 0-4 | servo move of thumb, index, middle, ring, little         | -1  | 1   |
    | 5   | lift signal: `> 0` lifts now and runs the grasp trial    | -1  | 1   |

    Each move changes that finger's servo command by `action * move_deg` degrees (10 by
    default; positive closes), clipped to 0..90 (incremental, like the SARSA trainer's moves).
    Every step then runs `sim_steps_per_action` physics steps of 1/240 s (6: 25 ms). The servo
    slews towards its command at 240 deg/s (6 deg per default step) and stops advancing while
    its FSR reads at its `force_limit_n`, so the command can run ahead of the finger, and in
    contact the flex stalls while the command goes on. On a lift step the moves are applied and
    the physics stepped first, then the trial runs holding that command.

    An action outside the bounds (beyond 1e-6 of float32 round-off), of another shape or not
    finite is refused with a `ValueError` naming the components, before anything moves: the
    env clamps nothing, so a policy that outputs past the bounds learns of it instead of
    having its actions quietly changed.

    ## Observation Space

    `Box(float32, (15,))`:

    | Num   | Observation                                     | Min | Max |
    |-------|-------------------------------------------------|-----|-----|
    | 0-4   | flex of each finger, deg (mean of its joints)   | 0   | 90  |
    | 5-9   | fingertip FSR of each finger, N (windowed mean) | 0   | 20  |
    | 10-14 | servo command of each finger, deg               | 0   | 90  |

    Fingers in the order thumb, index, middle, ring, little. Flex and FSR are clipped to their
    ranges; the command is the state the actions move.

    ## Rewards

    On the step that ends the episode (lift, or damage / break while closing):

    - `+success_reward` (10) when the trial succeeds,
    - `-broken_penalty` (5) when the object is broken,
    - `-damage_penalty` (5) when the hand is damaged,
    - 0 otherwise (dropped, slipped or never touched).

    During the closing steps, potential-based shaping (Ng, Harada and Russell, 1999, with
    gamma 1): each step pays `phi(s') - phi(s)` with

        phi = contact_weight * (fingers whose FSR >= 0.1 N) / 5
              - force_weight * mean over fingers of clip((r - 0.6) / 0.4, 0, 1),

    where `r` is the larger of the finger's peak FSR over its damage threshold and its peak
    contact force on the object over the object's break force (unbreakable: FSR only). So
    making contact earns up to `contact_weight` (0.5) and pressing towards a limit costs up to
    `force_weight` (1.0). The terminal state's potential is 0, so over a finished episode the
    shaping sums to `-phi(start)` (0 for an open hand): it guides credit assignment without
    changing which grasps are best, and stalling in contact earns nothing.

    ## Starting State

    The hand open (all commands 0 deg) over the object, placed by `HandSim.place` with a
    placement seed drawn from `self.np_random`: x and y uniform in +-`jitter_m`, yaw uniform
    in +-15 deg. `reset(options={"placement_seed": N})` places it as `HandSim.trial(...,
    seed=N)` does instead, so a policy can be executed under a benchmark's placements. One
    physics step is run before the first observation.

    ## Episode End

    1. Termination: the agent lifts (`action[5] > 0`); the grasp trial runs and its outcome
       is in `info` (`success`, `is_success`, `held`, `broken`, `damage`, `lift_m`, `slip_m`,
       `object_force_n`, `failure`, `lifted` True).
    2. Termination: the object is broken or the hand damaged while closing; no trial runs
       (`lifted` False, `success` and `held` False, `lift_m` 0, `failure` "broken" or
       "hand damage").
    3. Truncation: by the `TimeLimit` wrapper only, after the registration's
       `max_episode_steps` (40 actions, 1 s; `gym.make(..., max_episode_steps=N)` overrides
       it). The env never truncates itself and cannot see the wrapper's limit, so it does not
       lift on its own: an episode the limit cuts before the agent lifted ran no trial and has
       no `success` key; count it as a failure.

    Stepping after termination raises `gymnasium.error.ResetNeeded`. After a truncation call
    `reset()`, as with any gymnasium env: the wrapper lets a step through, and a lift then still
    runs a trial. After `close()`, `reset`, `step` and `render` raise
    `gymnasium.error.ClosedEnvironmentError` (the simulator is gone); closing again is fine.

    ## Arguments

    `gym.make("coda/HandGrasp-v0", obj="cube:0.05")`, keywords:

    - `obj`: object spec or catalogue name (`cube:0.05`, `mesh:duck_vhacd.obj@0.035`,
      `strawberry`, `sphere:0.02,break=5`; `shared.objects`). Built at construction, so a bad
      spec, a missing mesh file or a value that is neither a string nor an `ObjectSpec` raises
      `ObjectSpecError` naming it at `make`. `reset(options={"object": SPEC})` switches the
      object, refusing the same way.
    - `sim_steps_per_action` (6), `move_deg` (10.0): physics steps per action and degrees of
      command per unit action.
    - `jitter_m` (`shared.schemas.PLACEMENT_JITTER_M`, 0.005): placement jitter, 0..0.05 m.
    - `force_limit_n` (None): per-finger FSR limits (5,) at which each servo stops advancing.
    - `success_reward` (10), `broken_penalty` (5), `damage_penalty` (5), `contact_weight`
      (0.5), `force_weight` (1.0): the reward terms above; each must be a finite number
      (`ValueError` naming it), as a NaN would poison every return.
    - `params`: `HandParams` of the simulated hand.
    - `render_mode`: None or `"rgb_array"` (a 640x480 TinyRenderer image of the scene;
      through `gym.make` also `"rgb_array_list"`). `"human"` is refused: the simulator is
      headless; show the `rgb_array` frames yourself.

    Reset options: `object` and `placement_seed` only; any other key is refused (`ValueError`
    naming it and the accepted ones), as a misspelt option would otherwise be silently ignored.
    A refused reset leaves `self.np_random` as it was.

    Seeding: `reset(seed=...)` seeds `self.np_random`, the only randomness, so a seed and an
    action sequence give the identical rollout.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 40}

    def __init__(
        self,
        obj: ObjectSpec | str = "cube:0.05",
        sim_steps_per_action: int = 6,
        move_deg: float = 10.0,
        jitter_m: float = PLACEMENT_JITTER_M,
        force_limit_n=None,
        success_reward: float = 10.0,
        broken_penalty: float = 5.0,
        damage_penalty: float = 5.0,
        contact_weight: float = 0.5,
        force_weight: float = 1.0,
        params: HandParams | None = None,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(_render_mode_message(render_mode))
        self.render_mode = render_mode
        self.sim_steps_per_action = _positive_int(sim_steps_per_action, "sim_steps_per_action")
        self.move_deg = _positive(move_deg, "move_deg")
        self.jitter_m = float(jitter_m)
        if not 0.0 <= self.jitter_m <= MAX_JITTER_M:
            raise ValueError(f"jitter_m {jitter_m!r} is outside 0..{MAX_JITTER_M} m")
        self.force_limit_n = _force_limits(force_limit_n)
        self.success_reward = _finite(success_reward, "success_reward")
        self.broken_penalty = _finite(broken_penalty, "broken_penalty")
        self.damage_penalty = _finite(damage_penalty, "damage_penalty")
        self.contact_weight = _finite(contact_weight, "contact_weight")
        self.force_weight = _finite(force_weight, "force_weight")
        self.obj = _spec(obj, "obj")
        self.action_space = spaces.Box(-1.0, 1.0, (N_ACTIONS,), dtype=np.float32)
        angle = np.full(N_FINGERS, ANGLE_MAX_DEG)
        high = np.concatenate([angle, np.full(N_FINGERS, FORCE_MAX_N), angle])
        self.observation_space = spaces.Box(
            np.zeros(3 * N_FINGERS, dtype=np.float32), high.astype(np.float32), dtype=np.float32
        )
        self.sim = HandSim(params)
        self._build(self.obj)  # a bad spec fails here, at make, not at the first reset
        self._cmd = np.zeros(N_FINGERS)
        self._phi = 0.0
        self._done = True
        self._closed = False

    def _build(self, spec: ObjectSpec) -> None:
        """Load the object and build its reset state (cached by the simulator)."""
        try:
            self.sim.place(spec, seed=0, jitter_m=0.0)
        except ObjectSpecError:
            raise
        except Exception as exc:  # pybullet's own errors, named
            raise ObjectSpecError(f"object spec {str(spec)!r}: cannot be built: {exc}") from exc

    # ------------------------------------------------------------------ helpers
    def _observe(self) -> tuple[np.ndarray, dict]:
        reading = self.sim.read()
        flex = np.clip(reading.flex_deg, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        fsr = np.clip(reading.fsr_n, 0.0, FORCE_MAX_N)
        obs = np.concatenate([flex, fsr, self._cmd]).astype(np.float32)
        info = {
            "flex_deg": reading.flex_deg.copy(),
            "fsr_n": reading.fsr_n.copy(),
            "command_deg": self._cmd.copy(),
            "stalled": reading.stalled.copy(),
        }
        return obs, info

    def _potential(self, fsr: np.ndarray) -> float:
        contact = float(np.mean(fsr >= CONTACT_N))
        ratio = self.sim.peak_force_n / DAMAGE_FORCE_N
        if self.obj.break_n is not None:
            ratio = np.maximum(ratio, self.sim.peak_object_force_n / self.obj.break_n)
        near = np.clip((ratio - FORCE_MARGIN) / (1.0 - FORCE_MARGIN), 0.0, 1.0)
        return self.contact_weight * contact - self.force_weight * float(np.mean(near))

    def _check_open(self) -> None:
        if self._closed:
            raise ClosedEnvironmentError("the environment is closed; make a new one")

    def _check_action(self, action) -> np.ndarray:
        act = np.asarray(action, dtype=np.float64)
        if act.shape != (N_ACTIONS,) or not np.all(np.isfinite(act)):
            raise ValueError(f"action must be 6 finite values (5 moves, lift), got {action!r}")
        low, high = self.action_space.low, self.action_space.high
        out = np.flatnonzero((act < low - ACTION_TOL) | (act > high + ACTION_TOL))
        if out.size:
            named = ", ".join(f"action[{i}] ({ACTION_NAMES[i]}) = {float(act[i])!r}" for i in out)
            raise ValueError(
                f"action outside the action space's bounds {low[0]:g}..{high[0]:g}: {named} "
                "(the env clamps nothing: scale the policy's output)"
            )
        return np.clip(act, low, high)  # only the round-off is left to clip

    def _terminal_reward(self, outcome: dict) -> float:
        return (
            self.success_reward * outcome["success"]
            - self.broken_penalty * outcome["broken"]
            - self.damage_penalty * outcome["damage"]
        )

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._check_open()
        options = _reset_options(options)
        spec = _spec(options["object"], "options['object']") if "object" in options else None
        given_seed = options.get("placement_seed")
        if given_seed is not None:
            given_seed = _placement_seed(given_seed)
        self._done = True  # from here the old episode is gone, even if the object fails to build
        if spec is not None:
            self._build(spec)  # before seeding: a refused reset leaves the generator as it was
            self.obj = spec
        super().reset(seed=seed)
        placement_seed = int(self.np_random.integers(0, 2**31 - 1))
        if given_seed is not None:
            placement_seed = given_seed
        jitter = self.sim.place(self.obj, seed=placement_seed, jitter_m=self.jitter_m)
        self._cmd = np.zeros(N_FINGERS)
        self.sim.command(self._cmd, self.force_limit_n)
        self.sim.step(1)
        obs, info = self._observe()
        self._phi = self._potential(info["fsr_n"])
        self._done = False
        info["placement_seed"] = placement_seed
        info["jitter"] = jitter
        return obs, info

    def step(self, action):
        self._check_open()
        if self._done:
            raise ResetNeeded("the episode has ended (or never began): call reset() first")
        act = self._check_action(action)
        move = act[:N_FINGERS]
        self._cmd = np.clip(self._cmd + move * self.move_deg, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        self.sim.command(self._cmd, self.force_limit_n)
        self.sim.step(self.sim_steps_per_action)
        broken, damage = self.sim.broken, damaged(self.sim.peak_force_n)
        outcome = None
        if broken or damage:
            outcome = {
                "success": False,
                "held": False,
                "broken": broken,
                "damage": damage,
                "lift_m": 0.0,
                "slip_m": 0.0,
                "object_force_n": self.sim.peak_object_force_n.tolist(),
                "lifted": False,
                "failure": "broken" if broken else "hand damage",  # FAILURES' order
            }
        elif act[LIFT] > 0.0:
            outcome = dict(self.sim.lift_test(), lifted=True)
        obs, info = self._observe()
        if outcome is None:
            phi = self._potential(info["fsr_n"])
            reward = phi - self._phi
        else:
            phi = 0.0  # the terminal state's potential
            reward = self._terminal_reward(outcome) - self._phi
            info.update(outcome)
            info["is_success"] = outcome["success"]  # stable-baselines3's success key
            self._done = True
        self._phi = phi
        return obs, float(reward), outcome is not None, False, info

    def render(self):
        self._check_open()
        if self.render_mode == "rgb_array":
            from .snapshot import render

            return render(self.sim)
        return None

    def close(self):
        self.sim.close()
        self._closed = True


def make_hand_grasp_env(render_mode: str | None = None, **kwargs) -> gym.Env:
    """The registered entry point of `coda/HandGrasp-v0`: a `HandGraspEnv`.

    A function, not the class, so that `gym.make` hands `render_mode` over as asked: given the
    class, gymnasium turns `"human"` into `"rgb_array"` plus a `HumanRendering` wrapper that
    fails only at reset (it needs pygame and a display). Here `"human"` is refused at `make`
    and `"rgb_array_list"` is `RenderCollection` over `"rgb_array"`, as gymnasium would do.
    """
    if render_mode == "rgb_array_list":
        return gym.wrappers.RenderCollection(HandGraspEnv(render_mode="rgb_array", **kwargs))
    return HandGraspEnv(render_mode=render_mode, **kwargs)


def _render_mode_message(render_mode) -> str:
    hint = (
        ": the simulator is headless (pybullet DIRECT, no window); use render_mode='rgb_array' "
        "and show the frames yourself"
        if render_mode == "human"
        else ""
    )
    return f"render_mode {render_mode!r} is not supported (None or 'rgb_array'){hint}"


def _finite(value, name: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        out = float("nan")
    if isinstance(value, bool) or not np.isfinite(out):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return out


def _spec(obj, name: str) -> ObjectSpec:
    if not isinstance(obj, (str, ObjectSpec)):
        raise ObjectSpecError(
            f"{name} must be an object spec string (e.g. 'cube:0.05') or an ObjectSpec, got {obj!r}"
        )
    return as_spec(obj)


def _reset_options(options) -> Mapping:
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"reset options must be a dict, got {options!r}")
    unknown = [key for key in options if key not in RESET_OPTIONS]
    if unknown:
        accepted = ", ".join(repr(key) for key in RESET_OPTIONS)
        raise ValueError(
            f"unknown reset option(s) {', '.join(map(repr, unknown))}; accepted: {accepted}"
        )
    return options


def _positive(value, name: str) -> float:
    out = float(value)
    if not np.isfinite(out) or out <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return out


def _placement_seed(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"options['placement_seed'] must be a whole number >= 0, got {value!r}")
    return int(value)


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or int(value) != value or int(value) < 1:
        raise ValueError(f"{name} must be a whole number >= 1, got {value!r}")
    return int(value)


def _force_limits(force_limit_n) -> np.ndarray | None:
    if force_limit_n is None:
        return None
    limits = np.asarray(force_limit_n, dtype=float)
    if limits.shape != (N_FINGERS,) or not np.all(np.isfinite(limits)) or np.any(limits < 0):
        raise ValueError(f"force_limit_n must be 5 finite forces >= 0 N, got {force_limit_n!r}")
    return limits
