"""`coda sim reach`: a grid of closures tells an object the hand cannot hold from one it can."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from coda import cli_sim
from services.hand.reach import SHAPES, closures, reach

SMALL = closures(shapes=("power",), flex_deg=(60.0,), thumb_deg=(50.0,), limits_n=((2.0, 4.0),))


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="coda")
    cli_sim.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_the_grid_closes_only_the_fingers_of_each_shape():
    grid = closures()
    assert len(grid) == 3 * 4 * 4 * 3
    for shape, posture in grid:
        closed = {i for i in range(1, 5) if posture[i, 0] > 0}
        assert closed == set(SHAPES[shape]) and posture[0, 0] > 0
        assert np.all(posture[:, 1] > 0)
    with pytest.raises(ValueError, match="unknown grasp shape 'fist'"):
        closures(shapes=("fist",))


def test_a_light_cube_is_held_and_a_lead_ball_is_beyond_the_hand(sim):
    light = reach(sim, "cube:0.05", seeds=1, grid=SMALL)
    assert light["held_cleanly_everywhere"] == 1.0 and light["best"]["success"] == 1
    lead = reach(sim, "sphere:0.03,mass=1.5,friction=0.3", seeds=1, grid=SMALL)
    assert lead["held_at_all"] == 0.0 and lead["best"]["success"] == 0
    assert "beyond what this hand can lift" in cli_sim._verdict(lead)
    assert "held cleanly by 100% of the closures" in cli_sim._verdict(light)
    with pytest.raises(ValueError, match="seeds must be 1 or more"):
        reach(sim, "cube:0.05", seeds=0, grid=SMALL)


def test_sim_reach_json_and_bad_input(capsys, monkeypatch):
    import services.hand.reach as module

    monkeypatch.setattr(module, "closures", lambda: SMALL)  # one closure: a short test
    assert _run(["sim", "reach", "--object", "cube:0.05", "--seeds", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["closures"] == 1 and data["rows"][0]["success"] == 1
    assert data["object"] == "cube:0.05"
    assert _run(["sim", "reach", "--seeds", "0"]) == 2
    assert "--seeds must be 1 or more, got 0" in capsys.readouterr().err
    assert _run(["sim", "reach", "--object", "sphere:-1"]) == 2
    assert "sphere:-1" in capsys.readouterr().err
