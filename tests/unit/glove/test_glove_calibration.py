"""Calibration: counts to units and back, save/load, the guided procedure."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.glove.calibration import (
    ADC_MAX,
    DEFAULT_WEIGHTS_N,
    Calibration,
    CalibrationError,
    calibrate,
    conductance,
    fit_fsr,
)
from shared.ranges import N_FINGERS


def glove_truth() -> Calibration:
    """A glove with a different response per finger and a slightly non-linear FSR."""
    return Calibration(
        flex_open=[180, 210, 195, 230, 170],
        flex_closed=[640, 760, 700, 690, 610],
        fist_angle_deg=[90] * 5,
        fsr_a=[1.3, 0.9, 1.1, 1.0, 1.2],
        fsr_b=[1.1, 0.95, 1.05, 1.2, 0.9],
        fsr_x0=[0.01, 0.02, 0.0, 0.015, 0.01],
        glove="L1",
    )


def test_round_trip_units_counts_units():
    cal = glove_truth()
    rng = np.random.default_rng(0)
    angles = rng.uniform(0, 90, (200, N_FINGERS))
    forces = rng.uniform(0.05, 20, (200, N_FINGERS))
    counts = cal.counts_for(angles, forces)
    assert counts.shape == (200, 10) and counts.min() >= 0 and counts.max() <= ADC_MAX
    a2, f2 = cal.apply(counts)
    np.testing.assert_allclose(a2, angles, atol=1e-9)
    np.testing.assert_allclose(f2, forces, rtol=1e-9)
    # integer ADC counts: within one count's worth
    a3, f3 = cal.apply(np.round(counts))
    assert np.abs(a3 - angles).max() < 0.2
    assert np.all(np.abs(f3 - forces) <= 0.1 + 0.06 * forces)


def test_apply_saturates_at_the_posture_range():
    cal = Calibration.nominal()
    angles, forces = cal.apply(np.array([[0] * 5 + [0] * 5, [1023] * 10]))
    assert angles.min() == 0 and angles.max() == 90
    assert forces[0].max() == 0 and forces[1].min() == 20
    with pytest.raises(CalibrationError, match="10 channels"):
        cal.apply(np.zeros((3, 9)))


def test_save_load_round_trip(tmp_path):
    cal = glove_truth()
    path = tmp_path / "cal.json"
    cal.save(path)
    data = json.loads(path.read_text())
    assert data["schema"] == "coda.glove.calibration" and data["v"] == 1
    back = Calibration.load(path)
    counts = np.random.default_rng(1).integers(0, 1024, (50, 10))
    for x, y in zip(cal.apply(counts), back.apply(counts), strict=True):
        np.testing.assert_array_equal(x, y)
    assert back.glove == "L1"


@pytest.mark.parametrize(
    ("change", "what"),
    [
        ({"schema": "other"}, "schema 'other'"),
        ({"v": 2}, "version 2"),
        ({"fsr_a": [1, 1, 1]}, "fsr_a must be a list of 5"),
        ({"flex_closed": [180, 210, 195, 230, 170]}, "open and fist counts are equal"),
        ({"fsr_b": [1, 1, -1, 1, 1]}, "must be positive"),
    ],
)
def test_load_rejects_bad_files(tmp_path, change, what):
    data = glove_truth().to_dict()
    data.update(change)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=str(path)) as info:
        Calibration.load(path)
    assert what in str(info.value)
    del data["fsr_x0"]
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError):
        Calibration.load(path)


def test_fit_fsr_recovers_power_law():
    a, b, x0 = 1.4, 1.15, 0.02
    weights = [0.98, 1.96, 4.9, 9.8]
    x = x0 + (np.array(weights) / a) ** (1 / b)
    counts = ADC_MAX * x / (1 + x)
    fa, fb = fit_fsr(counts, weights, x0)
    assert abs(fa - a) < 1e-6 and abs(fb - b) < 1e-6
    fa1, fb1 = fit_fsr(counts[:1], weights[:1], x0)
    assert fb1 == 1.0 and abs(fa1 * (conductance(counts[0]) - x0) - weights[0]) < 1e-9
    with pytest.raises(CalibrationError, match="did not respond"):
        fit_fsr([0, 0], [1, 2], 0.0)


class FakeGlove:
    """Answers read_frames with noisy counts for whatever the last prompt asked for."""

    def __init__(self, truth: Calibration, seed=0, wobble_first=False):
        self.truth = truth
        self.rng = np.random.default_rng(seed)
        self.pose = ("open", None, 0.0)
        self.prompts: list[str] = []
        self.wobble_first = wobble_first

    def prompt(self, text: str) -> str:
        self.prompts.append(text)
        if "fist" in text:
            self.pose = ("fist", None, 0.0)
        elif "weight" in text:
            finger = next(
                f for f in ("thumb", "index", "middle", "ring", "little") if f" {f} " in text
            )
            weight = float(text.split("Rest the ")[1].split(" N")[0])
            self.pose = ("load", finger, weight)
        return ""

    def read_frames(self) -> np.ndarray:
        kind, finger, weight = self.pose
        angles = np.full(5, 90.0 if kind == "fist" else 0.0)
        forces = np.zeros(5)
        if kind == "load":
            forces[("thumb", "index", "middle", "ring", "little").index(finger)] = weight
        counts = self.truth.counts_for(angles, forces)
        counts = np.round(counts + self.rng.normal(0, 1.5, (150, 10)))
        if self.wobble_first:
            self.wobble_first = False
            counts[:, 2] += np.linspace(0, 200, 150)
        return np.clip(counts, 0, ADC_MAX)


def test_guided_calibration_recovers_the_glove():
    truth = glove_truth()
    fake = FakeGlove(truth)
    cal = calibrate(fake.read_frames, fake.prompt, glove="L1")
    assert len(fake.prompts) == 2 + 5 * len(DEFAULT_WEIGHTS_N)
    rng = np.random.default_rng(2)
    angles = rng.uniform(0, 90, (100, 5))
    forces = rng.uniform(0.3, 8, (100, 5))
    a, f = cal.apply(truth.counts_for(angles, forces))
    assert np.abs(a - angles).max() < 1.0
    assert np.all(np.abs(f - forces) < 0.15 + 0.1 * forces)
    assert cal.glove == "L1"


def test_guided_calibration_asks_again_and_aborts():
    fake = FakeGlove(glove_truth(), wobble_first=True)
    calibrate(fake.read_frames, fake.prompt)
    assert "middle flex sensor moved" in fake.prompts[1] and "try again" in fake.prompts[1]

    with pytest.raises(CalibrationError, match="aborted"):
        calibrate(fake.read_frames, lambda text: "q")

    dead = glove_truth()
    stuck = FakeGlove(dead)
    stuck.read_frames = lambda: np.full((50, 10), 300.0)  # nothing moves, nothing responds
    with pytest.raises(CalibrationError, match="flex sensor barely changed"):
        calibrate(stuck.read_frames, stuck.prompt, retries=2)
