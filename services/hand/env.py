"""Gymnasium view of the hand: observe flex + FSR, move the five finger servos, earn grip.

Action: Box(-1, 1, (5,)) — per-finger servo moves; each component moves that finger's commanded
flex by `action * move_deg` (incremental, like the SARSA trainer's discrete moves), clipped to
the servo range. Every action runs `sim_steps_per_action` physics steps.

Observation: Box float32 (10,) — flex in degrees (5, clipped to 0..90) then FSR in newtons
(5, clipped to 0..FORCE_MAX_N).

Reward per step: mean over fingers of min(FSR, target_force_n) / target_force_n (grip, 0..1)
+ 0.1 * mean commanded flex / 90 (closing), minus 1 per finger whose FSR is past its damage
threshold. An episode terminates on damage and is truncated after `max_steps` actions.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from shared.objects import ObjectSpec
from shared.ranges import ANGLE_MAX_DEG, ANGLE_MIN_DEG, DAMAGE_FORCE_N, FORCE_MAX_N, N_FINGERS

from .model import HandParams
from .objects import as_spec
from .sim import HandSim


class HandGraspEnv(gym.Env):
    """Close the simulated hand on one object; deterministic given the reset seed."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        obj: ObjectSpec | str = "cube:0.05",
        max_steps: int = 40,
        sim_steps_per_action: int = 6,
        move_deg: float = 10.0,
        jitter_m: float = 0.005,
        target_force_n: float = 2.0,
        force_limit_n=None,
        params: HandParams | None = None,
        render_mode: str | None = None,
    ):
        self.spec_obj = as_spec(obj)
        self.max_steps = int(max_steps)
        self.sim_steps_per_action = int(sim_steps_per_action)
        self.move_deg = float(move_deg)
        self.jitter_m = float(jitter_m)
        self.target_force_n = float(target_force_n)
        self.force_limit_n = None if force_limit_n is None else np.asarray(force_limit_n, float)
        self.render_mode = render_mode
        self.sim = HandSim(params)
        self.action_space = spaces.Box(-1.0, 1.0, (N_FINGERS,), dtype=np.float32)
        low = np.zeros(2 * N_FINGERS, dtype=np.float32)
        high = np.concatenate([np.full(N_FINGERS, ANGLE_MAX_DEG), np.full(N_FINGERS, FORCE_MAX_N)])
        self.observation_space = spaces.Box(low, high.astype(np.float32), dtype=np.float32)
        self._cmd = np.zeros(N_FINGERS)
        self._steps = 0

    def _observe(self) -> tuple[np.ndarray, dict]:
        reading = self.sim.read()
        flex = np.clip(reading.flex_deg, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        fsr = np.clip(reading.fsr_n, 0.0, FORCE_MAX_N)
        obs = np.concatenate([flex, fsr]).astype(np.float32)
        info = {
            "flex_deg": reading.flex_deg.copy(),
            "fsr_n": reading.fsr_n.copy(),
            "command_deg": self._cmd.copy(),
            "stalled": reading.stalled.copy(),
        }
        return obs, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "object" in options:
            self.spec_obj = as_spec(options["object"])
        placement_seed = int(self.np_random.integers(0, 2**31 - 1))
        self.sim.place(self.spec_obj, seed=placement_seed, jitter_m=self.jitter_m)
        self._cmd = np.zeros(N_FINGERS)
        self._steps = 0
        self.sim.command(self._cmd, self.force_limit_n)
        self.sim.step(1)
        obs, info = self._observe()
        info["placement_seed"] = placement_seed
        return obs, info

    def step(self, action):
        move = np.clip(np.asarray(action, dtype=float).reshape(N_FINGERS), -1.0, 1.0)
        self._cmd = np.clip(self._cmd + move * self.move_deg, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        self.sim.command(self._cmd, self.force_limit_n)
        self.sim.step(self.sim_steps_per_action)
        self._steps += 1
        obs, info = self._observe()
        fsr = info["fsr_n"]
        over = fsr > DAMAGE_FORCE_N
        grip = float(np.mean(np.minimum(fsr, self.target_force_n) / self.target_force_n))
        reward = grip + 0.1 * float(np.mean(self._cmd)) / ANGLE_MAX_DEG - float(np.sum(over))
        terminated = bool(np.any(over))
        truncated = self._steps >= self.max_steps
        info["damage"] = terminated
        return obs, reward, terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array":
            from .snapshot import render

            return render(self.sim)
        return None

    def close(self):
        self.sim.close()
