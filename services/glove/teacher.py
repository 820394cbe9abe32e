"""A synthetic teacher: seeded human demonstrations for any object, as glove recordings.

A demonstration follows the chapter's protocol (section 6): the person reaches with the hand
open, closes on the object, holds it still (the stable window that becomes the antigen), and
may let go. What the glove reports is shaped by three things, all seeded:

- the object (`hold_posture`): the fingertip sweeps an arc of about L * flex to cover the gap
  between the open fingertip and the object's surface, `REACH_GAP_M - half_width`; so the flex
  is `FLEX_PER_SWEEP * gap / L`. A human finger (L = 1.3..1.5 x the robot's 9 cm) needs less
  flex than the robot's for the same object, and a smaller object needs more. A 5 cm object
  gives a person about 25..45 deg; fingers beyond the object's height do not touch it and
  curl further without force. The shape bends the pattern: a sphere evens the fingers out, a
  cube keeps them flatter. Forces: the fingers share the grip force needed to hold the mass
  with a human safety margin (0.5..3 N each), and the thumb opposes them all (the largest).
- the person (`Person`): hand size, finger habits, grip strength, tremor (8..12 Hz), drift,
  speed, and their glove's calibration error (gain and offset per finger) and sensor noise.
- the demonstration seed: timing, phases and noise draws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.glove.recording import Recording, write_csv
from shared.objects import ObjectSpec, parse_object_spec
from shared.ranges import (
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    FORCE_MAX_N,
    FORCE_MIN_N,
    N_FINGERS,
)

__all__ = ["Person", "Recording", "demonstrate", "hold_posture", "sweep_flex_deg", "write_csv"]

ROBOT_FINGER_M = 0.09
REACH_GAP_M = 0.0566  # open fingertip to the object's centre plane, for an object in the hand
FLEX_PER_SWEEP = 151.5  # deg of mean joint flex per (gap / finger length)
# Relative to the middle finger: length, and the share of the gap (the thumb starts closer).
FINGER_LENGTH = np.array([0.80, 0.92, 1.00, 0.95, 0.78])
FINGER_GAP = np.array([0.70, 1.00, 1.00, 0.95, 0.85])
# Lateral place of each finger's pad relative to the middle finger, in finger pitches; the
# thumb opposes at the centre.
FINGER_PLACE = np.array([0.0, -1.0, 0.0, 1.0, 2.0])
FINGER_PITCH_M = 0.02
FREE_CURL_DEG = 8.0  # a finger past the object's edge curls this much further, unloaded
# Share of the fingers' grip force per finger (index..little), before contact weighting.
FORCE_SHARE = np.array([0.35, 0.33, 0.20, 0.12])
SHAPE_FLEX = {"cube": 0.90, "hexprism": 0.95, "cylinder": 1.0, "sphere": 1.05}
SHAPE_EVEN = {"sphere": 0.5}  # how far the fingers' flex is pulled to their mean
GRAVITY = 9.81
# The glove a person wears sets the sample rate; seeds cycle through them so that any three
# consecutive people cover 50, 60 and 100 Hz.
GLOVE_RATES_HZ = (50.0, 100.0, 60.0)
FLEX_RANGE_DEG = (5.0, 85.0)


def sweep_flex_deg(half_width_m: float, finger_length_m: float, gap_share: float = 1.0) -> float:
    """Mean joint flex for a finger of this length to reach an object of this half-width."""
    gap = max(REACH_GAP_M * gap_share - half_width_m, 0.0)
    return float(np.clip(FLEX_PER_SWEEP * gap / finger_length_m, *FLEX_RANGE_DEG))


@dataclass(frozen=True, eq=False)
class Person:
    """One seeded teacher: their hand, their habits, and their glove's calibration error."""

    seed: int
    name: str
    glove: str
    hand_scale: float  # middle finger length / ROBOT_FINGER_M, 1.3..1.5
    finger_length: np.ndarray  # (5,) m
    flex_habit_deg: np.ndarray  # (5,) personal posture bias
    grip: float  # grip strength factor
    angle_gain: np.ndarray  # (5,) glove calibration error: reading = gain * angle + offset
    angle_offset_deg: np.ndarray  # (5,)
    force_gain: np.ndarray  # (5,)
    noise_deg: float  # white sensor noise std
    noise_n: float
    tremor_deg: float  # physiological tremor amplitude
    tremor_hz: float
    tremor_force: float  # force tremor as a fraction of the force
    drift_deg_s: float  # slow drift during the hold (sign per finger)
    creep_per_s: float  # FSR creep under constant load, fraction per second
    spike_rate: float  # glitches per sample per channel
    rate_hz: float
    close_s: float  # time to close the hand

    @classmethod
    def from_seed(cls, seed: int) -> Person:
        rng = np.random.default_rng([int(seed), 0x70657273])
        hand_scale = rng.uniform(1.3, 1.5)
        lengths = ROBOT_FINGER_M * hand_scale * FINGER_LENGTH * rng.uniform(0.96, 1.04, N_FINGERS)
        return cls(
            seed=int(seed),
            name=f"p{seed}",
            glove=f"sim-glove-{seed}",
            hand_scale=float(hand_scale),
            finger_length=lengths,
            flex_habit_deg=rng.uniform(-3.0, 3.0, N_FINGERS),
            grip=float(rng.uniform(0.8, 1.25)),
            angle_gain=rng.uniform(0.85, 1.15, N_FINGERS),
            angle_offset_deg=rng.uniform(-8.0, 6.0, N_FINGERS),
            force_gain=rng.uniform(0.7, 1.3, N_FINGERS),
            noise_deg=float(rng.uniform(0.15, 0.5)),
            noise_n=float(rng.uniform(0.01, 0.05)),
            tremor_deg=float(rng.uniform(0.2, 0.6)),
            tremor_hz=float(rng.uniform(8.0, 12.0)),
            tremor_force=float(rng.uniform(0.01, 0.04)),
            drift_deg_s=float(rng.uniform(0.0, 0.6)),
            creep_per_s=float(rng.uniform(0.0, 0.03)),
            spike_rate=float(rng.uniform(0.0, 0.002)),
            rate_hz=GLOVE_RATES_HZ[int(seed) % len(GLOVE_RATES_HZ)],
            close_s=float(rng.uniform(0.4, 0.8)),
        )

    def glove_reading(
        self, angles: np.ndarray, forces: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """What this person's glove reports for true angles and forces, saturated at the range."""
        read_angles = np.clip(
            self.angle_gain * angles + self.angle_offset_deg, ANGLE_MIN_DEG, ANGLE_MAX_DEG
        )
        read_forces = np.clip(self.force_gain * forces, FORCE_MIN_N, FORCE_MAX_N)
        return read_angles, read_forces


def _contact(obj: ObjectSpec) -> np.ndarray:
    """Per finger 0..1: how much of its pad lands on the object, from the object's height."""
    reach = obj.height / 2 + FINGER_PITCH_M / 2
    return np.clip((reach - np.abs(FINGER_PLACE) * FINGER_PITCH_M) / (FINGER_PITCH_M / 2), 0.0, 1.0)


def hold_posture(obj: ObjectSpec, person: Person) -> np.ndarray:
    """The true (5, 2) posture this person holds the object with: flex deg, force N."""
    r = obj.half_width
    flex = np.array(
        [sweep_flex_deg(r, person.finger_length[i], FINGER_GAP[i]) for i in range(N_FINGERS)]
    )
    flex *= SHAPE_FLEX.get(obj.shape, 1.0)
    even = SHAPE_EVEN.get(obj.shape, 0.0)
    flex[1:] = (1 - even) * flex[1:] + even * flex[1:].mean()
    contact = _contact(obj)
    flex += (1 - contact) * FREE_CURL_DEG + person.flex_habit_deg
    share = FORCE_SHARE * contact[1:]
    share = share / share.sum() if share.sum() > 0 else FORCE_SHARE
    friction = max(obj.friction, 0.2)
    grip_total = person.grip * (1.5 + 1.5 * obj.mass * GRAVITY / friction)
    forces = np.zeros(N_FINGERS)
    forces[1:] = np.where(contact[1:] > 0, np.clip(grip_total * share, 0.5, 3.0), 0.0)
    forces[1:] *= contact[1:]
    forces[0] = np.clip(0.8 * forces[1:].sum(), 0.5, 6.0)
    flex = np.clip(flex, *FLEX_RANGE_DEG)
    return np.column_stack([flex, forces])


def _min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def demonstrate(
    obj: ObjectSpec | str, person: Person, seed: int, release: bool | None = None
) -> Recording:
    """A seeded demonstration recording (n, 11) of `person` grasping `obj`, about 3..5 s.

    Phases: rest, open (pre-shape), close (minimum jerk, fingers slightly staggered), squeeze
    (force builds), hold (tremor, drift, creep), and unless `release` is False (None: seeded,
    three times in four) release and rest. `meta` carries the phase times, the true hold
    posture and the noise-free glove reading of it (`hold_glove`: what the antigen should be).
    """
    if isinstance(obj, str):
        obj = parse_object_spec(obj)
    rng = np.random.default_rng([int(seed), person.seed, 0x64656D6F])
    target = hold_posture(obj, person)
    flex_hold, force_hold = target[:, 0], target[:, 1]
    relaxed = rng.uniform(12.0, 18.0, N_FINGERS)
    opened = rng.uniform(2.0, 6.0, N_FINGERS)
    t_open = rng.uniform(0.4, 0.7)
    t_close = t_open + 0.3
    close_s = person.close_s * rng.uniform(0.9, 1.1)
    delay = rng.uniform(0.0, 0.06, N_FINGERS)
    t_contact = t_close + close_s + delay
    squeeze_s, squeeze_deg = 0.3, rng.uniform(1.5, 3.0) * (force_hold > 0)
    t_hold = float(t_contact.max() + squeeze_s)
    hold_s = rng.uniform(1.6, 2.4)
    t_release = t_hold + hold_s
    release = bool(rng.random() < 0.75) if release is None else release
    t_end = t_release + (rng.uniform(0.7, 1.0) if release else rng.uniform(0.05, 0.15))

    dt = 1.0 / person.rate_hz
    t = np.arange(0.0, t_end, dt)[:, None]
    # true flex: relaxed -> opened -> closed on the object -> squeezed -> (released)
    flex = relaxed + (opened - relaxed) * _min_jerk((t - t_open) / 0.3)
    flex = flex + (flex_hold - squeeze_deg - opened) * _min_jerk((t - t_close - delay) / close_s)
    flex = flex + squeeze_deg * _min_jerk((t - t_contact) / squeeze_s)
    force = force_hold * _min_jerk((t - t_contact) / squeeze_s)
    if release:
        flex = flex + (relaxed - flex_hold) * _min_jerk((t - t_release - 0.1) / 0.45)
        force = force * (1 - _min_jerk((t - t_release) / 0.15))
    held = (t >= t_hold) & (t < t_release)
    since = np.clip(t - t_hold, 0.0, hold_s)
    drift = (
        person.drift_deg_s * rng.choice([-1.0, 1.0], N_FINGERS) * rng.uniform(0.3, 1.0, N_FINGERS)
    )
    flex = flex + drift * since * (t >= t_hold)
    loaded = force > 0
    force = force * (1 + person.creep_per_s * np.clip(t - t_contact, 0.0, None) * loaded)
    phase = rng.uniform(0, 2 * math.pi, N_FINGERS)
    tremor = np.sin(2 * math.pi * person.tremor_hz * t + phase)
    flex = flex + person.tremor_deg * tremor
    force = force * (1 + person.tremor_force * tremor)

    angles, forces = person.glove_reading(flex, force)
    angles = angles + rng.normal(0.0, person.noise_deg, angles.shape)
    forces = forces + rng.normal(0.0, person.noise_n, forces.shape) * (forces > 0)
    _add_spikes(rng, person, angles, 8.0, 20.0)
    _add_spikes(rng, person, forces, 1.0, 3.0, only=forces > 0)
    angles = np.clip(angles, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
    forces = np.clip(forces, FORCE_MIN_N, FORCE_MAX_N)

    hold_angles, hold_forces = person.glove_reading(flex_hold, force_hold)
    frames = np.column_stack([t[:, 0], angles, forces])
    meta = {
        "seed": int(seed),
        "rate_hz": person.rate_hz,
        "phases_s": {
            "open": float(t_open),
            "close": float(t_close),
            "hold": t_hold,
            "release": float(t_release) if release else None,
            "end": float(frames[-1, 0]),
        },
        "held_frames": int(held.sum()),
        "hold_true": target,
        "hold_glove": np.column_stack([hold_angles, hold_forces]),
    }
    return Recording(
        frames,
        source=f"teacher:{obj}:{person.name}:seed={seed}",
        object=str(obj),
        person=person.name,
        glove=person.glove,
        meta=meta,
    )


def _add_spikes(rng, person: Person, values: np.ndarray, lo: float, hi: float, only=None) -> None:
    """Isolated glitches of one or two samples, the kind a loose connector gives."""
    hits = rng.random(values.shape) < person.spike_rate
    if only is not None:
        hits &= only
    rows, cols = np.nonzero(hits)
    for r, c in zip(rows, cols, strict=True):
        size = rng.uniform(lo, hi) * rng.choice([-1.0, 1.0])
        values[r : r + int(rng.integers(1, 3)), c] += size
