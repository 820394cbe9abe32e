"""`coda sim trial|snapshot` as the lead's coda/cli.py wires them."""

from __future__ import annotations

import argparse
import json

import pytest

from coda import cli_sim


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="coda")
    sub = parser.add_subparsers(dest="command", required=True)
    cli_sim.register(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_sim_trial_json_has_the_fields(capsys):
    code = _run(
        [
            "sim",
            "trial",
            "--object",
            "cube:0.05",
            "--posture",
            "50,50,50,50,50:4,4,4,4,4",
            "--seed",
            "1",
            "--json",
        ]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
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
    assert data["success"] is True and data["seed"] == 1 and data["object"] == "cube:0.05"


def test_sim_trial_human_table(capsys):
    assert _run(["sim", "trial", "--posture", "10,10,10,10,10", "--jitter", "0"]) == 0
    out = capsys.readouterr().out
    assert "success no" in out and "thumb" in out and "little" in out


@pytest.mark.parametrize("text", ["50,50,50,50", "a,b,c,d,e", "1,2,3,4,5:1,2", "1,2,3,4,5:1:2"])
def test_bad_posture_is_named_and_exits_2(capsys, text):
    assert _run(["sim", "trial", "--posture", text]) == 2
    assert repr(text) in capsys.readouterr().err


def test_bad_object_exits_2(capsys):
    assert _run(["sim", "trial", "--object", "mesh:nope.obj@1", "--posture", "1,2,3,4,5"]) == 2
    assert "nope.obj" in capsys.readouterr().err


def test_parse_posture_shapes():
    assert cli_sim.parse_posture("1,2,3,4,5").shape == (5,)
    assert cli_sim.parse_posture("1,2,3,4,5:6,7,8,9,10").tolist()[4] == [5.0, 10.0]


def test_sim_snapshot_writes_a_png(tmp_path, capsys):
    png = tmp_path / "grasp.png"
    code = _run(
        [
            "sim",
            "snapshot",
            "--object",
            "sphere:0.027",
            "--posture",
            "50,50,50,50,50:4,4,4,4,4",
            "--png",
            str(png),
        ]
    )
    assert code == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
