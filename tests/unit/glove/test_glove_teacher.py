"""The synthetic teacher: deterministic per seed, people differ, the hand model's trends."""

from __future__ import annotations

import numpy as np
import pytest

from services.glove.recording import FRAME_WIDTH, extract_recording, validate_frames
from services.glove.teacher import (
    ROBOT_FINGER_M,
    Person,
    demonstrate,
    hold_posture,
    sweep_flex_deg,
)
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
    assert gains.min() >= 0.85 and gains.max() <= 1.15
    assert offsets.min() >= -8 and offsets.max() <= 6
    assert forces.min() >= 0.7 and forces.max() <= 1.3
    scales = [p.hand_scale for p in people]
    assert min(scales) >= 1.3 and max(scales) <= 1.5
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
    assert 3.0 <= duration <= 5.0
    np.testing.assert_allclose(np.diff(rec.t), 1 / person.rate_hz, atol=1e-9)
    true = rec.meta["hold_true"]
    assert np.all((true[:, 0] >= 15) & (true[:, 0] <= 55)), true
    fingers = true[1:, 1][true[1:, 1] > 0]
    assert np.all((fingers >= 0.5) & (fingers <= 3.0))
    assert true[0, 1] == true[:, 1].max()  # the thumb opposes them all
    assert rec.forces[0].max() == 0  # nothing touched before the reach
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
    person = Person.from_seed(2)
    sphere = hold_posture(parse_object_spec("sphere:0.025"), person)
    cylinder = hold_posture(parse_object_spec("cylinder:0.025x0.05"), person)
    cube = hold_posture(parse_object_spec("cube:0.05"), person)
    contact = slice(1, 4)  # index..ring, all on the object
    assert np.ptp(sphere[contact, 0]) < np.ptp(cylinder[contact, 0])
    assert cube[contact, 0].mean() < cylinder[contact, 0].mean()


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
    assert let_go.forces[-1].sum() == 0.0
