"""The grasp trial: posture decides success, damage is flagged, results are reproducible."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hand_cases import CRUSH, FIRM, OPEN, SHAPES, SHORT, posture

from services.hand.model import HandParams
from services.hand.sim import HandSim, SensorNoise, TrialResult
from shared.ranges import DAMAGE_FORCE_N


@pytest.mark.parametrize("shape", SHAPES)
def test_open_posture_fails(sim, shape):
    result = sim.trial(shape, OPEN, seed=0)
    assert not result.success
    assert result.lift_m < 0.02
    assert not result.damage


@pytest.mark.parametrize("shape", SHAPES)
def test_short_of_a_firm_grip_fails(sim, shape):
    for seed in (0, 1):
        assert not sim.trial(shape, SHORT, seed=seed).success


@pytest.mark.parametrize("shape", SHAPES)
def test_firm_power_grasp_passes(sim, shape):
    for seed in (0, 1, 2):
        result = sim.trial(shape, FIRM, seed=seed)
        assert result.success, result.to_dict()
        assert not result.damage
        assert result.lift_m > 0.06
        assert result.slip_m < 0.015
        # fingertips press in the newton range, below damage; the thumb opposes all four
        assert 1.0 < result.fsr_n[0] < DAMAGE_FORCE_N[0]
        assert np.all(result.fsr_n[1:] > 0.3)
        assert np.all(result.peak_force_n < DAMAGE_FORCE_N)


@pytest.mark.parametrize("shape", SHAPES)
def test_crushing_posture_holds_but_is_flagged_damage(sim, shape):
    result = sim.trial(shape, CRUSH, seed=0)
    assert result.held  # it came up with the hand ...
    assert not result.success  # ... but a grasp that damages the hand is no success
    assert result.damage
    assert np.any(result.peak_force_n > DAMAGE_FORCE_N)


def test_angles_only_posture_means_no_force_limit(sim):
    result = sim.trial("cube:0.05", np.full(5, 50.0), seed=0)
    assert result.success
    assert result.to_dict()["posture"][0] == [50.0, None]


def test_same_seed_twice_is_identical(sim):
    first = sim.trial("cube:0.05", FIRM, seed=3).to_dict()
    sim.trial("sphere:0.027", FIRM, seed=1)  # another object in between
    assert sim.trial("cube:0.05", FIRM, seed=3).to_dict() == first


def test_result_does_not_depend_on_simulator_history(sim):
    sim.trial("cylinder:0.025x0.06", FIRM, seed=5)
    with HandSim() as fresh:
        assert fresh.trial("cube:0.05", FIRM, seed=4).to_dict() == (
            sim.trial("cube:0.05", FIRM, seed=4).to_dict()
        )


def test_other_jitter_seeds_vary(sim):
    results = [sim.trial("cube:0.05", FIRM, seed=s).to_dict() for s in range(3)]
    assert len({tuple(r["jitter"]) for r in results}) == 3
    assert len({tuple(r["fsr_n"]) for r in results}) == 3
    no_jitter = sim.trial("cube:0.05", FIRM, seed=7, jitter_m=0.0)
    assert no_jitter.jitter == (0.0, 0.0, 0.0)


# Measured where the cube sits as it did under the first benchmark's +-10 deg yaw jitter: a
# corner met first (at the wider +-15 deg) makes the force steps uneven, as a real corner does.
def test_fsr_rises_with_commanded_closure_past_contact():
    sim = HandSim(HandParams(yaw_jitter_deg=10.0))
    totals, thumb = [], []
    for angle in range(35, 70, 5):
        sim.place("cube:0.05", seed=0)
        reading = sim.grasp(np.full(5, float(angle)))
        totals.append(reading.fsr_n.sum())
        thumb.append(reading.fsr_n[0])
    assert np.all(np.diff(totals) > 0.3), totals
    assert np.all(np.diff(thumb) > 0.2), thumb
    # roughly proportional to how far past contact the command is
    slope = np.diff(totals) / 5.0
    assert slope.max() < 3 * slope.min()


def test_force_limit_caps_the_squeeze():
    sim = HandSim(HandParams(yaw_jitter_deg=10.0))
    capped = sim.trial("cube:0.05", posture(90, 2), seed=0)
    assert capped.held
    assert capped.fsr_n[0] < 3.5  # the closure stopped at the limit, far short of 90 deg
    # (a limit only stops the servo advancing: fully wrapped at 90 deg, the index finger's
    # force still creeps up through the hold and the shakes, here past its damage threshold)


def test_to_dict_is_plain_json(sim):
    result = sim.trial("cube:0.05", FIRM, seed=0)
    data = result.to_dict()
    text = json.dumps(data, allow_nan=False)
    assert json.loads(text) == data
    for key in (
        "success",
        "damage",
        "flex_deg",
        "fsr_n",
        "peak_force_n",
        "lift_m",
        "slip_m",
        "palm_force_n",
        "seed",
        "object",
    ):
        assert key in data
    assert isinstance(data["success"], bool) and isinstance(data["damage"], bool)
    assert len(data["flex_deg"]) == 5 and all(isinstance(v, float) for v in data["fsr_n"])
    assert data["object"] == "cube:0.05"
    assert isinstance(result, TrialResult)


def test_trials_batch_matches_single_trials(sim):
    postures = np.stack([OPEN, FIRM])
    batch = sim.trials("cube:0.05", postures, seeds=[0, 1])
    assert [r.success for r in batch] == [False, True]
    assert batch[1].to_dict() == sim.trial("cube:0.05", FIRM, seed=1).to_dict()


def test_bad_posture_shape_is_rejected(sim):
    with pytest.raises(ValueError, match="shape"):
        sim.trial("cube:0.05", np.zeros((4, 2)))


def test_read_and_stall_while_squeezing(sim):
    sim.place("cube:0.05", seed=0, jitter_m=0.0)
    sim.command(np.full(5, 80.0))
    sim.step(sim.params.steps(0.8))
    reading = sim.read()
    assert reading.flex_deg.shape == (5,) and reading.fsr_n.shape == (5,)
    assert reading.stalled[0]  # the thumb pushes against the object and cannot move
    assert reading.t_s == pytest.approx(sim.params.steps(0.8) * sim.params.timestep_s)
    sim.command(np.zeros(5))
    sim.step(sim.params.steps(0.6))
    assert not sim.read().stalled.any()


def test_sensor_noise_is_seeded():
    noise = SensorNoise(flex_sd_deg=1.0, fsr_sd_n=0.05, seed=11)
    with HandSim(noise=noise) as noisy:
        a = noisy.trial("cube:0.05", FIRM, seed=2).to_dict()
        b = noisy.trial("cube:0.05", FIRM, seed=2).to_dict()
    with HandSim() as clean:
        c = clean.trial("cube:0.05", FIRM, seed=2).to_dict()
    assert a == b
    assert a["flex_deg"] != c["flex_deg"]
    assert np.allclose(a["flex_deg"], c["flex_deg"], atol=1.0)


def _full_lift_test(sim, obj, posture_, seed):
    """The same placement and closure, lifted through every phase (what a live lift runs)."""
    sim.place(obj, seed=seed)
    sim.grasp(posture_)
    out = sim.lift_test()
    return out, sim.t_s, sim.peak_force_n.copy()


@pytest.mark.parametrize("obj,posture_,seed", [("cube:0.05", OPEN, 0),
                                               ("cylinder:0.025x0.06", SHORT, 1),
                                               ("sphere:0.027", SHORT, 1)])
def test_a_trial_stops_once_the_object_is_let_go_with_the_full_outcome(sim, obj, posture_, seed):
    result = sim.trial(obj, posture_, seed=seed)
    stopped_at = sim.t_s
    full, full_t, full_peak = _full_lift_test(sim, obj, posture_, seed)
    assert stopped_at < full_t - 0.4  # part of the hold or the shakes was not simulated
    for key in ("success", "held", "broken", "damage"):
        assert getattr(result, key) == full[key], key
    assert not result.in_hand and not full["in_hand"]
    np.testing.assert_array_equal(result.peak_force_n, full_peak)
    np.testing.assert_array_equal(result.object_force_n, full["object_force_n"])
    assert result.lift_m < 0.02


def test_a_held_grasp_runs_every_phase_of_the_trial(sim):
    result = sim.trial("cube:0.05", FIRM, seed=1)
    trial_t = sim.t_s
    full, full_t, _ = _full_lift_test(sim, "cube:0.05", FIRM, 1)
    assert result.success and full["success"]
    assert trial_t == pytest.approx(full_t)
    assert result.slip_m == full["slip_m"] and result.lift_m == full["lift_m"]
