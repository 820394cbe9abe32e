"""Recordings in, antigen out: the stable-window rule and every bad-file kind."""

from __future__ import annotations

import json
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
    find_stable_window,
    read_csv,
    write_csv,
)

POSTURE = np.array([[25.0, 2.5], [40.0, 1.4], [35.0, 1.2], [33.0, 0.9], [45.0, 0.6]])


def grasp_frames(
    rate_hz=100.0,
    noise_deg=0.4,
    noise_n=0.04,
    drift_deg_s=0.0,
    hold=(1.5, 3.5),
    end_s=4.5,
    seed=0,
):
    """Open hand, close over 0.5 s, hold POSTURE, release: a known antigen under noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, end_s, 1.0 / rate_hz)
    s = np.clip((t - (hold[0] - 0.5)) / 0.5, 0, 1) - np.clip((t - hold[1]) / 0.4, 0, 1)
    angles = 5.0 + (POSTURE[:, 0] - 5.0) * s[:, None]
    forces = POSTURE[:, 1] * s[:, None]
    held = (t >= hold[0]) & (t <= hold[1])
    angles = angles + drift_deg_s * np.clip(t - hold[0], 0, None)[:, None] * held[:, None]
    angles = angles + rng.normal(0, noise_deg, angles.shape)
    forces = forces + rng.normal(0, noise_n, forces.shape) * (forces > 0)
    return np.column_stack([t, np.clip(angles, 0, 90), np.clip(forces, 0, 20)])


def assert_posture(antigen, tol_deg=0.4, tol_n=0.05):
    error = np.abs(antigen - POSTURE)
    assert error[:, 0].max() <= tol_deg and error[:, 1].max() <= tol_n, error


def write_rows(path, rows, header=DEFAULT_HEADER, comments=()):
    lines = list(comments) + [header] + [",".join(f"{v:.4f}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


# --------------------------------------------------------------------------- stable window


def test_clean_hold_gives_its_posture(tmp_path):
    path = write_rows(tmp_path / "g.csv", grasp_frames(), comments=["# object: cube:0.05"])
    ex = extract(path)
    assert ex.antigen.shape == (5, 2) and ex.antigen.dtype == np.float64
    np.testing.assert_allclose(ex.antigen[:, 0], POSTURE[:, 0], atol=0.3)
    np.testing.assert_allclose(ex.antigen[:, 1], POSTURE[:, 1], atol=0.03)
    assert 1.3 <= ex.window.start_s <= 1.7 and 3.3 <= ex.window.end_s <= 3.6
    assert ex.object == "cube:0.05" and ex.frames == 450 and ex.source == str(path)


def test_isolated_spikes_do_not_break_or_bias_the_window():
    frames = grasp_frames(seed=1)
    rng = np.random.default_rng(5)
    hold = np.flatnonzero((frames[:, 0] > 1.6) & (frames[:, 0] < 3.4))
    for i in rng.choice(hold, 12, replace=False):
        col = int(rng.integers(1, 11))
        frames[i : i + int(rng.integers(1, 3)), col] += 15.0 if col <= 5 else 2.5
    ex = extract_recording(Recording(frames))
    assert ex.window.duration_s > 1.7
    assert_posture(ex.antigen)


def test_slow_drift_still_counts_as_stable_and_averages():
    drift = 1.0  # deg/s: 2 deg over the hold, far below closing speed
    frames = grasp_frames(drift_deg_s=drift, seed=2)
    ex = extract_recording(Recording(frames))
    assert ex.window.duration_s > 1.7
    mid = (ex.window.start_s + ex.window.end_s) / 2 - 1.5
    np.testing.assert_allclose(ex.antigen[:, 0], POSTURE[:, 0] + drift * mid, atol=0.4)


def test_fast_motion_is_never_stable():
    frames = grasp_frames(seed=3)
    # a person who keeps adjusting: 3 deg, 4 Hz wobble through the whole hold
    frames[:, 1:6] += 3.0 * np.sin(2 * np.pi * 4.0 * frames[:, :1])
    frames[:, 1:6] = np.clip(frames[:, 1:6], 0, 90)
    with pytest.raises(RecordingError, match="never settle"):
        extract_recording(Recording(frames, source="wobbly"))


def test_open_hand_rest_is_not_the_grasp():
    """Long still rests before and after a short hold: the hold is chosen, not the rest."""
    frames = grasp_frames(hold=(3.0, 4.0), end_s=8.0, seed=4)
    ex = extract_recording(Recording(frames))
    assert 2.7 <= ex.window.start_s and ex.window.end_s <= 4.2
    assert ex.antigen[:, 1].sum() > 5.0


def test_longest_and_last_choice():
    frames = grasp_frames(hold=(1.5, 2.3), end_s=6.0, seed=6)
    second = grasp_frames(hold=(4.0, 5.5), end_s=6.0, seed=7)
    later = frames[:, 0] >= 3.0
    frames[later] = second[later]
    longest = find_stable_window(frames, StableWindowConfig())
    assert longest.start_s > 3.0
    frames2 = grasp_frames(hold=(1.5, 3.5), end_s=6.0, seed=6)
    short = grasp_frames(hold=(4.6, 5.4), end_s=6.0, seed=7)
    frames2[frames2[:, 0] >= 4.0] = short[short[:, 0] >= 4.0]
    assert find_stable_window(frames2, StableWindowConfig()).start_s < 2.0
    assert find_stable_window(frames2, StableWindowConfig(choose="last")).start_s > 4.0


def test_threshold_and_duration_are_configurable():
    frames = grasp_frames(noise_deg=1.2, seed=8)
    with pytest.raises(RecordingError, match="no stable window"):
        extract_recording(Recording(frames), StableWindowConfig(angle_threshold_deg=0.3))
    ok = extract_recording(Recording(frames), StableWindowConfig(angle_threshold_deg=2.5))
    assert ok.window.duration_s > 1.5
    with pytest.raises(RecordingError, match="longest stable stretch"):
        extract_recording(Recording(frames), StableWindowConfig(min_duration_s=3.0))


def test_glove_without_force_sensors_needs_grip_zero():
    frames = grasp_frames(seed=9)
    frames[:, 6:] = 0.0
    with pytest.raises(RecordingError, match="no grasp: forces never rise.*--grip-force"):
        extract_recording(Recording(frames))
    ex = extract_recording(Recording(frames), StableWindowConfig(grip_force_n=0.0))
    assert ex.window.duration_s > 0.5


@pytest.mark.parametrize("rate", [50.0, 100.0])
def test_works_at_glove_rates(rate):
    ex = extract_recording(Recording(grasp_frames(rate_hz=rate, seed=10)))
    assert_posture(ex.antigen)


def test_config_rejects_nonsense():
    for bad in (
        {"window_s": 0},
        {"min_duration_s": -1},
        {"spike_kernel": 4},
        {"choose": "middle"},
        {"grip_force_n": float("nan")},
    ):
        with pytest.raises(ValueError):
            StableWindowConfig(**bad)


# --------------------------------------------------------------------------- formats


def test_to_dict_is_json_and_a_valid_antigen_file(tmp_path):
    ex = extract(write_rows(tmp_path / "g.csv", grasp_frames(), comments=["# person: ana"]))
    data = ex.to_dict()
    assert data["person"] == "ana" and data["window"]["end_index"] > data["window"]["start_index"]
    (tmp_path / "a.json").write_text(json.dumps(data))
    again = extract(tmp_path / "a.json")
    np.testing.assert_allclose(again.antigen, ex.antigen)
    assert again.window is None and again.person == "ana"


def test_json_antigen(tmp_path):
    path = tmp_path / "cube.json"
    path.write_text(
        json.dumps(
            {
                "angles_deg": [20, 40, 35, 33, 45],
                "forces_n": [2.5, 1.4, 1.2, 0.9, 0.6],
                "object": "cube:0.05",
                "glove": "g1",
            }
        )
    )
    ex = extract(path)
    np.testing.assert_allclose(ex.antigen[:, 0], [20, 40, 35, 33, 45])
    assert (ex.object, ex.glove, ex.person, ex.frames) == ("cube:0.05", "g1", None, 0)


def test_jsonl_recording_both_forms(tmp_path):
    frames = grasp_frames(seed=11)
    lines = [json.dumps({"object": "sphere:0.027", "person": "p9"})]
    for i, r in enumerate(frames):
        if i % 2:
            lines.append(
                json.dumps({"t": r[0], "angles_deg": list(r[1:6]), "forces_n": list(r[6:])})
            )
        else:
            lines.append(json.dumps(dict(zip(DEFAULT_HEADER.split(","), r.tolist(), strict=True))))
    path = tmp_path / "g.jsonl"
    path.write_text("\n".join(lines) + "\n")
    ex = extract(path)
    assert ex.object == "sphere:0.027" and ex.person == "p9" and ex.frames == len(frames)
    assert_posture(ex.antigen)


def test_column_mapping_for_another_glove(tmp_path):
    frames = grasp_frames(seed=12)
    names = ["time_ms"] + [f"flex{i}" for i in range(5)] + [f"fsr{i}_g" for i in range(5)]
    theirs = frames.copy()
    theirs[:, 0] *= 1000.0
    theirs[:, 6:] *= 1000.0 / 9.80665  # grams-force
    rows = [list(r) + [0.0] for r in theirs]
    path = write_rows(tmp_path / "other.csv", rows, header=",".join(names + ["imu_x"]))
    mapping = {
        "columns": dict(zip(DEFAULT_HEADER.split(","), names, strict=True)),
        "scale": {"t": 0.001, "forces": 9.80665 / 1000.0},
        "ignore": ["imu_x"],
    }
    (tmp_path / "map.json").write_text(json.dumps(mapping))
    for m in (mapping, tmp_path / "map.json", ColumnMapping.load(tmp_path / "map.json")):
        ex = extract(path, mapping=m)
        assert_posture(ex.antigen)
    with pytest.raises(RecordingError, match=r"other\.csv:1: unknown column 'time_ms'"):
        extract(path)


def test_sidecar_metadata(tmp_path):
    path = write_rows(tmp_path / "g.csv", grasp_frames(seed=13))
    (tmp_path / "g.meta.json").write_text(
        json.dumps({"object": "cylinder:0.025x0.06", "glove": "L"})
    )
    ex = extract(path)
    assert ex.object == "cylinder:0.025x0.06" and ex.glove == "L"


def test_write_csv_round_trip(tmp_path):
    rec = Recording(grasp_frames(seed=14), object="cube:0.05", person="p1", glove="g")
    write_csv(rec, tmp_path / "r.csv")
    back = read_csv(tmp_path / "r.csv")
    np.testing.assert_allclose(back.frames, rec.frames, atol=0.006)
    assert (back.object, back.person, back.glove) == ("cube:0.05", "p1", "g")


def test_tab_separated_files_are_read_as_tabs(tmp_path):
    """A `.tsv` file, or any file whose header has tabs and no commas, is split on tabs; a
    mapping's own delimiter wins."""
    rec = Recording(grasp_frames(seed=15), object="cube:0.05", person="p1", glove="g")
    write_csv(rec, tmp_path / "r.csv")
    tabbed = (tmp_path / "r.csv").read_text().replace(",", "\t")
    want = extract(tmp_path / "r.csv").antigen
    for name in ("r.tsv", "r.txt", "r.log"):
        (tmp_path / name).write_text(tabbed)
        np.testing.assert_array_equal(extract(tmp_path / name).antigen, want)
    semi = ColumnMapping(delimiter=";")
    (tmp_path / "s.csv").write_text((tmp_path / "r.csv").read_text().replace(",", ";"))
    np.testing.assert_array_equal(extract(tmp_path / "s.csv", mapping=semi).antigen, want)
    with pytest.raises(RecordingError, match="unknown column"):
        extract(tmp_path / "r.tsv", mapping=ColumnMapping(delimiter=","))


# --------------------------------------------------------------------------- bad files

GOOD = "0.00,20,40,35,33,45,2.5,1.4,1.2,0.9,0.6"


def bad_csv(tmp_path, lines, name="bad.csv"):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def row(t, **change):
    cells = dict(zip(DEFAULT_HEADER.split(","), GOOD.split(","), strict=True))
    cells["t"] = f"{t:.2f}"
    cells.update({k: str(v) for k, v in change.items()})
    return ",".join(cells.values())


@pytest.mark.parametrize(
    ("lines", "line", "what"),
    [
        (
            ["# object: cube:0.05", DEFAULT_HEADER, row(0), row(0.01, index_deg="nan")],
            4,
            "index_deg is nan",
        ),
        ([DEFAULT_HEADER, row(0), row(0.01, ring_n="inf")], 3, "ring_n is inf"),
        (
            [DEFAULT_HEADER, row(0), row(0.01, middle_deg="abc")],
            3,
            "middle_deg: 'abc' is not a number",
        ),
        ([DEFAULT_HEADER, row(0), row(0.01, thumb_n="")], 3, "thumb_n: '' is not a number"),
        ([DEFAULT_HEADER, row(0), row(0.01) + ",7"], 3, "expected 11 values"),
        ([DEFAULT_HEADER, row(0), "0.01,20,40"], 3, "got 3"),
        ([DEFAULT_HEADER.replace("ring_n", "ring_force")], 1, "unknown column 'ring_force'"),
        (["# c", DEFAULT_HEADER.replace(",little_n", "")], 2, "missing column(s) little_n"),
        ([DEFAULT_HEADER + ",t"], 1, "column 't' appears twice"),
        ([DEFAULT_HEADER, row(0.5), row(0.4)], 3, "time 0.4 s is not after"),
        ([GOOD, GOOD], 1, "expected a header line"),
    ],
)
def test_bad_csv_names_file_and_line(tmp_path, lines, line, what):
    path = bad_csv(tmp_path, lines)
    with pytest.raises(RecordingError) as info:
        extract(path)
    message = str(info.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert what in message
    assert info.value.line == line and info.value.path == str(path)
    assert isinstance(info.value, ValueError)


def test_too_few_frames_and_no_header(tmp_path):
    path = bad_csv(tmp_path, [DEFAULT_HEADER, row(0), row(0.01)])
    with pytest.raises(RecordingError, match=re.escape(f"{path}: too few frames: 2")):
        extract(path)
    path = bad_csv(tmp_path, ["# object: cube:0.05"], name="empty.csv")
    with pytest.raises(RecordingError, match="no header line"):
        extract(path)


def test_no_stable_window_names_file(tmp_path):
    frames = grasp_frames(seed=15)
    frames[:, 1:6] = np.clip(frames[:, 1:6] + 10 * np.sin(6 * frames[:, :1]), 0, 90)
    path = write_rows(tmp_path / "moving.csv", frames)
    with pytest.raises(RecordingError, match=re.escape(f"{path}: no stable window")):
        extract(path)


def test_missing_file_and_binary(tmp_path):
    with pytest.raises(RecordingError, match="nope.csv: no such file"):
        extract(tmp_path / "nope.csv")
    path = tmp_path / "bin.csv"
    path.write_bytes(DEFAULT_HEADER.encode() + b"\n0,1,2\xff\xfe\n")
    with pytest.raises(RecordingError, match=r"bin\.csv:2: not UTF-8"):
        extract(path)


@pytest.mark.parametrize(
    ("text", "line", "what"),
    [
        ('{"angles_deg": [1,2,3,4,5],\n "forces_n": [1,2,3,4,]}', 2, "not valid JSON"),
        (
            '{"angles_deg": [1,2,3,4],\n "forces_n": [1,2,3,4,5]}',
            1,
            "angles_deg must have 5 numbers",
        ),
        (
            '{"angles_deg": [1,2,3,4,5],\n "forces_n": [1,2,"x",4,5]}',
            2,
            "forces_n[2] (middle): 'x'",
        ),
        (
            '{"angles_deg": [1,2,3,4,5],\n\n "forces_n": [1,2,3,4,50]}',
            3,
            "forces_n[4] (little) = 50 N",
        ),
        (
            '{"angles_deg": [1,2,3,4,-5],\n "forces_n": [1,2,3,4,5]}',
            1,
            "angles_deg[4] (little) = -5 deg",
        ),
        (
            '{"angles_deg": [1,2,3,4,5],\n "forces_n": [1,2,3,4,5],\n "objet": "x"}',
            3,
            "unknown key 'objet'",
        ),
    ],
)
def test_bad_json_antigen(tmp_path, text, line, what):
    path = tmp_path / "a.json"
    path.write_text(text)
    with pytest.raises(RecordingError) as info:
        extract(path)
    assert str(info.value).startswith(f"{path}:{line}: ") and what in str(info.value)


def test_bad_json_antigen_without_line(tmp_path):
    path = tmp_path / "a.json"
    path.write_text('{"angles_deg": [1,2,3,4,NaN], "forces_n": [1,2,3,4,5]}')
    with pytest.raises(RecordingError, match="NaN is not a finite number"):
        extract(path)
    path.write_text('{"angles_deg": [1,2,3,4,5]}')
    with pytest.raises(RecordingError, match="missing 'forces_n'"):
        extract(path)


@pytest.mark.parametrize(
    ("line_text", "what"),
    [
        ('{"t": 0.01, "angles_deg": [1,2,3,4,5]', "not valid JSON"),
        (
            '{"t": 0.01, "angles_deg": [1,2,3,4,5], "forces_n": [1,2,3,4,5], "x": 1}',
            "unknown key(s) 'x'",
        ),
        ('{"angles_deg": [1,2,3,4,5], "forces_n": [1,2,3,4,5]}', "missing 't'"),
        ('{"t": 0.01, "angles_deg": [1,2,3,4,NaN], "forces_n": [1,2,3,4,5]}', "NaN"),
        ("[1, 2]", "must be a JSON object"),
        ('{"t": 0.01, "thumb_deg": 3}', "missing key(s) index_deg"),
    ],
)
def test_bad_jsonl_names_line(tmp_path, line_text, what):
    good = '{"t": 0.0, "angles_deg": [1,2,3,4,5], "forces_n": [1,2,3,4,5]}'
    path = tmp_path / "g.jsonl"
    path.write_text(f"{good}\n{line_text}\n")
    with pytest.raises(RecordingError) as info:
        extract(path)
    assert str(info.value).startswith(f"{path}:2: ") and what in str(info.value)


def test_bad_mapping_names_mapping_file(tmp_path):
    bad = tmp_path / "map.json"
    bad.write_text(json.dumps({"columns": {"thumb_angle": "f0"}}))
    with pytest.raises(RecordingError, match=r"map\.json: unknown field 'thumb_angle'"):
        ColumnMapping.load(bad)
    bad.write_text('{"columns": {')
    with pytest.raises(RecordingError, match=r"map\.json:1: not valid JSON"):
        ColumnMapping.load(bad)
    with pytest.raises(RecordingError, match="several fields map"):
        ColumnMapping(columns={"thumb_deg": "a", "index_deg": "a"})
    with pytest.raises(RecordingError, match="scale for 't'"):
        ColumnMapping.from_dict({"scale": {"t": "fast"}})


def test_an_object_the_file_names_is_checked_naming_the_file(tmp_path):
    """A file naming an object no part of the system can build is refused where the file is
    read; an object given with it (`--object`) replaces it."""
    antigen = tmp_path / "a.json"
    antigen.write_text('{"angles_deg": [10, 20, 30, 40, 50], "forces_n": [1, 1, 1, 1, 1], '
                       '"object": "torus:1"}')
    rec = Recording(grasp_frames(seed=16), object="cube:0.05,mass=0.1,mass=0.2")
    write_csv(rec, tmp_path / "r.csv")
    for path, says in [(antigen, "unknown shape 'torus'"), (tmp_path / "r.csv", "given twice")]:
        with pytest.raises(RecordingError, match=f"{path.name}: the object it names: .*{says}"):
            extract(path)
        assert extract(path, object="cube:0.05").object == "cube:0.05"


def test_a_clock_in_milliseconds_is_pointed_out(tmp_path):
    frames = grasp_frames(seed=17)
    said: list[str] = []
    extract_recording(Recording(frames, source="s.csv"), warn=said.append)
    assert not any("milliseconds" in text for text in said)
    slow = frames.copy()
    slow[:, 0] *= 1000.0
    extract_recording(Recording(slow, source="ms.csv"), warn=said.append)
    assert any(t.startswith("ms.csv: frames come every 10 s") and '{"t": 0.001}' in t
               for t in said), said
