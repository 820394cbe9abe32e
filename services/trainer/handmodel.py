"""The hand model SARSA trains on: a per-finger series-elastic hinge fitted from grasp trials.

`fit_hand_model` fits per finger a contact angle c, a series-elastic stiffness k
(force = k * max(0, cmd - c)) and a compliance to the grasp trials the evaluator already ran;
SARSA trains on that model in a fraction of a second (services/trainer/training.py), with c and
k jittered every episode so the table copes with a real hand that differs from the fit.
`HandModel` is also a `Hand` (services/trainer/execute.py): `command(angles, force_limit)`
returns the settled reading, so the one closed loop that drives the live hand runs on it too.
docs/sarsa.md, *The hand model*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.ranges import ANGLE_MAX_DEG, ANGLE_MIN_DEG, N_FINGERS

DEFAULT_CONTACT_DEG = ANGLE_MAX_DEG  # no contact seen: assume the finger closes freely
# Defaults when trials say nothing: what services/hand's simulator measures (cube, cylinder)
# with its default HandParams: thumb about 0.17 N/deg, fingers about 0.045 N/deg, and the
# flex creeping about 0.3 deg per commanded degree past contact.
DEFAULT_STIFFNESS_N_PER_DEG = np.array([0.17, 0.045, 0.045, 0.045, 0.045])
DEFAULT_COMPLIANCE = 0.3


@dataclass(frozen=True)
class FitConfig:
    """The thresholds of `fit_hand_model` (docs/sarsa.md, *The hand model*).

    censor_fraction, censor_slack_n: a finger whose reading reached censor_fraction x its
        force limit - censor_slack_n is censored (the servo stopped advancing there).
    blocked_deg: a finger that never touched but stopped this far short of its command is
        blocked by the object at that flex.
    min_spread_deg: the compliance slope is fitted only over commands spread at least this far
        (and over at least 3 trials).
    compliance_prior_sd: sd of the prior on the compliance (the default) the slope is shrunk to.
    max_compliance: the fitted compliance is kept within [0, max_compliance].
    min_past_deg: the stiffness is fitted on trials at least this far past contact.
    stiffness_range: the fitted stiffness is kept within it (N/deg).
    noise: the model's step noise (flex deg, force N).
    """

    censor_fraction: float = 0.9
    censor_slack_n: float = 0.05
    blocked_deg: float = 3.0
    min_spread_deg: float = 2.0
    compliance_prior_sd: float = 0.1
    max_compliance: float = 0.6
    min_past_deg: float = 2.0
    stiffness_range: tuple[float, float] = (0.01, 5.0)
    noise: tuple[float, float] = (0.5, 0.05)

    def __post_init__(self) -> None:
        for name in ("censor_fraction", "compliance_prior_sd", "max_compliance"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"fit.{name} must be a finite number > 0, got "
                                 f"{getattr(self, name)!r}")
        for name in ("censor_slack_n", "blocked_deg", "min_spread_deg", "min_past_deg"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"fit.{name} must be a finite number >= 0, got "
                                 f"{getattr(self, name)!r}")
        lo, hi = self.stiffness_range
        if not 0 < lo <= hi:
            raise ValueError(f"fit.stiffness_range must satisfy 0 < lo <= hi, got {lo}, {hi}")
        if len(self.noise) != 2 or min(self.noise) < 0:
            raise ValueError(f"fit.noise must be two values >= 0, got {self.noise!r}")
        if self.max_compliance >= 1.0:
            raise ValueError(f"fit.max_compliance must be < 1, got {self.max_compliance}")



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

    def command(self, angles: np.ndarray, force_limit: np.ndarray | None = None) -> dict:
        """The `Hand` protocol (services/trainer/execute.py): command the servos, return the
        settled reading {"flex_deg", "fsr_n"}. A force limit stops a servo where the model's
        force reaches it, as the hand's servos do (NaN or None: no limit)."""
        cmd = np.clip(np.asarray(angles, dtype=np.float64), ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        if force_limit is not None:
            limit = np.asarray(force_limit, dtype=np.float64)
            stop = self.contact_deg + np.maximum(limit, 0.0) / self.stiffness
            cmd = np.where(np.isfinite(limit), np.minimum(cmd, stop), cmd)
        flex, force = self.step(cmd)
        return {"flex_deg": flex, "fsr_n": force}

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
                   noise: tuple[float, float] | None = None, seed: int = 0,
                   config: FitConfig | None = None) -> HandModel:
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
    The thresholds are `config` (FitConfig; the numbers above are its defaults).
    The model's step noise is `noise` (flex deg, force N; default config.noise): trial-to-trial
    scatter is placement and object motion, which the trainer covers by jittering c and k, not
    sensor noise. The residual RMS of the fit is kept in `fit_rms`. Few or no trials give the
    defaults.
    """
    fc = config if config is not None else FitConfig()
    noise = fc.noise if noise is None else noise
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
        free = ~(np.isfinite(li) & (fi >= fc.censor_fraction * li - fc.censor_slack_n))
        fit = touch & free
        if not touch.any():
            blocked = free & (xi < ci - fc.blocked_deg)
            if blocked.any():
                c[i] = float(np.median(xi[blocked]))
            continue
        if fit.sum() >= 3 and np.ptp(ci[fit]) >= fc.min_spread_deg:
            comp[i] = _shrunk_slope(ci[fit], xi[fit], comp[i], fc.compliance_prior_sd,
                                    fc.max_compliance)
        m = comp[i]
        if fit.any():
            c[i] = float(np.median((xi[fit] - m * ci[fit]) / (1.0 - m)))
        else:
            c[i] = float(np.median(xi[touch] - m * fi[touch] / k[i]))
        # Contact lies below every command that met force and above every free closure; a
        # finger that slid past the object can contradict the rest, and then loses the vote.
        hi = ci[fit].min() - 0.5 if fit.any() else ANGLE_MAX_DEG - 1.0
        lo = ci[free & ~touch & (xi >= ci - fc.blocked_deg)]
        lo = lo[lo < hi]
        c[i] = float(np.clip(c[i], lo.max() if lo.size else ANGLE_MIN_DEG, hi))
        past = ci[fit] - c[i]
        far = past >= fc.min_past_deg
        if far.any():
            k[i] = float(np.median(fi[fit][far] / past[far]))
        pf, pfor = _hinge(ci[fit], c[i], k[i], m)
        res_flex.append(xi[fit] - pf)
        res_force.append(fi[fit] - pfor)
    model = HandModel(c, np.clip(k, *fc.stiffness_range), comp, noise[0], noise[1], seed, len(rows))
    model.fit_rms = (_rms(res_flex), _rms(res_force))
    return model


def _shrunk_slope(x: np.ndarray, y: np.ndarray, prior: float, prior_sd: float,
                  max_slope: float = 0.6) -> float:
    """Theil-Sen slope of y on x (median of pairwise slopes, robust to a slipped finger),
    pulled toward `prior` by precision weighting with its standard error; within [0, max_slope]."""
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
    return float(np.clip(prior + w * (slope - prior), 0.0, max_slope))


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



def _as5(x) -> np.ndarray:
    v = np.asarray(x, dtype=np.float64).reshape(-1)
    if v.shape != (N_FINGERS,):
        raise ValueError(f"expected 5 values, got {v.shape}")
    return v

