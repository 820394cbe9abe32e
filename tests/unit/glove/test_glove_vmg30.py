"""The VMG30 reader, the one option surface, and `coda glove synth` read back by `extract`."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from coda.cli_glove import register
from services.glove.options import add_window_options, read_options, window_config
from services.glove.recording import RecordingError, extract
from services.glove.teacher import Person, demonstrate
from services.glove.vmg30 import Vmg30Calibration, looks_like_vmg30, read_vmg30, write_vmg30


def vmg30_lines(angles, forces, rate=100.0, stuck=None):
    """A VMG30 export written by hand: tick, time, 23 values, 8 quaternion numbers."""
    out = []
    for i, (a, f) in enumerate(zip(angles, forces, strict=True)):
        values = np.zeros(23)
        values[[0, 2, 4, 6, 8]] = a / 0.09 + 20  # second phalanges read a little more
        values[[1, 3, 5, 7, 9]] = a / 0.09 - 20
        if stuck is not None:
            values[stuck] = 1000
        values[14:19] = 999 - f / 0.02
        t = i / rate
        out.append(
            ",".join(
                [str(1000 + round(t * 1000)), f"{12.5 + t:.3f}"]
                + [f"{v:.0f}" for v in values]
                + ["0.1"] * 8
            )
        )
    return "\n".join(out) + "\n"


def test_reads_layout_scaling_and_saturated_phalanx(tmp_path):
    n = 50
    angles = np.tile([20.0, 40.0, 45.0, 30.0, 60.0], (n, 1))
    forces = np.tile([3.0, 1.0, 0.0, 0.0, 0.5], (n, 1))
    path = tmp_path / "take.txt"
    path.write_text("# object: cube:0.05\n" + vmg30_lines(angles, forces, stuck=4))
    assert looks_like_vmg30(path)
    rec = read_vmg30(path)
    assert rec.object == "cube:0.05" and rec.glove == "vmg30"
    np.testing.assert_allclose(rec.t[:3], [0.0, 0.01, 0.02], atol=1e-9)
    # middle's second phalanx stuck at 1000: its first phalanx alone (45 deg - 20 units)
    np.testing.assert_allclose(rec.angles[0], [20, 40, 45 - 1.8, 30, 60], atol=0.05)
    np.testing.assert_allclose(rec.forces[0], forces[0], atol=0.02)
    cal = Vmg30Calibration.from_dict({"flex_deg_per_unit": 0.1, "pressure_n_per_unit": 0.01})
    scaled = read_vmg30(path, cal)
    assert scaled.angles[0, 0] == pytest.approx(20 / 0.9, abs=0.1)
    assert scaled.forces[0, 0] == pytest.approx(1.5, abs=0.01)


def test_calibration_file_json_and_toml(tmp_path):
    (tmp_path / "c.toml").write_text("flex_deg_per_unit = 0.1\npressure_zero = 1000\n")
    cal = Vmg30Calibration.load(tmp_path / "c.toml")
    assert cal.flex_deg_per_unit == (0.1,) * 5 and cal.pressure_zero == (1000.0,) * 5
    (tmp_path / "c.json").write_text(json.dumps({"flex_gain": 1}))
    with pytest.raises(RecordingError, match=r"c\.json: unknown key\(s\) 'flex_gain'"):
        Vmg30Calibration.load(tmp_path / "c.json")


def test_bad_vmg30_lines_name_the_line(tmp_path):
    good = vmg30_lines(np.full((3, 5), 20.0), np.zeros((3, 5))).splitlines()
    path = tmp_path / "bad.txt"
    path.write_text("\n".join([*good, "1,2,3"]) + "\n")
    with pytest.raises(RecordingError, match=r"bad\.txt:4: expected a tick"):
        read_vmg30(path)
    path.write_text("\n".join([good[1], good[0]]) + "\n")
    with pytest.raises(RecordingError, match=r"bad\.txt:2: time goes backwards"):
        read_vmg30(path)


def test_teacher_demonstration_as_vmg30_extracts_to_its_hold(tmp_path):
    rec = demonstrate("cylinder:0.03x0.1,mass=0.3", Person.from_seed(8), seed=3)
    path = tmp_path / "p8.txt"
    write_vmg30(rec, path)
    for glove in ("vmg30", None):  # named, or recognised by its shape
        ex = extract(path, glove=glove)
        error = np.abs(ex.antigen - rec.meta["hold_glove"]).max(axis=0)
        assert error[0] <= 6.0 and error[1] <= 0.8, error


def parse(argv):
    parser = argparse.ArgumentParser(prog="coda")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_one_option_surface_names_the_flags():
    parser = argparse.ArgumentParser()
    add_window_options(parser)
    args = parser.parse_args(["--min-duration", "0.8", "--choose", "last", "--grip-force", "0"])
    config = window_config(args)
    assert config.min_duration_s == 0.8 and config.choose == "last" and config.grip_force_n == 0
    for bad, flag in (
        ("--min-duration=-1", "--min-duration"),
        ("--threshold=0", "--threshold"),
        ("--grip-force=-2", "--grip-force"),
        ("--max-bad=1.5", "--max-bad"),
    ):
        with pytest.raises(ValueError, match=f"^{flag} must be"):
            read_options(parser.parse_args([bad]))


def test_cli_synth_then_extract_with_object(tmp_path, capsys):
    out = tmp_path / "egg.csv"
    assert (
        parse(
            [
                "glove",
                "synth",
                "--object",
                "egg",
                "--person",
                "17",
                "--out",
                str(out),
                "--seed",
                "4",
            ]
        )
        == 0
    )
    assert "wrote" in capsys.readouterr().out
    rec = demonstrate("egg", Person.from_seed(17), seed=4)
    code = parse(["glove", "extract", str(out), "--json", "--object", "cube:0.04"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and data["object"] == "cube:0.04" and data["dropped_frames"] >= 0
    assert data["rest_s"][0] == 0.0 and data["contact_s"][0] <= data["window"]["start_s"]
    antigen = np.column_stack([data["angles_deg"], data["forces_n"]])
    error = np.abs(antigen - rec.meta["hold_glove"]).max(axis=0)
    assert error[0] <= 6.0 and error[1] <= 0.8, error


def test_cli_synth_refuses_a_mesh_it_cannot_find(tmp_path, capsys):
    out = tmp_path / "ghost.csv"
    argv = ["glove", "synth", "--object", "mesh:no/such.obj@0.05", "--person", "3"]
    assert parse([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--object" in err and "'no/such.obj' not found" in err and not out.exists()
    assert parse(["glove", "synth", "--object", "urdf:duck_vhacd.urdf@0.6", "--person", "3",
                  "--out", str(out)]) == 0  # a pybullet_data file is found
    assert out.exists()


def test_cli_synth_refuses_files_the_simulator_refuses_and_sizes_out_of_reach(tmp_path, capsys):
    """The teacher sizes its grasp from the file: an empty mesh, text that is not a URDF or
    a scale that makes a 165 m duck would give a demonstration of no object."""
    empty, junk = tmp_path / "empty.obj", tmp_path / "junk.urdf"
    empty.write_text("# nothing\n")
    junk.write_text("not a urdf")
    out = tmp_path / "x.csv"
    for obj, says in [(f"mesh:{empty}@1", "empty.obj': no mesh vertices"),
                      (f"urdf:{junk}@1", "junk.urdf' is not a URDF"),
                      ("mesh:duck_vhacd.obj@100", "165 m across at scale 100"),
                      ("urdf:plane.urdf@1", "within 0.005..0.5 m (change @SCALE)")]:
        assert parse(["glove", "synth", "--object", obj, "--person", "3", "--out", str(out)]) == 2
        assert says in capsys.readouterr().err and not out.exists(), obj


def test_cli_synth_warns_where_a_urdf_cannot_be_sized(tmp_path, capsys):
    visual = tmp_path / "visual_only.urdf"
    visual.write_text("<robot name='v'><link name='base'><inertial><mass value='0.1'/>"
                      "</inertial></link></robot>")
    out = tmp_path / "v.csv"
    assert parse(["glove", "synth", "--object", f"urdf:{visual}@0.05", "--person", "3",
                  "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "no link/collision/geometry" in err and "0.05 m across" in err
    assert out.exists()


def test_cli_synth_refuses_a_negative_seed_naming_the_flag(tmp_path, capsys):
    out = tmp_path / "x.csv"
    for extra, says in [(["--person", "-1"], "--person must be an integer >= 0, got -1"),
                        (["--person", "3", "--seed", "-2"], "--seed must be an integer >= 0")]:
        assert parse(["glove", "synth", "--object", "egg", *extra, "--out", str(out)]) == 2
        assert says in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("name, read_as", [("x.json", "a JSON antigen"),
                                            ("x.jsonl", "JSON lines"),
                                            ("x.tsv", "tab-separated text")])
def test_cli_synth_refuses_a_name_it_would_not_be_read_back_by(tmp_path, capsys, name, read_as):
    out = tmp_path / name
    assert parse(["glove", "synth", "--object", "egg", "--person", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--out {out}" in err and f"read as {read_as}" in err and "name it .csv" in err
    assert not out.exists()
    txt = tmp_path / "x.txt"  # read as CSV, as written
    assert parse(["glove", "synth", "--object", "egg", "--person", "3", "--out", str(txt)]) == 0
    assert parse(["glove", "extract", str(txt), "--json"]) == 0


def test_cli_no_grasp_names_file_and_flag(tmp_path, capsys):
    rec = demonstrate("cube:0.05", Person.from_seed(2), seed=1)
    frames = rec.frames.copy()
    frames[:, 1:] = frames[:20, 1:].mean(axis=0)  # the hand never moves from its rest
    path = tmp_path / "nothing.csv"
    lines = [
        "t,thumb_deg,index_deg,middle_deg,ring_deg,little_deg,thumb_n,index_n,middle_n,"
        "ring_n,little_n"
    ] + [",".join(f"{v:.3f}" for v in r) for r in frames]
    path.write_text("\n".join(lines) + "\n")
    assert parse(["glove", "extract", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: no grasp: forces never rise above the" in err and "--grip-force" in err
    assert parse(["glove", "extract", str(path), "--min-duration", "-1"]) == 2
    assert "--min-duration must be a positive number" in capsys.readouterr().err
    assert parse(["glove", "extract", str(path), "--light-grip", "-1"]) == 2
    assert "--light-grip must be a number >= 0" in capsys.readouterr().err


def test_cli_synth_warns_of_an_object_the_simulated_hand_refuses(tmp_path, capsys):
    """A person can demonstrate a 40 cm ball (for another hand); the recording is written,
    and the warning says the teach of it will fail, and why."""
    out = tmp_path / "ball.csv"
    assert parse(["glove", "synth", "--object", "sphere:0.2", "--person", "3",
                  "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning: the simulated hand refuses this object" in err and "too wide" in err
    assert out.exists()
    assert parse(["glove", "synth", "--object", "egg", "--person", "3", "--out", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err


def test_cli_synth_says_when_extract_would_find_no_hold_and_which_flag_reads_it(
    tmp_path, capsys
):
    """A person holds a 0.2 N-break cylinder with less than the 0.4 N light grip that extract
    looks for: the recording is written, and synth names the flag that reads it back."""
    out = tmp_path / "fragile.csv"
    spec = "cylinder:0.015x0.05,mass=0.01,break=0.2"
    assert parse(["glove", "synth", "--object", spec, "--person", "3", "--out", str(out)]) == 0
    said = capsys.readouterr()
    err = said.err
    assert "no grasp: forces never rise" in err and "or less for a light grasp" in err, err
    pressed = float(said.out.split("the person pressed at most ")[1].split(" N")[0])
    assert 0 < pressed < 0.2, said.out  # under the break force, whatever the glove reads
    assert "it is read back with --light-grip 0.1" in err, err
    assert parse(["glove", "extract", str(out)]) == 2
    assert parse(["glove", "extract", str(out), "--light-grip", "0.1"]) == 0
