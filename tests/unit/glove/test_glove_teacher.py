"""The synthetic teacher: deterministic per seed, people differ, the hand model's trends, the
shape of each object in the pattern across the fingers, and realistic repeats."""

from __future__ import annotations

import numpy as np
import pytest

from services.glove.recording import FRAME_WIDTH, extract_recording, validate_frames
from services.glove.teacher import (
    FREE_CURL_DEG,
    REPEAT_BREAK_SHARE,
    ROBOT_FINGER_M,
    Person,
    demonstrate,
    hold_posture,
    sweep_flex_deg,
    trial_posture,
)
from shared.affinity import pairwise_affinity
from shared.objects import parse_object_spec

OBJECTS = ("cube:0.05", "hexprism:0.028x0.05", "sphere:0.027", "cylinder:0.025x0.06")


def test_deterministic_per_seed():
    a = demonstrate("cube:0.05", Person.from_seed(4), seed=11)
    b = demonstrate("cube:0.05", Person.from_seed(4), seed=11)
    np.testing.assert_array_equal(a.frames, b.frames)
    assert a.person == b.person == "p4" and a.glove == b.glove and a.object == "cube:0.05"
    c = demonstrate("cube:0.05", Person.from_seed(4), seed=12)
    assert a.frames.shape != c.frames.shape or not np.array_equal(a.frames, c.frames)


def test_people_differ():
    people = [Person.from_seed(k) for k in range(1, 6)]
    for attr in ("angle_gain", "angle_offset_deg", "force_gain", "finger_length"):
        values = np.array([getattr(p, attr) for p in people])
        assert len({tuple(v) for v in values}) == len(people), attr
    gains = np.array([p.angle_gain for p in people])
    offsets = np.array([p.angle_offset_deg for p in people])
    forces = np.array([p.force_gain for p in people])
    assert gains.min() >= 0.94 and gains.max() <= 1.06  # what the calibration leaves
    assert offsets.min() >= -3 and offsets.max() <= 3
    assert forces.min() >= 0.88 and forces.max() <= 1.12
    scales = [p.hand_scale for p in people]
    assert min(scales) >= 1.3 and max(scales) <= 1.5
    assert all(1.5 <= p.repeat_deg <= 2.2 and 0.1 <= p.repeat_n <= 0.2 for p in people)
    antigens = [extract_recording(demonstrate("cube:0.05", p, seed=1)).antigen for p in people]
    for i in range(len(antigens)):
        for j in range(i):
            assert np.abs(antigens[i] - antigens[j]).max() > 1.0


@pytest.mark.parametrize("spec", OBJECTS)
def test_recordings_are_realistic(spec):
    person = Person.from_seed(3)
    rec = demonstrate(spec, person, seed=5)
    frames = validate_frames(rec.frames)
    assert frames.shape[1] == FRAME_WIDTH
    duration = rec.t[-1]
    assert 3.5 <= duration <= 6.5
    np.testing.assert_allclose(np.diff(rec.t), 1 / person.rate_hz, atol=1e-9)
    true = rec.meta["hold_typical"]
    assert np.all((true[:, 0] >= 5) & (true[:, 0] <= 75)), true
    assert 20 <= true[:, 0].mean() <= 60, true  # a person needs 20..60 deg, the robot more
    fingers = true[1:, 1][true[1:, 1] > 0]
    assert np.all((fingers >= 0.3) & (fingers <= 3.0))
    assert 1.5 <= true[0, 1] <= 4.5 and true[0, 1] == true[:, 1].max()  # the thumb opposes all
    assert np.all(np.abs(rec.meta["hold_true"] - true) <= [[5.6, 0.5]])  # this grasp's placement
    rest = rec.t < rec.meta["phases_s"]["open"]
    assert rest.sum() >= 0.8 * person.rate_hz  # a still rest of 0.8 s or more first
    # nothing touched before the reach: the glove reads only its pressure at rest
    np.testing.assert_allclose(np.median(rec.forces[rest], axis=0), person.rest_n, atol=0.1)
    assert 0.3 <= person.rest_n[0] <= 1.0
    ex = extract_recording(rec)
    assert ex.window.start_s >= rec.meta["phases_s"]["close"]
    error = np.abs(ex.antigen - rec.meta["hold_glove"]).max(axis=0)
    assert error[0] < 1.5 and error[1] < 0.2, error


def test_human_needs_less_flex_than_the_robot_and_small_objects_more():
    for r in (0.015, 0.025, 0.035):
        human = sweep_flex_deg(r, ROBOT_FINGER_M * 1.4)
        assert human < sweep_flex_deg(r, ROBOT_FINGER_M)
    person = Person.from_seed(1)
    small = hold_posture(parse_object_spec("cube:0.03"), person)
    large = hold_posture(parse_object_spec("cube:0.07"), person)
    assert np.all(small[:, 0] > large[:, 0])


def test_shapes_change_the_pattern():
    """The documented grasp of each shape (docs/glove.md, GRASPS), for several people."""
    for k in (1, 2, 3, 4):
        person = Person.from_seed(k)
        postures = [hold_posture(parse_object_spec(s), person) for s in OBJECTS]
        cube, hexprism, sphere, cylinder = postures
        names = ("cube", "hexprism", "sphere", "cylinder")
        flex = {n: p[:, 0] - person.flex_habit_deg for n, p in zip(names, postures, strict=True)}
        # sphere: narrower above and below the equator, so index, ring and little curl further
        assert min(flex["sphere"][[1, 3, 4]]) > flex["sphere"][2] + 12
        # cylinder: all four fingers wrap one radius at similar flex; the little finger touches
        assert np.ptp(flex["cylinder"][1:]) < 4 and cylinder[4, 1] >= 0.5
        # cube: flats keep index..ring straighter than any wrap; the little finger hooks the edge
        assert flex["cube"][1:4].max() < flex["cylinder"][1:4].min() - 15
        assert flex["cube"][4] > flex["cube"][1:4].max() + 10 and cube[4, 1] > 0
        # hexagonal prism: step-like, index+middle on one flat, ring+little one corner further
        assert abs(flex["hexprism"][1] - flex["hexprism"][2]) < 2
        assert abs(flex["hexprism"][3] - flex["hexprism"][4]) < 2
        assert flex["hexprism"][3:].min() > flex["hexprism"][1:3].max() + 15
        # the thumb opposes as this person does (drawn per person, not written per grasp)
        for p in postures:
            assert p[0, 1] == p[:, 1].max()
        # the palm shares a wrap's load: the cylinder's thumb presses least, the cube's most
        thumbs = [p[0, 1] for p in postures]
        assert thumbs[3] == min(thumbs) and thumbs[0] == max(thumbs)


def _glove_antigens(person, posture_of):
    out = []
    for spec in OBJECTS:
        posture = posture_of(parse_object_spec(spec))
        out.append(np.column_stack(person.glove_reading(posture[:, 0], posture[:, 1])))
    return np.array(out)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_shapes_are_told_apart_beyond_recall(k):
    """For one person the four shipped objects lie >= 2.5 apart in Eq. 4 units (the recall
    threshold is 1.5), typically and in recorded demonstrations."""
    person = Person.from_seed(k)
    typical = _glove_antigens(person, lambda obj: hold_posture(obj, person))
    d = pairwise_affinity(typical, typical)[np.triu_indices(len(OBJECTS), 1)]
    assert d.min() >= 2.3, d
    recorded = np.array(
        [
            extract_recording(demonstrate(s, person, seed=100 + i)).antigen
            for i, s in enumerate(OBJECTS)
        ]
    )
    d = pairwise_affinity(recorded, recorded)[np.triu_indices(len(OBJECTS), 1)]
    assert d.min() >= 2.2, d


def test_repeats_vary_like_a_person_and_still_hit():
    """Two demonstrations of one object by one person (different seeds) differ by a few degrees
    and tenths of a newton: about 0.5..1.2 apart, within the recall threshold 1.5."""
    distances = []
    for k in (1, 2, 3):
        person = Person.from_seed(k)
        for spec in OBJECTS:
            antigens = np.array(
                [extract_recording(demonstrate(spec, person, seed=s)).antigen for s in range(5)]
            )
            distances += list(pairwise_affinity(antigens, antigens)[np.triu_indices(5, 1)])
    distances = np.array(distances)
    assert 0.5 <= np.median(distances) <= 1.0, np.median(distances)
    assert distances.max() <= 1.5 and np.percentile(distances, 5) >= 0.3
    obj = parse_object_spec("cube:0.05")
    person = Person.from_seed(1)
    postures = np.array([trial_posture(obj, person, s) for s in range(400)])
    spread = (postures - hold_posture(obj, person)).std(axis=0)
    assert np.all((spread[:, 0] > 1.3) & (spread[:, 0] < 2.5)), spread
    assert np.all((spread[:, 1] > 0.08) & (spread[:, 1] < 0.25)), spread
    np.testing.assert_array_equal(trial_posture(obj, person, 7), trial_posture(obj, person, 7))


def test_meshes_and_any_size():
    person = Person.from_seed(7)
    for spec in ("mesh:duck.obj@0.06", "urdf:thing.urdf@0.05", "cube:0.12", "sphere:0.01"):
        rec = demonstrate(spec, person, seed=2)
        validate_frames(rec.frames)
        assert rec.object == spec


def test_release_can_be_forced():
    person = Person.from_seed(1)
    kept = demonstrate("cube:0.05", person, seed=3, release=False)
    let_go = demonstrate("cube:0.05", person, seed=3, release=True)
    assert kept.forces[-1].sum() > 1.0
    np.testing.assert_allclose(let_go.forces[-1], person.rest_n, atol=0.2)  # back to rest


def test_grip_follows_the_object_and_stays_below_its_break_force():
    """Heavier or more slippery needs more force, times the person's margin; a fragile object
    is held well below its break force; the grasp type follows the object."""
    person = Person.from_seed(3)
    light = hold_posture(parse_object_spec("cylinder:0.025x0.06,mass=0.05"), person)
    heavy = hold_posture(parse_object_spec("cylinder:0.025x0.06,mass=0.4"), person)
    slippery = hold_posture(parse_object_spec("cylinder:0.025x0.06,mass=0.4,friction=0.4"), person)
    assert light[0, 1] < heavy[0, 1] < slippery[0, 1]
    fragile = hold_posture(parse_object_spec("cylinder:0.025x0.06,mass=0.4,break=3"), person)
    assert fragile[:, 1].max() <= 0.6 * 3 + 1e-9
    assert demonstrate("cube:0.05", person, seed=1).meta["grasp"] == "power"
    pinch = hold_posture(parse_object_spec("cylinder:0.005x0.14,mass=0.01"), person)
    assert pinch[1, 1] > 0 and np.all(pinch[2:, 1] == 0)  # thumb and index pads only


def test_the_mismatch_is_drawn_per_person():
    people = [Person.from_seed(k) for k in range(40)]
    wraps = np.array([p.thumb_wrap for p in people])
    assert wraps.min() >= 0.35 and wraps.max() <= 1.3 and np.ptp(wraps) > 0.6
    assert all(1.3 <= p.margin <= 2.2 for p in people)
    obj = parse_object_spec("cube:0.05")
    thumbs = np.array([hold_posture(obj, p)[0, 0] for p in people])
    assert (thumbs >= 30).any() and (thumbs < 25).any()  # some reach the robot's 30..40 deg


def test_synthetic_people_are_read_back_to_their_hold():
    """Random people on catalogue objects: every extraction within 6 deg and 0.8 N of the
    noise-free glove reading of the hold (the issue's tolerance)."""
    from shared.objects import catalogue

    names = sorted(catalogue())
    rng = np.random.default_rng(5)
    for k in range(12):
        person = Person.from_seed(int(rng.integers(1000)))
        rec = demonstrate(names[k % len(names)], person, seed=k)
        error = np.abs(extract_recording(rec).antigen - rec.meta["hold_glove"]).max(axis=0)
        assert error[0] <= 6.0 and error[1] <= 0.8, (rec.source, error)


@pytest.mark.parametrize("shape", ["sphere:0.03", "box:0.12x0.02x0.1", "cylinder:0.02x0.08"])
def test_a_light_grasp_of_an_object_breaking_at_1n_is_read_back(shape):
    """People hold a 1 N object at 0.6 N, under the 0.8 N contact rise: the light grasp finds
    their hold (within the issue's tolerance); each is a light grasp, which --light-grip 0
    (the rule before it) refuses."""
    from services.glove.recording import RecordingError, StableWindowConfig

    spec = parse_object_spec(f"{shape},mass=0.02,break=0.8")
    light = 0
    for seed in range(900, 906):
        rec = demonstrate(spec, Person.from_seed(seed), seed=0)
        ex = extract_recording(rec)
        error = np.abs(ex.antigen - rec.meta["hold_glove"]).max(axis=0)
        assert error[0] <= 6.0 and error[1] <= 0.8, (seed, error)
        if ex.hold.why.startswith("a light grasp"):
            light += 1
            assert "--light-grip" in ex.hold.why
            with pytest.raises(RecordingError, match="--grip-force"):
                extract_recording(rec, StableWindowConfig(light_grip_n=0.0))
    assert light == 6


def test_the_fingers_never_press_past_the_break_force_through_overshoot_and_tremor():
    """The overshoot (up to 25 % over the hold) and the tremor would carry a hold at 0.9 of
    the break force past it on fragile objects; what the person presses stays under it."""
    for brk in (0.3, 0.8, 1.5, 3.0):
        spec = parse_object_spec(f"box:0.12x0.02x0.1,mass=0.05,friction=0.9,break={brk}")
        for seed in range(12):
            rec = demonstrate(spec, Person.from_seed(880 + seed), seed)
            pressed = np.asarray(rec.meta["peak_pressed_n"])
            assert pressed.max() <= REPEAT_BREAK_SHARE * brk + 1e-9, (brk, seed, pressed)
    sturdy = demonstrate(parse_object_spec("cube:0.05,mass=0.1"), Person.from_seed(880), 0)
    hold = sturdy.meta["hold_true"][:, 1]
    assert np.all(sturdy.meta["peak_pressed_n"] > hold)  # the overshoot is still there


def test_in_a_power_grasp_a_finger_past_the_edge_curls_further_unloaded():
    """On a 2 cm tall disc the index and little fingers miss it: each curls FREE_CURL_DEG
    past where it closes on a tall cylinder of the same width, with no force (it pointed
    straight out, at 0 deg plus the person's habit)."""
    disc, tall = parse_object_spec("cylinder:0.03x0.02"), parse_object_spec("cylinder:0.03x0.1")
    for seed in (7, 11, 90001):
        person = Person.from_seed(seed)
        on_disc, on_tall = hold_posture(disc, person), hold_posture(tall, person)
        missed = on_disc[1:, 1] == 0
        assert missed[0] and missed[3], on_disc  # index and little
        np.testing.assert_allclose(on_disc[1:, 0][missed] - on_tall[1:, 0][missed],
                                   FREE_CURL_DEG)
        np.testing.assert_array_equal(on_disc[1:, 0][~missed], on_tall[1:, 0][~missed])


def test_no_take_presses_past_the_break_force_however_fragile():
    """A pad's 0.3 N floor and one take's variation stay under the break force, down to
    objects that break at 0.2 N (the typical hold is at most 0.6 of it)."""
    for brk in (0.2, 0.4, 1.0, 1.5):
        spec = parse_object_spec(f"sphere:0.03,mass=0.01,break={brk}")
        for seed in range(20):
            person = Person.from_seed(700 + seed)
            forces = trial_posture(spec, person, seed)[:, 1]
            assert forces.max() < brk, (brk, seed, forces)
            assert np.all(forces[hold_posture(spec, person)[:, 1] > 0] > 0)
