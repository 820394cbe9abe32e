"""A synthetic teacher: seeded human demonstrations for any object, as glove recordings.

A demonstration follows the chapter's protocol (section 6): the person reaches with the hand
open, closes on the object, holds it still (the stable window that becomes the antigen), and
may let go. What the glove reports is shaped by four things, all seeded:

- the object's size (`sweep_flex_deg`): the fingertip sweeps an arc of about L * flex to cover
  the gap between the open fingertip and the object's surface, `REACH_GAP_M - half_width`; so
  the flex is `FLEX_PER_SWEEP * gap / L`. A human finger (L = 1.3..1.5 x the robot's 9 cm)
  needs less flex than the robot's for the same object, and a smaller object needs more. Size
  moves all the fingers together.
- the object's shape (`GRASPS`, `hold_posture`): how a hand wraps it, which sets the pattern
  across the fingers. A cube is held on its flats with the fingers straight at the distal
  joints, the thumb flat on the opposite face and the little finger hooked over the bottom
  edge; a cylinder is wrapped by all four fingers at one flex, the little finger included; a
  sphere narrows above and below the equator, so the index, ring and little fingers curl much
  further than the middle; a hexagonal prism is wrapped like a cylinder but its flats make the
  flex step-like (index and middle on one flat, ring and little one corner further round).
  Forces: the grip needed to hold the mass with a human safety margin, shared across the
  fingers that touch as that grasp loads them (0.5..3 N each), the thumb opposing them all
  (the largest).
- the person (`Person`): hand size, finger habits, grip strength, tremor (8..12 Hz), drift,
  speed, how much their repeated grasps vary, and the residual error of their glove's
  calibration (gain and offset per finger) and its sensor noise.
- the demonstration seed: this grasp's hand placement (a few degrees per finger and a few
  tenths of a newton off the person's typical posture), timing, phases and noise draws.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.glove.recording import Recording, write_csv
from shared.objects import ObjectSpec, parse_object_spec
from shared.ranges import (
    ANGLE_MAX_DEG,
    DAMAGE_FORCE_N,
    ANGLE_MIN_DEG,
    FORCE_MAX_N,
    FORCE_MIN_N,
    N_FINGERS,
    int_at_least,
)

__all__ = [
    "GRASPS",
    "Grasp",
    "Person",
    "Recording",
    "demonstrate",
    "hold_posture",
    "sweep_flex_deg",
    "trial_posture",
    "write_csv",
]

ROBOT_FINGER_M = 0.09
REACH_GAP_M = 0.0566  # open fingertip to the object's centre plane, for an object in the hand
FLEX_PER_SWEEP = 151.5  # deg of mean joint flex per (gap / finger length)
# Relative to the middle finger: length, and the share of the gap (the thumb starts closer).
FINGER_LENGTH = np.array([0.80, 0.92, 1.00, 0.95, 0.78])
FINGER_GAP = np.array([0.85, 1.00, 1.00, 0.95, 0.85])
# Fingertip pads of index..little, adducted, relative to the middle of the four: in pitches of
# FINGER_PITCH_M (at hand scale 1.4; it scales with the hand). The hand centres them on the
# object's height; the thumb opposes at the centre.
FINGER_PLACE = np.array([-1.5, -0.5, 0.5, 1.5])
FINGER_PITCH_M = 0.016
FREE_CURL_DEG = 8.0  # a finger that misses the object curls this much further, unloaded
FULL_CONTACT = 0.25  # a pad this much on the object (at an edge) presses as if fully on it
GRAVITY = 9.81
MIN_FINGER_FORCE_N = 0.5
MAX_FINGER_FORCE_N = 3.0
MAX_THUMB_FORCE_N = 4.5
# The glove a person wears sets the sample rate; seeds cycle through them so that any three
# consecutive people cover 50, 60 and 100 Hz.
GLOVE_RATES_HZ = (50.0, 100.0, 60.0)
FLEX_RANGE_DEG = (5.0, 85.0)


@dataclass(frozen=True)
class Grasp:
    """How a hand wraps one kind of object: the pattern across the fingers (thumb..little).

    flex = wrap[i] * the finger's sweep flex (after `pair`/`even`), index..little; the thumb's
    flex is the person's (`Person.thumb_wrap`, drawn per person, not written per grasp).
    Forces: what the object needs (`grip_needed_n`) x the person's margin, shared as `share`
    over index..little (0: the finger does not touch and curls `curl` of a full close), the
    thumb pressing `thumb_ratio` x their sum.
    """

    name: str
    wrap: tuple[float, float, float, float]
    share: tuple[float, float, float, float]
    thumb_ratio: float
    grip: float = 1.0
    even: float = 0.0  # pull index..little towards their mean flex (one radius wraps them all)
    pair: bool = False  # index+middle and ring+little settle on one flat each: equal flex
    latitude_deg: tuple[float, float, float, float] | None = None  # sphere: where each touches
    curl: float = 0.0  # a finger that does not touch: this share of a full close (+ habit)


# The person's typical grasp of each primitive shape. Size enters through the sweep flex (all
# the fingers together); the shape through these factors (the pattern across the fingers).
# Typical true flex deg / force N of an average person, thumb..little, at the shipped sizes:
#   cube:0.05            10/3.6  30/1.3  29/1.2  30/0.7  47/0.5
#   hexprism:0.028x0.05  16/2.8  33/0.8  33/0.8  55/1.0  55/0.8
#   sphere:0.027         18/3.0  57/0.7  32/1.3  54/0.8  62/0.5
#   cylinder:0.025x0.06  19/2.1  54/0.9  54/0.9  53/0.8  53/0.7
# In every grasp the thumb, short and opposing with its pad, flexes least (8..25 deg): the
# robot's thumb must close to 30..40 deg to reach the same objects, so a raw demonstration is
# too open for the robot hand.
GRASPS: dict[str, Grasp] = {
    # Prismatic grasp on the flats: pads on one face, the thumb on the opposite one. Flat faces
    # keep index..ring straight at the distal joints (0.72..0.80 of the sweep: the knuckle bends,
    # the pad lies flat) and the thumb nearly straight (0.30); the little finger, below the
    # face, hooks over the bottom edge and corner (1.30), lightly loaded. Fingertips only, no
    # palm: a firmer grip (1.1), the thumb opposing all of it (1.0).
    "cube": Grasp(
        "prismatic on flats",
        wrap=(0.72, 0.76, 0.80, 1.30),
        share=(0.36, 0.34, 0.20, 0.10),
        thumb_ratio=1.0,
        grip=1.1,
    ),
    # Medium wrap from the side (6 cm tall): palm contact, all four fingers wrap the same
    # radius, so they flex alike (pulled 0.8 of the way to their mean) and much further than
    # on flats (1.40); the little finger touches and pushes (share 0.21). The thumb wraps round
    # the far side (0.55); the palm takes part of the load, so the thumb presses least (0.65).
    "cylinder": Grasp(
        "medium wrap",
        wrap=(1.40, 1.40, 1.40, 1.40),
        share=(0.27, 0.27, 0.25, 0.21),
        thumb_ratio=0.65,
        even=0.8,
    ),
    # Power sphere: the middle finger on the equator, the index 45 deg above it, the ring 50
    # deg and the little 60 deg below, each reaching the narrower circle R cos(latitude) there,
    # so index, ring and little curl much further than the middle (1.15 of their sweep: the
    # surface curves both ways), and the middle, along the widest circle, less (0.90). The
    # middle presses hardest (share 0.40); the little finger cups the ball from below. The thumb
    # wraps over the top (0.58, more than on a flat).
    "sphere": Grasp(
        "power sphere",
        wrap=(1.15, 0.90, 1.15, 1.15),
        share=(0.22, 0.40, 0.24, 0.14),
        thumb_ratio=0.9,
        grip=1.05,
        latitude_deg=(45.0, 0.0, -50.0, -60.0),
    ),
    # Wrapped like a cylinder, but the flats make the flex step-like: a phalanx lies flat on a
    # face and the finger bends at the corners, so the index and middle settle together on one
    # flat (equal flex, 0.80: straight like the cube's) and the ring and little together on the
    # next flat, one 60-degree corner further round (1.45). The thumb lies on a flat (0.45). The
    # corners press into the ring and little fingers (shares 0.30, 0.22).
    "hexprism": Grasp(
        "wrap on flats",
        wrap=(0.80, 0.80, 1.45, 1.45),
        share=(0.24, 0.24, 0.30, 0.22),
        thumb_ratio=0.8,
        grip=1.1,
        pair=True,
    ),
}
# Meshes and URDFs: a plain reach with the thumb 0.7 of a wrap, forces shared by contact.
DEFAULT_GRASP = Grasp(
    "reach", wrap=(1.0, 1.0, 1.0, 1.0), share=(0.35, 0.33, 0.20, 0.12), thumb_ratio=0.8
)
# Precision and lateral grasps (shared.objects.grasp_type: small, thin or flat objects):
# only some pads touch; the other fingers curl out of the way, unloaded.
PRECISION_GRASPS: dict[str, Grasp] = {
    # thumb and index pads; middle..little tucked towards the palm
    "pinch": Grasp("pinch", wrap=(1.0, 1.0, 1.0, 1.0), share=(1.0, 0, 0, 0), thumb_ratio=1.0,
                   curl=0.55),
    # thumb, index and middle pads (a pen, a marker held to write); ring and little curled
    "tripod": Grasp("tripod", wrap=(1.0, 1.0, 1.0, 1.0), share=(0.55, 0.45, 0, 0),
                    thumb_ratio=1.0, curl=0.6),
    # the thumb pad presses the object onto the side of the curled index (a key, a card)
    "lateral": Grasp("lateral", wrap=(1.6, 1.0, 1.0, 1.0), share=(1.0, 0, 0, 0),
                     thumb_ratio=1.0, curl=0.7),
}
FULL_CLOSE_DEG = 85.0  # a finger closed on nothing
BREAK_SHARE = 0.6  # people stay well below what crushes an object: at most this share of it
REPEAT_BREAK_SHARE = 0.9  # ... and one take's variation never reaches it (above about
# 1.7 N of break force the variation cannot reach this share anyway)
DAMAGE_SHARE = 0.85  # ... and below the robot hand's damage threshold (shared.ranges)


def grasp_for(obj: ObjectSpec) -> tuple[str, Grasp]:
    """The grasp type people use for the object (shared.objects.grasp_type) and its pattern:
    a power grasp wraps as the shape asks (GRASPS), the others are PRECISION_GRASPS."""
    kind = _grasp_type(obj)
    if kind in PRECISION_GRASPS:
        return kind, PRECISION_GRASPS[kind]
    return kind, GRASPS.get(obj.shape, DEFAULT_GRASP)


def _grasp_type(obj: ObjectSpec) -> str:
    try:
        from shared.objects import grasp_type
    except ImportError:  # an objects module without grasp types: everything is a wrap
        return "power"
    return grasp_type(obj)


def grip_needed_n(obj: ObjectSpec) -> float:
    """The thumb's normal force that holds the object's weight by friction on both sides of
    it (two contacts, m g / (2 mu)), plus the newton people use on even the lightest object."""
    friction = max(obj.friction, 0.2)
    return 1.0 + obj.mass * GRAVITY / (2 * friction)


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
    angle_gain: np.ndarray  # (5,) calibration residual: reading = gain * angle + offset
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
    repeat_deg: float = 0.0  # trial-to-trial variation of the hold, std per finger (deg)
    repeat_n: float = 0.0  # ... and of each loaded fingertip's force (N)
    thumb_wrap: float = 0.55  # how far the thumb opposes: a share of its sweep flex
    margin: float = 1.6  # grip force over what the object needs (people: 1.3..2.2)
    rest_n: np.ndarray = field(default_factory=lambda: np.zeros(N_FINGERS))  # pressure at rest

    @classmethod
    def from_seed(cls, seed: int) -> Person:
        int_at_least("person seed", seed, 0)  # numpy would only say "expected non-negative"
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
            # What the glove source's per-person calibration (open hand = 0 deg, fist = 90 deg,
            # known weights on each FSR) leaves: the open hand is flat only to a few degrees,
            # the fist's mean flex is 90 deg to a few percent, the fingertip meets the FSR a
            # little off centre.
            angle_gain=rng.uniform(0.94, 1.06, N_FINGERS),
            angle_offset_deg=rng.uniform(-3.0, 3.0, N_FINGERS),
            force_gain=rng.uniform(0.88, 1.12, N_FINGERS),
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
            # Trial to trial (demonstrate's seed): where the hand lands on the object moves
            # each finger's flex by about 2 deg and its force by a tenth or two of a newton.
            repeat_deg=float(rng.uniform(1.5, 2.2)),
            repeat_n=float(rng.uniform(0.1, 0.2)),
            **_mismatch(int(seed)),
        )

    def glove_reading(
        self, angles: np.ndarray, forces: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """What this person's glove reports for true angles and forces, saturated at the range:
        the calibration residual, and the pressure its sensors read with no load (`rest_n`)."""
        read_angles = np.clip(
            self.angle_gain * angles + self.angle_offset_deg, ANGLE_MIN_DEG, ANGLE_MAX_DEG
        )
        read_forces = np.clip(self.force_gain * forces + self.rest_n, FORCE_MIN_N, FORCE_MAX_N)
        return read_angles, read_forces


def _mismatch(seed: int) -> dict:
    """The person-robot mismatch beyond hand size, drawn from its own stream (so that the other
    draws of a seed stay as they were): thumb opposition, grip margin, glove pressure at rest.

    Thumb opposition: people oppose the thumb from barely (0.35 of its sweep) to fully (1.3);
    the robot's thumb needs about 30..40 deg, so some people's raw demonstration reaches it
    and most do not. Margin: 1.3..2.2 x the force an object needs (grip-force studies put a
    person's safety margin there). Pressure at rest: a real glove's thumb sensor reads
    0.3..1.0 N with the hand open (a VMG30 does), the others up to 0.15 N.
    """
    rng = np.random.default_rng([seed, 0x6D69736D])
    return {
        "thumb_wrap": float(rng.uniform(0.35, 1.3)),
        "margin": float(rng.uniform(1.3, 2.2)),
        "rest_n": np.r_[rng.uniform(0.3, 1.0), rng.uniform(0.0, 0.15, N_FINGERS - 1)],
    }


def _contact(obj: ObjectSpec, person: Person) -> np.ndarray:
    """Per finger index..little, 0..1: how much of its pad lands on the object's height (the
    hand centres the four pads on it). On a sphere every finger wraps the ball."""
    if obj.shape == "sphere":
        return np.ones(N_FINGERS - 1)
    pitch = FINGER_PITCH_M * person.hand_scale / 1.4
    reach = obj.height / 2 + pitch / 2
    return np.clip((reach - np.abs(FINGER_PLACE) * pitch) / pitch, 0.0, 1.0)


def hold_posture(obj: ObjectSpec, person: Person) -> np.ndarray:
    """The (5, 2) posture, flex deg and force N, this person typically holds the object with.

    The grasp type follows the object (`grasp_for`); the force follows what the object needs
    (`grip_needed_n`) times the person's margin, capped well below its break force and the
    robot hand's damage threshold. One demonstration varies around it by the person's
    `repeat_deg`/`repeat_n` (`demonstrate`).
    """
    kind, grasp = grasp_for(obj)
    half_width = np.full(N_FINGERS, obj.half_width)
    if grasp.latitude_deg is not None:
        half_width[1:] = obj.size[0] * np.cos(np.radians(grasp.latitude_deg))
    flex = np.array(
        [
            sweep_flex_deg(half_width[i], person.finger_length[i], FINGER_GAP[i])
            for i in range(N_FINGERS)
        ]
    )
    if grasp.pair:
        flex[1:3] = flex[1:3].mean()
        flex[3:5] = flex[3:5].mean()
    flex[1:] = (1 - grasp.even) * flex[1:] + grasp.even * flex[1:].mean()
    flex[1:] *= np.array(grasp.wrap)
    flex[0] *= person.thumb_wrap
    share = np.array(grasp.share, dtype=float)
    if kind == "power":
        # A pad a quarter on the object (at an edge) grips as well as one fully on it; a
        # finger past the edge curls further, unloaded.
        hold = np.clip(_contact(obj, person) / FULL_CONTACT, 0.0, 1.0)
        flex[1:] += (1 - hold) * FREE_CURL_DEG
        share = share * hold
    touch = share > 0
    # the fingers a precision grasp leaves out curl out of the way; in a power grasp a finger
    # past the object's edge keeps its curl from above
    free = flex[1:] if kind == "power" else grasp.curl * FULL_CLOSE_DEG
    flex[1:] = np.where(touch, flex[1:], free)
    flex = np.clip(flex + person.flex_habit_deg, *FLEX_RANGE_DEG)

    share = share / share.sum() if share.sum() > 0 else np.array(grasp.share)
    thumb = person.margin * grip_needed_n(obj) * grasp.grip
    forces = np.zeros(N_FINGERS)
    forces[1:] = np.where(touch, np.maximum(thumb / grasp.thumb_ratio * share, 0.3), 0.0)
    forces[0] = grasp.thumb_ratio * forces[1:].sum()
    cap = DAMAGE_SHARE * DAMAGE_FORCE_N
    if getattr(obj, "break_n", None) is not None:
        cap = np.minimum(cap, BREAK_SHARE * obj.break_n)
    forces = np.minimum(forces, cap)
    return np.column_stack([flex, forces])


def _bounded_normal(rng: np.random.Generator) -> np.ndarray:
    """Five standard normal draws clipped at +-2.5: a hand lands within a few degrees."""
    return np.clip(rng.normal(0.0, 1.0, N_FINGERS), -2.5, 2.5)


def trial_posture(obj: ObjectSpec, person: Person, seed: int) -> np.ndarray:
    """This demonstration's hold: the person's typical posture moved by where the hand lands on
    the object this time, seeded by the demonstration seed: each finger's flex by N(0,
    `repeat_deg`) and each loaded fingertip's force by N(0, `repeat_n`), both clipped at 2.5
    standard deviations."""
    typical = hold_posture(obj, person)
    rng = np.random.default_rng([int(seed), person.seed, 0x706C6163])
    flex = typical[:, 0] + person.repeat_deg * _bounded_normal(rng)
    loaded = typical[:, 1] > 0
    forces = typical[:, 1] + person.repeat_n * _bounded_normal(rng) * loaded
    # a pad presses at least 0.3 N, or less where the object's break force asks for less
    forces = np.where(loaded, np.maximum(forces, np.minimum(typical[:, 1], 0.3)), 0.0)
    if getattr(obj, "break_n", None) is not None:  # no take crushes what the person holds
        forces = np.minimum(forces, REPEAT_BREAK_SHARE * obj.break_n)
    return np.column_stack([np.clip(flex, *FLEX_RANGE_DEG), forces])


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
    posture (`hold_typical`: the person's usual one; `hold_true`: this demonstration's, moved by
    the hand's placement) and the noise-free glove reading of it (`hold_glove`: what the antigen
    should be).
    """
    if isinstance(obj, str):
        obj = parse_object_spec(obj)
    int_at_least("demonstration seed", seed, 0)
    rng = np.random.default_rng([int(seed), person.seed, 0x64656D6F])
    target = trial_posture(obj, person, seed)
    flex_hold, force_hold = target[:, 0], target[:, 1]
    relaxed = rng.uniform(12.0, 18.0, N_FINGERS)
    opened = rng.uniform(2.0, 6.0, N_FINGERS)
    t_open = rng.uniform(0.8, 1.8)  # a still rest first, as real captures start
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
    # the overshoot after the reach: the hand closes a little past the hold, then settles
    over_deg = rng.uniform(1.0, 5.0, N_FINGERS)
    over_share = rng.uniform(0.05, 0.25)
    bump = np.exp(-0.5 * ((t - t_contact - 0.8 * squeeze_s) / rng.uniform(0.05, 0.09)) ** 2)
    flex = flex + over_deg * bump
    force = force * (1 + over_share * bump)
    if release:
        flex = flex + (relaxed - flex_hold) * _min_jerk((t - t_release - 0.1) / 0.45)
        force = force * (1 - _min_jerk((t - t_release) / 0.15))
    pressed = force  # what the fingers press with: before the sensor's creep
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
    pressed = pressed * (1 + person.tremor_force * tremor)
    if getattr(obj, "break_n", None) is not None:
        # the person feels the object start to give: through the overshoot and the tremor
        # the fingers press at most REPEAT_BREAK_SHARE of its break force (the FSR's creep,
        # a sensor's drift, comes on top of what is pressed)
        cap = REPEAT_BREAK_SHARE * obj.break_n
        over = pressed > cap
        force = np.where(over, force * (cap / np.where(over, pressed, 1.0)), force)
        pressed = np.minimum(pressed, cap)

    angles, forces = person.glove_reading(flex, force)
    angles = angles + rng.normal(0.0, person.noise_deg, angles.shape)
    forces = forces + rng.normal(0.0, person.noise_n, forces.shape)
    _add_spikes(rng, person, angles, 8.0, 20.0)
    _add_spikes(rng, person, forces, 1.0, 3.0, only=force > 0)
    angles = np.clip(angles, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
    forces = np.clip(forces, FORCE_MIN_N, FORCE_MAX_N)

    hold_angles, hold_forces = person.glove_reading(flex_hold, force_hold)
    frames = np.column_stack([t[:, 0], angles, forces])
    meta = {
        "seed": int(seed),
        "grasp": grasp_for(obj)[0],
        "rate_hz": person.rate_hz,
        "phases_s": {
            "rest": [0.0, float(t_open)],
            "open": float(t_open),
            "close": float(t_close),
            "hold": t_hold,
            "release": float(t_release) if release else None,
            "end": float(frames[-1, 0]),
        },
        "held_frames": int(held.sum()),
        "peak_pressed_n": pressed.max(axis=0),  # each finger's highest true force, N
        "hold_typical": hold_posture(obj, person),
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
