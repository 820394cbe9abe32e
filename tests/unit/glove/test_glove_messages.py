"""What the reader says when it refuses or explains a take: the way out it names must be the
right one (a take recorded from mid-grasp wants --rest 0, not a lower --grip-force; a header
split on the wrong delimiter says so), and its lists read as sentences."""

from __future__ import annotations

import re

import numpy as np
import pytest

from services.glove.recording import (
    DEFAULT_HEADER,
    ColumnMapping,
    Recording,
    RecordingError,
    StableWindowConfig,
    extract,
    extract_recording,
)

REST = np.array([12.0, 15, 14, 13, 16])
GRIP = np.array([35.0, 45, 45, 40, 50])
PRESS = np.array([3.0, 1.2, 1.0, 0.8, 0.5])


def take(rest_n=(0.5, 0.05, 0.05, 0.05, 0.05), press=PRESS, seed=0):
    """Rest 1.5 s, close over 0.5 s, hold 2 s, release: 100 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, 4.8, 0.01)
    s = np.clip((t - 1.5) / 0.5, 0, 1) - np.clip((t - 4.0) / 0.3, 0, 1)
    angles = REST + s[:, None] * (GRIP - REST) + rng.normal(0, 0.2, (len(t), 5))
    forces = np.asarray(rest_n) + s[:, None] ** 3 * np.asarray(press)
    forces = np.clip(forces + rng.normal(0, 0.02, forces.shape), 0, None)
    return np.column_stack([t, angles, forces])


def test_a_take_recorded_from_mid_grasp_says_rest_0():
    """Forces high from the first frame: the rest window is a grip, and what lets the take
    be read is --rest 0 (lowering --grip-force would not)."""
    frames = take()[int(2.5 / 0.01):]  # starts inside the hold
    with pytest.raises(RecordingError) as info:
        extract_recording(Recording(frames, source="midhold.csv"))
    why = str(info.value)
    assert "seems to start mid-grasp" in why and "pass --rest 0" in why, why
    assert "lower --grip-force" not in why
    assert re.search(r"read thumb 3\.\d+, index 1\.\d+, .*, little 0\.\d+ N", why)
    ex = extract_recording(Recording(frames), StableWindowConfig(rest_s=0.0))
    np.testing.assert_allclose(ex.antigen[:, 1], np.array([0.5] + [0.05] * 4) + PRESS, atol=0.1)


def test_a_glove_without_force_sensors_still_hears_grip_force_0():
    """A real no-force take is not taken for mid-grasp, and its sentences read properly
    (they said `none N over the first 0.3 s` and `force rises none N`)."""
    frames = take()
    frames[:, 6:] = 0.0
    with pytest.raises(RecordingError) as info:
        extract_recording(Recording(frames))
    why = str(info.value)
    assert "lower --grip-force (0 for a glove without force sensors)" in why
    assert "0 N on every finger over the first 0.3 s" in why and "none N" not in why, why
    assert "no finger's force rises at all" in why
    ex = extract_recording(Recording(frames), StableWindowConfig(grip_force_n=0.0))
    assert "none N" not in ex.hold.why
    assert "no force rises above rest: contact is the flex leaving the rest posture" in ex.hold.why


def test_the_rest_baseline_names_every_finger():
    """A finger whose rest reads 0.00 N is a reading too (the light grasp's `why` left the
    little finger out of its baseline)."""
    frames = take(rest_n=(0.5, 0.05, 0.05, 0.05, 0.0), press=PRESS * 0.25)
    ex = extract_recording(Recording(frames))
    assert ex.hold.why.startswith("a light grasp")
    assert re.search(r"ring 0\.0\d, little 0\.00 N over the first", ex.hold.why), ex.hold.why


def write(path, header, sep=","):
    rows = take()
    lines = [header] + [sep.join(f"{v:.3f}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_header_split_on_the_wrong_delimiter_says_which_it_holds(tmp_path):
    semi = write(tmp_path / "semi.csv", DEFAULT_HEADER.replace(",", ";"), sep=";")
    mapping = ColumnMapping(delimiter=",")
    with pytest.raises(RecordingError) as info:
        extract(semi, mapping=mapping)
    assert "the header holds ';' but is split on ','" in str(info.value)
    assert '"delimiter": ";"' in str(info.value)
    extract(semi, mapping=ColumnMapping(delimiter=";"))  # the way out it names
    tabs = write(tmp_path / "tabs.csv", DEFAULT_HEADER.replace(",", "\t"), sep="\t")
    with pytest.raises(RecordingError, match=r"holds '\\t' but is split on ','"):
        extract(tabs, mapping=mapping)


def test_a_header_ending_in_a_delimiter_names_the_empty_column(tmp_path):
    path = write(tmp_path / "trailing.csv", DEFAULT_HEADER + ",")
    with pytest.raises(RecordingError) as info:
        extract(path)
    assert "empty column name (column 12 of 12)" in str(info.value)
    assert "unknown column ''" not in str(info.value)
