"""`coda sim reach`: a grid of closures tells an object the hand cannot hold from one it can."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from coda import cli_sim
from services.hand.reach import SHAPES, best_closure, closures, reach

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


def test_where_nothing_holds_cleanly_the_best_closure_is_one_that_held():
    """A slippery cube held only by crushing closures: the verdict names one that held it,
    not the first that lifted nothing (which has no damage either)."""
    posture = SMALL[0][1].tolist()
    rows = [
        {"shape": "power", "posture": posture, "held": 0, "success": 0, "broken": 0, "damage": 0},
        {"shape": "power", "posture": posture, "held": 2, "success": 0, "broken": 0, "damage": 2},
        {"shape": "power", "posture": posture, "held": 1, "success": 0, "broken": 0, "damage": 1},
    ]
    assert best_closure(rows) is rows[1]
    clean = dict(rows[0], held=1, success=1)
    assert best_closure([*rows, clean]) is clean
    data = {"best": rows[1], "seeds": 2, "held_at_all": 2 / 3, "held_cleanly_somewhere": 0.0}
    assert "held at 2/2 placements" in cli_sim._verdict(data)
