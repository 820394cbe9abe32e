"""The grasp MDP: drive the sensed hand to the repertoire's best antibody without damage.

Chapter section 3 (Figure 3): the hand's sensors define the state, the actions move its
actuators, and the reward is the similarity between the desired (goal) and the present
readings. Appendix lines 25-38 train SARSA (Eq. 2) on it from random start states (line 27);
`algorithm="qlearning"` swaps in Eq. 1 for comparison. docs/sarsa.md has the reasoning and
the measured figures.

* Factorised table. Each finger has its own table; its state is (flex bin, force bin,
  touched-since-reset), flex binned around the finger's goal flex read relative to where
  the sensors place the object (a contact estimate that follows the touching finger and is
  pushed ahead by a free one, so the state is one the model can produce even when the real
  contact angle is not the fitted one), force binned around its goal force, and its actions
  are six servo moves (open/close by a big, a mid and a fine step). Default bins: 10 flex x
  10 force x 2 = 200 states x 6 actions per finger, Q of shape (5, 200, 6) = 6000 values;
  a joint table would need 200**5 states. Fingers are coupled only through the object,
  which the per-finger goal forces already encode.
* `fit_hand_model` fits per finger a contact angle c, a series-elastic stiffness k
  (force = k * max(0, cmd - c)) and a compliance to the grasp trials the evaluator already
  ran; SARSA trains on that model in a fraction of a second, with c and k jittered every
  episode so the table copes with a real hand that differs from the fit.
* A contact finger's goal is its fingertip force (past contact the flex is set by the
  object); a free finger's goal is its flex angle, kept short of the contact angle.
* A shield caps every closing move so that, under the fitted model with the stiffness
  inflated by a margin, one step cannot push the fingertip force past `safe_fraction` of
  the damage threshold (shared.ranges.DAMAGE_FORCE_N). It is on while the policy acts and,
  by default, during training too (safe exploration).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from shared.ranges import (
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    DAMAGE_FORCE_N,
    LOWER,
    N_FINGERS,
    UPPER,
)

from .td import TDConfig, TrainingLog, make_agent

SCHEMA = "coda.grasp_policy"
VERSION = 1

DEFAULT_CONTACT_DEG = ANGLE_MAX_DEG  # no contact seen: assume the finger closes freely
# Defaults when trials say nothing: what services/hand's simulator measures (cube, cylinder)
# with its default HandParams: thumb about 0.17 N/deg, fingers about 0.045 N/deg, and the
# flex creeping about 0.3 deg per commanded degree past contact.
DEFAULT_STIFFNESS_N_PER_DEG = np.array([0.17, 0.045, 0.045, 0.045, 0.045])
DEFAULT_COMPLIANCE = 0.3
ACTION_NAMES = ("open_big", "open_mid", "open_fine", "close_fine", "close_mid", "close_big")
_N_DIR = 3  # moves per direction
_LEVEL = np.array([2, 1, 0, 0, 1, 2])  # size of each move: fine 0, mid 1, big 2
_MAX_LEVEL = 2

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


# ---------------------------------------------------------------------------------------
# Hand model fitted from grasp trials
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FingerModel:
    """One finger of the series-elastic hinge model.

    The finger follows its servo freely up to the contact angle c; past it the flex stays
    near c (plus `compliance` degrees per commanded degree) and the fingertip force grows
    like k * (cmd - c).
    """

    contact_deg: float = DEFAULT_CONTACT_DEG
    stiffness_n_per_deg: float = float(DEFAULT_STIFFNESS_N_PER_DEG[1])
    compliance: float = DEFAULT_COMPLIANCE

    def predict(self, cmd_deg: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _hinge(np.asarray(cmd_deg, dtype=np.float64), self.contact_deg,
                      self.stiffness_n_per_deg, self.compliance)


def _hinge(cmd, c, k, comp):
    past = np.maximum(0.0, cmd - c)
    flex = np.minimum(cmd, c) + comp * past
    return np.clip(flex, ANGLE_MIN_DEG, ANGLE_MAX_DEG), k * past


class HandModel:
    """Five FingerModels plus sensor noise: a millisecond stand-in for the pybullet hand.

    `predict` is noise-free; `step` adds seeded Gaussian noise (flex in degrees, force in
    newtons), which is what the hand's settle-and-read would show.
    """

    def __init__(self, contact_deg, stiffness_n_per_deg, compliance=DEFAULT_COMPLIANCE,
                 flex_noise_deg: float = 0.0, force_noise_n: float = 0.0, seed: int = 0,
                 n_trials: int = 0) -> None:
        self.contact_deg = _vec5(contact_deg, "contact_deg")
        self.stiffness = _vec5(stiffness_n_per_deg, "stiffness_n_per_deg")
        self.compliance = _vec5(compliance, "compliance")
        if np.any(self.stiffness <= 0) or np.any(self.compliance < 0):
            raise ValueError("stiffness must be > 0 and compliance >= 0")
        self.flex_noise_deg = float(flex_noise_deg)
        self.force_noise_n = float(force_noise_n)
        self.n_trials = int(n_trials)
        self.fit_rms = (0.0, 0.0)  # (flex deg, force N) residual of fit_hand_model
        self.rng = np.random.default_rng(seed)

    @property
    def fingers(self) -> list[FingerModel]:
        return [FingerModel(float(c), float(k), float(m))
                for c, k, m in zip(self.contact_deg, self.stiffness, self.compliance)]

    def predict(self, cmd_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free (flex_deg, force_n) for commands (..., 5)."""
        cmd = np.clip(np.asarray(cmd_deg, dtype=np.float64), ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        return _hinge(cmd, self.contact_deg, self.stiffness, self.compliance)

    def step(self, cmd_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Command the servos and read the sensors once settled (with the model's noise)."""
        flex, force = self.predict(cmd_deg)
        if self.flex_noise_deg > 0:
            flex = flex + self.rng.normal(0.0, self.flex_noise_deg, flex.shape)
        if self.force_noise_n > 0:
            force = force + self.rng.normal(0.0, self.force_noise_n, force.shape)
        return np.clip(flex, ANGLE_MIN_DEG, ANGLE_MAX_DEG), np.maximum(force, 0.0)

    def perturbed(self, rng: np.random.Generator, contact_jitter_deg: float = 5.0,
                  stiffness_jitter: float = 0.3, seed: int | None = None) -> HandModel:
        """A hand that differs from this one: c +- jitter degrees, k times (1 +- jitter)."""
        free = self.contact_deg >= DEFAULT_CONTACT_DEG
        c = self.contact_deg + rng.uniform(-contact_jitter_deg, contact_jitter_deg, N_FINGERS)
        c = np.where(free, self.contact_deg, np.clip(c, 1.0, ANGLE_MAX_DEG - 1.0))
        k = self.stiffness * (1.0 + rng.uniform(-stiffness_jitter, stiffness_jitter, N_FINGERS))
        s = int(rng.integers(2**31)) if seed is None else seed
        return HandModel(c, k, self.compliance, self.flex_noise_deg, self.force_noise_n, s,
                         self.n_trials)

    def to_dict(self) -> dict[str, Any]:
        return {"contact_deg": self.contact_deg.copy(), "stiffness_n_per_deg":
                self.stiffness.copy(), "compliance": self.compliance.copy(),
                "flex_noise_deg": self.flex_noise_deg, "force_noise_n": self.force_noise_n,
                "n_trials": self.n_trials, "fit_rms": [float(x) for x in self.fit_rms]}

    @classmethod
    def from_dict(cls, d: dict[str, Any], seed: int = 0) -> HandModel:
        return cls(d["contact_deg"], d["stiffness_n_per_deg"], d["compliance"],
                   d["flex_noise_deg"], d["force_noise_n"], seed, d.get("n_trials", 0))

    def __repr__(self) -> str:
        return (f"HandModel(c={np.round(self.contact_deg, 1).tolist()}, "
                f"k={np.round(self.stiffness, 3).tolist()})")


def _vec5(x, name: str) -> np.ndarray:
    v = np.broadcast_to(np.asarray(x, dtype=np.float64), (N_FINGERS,)).copy()
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite")
    return v


def fit_hand_model(trials: list[dict[str, Any]], touch_force_n: float = 0.3,
                   default_stiffness: np.ndarray | float = DEFAULT_STIFFNESS_N_PER_DEG,
                   default_compliance: float = DEFAULT_COMPLIANCE,
                   noise: tuple[float, float] = (0.5, 0.05), seed: int = 0) -> HandModel:
    """Fit per finger the contact angle c, stiffness k and compliance from grasp trials.

    Each trial is {"posture": (5, 2) commanded angles and force limits (NaN = none),
    "flex_deg": (5,), "fsr_n": (5,)}; malformed or non-finite trials are skipped. Past contact
    the model reads flex = c + compliance * (cmd - c) and force = k * (cmd - c). Trials on a
    loose object are noisy (it shifts as the other fingers push) and evaluator trials span a
    narrow range of commands, where a least-squares hinge on force alone trades c against k
    freely; so the fit is robust and uses both sensors, per finger:
    * the hand's servo stops advancing once the FSR reaches the posture's force limit, so a
      finger that read >= 90 % of its limit is censored (its command says nothing about k);
    * compliance: Theil-Sen slope of flex against command over uncensored contact trials
      (force >= touch_force_n), shrunk toward the default by its standard error (prior sd
      0.1), since a narrow spread of commands pins the slope down poorly;
    * c: median of (flex - compliance * cmd) / (1 - compliance) over uncensored contact
      trials (of flex - compliance * force / k over censored ones), kept below every contact
      command and above every free (no-force, unblocked) one;
    * k: median force / (cmd - c) over uncensored contact trials at least 2 deg past c
      (the hinge force = k * max(0, cmd - c) through the data), else the default;
    * no contact but the finger stopped short of its command (flex < cmd - 3 deg): c = that
      flex (the object blocks a phalanx without a fingertip reading);
    * nothing: c = 90 (closes freely in range) and the defaults.
    The model's step noise is `noise` (flex deg, force N): trial-to-trial scatter is placement
    and object motion, which the trainer covers by jittering c and k, not sensor noise. The
    residual RMS of the fit is kept in `fit_rms`. Few or no trials give the defaults.
    """
    c = np.full(N_FINGERS, DEFAULT_CONTACT_DEG)
    k = _vec5(default_stiffness, "default_stiffness")
    comp = np.full(N_FINGERS, float(default_compliance))
    rows = [r for r in (_trial_row(t) for t in trials or []) if r is not None]
    if rows:
        cmd, limit, flex, force = (np.array([r[j] for r in rows]) for j in range(4))
    else:
        cmd = limit = flex = force = np.zeros((0, N_FINGERS))
    res_flex, res_force = [], []
    for i in range(N_FINGERS):
        ci, fi, xi, li = cmd[:, i], force[:, i], flex[:, i], limit[:, i]
        touch = fi >= touch_force_n
        free = ~(np.isfinite(li) & (fi >= 0.9 * li - 0.05))
        fit = touch & free
        if not touch.any():
            blocked = free & (xi < ci - 3.0)
            if blocked.any():
                c[i] = float(np.median(xi[blocked]))
            continue
        if fit.sum() >= 3 and np.ptp(ci[fit]) >= 2.0:
            comp[i] = _shrunk_slope(ci[fit], xi[fit], comp[i], prior_sd=0.1)
        m = comp[i]
        if fit.any():
            c[i] = float(np.median((xi[fit] - m * ci[fit]) / (1.0 - m)))
        else:
            c[i] = float(np.median(xi[touch] - m * fi[touch] / k[i]))
        # Contact lies below every command that met force and above every free closure; a
        # finger that slid past the object can contradict the rest, and then loses the vote.
        hi = ci[fit].min() - 0.5 if fit.any() else ANGLE_MAX_DEG - 1.0
        lo = ci[free & ~touch & (xi >= ci - 3.0)]
        lo = lo[lo < hi]
        c[i] = float(np.clip(c[i], lo.max() if lo.size else ANGLE_MIN_DEG, hi))
        past = ci[fit] - c[i]
        if (past >= 2.0).any():
            k[i] = float(np.median(fi[fit][past >= 2.0] / past[past >= 2.0]))
        pf, pfor = _hinge(ci[fit], c[i], k[i], m)
        res_flex.append(xi[fit] - pf)
        res_force.append(fi[fit] - pfor)
    model = HandModel(c, np.clip(k, 0.01, 5.0), comp, noise[0], noise[1], seed, len(rows))
    model.fit_rms = (_rms(res_flex), _rms(res_force))
    return model


def _shrunk_slope(x: np.ndarray, y: np.ndarray, prior: float, prior_sd: float) -> float:
    """Theil-Sen slope of y on x (median of pairwise slopes, robust to a slipped finger),
    pulled toward `prior` by precision weighting with its standard error; within [0, 0.6]."""
    dx = x[None, :] - x[:, None]
    dy = y[None, :] - y[:, None]
    ok = np.triu(np.abs(dx) > 1e-9, 1)
    if not ok.any():
        return prior
    slope = float(np.median(dy[ok] / dx[ok]))
    res = y - np.median(y - slope * x) - slope * x
    sxx = float(np.sum((x - x.mean()) ** 2))
    se2 = float(np.sum(res * res)) / max(len(x) - 2, 1) / max(sxx, 1e-9)
    w = prior_sd**2 / (prior_sd**2 + se2)
    return float(np.clip(prior + w * (slope - prior), 0.0, 0.6))


def _trial_row(t: dict[str, Any]):
    """(cmd, force limit, flex, force), each (5,), from one trial dict; None if unusable."""
    try:
        posture = np.asarray(t["posture"], dtype=np.float64)
        flex = np.asarray(t["flex_deg"], dtype=np.float64).reshape(N_FINGERS)
        force = np.asarray(t["fsr_n"], dtype=np.float64).reshape(N_FINGERS)
    except (KeyError, TypeError, ValueError):
        return None
    if posture.shape == (N_FINGERS,):
        posture = np.stack([posture, np.full(N_FINGERS, np.nan)], axis=1)
    if posture.shape != (N_FINGERS, 2):
        return None
    cmd, limit = posture[:, 0], posture[:, 1]
    if not (np.isfinite(cmd).all() and np.isfinite(flex).all() and np.isfinite(force).all()):
        return None
    return np.clip(cmd, ANGLE_MIN_DEG, ANGLE_MAX_DEG), limit, flex, force


def _rms(parts: list[np.ndarray]) -> float:
    if not parts:
        return 0.0
    r = np.concatenate(parts)
    return float(np.sqrt(np.mean(r * r))) if r.size else 0.0


# ---------------------------------------------------------------------------------------
# Configuration, goal and discretisation
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GraspConfig:
    """Everything that shapes the grasp MDP and its training.

    Goal tolerance: a contact finger is at its goal when it touches (force >= touch_force_n)
    and |force - goal force| <= tol_force_n; a free finger when it does not touch and
    |flex - goal angle| <= tol_angle_deg. State bins per finger: flex at `flex_edges_deg`
    around the goal flex, for a force goal read relative to the sensed contact estimate
    (`_remember`: the touching flex less its creep, never below a free finger's flex);
    force: free (< touch_force_n), then at `force_edges_n` around the goal force (a free
    finger's goal uses 1, 2, 3.5 N instead), and near damage (>= safe_fraction * D); and
    whether the finger has touched since reset. Moves: +-big_step_deg, +-mid (the step that
    adds mid_force_n, at most mid_force_fraction of the goal force, on the model), +-fine
    (adds fine_force_n, within fine_step_bounds_deg; the upper bound for angle goals).
    Reward per finger and step: w_sim * (similarity - 1) + w_task * (task - task at goal)
    - step_cost, + goal_bonus on reaching the goal (episode end), - damage_penalty (episode
    end) when the force reaches the damage threshold, with
    similarity = exp(-((flex - goal flex)/sigma_a)^2/2 - ((force - goal force)/sigma_f)^2/2).
    In execution a touching finger never opens more than push_margin_deg below its flex
    (`_pushed_floor`). Once every finger is at its goal, `GraspPolicy.squeeze` closes each
    contact finger still more than squeeze_below_n under its target force by fine moves, for
    at most squeeze_steps steps, and lets go of a finger whose force drops by slip_drop_n or
    whose flex advances more than give_way_deg beyond its servo's move (the object moved).
    """

    tol_angle_deg: float = 3.0
    tol_force_n: float = 0.5
    touch_force_n: float = 0.3
    flex_edges_deg: tuple[float, ...] = (-30.0, -16.0, -8.0, -4.0, -1.5, 1.5, 4.0, 8.0, 16.0)
    force_edges_n: tuple[float, ...] = (-4.0, -2.0, -1.0, -0.5, 0.5, 1.0, 2.0)
    big_step_deg: float = 8.0
    mid_force_n: float = 1.2
    mid_force_fraction: float = 0.5
    fine_force_n: float = 0.4
    fine_step_bounds_deg: tuple[float, float] = (0.25, 2.0)
    free_margin_deg: float = 8.0
    safe_fraction: float = 0.9
    shield_stiffness_margin: float = 0.5
    shield_in_training: bool = True
    sigma_angle_deg: float = 10.0
    sigma_force_n: float = 1.0
    w_sim: float = 1.0
    w_task: float = 0.2
    step_cost: float = 0.05
    goal_bonus: float = 10.0
    damage_penalty: float = 50.0
    contact_jitter_deg: float = 6.0
    stiffness_jitter: float = 0.35
    parallel: int = 16
    exec_max_steps: int = 100
    damp_cycles: bool = True
    push_margin_deg: float = 4.0
    balance_fraction: float = 0.8
    squeeze_below_n: float = 0.25
    squeeze_steps: int = 8
    slip_drop_n: float = 0.05
    give_way_deg: float = 0.5
    wrap_gap_deg: float = 10.0
    td: TDConfig = field(default_factory=lambda: TDConfig(
        mu=0.3, mu_decay=0.9997, mu_min=0.05, gamma=0.95, epsilon=0.2,
        epsilon_decay=0.99962, epsilon_min=0.02, episodes=6000, max_steps=60))

    def __post_init__(self) -> None:
        positive = ("tol_angle_deg", "tol_force_n", "touch_force_n", "big_step_deg",
                    "mid_force_n", "mid_force_fraction", "fine_force_n", "sigma_angle_deg",
                    "sigma_force_n")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"GraspConfig.{name} must be > 0")
        if not 0.0 < self.safe_fraction <= 1.0:
            raise ValueError("GraspConfig.safe_fraction must be in (0, 1]")
        for name in ("flex_edges_deg", "force_edges_n"):
            edges = np.asarray(getattr(self, name), dtype=np.float64)
            if edges.ndim != 1 or len(edges) < 1 or np.any(np.diff(edges) <= 0):
                raise ValueError(f"GraspConfig.{name} must be strictly increasing")
        lo, hi = self.fine_step_bounds_deg
        if not 0 < lo <= hi <= self.big_step_deg:
            raise ValueError("GraspConfig.fine_step_bounds_deg must satisfy 0 < lo <= hi <= big")
        for name in ("shield_stiffness_margin", "step_cost", "w_task", "goal_bonus",
                     "damage_penalty", "contact_jitter_deg", "stiffness_jitter", "free_margin_deg",
                     "push_margin_deg", "balance_fraction", "squeeze_below_n", "squeeze_steps",
                     "slip_drop_n", "give_way_deg", "wrap_gap_deg"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"GraspConfig.{name} must be >= 0")
        if self.stiffness_jitter >= 1.0:
            raise ValueError("GraspConfig.stiffness_jitter must be < 1")
        if isinstance(self.squeeze_steps, bool) or not isinstance(self.squeeze_steps, int):
            raise ValueError(f"GraspConfig.squeeze_steps must be a whole number, got "
                             f"{self.squeeze_steps!r}")
        if self.parallel < 1 or self.exec_max_steps < 1:
            raise ValueError("GraspConfig.parallel and exec_max_steps must be >= 1")

    @property
    def n_flex_bins(self) -> int:
        return len(self.flex_edges_deg) + 1

    @property
    def n_force_bins(self) -> int:
        """Free, the bins of force_edges_n around the goal force, near damage."""
        return len(self.force_edges_n) + 3

    @property
    def n_states(self) -> int:
        """States per finger: flex bins x force bins x touched-since-reset (no, yes)."""
        return self.n_flex_bins * self.n_force_bins * 2

    @property
    def n_actions(self) -> int:
        return len(ACTION_NAMES)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["flex_edges_deg"] = list(self.flex_edges_deg)
        d["force_edges_n"] = list(self.force_edges_n)
        d["fine_step_bounds_deg"] = list(self.fine_step_bounds_deg)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GraspConfig:
        d = dict(d)
        d["td"] = TDConfig(**d["td"])
        d["flex_edges_deg"] = tuple(float(x) for x in d["flex_edges_deg"])
        d["force_edges_n"] = tuple(float(x) for x in d["force_edges_n"])
        d["fine_step_bounds_deg"] = tuple(float(x) for x in d["fine_step_bounds_deg"])
        return cls(**d)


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


def sensed_goal(goal: np.ndarray, trial: dict[str, Any] | None) -> np.ndarray:
    """The antibody as the hand sensed it on the trials it passed: median flex and force.

    An antibody is a servo command with force limits; what made it a good grasp is the state
    the hand reached with it (the servo overshoots a force limit, the object settles the
    flex), so that is what the policy should drive the hand to. The readings are the trial's
    own if it passed and its passed confirmations (`confirm_readings`); with none, the goal
    is the antibody as given.
    """
    g = np.asarray(goal, dtype=np.float64)
    readings = []
    if _passed(trial) and "flex_deg" in trial:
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
    """(5,) bool: force-goal fingers whose sensed flex lies more than wrap_gap_deg beyond where
    the fitted hinge says a finger pressing with that force settles.

    Such a grasp wrapped the fingers round an object pulled deeper into the hand (a 3 cm ball
    touched at 27 deg of flex, held at 58 deg). The policy, trained on the hinge, presses
    where the fingertips first touch and never pulls the object in.
    """
    spec = make_goal_spec(sensed, model, cfg)
    return spec.contact & (np.asarray(sensed)[:, 0] - spec.target[:, 0] > cfg.wrap_gap_deg)


def choose_goal(antibodies, trials: list, best_index: int, expected_reward, model: HandModel,
                cfg: GraspConfig) -> int:
    """The antibody to train on: the repertoire's best, unless more than one of its fingers is
    wrapped (`wrapped_fingers`); then the passed antibody of highest expected reward that is
    not, if any.

    One wrapped finger is left alone: on a thin cylinder a single finger's fit can be that far
    off and the grasp still holds.
    """
    def sensed(i: int) -> np.ndarray:
        return sensed_goal(np.asarray(antibodies[i], dtype=np.float64),
                           trials[i] if i < len(trials) else None)

    def wrapped(i: int) -> bool:
        return int(wrapped_fingers(sensed(i), model, cfg).sum()) > 1

    if best_index < 0 or not wrapped(best_index):
        return best_index
    passed = [i for i, t in enumerate(trials[: len(antibodies)]) if _passed(t)]
    reward_of = np.asarray(expected_reward, dtype=np.float64)
    for i in sorted(passed, key=lambda i: -reward_of[i]):
        if i != best_index and not wrapped(i):
            return i
    return best_index


def _passed(trial: dict[str, Any] | None) -> bool:
    return bool(trial and trial.get("success") and not trial.get("damage"))


def trial_rows(trials: list[dict]) -> list[dict]:
    """The evaluator's trial results as `fit_hand_model` rows (a force limit of None is NaN)."""
    rows = []
    for t in trials:
        if not t or "flex_deg" not in t:
            continue
        posture = np.array([[np.nan if v is None else v for v in row] for row in t["posture"]])
        rows.append(
            {
                "posture": posture,
                "flex_deg": np.asarray(t["flex_deg"], float),
                "fsr_n": np.asarray(t["fsr_n"], float),
            }
        )
    return rows


def train_on_repertoire(antibodies, trials: list, best_index: int, expected_reward,
                        algorithm: str = "sarsa", seed: int = 0,
                        task_reward: TaskReward | None = None,
                        config: GraspConfig | None = None):
    """Appendix lines 25-38 from a repertoire: fit the hand to its trials, choose the antibody
    (`choose_goal`) and train on it as the hand sensed it. Returns (policy, training log,
    the antibody's index, the fitted model); the trainer service and `coda bench grasp`
    both train this way."""
    cfg = config if config is not None else GraspConfig()
    model = fit_hand_model(trial_rows(trials), seed=seed)
    pick = choose_goal(antibodies, trials, best_index, expected_reward, model, cfg)
    goal = sensed_goal(antibodies[pick], trials[pick] if pick < len(trials) else None)
    policy, log = train_grasp_policy(goal, model, cfg, algorithm, seed, task_reward=task_reward)
    return policy, log, pick, model


def make_goal_spec(goal: np.ndarray, model: HandModel, cfg: GraspConfig) -> GoalSpec:
    """Reconcile the antibody with the model and build bins and moves around it.

    A finger whose goal force is at least touch_force_n and whose model contact angle can be
    reached becomes a force goal: target force = goal force (capped at safe_n - 1 N so the
    band stays clear of damage), target flex = where the model says it settles. Otherwise it
    is an angle goal kept free_margin_deg short of the model's contact angle.
    """
    g = np.asarray(goal, dtype=np.float64)
    if g.shape != (N_FINGERS, 2) or not np.all(np.isfinite(g)):
        raise ValueError(f"goal must be a finite (5, 2) posture, got shape {g.shape}")
    c, k, comp = model.contact_deg, model.stiffness, model.compliance
    safe = cfg.safe_fraction * DAMAGE_FORCE_N
    f_goal = np.clip(g[:, 1], 0.0, np.maximum(safe - 1.0, cfg.touch_force_n))
    # What the servo range can produce on most of the hands trained on (the model softened
    # and its contact delayed by half the training jitter); a softer hand may stop short.
    k_q = k * (1.0 - 0.5 * cfg.stiffness_jitter)
    c_q = c + 0.5 * cfg.contact_jitter_deg
    f_goal = np.minimum(f_goal, k_q * np.maximum(0.0, ANGLE_MAX_DEG - c_q) - cfg.tol_force_n)
    contact = (f_goal >= cfg.touch_force_n) & (c < ANGLE_MAX_DEG)
    # The thumb presses against the four fingers: it cannot build more force than they push
    # back, so a thumb goal above their share is never met (it rolls or slides the object).
    opposing = float(np.sum(np.where(contact[1:], f_goal[1:], 0.0)))
    if contact[0] and opposing > 0:
        f_goal[0] = max(min(f_goal[0], cfg.balance_fraction * opposing), cfg.touch_force_n)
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
    free_steps = np.array([1.0, 2.0, 3.5])[: len(rel)]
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
    shield_k = k * (1.0 + cfg.shield_stiffness_margin)
    return GoalSpec(g.copy(), target, contact, flex_edges, force_edges, deltas, shield_k, safe,
                    c.copy(), comp / k)


def _remember(touched, shift, flex, force, contact, contact_deg, flex_per_n, touch_n):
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
    knows how far the object is.
    """
    touching = force >= touch_n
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
    """Keep a touching finger from opening more than push_margin_deg below its flex.

    Its command already below its flex means the object, pushed by the other fingers, is
    pressing the finger open: on the hinge model the force is zero there whatever the command,
    so opening further cannot lower it and only lets the object go. The model never produces
    this state, so training is unaffected; at or past the safe force the shield's opening wins.
    """
    pushed = (force >= cfg.touch_force_n) & (force < safe_n)
    floor = np.minimum(cmd, flex - cfg.push_margin_deg)
    return np.where(pushed, np.maximum(nxt, floor), nxt)


# ---------------------------------------------------------------------------------------
# Policy
# ---------------------------------------------------------------------------------------


class GraspPolicy:
    """Trained per-finger Q tables plus the goal, bins and moves they were trained on.

    `act` is one closed-loop step: sensed flex and force in, next servo command out. A finger
    at its goal holds; the others take the greedy move of their table, capped by the shield.
    """

    def __init__(self, q: np.ndarray, spec: GoalSpec, config: GraspConfig,
                 algorithm: str = "sarsa", model: dict[str, Any] | None = None,
                 shield: bool = True) -> None:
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
        self.shield = shield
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
                                   s.contact_deg, s.flex_per_n, self.config.touch_force_n)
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
                                               self.config.touch_force_n)
        states = _discretise(flex, force, self._touched, self._shift, s.flex_edges,
                             s.force_edges)
        a = np.argmax(self.q[np.arange(N_FINGERS), states], axis=1)
        if self.config.damp_cycles:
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
        servo's force limits, `hold_limits`).

        `act` stops anywhere within +-tol_force_n; a finger that stopped at the low edge holds
        too lightly for some objects (a hexagonal prism slips out at 0.45 N of a 0.85 N goal).
        Fine moves under the force limit cannot overshoot far. A finger whose force drops while
        pressing has slid along the object, and one whose flex advances further than its servo
        moved has pushed the object (a small cube turns in the grasp): either is left where it
        is.
        """
        flex, force, cmd = _as5(flex_deg), _as5(fsr_n), _as5(current_cmd)
        cfg, s = self.config, self.spec
        if self._last_force is not None:
            self._pressing &= ~(force < self._last_force - cfg.slip_drop_n)
            # a finger on a held object flexes less than its servo moves; more, and it moved it
            gave_way = flex - self._last_flex > cmd - self._last_cmd + cfg.give_way_deg
            self._pressing &= ~gave_way
        self._last_force, self._last_flex, self._last_cmd = force, flex, cmd
        short = self._pressing & (force < s.target[:, 1] - cfg.squeeze_below_n)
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
        return cls(np.asarray(d["q"], dtype=np.float32), spec, cfg, str(d["algorithm"]),
                   dict(model) if model is not None else None, bool(d.get("shield", True)))


def _as5(x) -> np.ndarray:
    v = np.asarray(x, dtype=np.float64).reshape(-1)
    if v.shape != (N_FINGERS,):
        raise ValueError(f"expected 5 values, got {v.shape}")
    return v


# ---------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------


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
    touched, shift = _remember(touched, shift, flex, force, contact, c_nom, fpn,
                               cfg.touch_force_n)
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
        if cfg.shield_in_training:
            delta = _shield(delta, flex, force, cmd, spec.shield_k[finger], spec.safe_n[finger],
                            cfg.touch_force_n)
        cmd = np.clip(cmd + delta, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        flex, force = sense(cmd)
        touched, shift = _remember(touched, shift, flex, force, contact, c_nom, fpn,
                                   cfg.touch_force_n)
        damaged = force >= damage
        at_goal = _reached(flex, force, target, contact, cfg) & ~damaged
        posture = base_posture.copy()
        posture[rows, finger, 0] = flex
        posture[rows, finger, 1] = force
        e_a = (flex - target[:, 0]) / cfg.sigma_angle_deg
        e_f = (force - target[:, 1]) / cfg.sigma_force_n
        sim = np.exp(-0.5 * (e_a * e_a + e_f * e_f))
        r = (cfg.w_sim * (sim - 1.0) + cfg.w_task * (np.asarray(task(posture)) - task0)
             - cfg.step_cost + cfg.goal_bonus * at_goal - cfg.damage_penalty * damaged)
        s2 = finger * n_s + _discretise(flex, force, touched, shift, fe, te)
        steps += 1
        ret += r
        terminal = damaged | at_goal
        ended = terminal | (steps >= td.max_steps)
        a2 = agent.act_batch(s2, td.epsilon_at(ep_done[finger]))
        agent.mu = td.mu_at(ep_done.mean())
        agent.update_batch(s, a, r, s2, a2, terminal)
        if ended.any():
            idx = np.flatnonzero(ended)
            n_damage += int(damaged.sum())
            out_returns.append(ret[idx].copy())
            out_steps.append(steps[idx].copy())
            out_goal.append(at_goal[idx].copy())
            np.add.at(ep_done, finger[idx], 1)
            reset(idx)
            fl, fo = sense(cmd[idx], idx)
            flex[idx], force[idx] = fl, fo
            touched[idx], shift[idx] = _remember(
                np.zeros(len(idx), dtype=bool), np.zeros(len(idx)), fl, fo, contact[idx],
                c_nom[idx], fpn[idx], cfg.touch_force_n)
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


# ---------------------------------------------------------------------------------------
# Closed-loop execution
# ---------------------------------------------------------------------------------------


def run_closed_loop(policy: GraspPolicy, hand_step: Callable[[np.ndarray], tuple],
                    start_cmd: np.ndarray, max_steps: int | None = None) -> dict[str, Any]:
    """Read the hand, act, command, repeat until every finger is at goal or max_steps.

    `hand_step(cmd) -> (flex_deg, fsr_n)` sends a command and returns the settled reading
    (HandModel.step, or the bus client's command-and-read on the real simulator).
    """
    steps_cap = max_steps if max_steps is not None else policy.config.exec_max_steps
    cmd = np.clip(_as5(start_cmd), ANGLE_MIN_DEG, ANGLE_MAX_DEG)
    policy.reset()
    flex, force = hand_step(cmd)
    peak = np.asarray(force, dtype=np.float64).copy()
    done = False
    n = 0
    for n in range(steps_cap + 1):
        nxt, done = policy.act(flex, force, cmd)
        if done or n == steps_cap:
            break
        cmd = nxt
        flex, force = hand_step(cmd)
        peak = np.maximum(peak, force)
    return {"reached": done, "steps": n, "cmd": cmd, "flex_deg": np.asarray(flex),
            "fsr_n": np.asarray(force), "peak_force_n": peak,
            "damage": bool(np.any(peak >= DAMAGE_FORCE_N))}
