"""The generated hand: one servo per finger over three joints, the wrist as sixth servo."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from services.hand.model import HandParams, hand_urdf


def test_urdf_has_fifteen_finger_joints_and_the_arm(sim):
    names = [
        p.getJointInfo(sim.hand, j, physicsClientId=sim.client)[1].decode()
        for j in range(p.getNumJoints(sim.hand, physicsClientId=sim.client))
    ]
    assert names[:3] == ["lift", "shake", "wrist"]
    assert len(names) == 18
    assert "thumb_distal" in names and "little_proximal" in names
    assert hand_urdf(HandParams()).count("<capsule") == 2 * 15  # visual + collision


def test_flex_reading_is_the_mean_of_the_coupled_joints(sim):
    sim.place("cube:0.05", seed=0)
    sim.command(np.full(5, 20.0))  # free motion, no contact yet
    sim.step(sim.params.steps(0.4))
    reading = sim.read()
    joints = np.degrees(sim._q)
    assert reading.flex_deg == pytest.approx(joints.mean(axis=1))
    assert reading.flex_deg == pytest.approx(np.full(5, 20.0), abs=1.5)
    assert reading.fsr_n == pytest.approx(np.zeros(5), abs=1e-9)


def test_wrist_is_the_sixth_servo(sim):
    sim.place("cube:0.05", seed=0)
    sim.command(np.zeros(5), wrist_deg=30.0)
    sim.step(sim.params.steps(0.5))
    wrist = p.getJointState(sim.hand, 2, physicsClientId=sim.client)[0]
    assert np.degrees(wrist) == pytest.approx(30.0, abs=2.0)


def test_steps_round_seconds():
    params = HandParams()
    assert params.steps(1.0) == 240
    assert params.steps(0.0) == 1
