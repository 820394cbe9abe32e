"""The task reward for a grasp posture (chapter section 7), shared by the evaluator and trainer.

Section 7: the reward "should be given as soon as the hand starts closing, that means when
angles are bigger and the force starts to increase in the finger tips", it should be high "when
the force starts increasing but reduce the reward if the force is beyond a certain threshold",
and "something similar happens with the angles since they may not ... completely close the
hand". Per finger i, with angle a_i (deg) and fingertip force f_i (N):

    closure  c_i = min(a_i / A_full, 1)
    force    g_i = f_i / lo_i                                  f_i <  lo_i   (force builds)
                 = 1                                           lo_i <= f_i <= hi_i
                 = 1 - (1 - v) (f_i - hi_i) / (d_i - hi_i)     hi_i < f_i <= d_i
                 = v                                           f_i >  d_i
    empty    e_i = P_e * clip((a_i - A_e) / (90 - A_e), 0, 1) * clip(1 - f_i / F_c, 0, 1)
    damage   D_i = [f_i > d_i] * (P_d + S_d * (f_i - d_i) / d_i)

    R = sum_i w_i (alpha c_i + beta g_i - e_i) / sum_i w_i  -  sum_i D_i

[lo_i, hi_i] is the target force band: around the demonstrated force, lo = max(F_d (1 - tol),
min_target), hi = min(max(F_d (1 + tol), lo), margin * d_i); or, with no demonstration, the
configured band. d_i is the damage threshold (shared.ranges.DAMAGE_FORCE_N: the thumb has its
own). A non-damaging posture scores in [-P_e, alpha + beta] (1 with the defaults); every finger
past its threshold costs at least P_d more, unaveraged, so one crushing finger drops the
reward below any gentle grasp ("falls sharply"). e_i penalises a finger curled past A_e with
no contact force: the hand closed on nothing. The closure term saturates at A_full = 50 deg by
default, well short of the 90 deg servo range: the angles' own "threshold" of section 7. A
finger is rewarded for closing onto an object, not for curling on past it; with the term
running to 90 deg the selection drove already-touching fingers as far as the affinity filter
allowed, which made grasps that slipped or missed under small placement changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shared.ranges import ANGLE, ANGLE_MAX_DEG, DAMAGE_FORCE_N, FORCE, N_FINGERS, POSTURE_SHAPE


def _per_finger(name: str, value: float | Sequence[float], positive: bool = False) -> tuple:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(N_FINGERS, float(arr))
    if arr.shape != (N_FINGERS,):
        raise ValueError(
            f"{name} must be a number or {N_FINGERS} numbers (thumb..little), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr < 0) or (positive and np.any(arr <= 0)):
        raise ValueError(
            f"{name} must be finite and {'>' if positive else '>='} 0, got {arr.tolist()}"
        )
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class RewardConfig:
    """Parameters of the reward (symbols as in the module docstring).

    angle_weight (alpha), force_weight (beta): weights of closure and force terms.
    closure_full_deg (A_full): angle at which the closure term saturates (50 deg: see above).
    target_low_n, target_high_n: force band [lo, hi] per finger when no demonstration is given.
    demo_tolerance (tol): relative half-width of the band around the demonstrated force.
    min_target_n: lower bound of lo, so a demonstration without force still asks for contact.
    damage_margin: a demonstrated band never reaches past margin * d.
    over_target_value (v): force term reached at the damage threshold, from 1 at hi.
    damage_force_n (d): per-finger damage threshold; defaults to shared.ranges.DAMAGE_FORCE_N.
    damage_penalty (P_d), damage_slope (S_d): step and slope of the damage penalty per finger.
    empty_angle_deg (A_e), contact_force_n (F_c), empty_penalty (P_e): closing with no force.
    finger_weights (w): relative weight of each finger in the average.
    """

    angle_weight: float = 0.3
    force_weight: float = 0.7
    closure_full_deg: float = 50.0
    target_low_n: float | Sequence[float] = (1.5, 1.0, 1.0, 1.0, 1.0)
    target_high_n: float | Sequence[float] = (4.5, 3.0, 3.0, 3.0, 3.0)
    demo_tolerance: float = 0.25
    min_target_n: float = 0.5
    damage_margin: float = 0.8
    over_target_value: float = 0.8
    damage_force_n: float | Sequence[float] = tuple(float(v) for v in DAMAGE_FORCE_N)
    damage_penalty: float = 1.0
    damage_slope: float = 4.0
    empty_angle_deg: float = 60.0
    contact_force_n: float = 0.3
    empty_penalty: float = 0.5
    finger_weights: float | Sequence[float] = 1.0

    def __post_init__(self) -> None:
        scalars = {
            "angle_weight": (0, None),
            "force_weight": (0, None),
            "closure_full_deg": (0, ANGLE_MAX_DEG),
            "demo_tolerance": (0, 1),
            "min_target_n": (0, None),
            "damage_margin": (0, 1),
            "over_target_value": (0, 1),
            "damage_penalty": (0, None),
            "damage_slope": (0, None),
            "empty_angle_deg": (0, ANGLE_MAX_DEG),
            "contact_force_n": (0, None),
            "empty_penalty": (0, None),
        }
        for name, (lo, hi) in scalars.items():
            v = getattr(self, name)
            if not (
                isinstance(v, (int, float))
                and math.isfinite(v)
                and v >= lo
                and (hi is None or v <= hi)
            ):
                rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
                raise ValueError(f"{name} must be a finite number {rng}, got {v!r}")
        for name in ("closure_full_deg", "min_target_n", "damage_margin", "contact_force_n"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.damage_margin >= 1:
            raise ValueError(f"damage_margin must be < 1, got {self.damage_margin!r}")
        if self.empty_angle_deg >= ANGLE_MAX_DEG:
            raise ValueError(f"empty_angle_deg must be < {ANGLE_MAX_DEG}")
        if self.angle_weight + self.force_weight <= 0:
            raise ValueError("angle_weight + force_weight must be > 0")
        for name, positive in (
            ("target_low_n", True),
            ("target_high_n", True),
            ("damage_force_n", True),
            ("finger_weights", False),
        ):
            object.__setattr__(self, name, _per_finger(name, getattr(self, name), positive))
        low, high, dmg = (
            np.array(getattr(self, n)) for n in ("target_low_n", "target_high_n", "damage_force_n")
        )
        if np.any(low > high):
            raise ValueError(
                f"target_low_n {low.tolist()} must be <= target_high_n {high.tolist()} per finger"
            )
        if np.any(high >= dmg):
            raise ValueError(
                f"target_high_n {high.tolist()} must be below damage_force_n "
                f"{dmg.tolist()} per finger"
            )
        if sum(self.finger_weights) <= 0:
            raise ValueError("finger_weights must not all be 0")

    def band(self, demonstrated: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The target force band (lo, hi), each (5,): around the demonstrated force or fixed."""
        dmg = np.asarray(self.damage_force_n)
        if demonstrated is None:
            return np.asarray(self.target_low_n), np.asarray(self.target_high_n)
        demo = np.asarray(demonstrated, dtype=np.float64)
        if demo.shape != POSTURE_SHAPE or not np.all(np.isfinite(demo)):
            raise ValueError(f"demonstrated must be a finite (5, 2) posture, got {demo.shape}")
        f = demo[:, FORCE]
        cap = self.damage_margin * dmg
        lo = np.minimum(np.maximum(f * (1 - self.demo_tolerance), self.min_target_n), cap)
        hi = np.minimum(np.maximum(f * (1 + self.demo_tolerance), lo), cap)
        return lo, hi


def _check_postures(postures: np.ndarray) -> np.ndarray:
    arr = np.asarray(postures, dtype=np.float64)
    if arr.ndim < 2 or arr.shape[-2:] != POSTURE_SHAPE:
        raise ValueError(f"postures must have shape (..., 5, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("postures contain non-finite values")
    return arr


def damaged(postures: np.ndarray, config: RewardConfig | None = None) -> np.ndarray:
    """(...) bool: some finger's force is past its damage threshold (section 7)."""
    cfg = RewardConfig() if config is None else config
    arr = _check_postures(postures)
    return np.any(arr[..., FORCE] > np.asarray(cfg.damage_force_n), axis=-1)


def reward(
    postures: np.ndarray,
    demonstrated: np.ndarray | None = None,
    config: RewardConfig | None = None,
) -> np.ndarray:
    """Expected reward of each posture (..., 5, 2) -> (...); formula in the module docstring.

    `demonstrated` is the antigen (5, 2) whose forces set the target band, or None for the
    configured band. Appendix lines 21-23: measured for every kept antibody at once.
    """
    cfg = RewardConfig() if config is None else config
    arr = _check_postures(postures)
    lo, hi = cfg.band(demonstrated)
    dmg = np.asarray(cfg.damage_force_n)
    a = arr[..., ANGLE]
    f = arr[..., FORCE]

    closure = np.clip(a / cfg.closure_full_deg, 0.0, 1.0)
    v = cfg.over_target_value
    rising = f / lo
    falling = 1.0 - (1.0 - v) * (f - hi) / (dmg - hi)
    force = np.where(f < lo, rising, np.where(f <= hi, 1.0, np.maximum(falling, v)))

    curl = np.clip((a - cfg.empty_angle_deg) / (ANGLE_MAX_DEG - cfg.empty_angle_deg), 0.0, 1.0)
    empty = cfg.empty_penalty * curl * np.clip(1.0 - f / cfg.contact_force_n, 0.0, 1.0)

    over = f > dmg
    damage = np.where(over, cfg.damage_penalty + cfg.damage_slope * (f - dmg) / dmg, 0.0)

    w = np.asarray(cfg.finger_weights)
    per_finger = cfg.angle_weight * closure + cfg.force_weight * force - empty
    return (per_finger * w).sum(axis=-1) / w.sum() - damage.sum(axis=-1)
