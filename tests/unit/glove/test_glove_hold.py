"""Finding the hold in captures shaped like real VMG30 ones: a still rest with a pressure
baseline that is longer than the hold, a reach that overshoots, a hold that drifts, force on
one to three fingers, glitch frames; and takes of a hand that grasps nothing, refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.glove.recording import (
    NoHold,
    Recording,
    RecordingError,
    StableWindowConfig,
    extract,
    extract_recording,
    find_hold,
    glitch_frames,
    write_csv,
)

TOL_DEG, TOL_N = 6.0, 0.8  # what the issue asks of every hold


def _smooth_step(s):
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def capture(seed: int, grasp: bool = True, rest_s: float | None = None, drift: float | None = None):
    """A seeded capture (frames (n, 11), hold mean (5, 2) or None) like a real VMG30 take."""
    rng = np.random.default_rng([seed, 0x766D67])
    rate = rng.choice([50.0, 60.0, 100.0])
    rest = rng.uniform(1.0, 2.5) if rest_s is None else rest_s
    reach = rng.uniform(0.3, 0.8)
    hold_s = rng.uniform(1.0, 2.0)
    release = rng.random() < 0.7
    after = rng.uniform(0.4, 1.5) if release else rng.uniform(0.0, 0.2)
    t = np.arange(0.0, rest + reach + hold_s + 0.45 + after, 1 / rate)
    rest_flex = rng.uniform(5.0, 25.0, 5)
    base = np.r_[rng.uniform(0.5, 1.3), rng.uniform(0.0, 0.3, 4)]  # pressure read at rest
    t_reach, t_hold = rest, rest + reach
    t_release = t_hold + hold_s
    s = _smooth_step((t - t_reach) / reach)[:, None]
    if release:
        s = s * (1 - _smooth_step((t - t_release) / 0.4)[:, None])
    held = (t >= t_hold) & (t < t_release)
    since = np.clip(t - t_hold, 0.0, None)[:, None]
    if grasp:
        hold_flex = np.clip(rest_flex + rng.uniform(10.0, 50.0, 5), 0, 85)
        n_loaded = int(rng.integers(1, 4))
        loaded = np.zeros(5, bool)
        loaded[0] = True  # the thumb opposes
        loaded[rng.choice(np.arange(1, 5), n_loaded - 1, replace=False)] = True
        hold_force = np.where(loaded, rng.uniform(1.5, 7.0, 5), 0.0)
        over = rng.uniform(0.0, 0.25)  # the overshoot after the reach, a share of the move
        tau = rng.uniform(0.1, 0.3)
        bump = over * np.exp(-np.clip(t - t_hold, 0, None) / tau)[:, None] * (t >= t_hold)[:, None]
        rate_deg = rng.uniform(-3.0, 3.0, 5) if drift is None else np.full(5, drift)
        rate_n = rng.uniform(-0.4, 0.4, 5) * loaded
        angles = rest_flex + (hold_flex - rest_flex) * (s + bump * (s > 0.99))
        angles = angles + rate_deg * since * s
        forces = base + (hold_force * (1 + bump) + rate_n * since) * s
    else:  # closing in the air or keeping still: the pressure sensors barely notice
        hold_flex = rest_flex + (rng.uniform(5.0, 50.0, 5) if rng.random() < 0.6 else 0.0)
        angles = rest_flex + (hold_flex - rest_flex) * s
        forces = base + rng.uniform(0.0, 0.12, 5) * s + rng.uniform(-0.05, 0.05, 5) * t[:, None]
    truth = np.column_stack([angles[held].mean(axis=0), forces[held].mean(axis=0)])
    tremor = np.sin(2 * np.pi * rng.uniform(8, 12) * t[:, None] + rng.uniform(0, 6, 5))
    angles = (
        angles + rng.uniform(0.2, 0.6) * tremor + rng.normal(0, rng.uniform(0.2, 0.6), angles.shape)
    )
    forces = forces * (1 + 0.03 * tremor) + rng.normal(0, 0.04, forces.shape)
    frames = np.column_stack([t, np.clip(angles, 0, 90), np.clip(forces, 0, 20)])
    return frames, (truth if grasp else None)


def _error(antigen, truth):
    error = np.abs(antigen - truth)
    return error[:, 0].max(), error[:, 1].max()


def test_every_hold_found_within_tolerance():
    for seed in range(40):
        frames, truth = capture(seed)
        hold = find_hold(frames)
        deg, n = _error(hold.antigen, truth)
        assert deg <= TOL_DEG and n <= TOL_N, (seed, deg, n, hold.why)


def test_every_no_grasp_take_is_refused_naming_the_file(tmp_path):
    for seed in range(30):
        frames, _ = capture(1000 + seed, grasp=False)
        path = tmp_path / f"nothing-{seed}.csv"
        write_csv(Recording(frames), path)
        with pytest.raises(RecordingError) as info:
            extract(path)
        message = str(info.value)
        assert message.startswith(f"{path}: no grasp: forces never rise above the "), message
        assert "--grip-force" in message


def test_a_drifting_pressure_baseline_is_no_light_grasp():
    """Takes that grasp nothing while the sensors drift up to 0.05 N/s: the light grasp,
    measured from the reach, never takes the drift for contact, and the first refusal
    stands."""
    for seed in range(1000, 1120):
        frames, _ = capture(seed, grasp=False)
        with pytest.raises(NoHold, match="^no grasp: forces never rise"):
            find_hold(frames)


def test_a_hold_found_at_grip_force_is_read_as_before():
    for seed in range(20):
        frames, _ = capture(seed)
        hold = find_hold(frames)
        assert not hold.why.startswith("a light grasp")
        same = find_hold(frames, StableWindowConfig(light_grip_n=0.0))
        assert np.array_equal(hold.antigen, same.antigen) and hold.why == same.why


def test_rest_longer_than_the_hold_is_not_the_hold():
    frames, truth = capture(7, rest_s=4.0)
    hold = find_hold(frames)
    assert hold.rest_s[0] == 0.0 and hold.rest_s[1] >= 3.9
    assert hold.window.start_s >= hold.contact_s[0] >= 4.0
    assert hold.baseline[0, 1] >= 0.5  # the thumb's pressure at rest
    deg, n = _error(hold.antigen, truth)
    assert deg <= TOL_DEG and n <= TOL_N


def test_a_drifting_hold_is_still_a_hold():
    frames, truth = capture(11, drift=3.0)  # 3 deg/s on every finger
    hold = find_hold(frames)
    assert hold.window.duration_s >= 0.8
    deg, n = _error(hold.antigen, truth)
    assert deg <= TOL_DEG and n <= TOL_N


def test_no_grasp_message_says_what_was_seen():
    frames, _ = capture(3, grasp=False)
    frames[:, 1:6] = frames[:1, 1:6]  # a hand kept perfectly still
    with pytest.raises(ValueError) as info:
        find_hold(frames)
    text = str(info.value)
    assert "forces never rise above the rest baseline (" in text
    assert "flex never leaves the rest posture by more than 3 deg" in text


def test_glitch_frame_is_dropped_counted_and_warned(tmp_path):
    frames, truth = capture(5)
    i = len(frames) // 2
    frames[i, 3] = 108.19  # the middle finger reads 108 deg for one frame
    frames[i + 7, 8] += 6.0  # and the ring force spikes
    path = tmp_path / "glitch.csv"
    lines = [
        "t,thumb_deg,index_deg,middle_deg,ring_deg,little_deg,thumb_n,index_n,middle_n,ring_n,little_n"
    ]
    lines += [",".join(f"{v:.4f}" for v in row) for row in frames]
    path.write_text("\n".join(lines) + "\n")
    assert glitch_frames(frames)[[i, i + 7]].all()
    warnings = []
    ex = extract(path, warn=warnings.append)
    assert ex.dropped_frames == 2 and ex.to_dict()["dropped_frames"] == 2
    assert (
        len(warnings) == 1
        and f"line {i + 2}: middle_deg = 108.19 deg is outside 0..90" in warnings[0]
    )
    deg, n = _error(ex.antigen, truth)
    assert deg <= TOL_DEG and n <= TOL_N


def test_too_many_glitches_are_refused():
    frames, _ = capture(6)
    frames[::4, 2] = 120.0  # every fourth frame: 25 % bad
    with pytest.raises(ValueError, match=r"are glitches .* more than --max-bad 0.2"):
        find_hold(frames)
    assert find_hold(frames, StableWindowConfig(max_bad_share=0.3)).antigen.shape == (5, 2)


def test_extraction_json_says_which_phase_and_why(tmp_path):
    frames, _ = capture(9)
    ex = extract_recording(Recording(frames, source="take9"))
    data = json.loads(json.dumps(ex.to_dict()))
    assert data["rest_s"][0] == 0.0 and data["rest_s"][1] <= data["contact_s"][0] + 0.2
    assert data["contact_s"][0] <= data["window"]["start_s"] < data["window"]["end_s"]
    assert data["window"]["end_s"] <= data["contact_s"][1] + 1e-9
    assert "rest" in data["why"] and "contact" in data["why"] and "hold" in data["why"]
    (tmp_path / "a.json").write_text(json.dumps(data))  # still a valid JSON antigen
    np.testing.assert_allclose(extract(tmp_path / "a.json").antigen, ex.antigen)


def test_choose_first_last_longest():
    a, _ = capture(21)
    b, _ = capture(22, rest_s=1.0)
    b = b.copy()
    b[:, 0] += a[-1, 0] + 0.02
    both = np.vstack([a, b])
    longest = find_hold(both).window
    first = find_hold(both, StableWindowConfig(choose="first")).window
    last = find_hold(both, StableWindowConfig(choose="last")).window
    assert first.start_s < a[-1, 0] < last.start_s
    assert longest.start_s in (first.start_s, last.start_s)
