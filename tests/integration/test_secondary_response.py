"""The secondary response for real (issue 16, item 5): on another take of the same grasp by
the same person, and on a take by another person, each at a placement of its own, through real
processes on a real router, from recordings `coda glove synth` makes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from shared.affinity import affinity
from shared.ranges import FAILURES

OBJECT = "block"  # the catalogue's 5 cm wooden block


def _synth(tmp_path, person: int, seed: int) -> str:
    out = tmp_path / f"{OBJECT}-p{person}-s{seed}.csv"
    done = subprocess.run(
        [sys.executable, "-m", "coda.cli", "glove", "synth", "--object", OBJECT,
         "--person", str(person), "--seed", str(seed), "--out", str(out)],
        capture_output=True, text=True, timeout=60,
    )
    assert done.returncode == 0, done.stderr
    return str(out)


def _antigen(path: str) -> np.ndarray:
    done = subprocess.run([sys.executable, "-m", "coda.cli", "glove", "extract", path, "--json"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout)
    return np.column_stack([got["angles_deg"], got["forces_n"]])


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("takes")
    return {
        "first": _synth(tmp, 1, 1),
        "again": _synth(tmp, 1, 2),  # the same person, another take: another antigen
        "other": _synth(tmp, 3, 1),  # another person's hand and glove
    }


def test_another_take_is_recalled_and_grasped_at_its_own_placement(system, takes):
    first = system.teach(takes["first"])
    assert first["response"] == "primary" and first["success"], first
    again = system.teach(takes["again"])
    assert again["antigen_id"] != first["antigen_id"]
    assert again["response"] == "secondary" and again["class_id"] == first["class_id"], again
    assert again["success"], again  # the recalled policy holds the block where it now lies
    assert again["latency_s"] < first["latency_s"]
    # `best.affinity` means what a primary's does, the antibody's distance to this take; the
    # distance to the recalled class is `recall_distance`
    best = np.column_stack([again["best"]["angles_deg"], again["best"]["forces_n"]])
    expected = affinity(best[None], _antigen(takes["again"]))[0]
    assert again["best"]["affinity"] == pytest.approx(expected, rel=1e-6)
    assert 0 < again["best"]["recall_distance"] != again["best"]["affinity"]
    # another person: recalled if their take is near enough, else a primary response of its
    # own; either way the grasp is executed and its outcome stored
    other = system.teach(takes["other"])
    assert other["stored"], other
    if other["response"] == "secondary":
        assert other["class_id"] == first["class_id"]
    else:
        assert other["response"] == "primary" and other["class_id"] != first["class_id"]
    print(f"another person's take: {other['response']}, success {other['success']}, "
          f"affinity {other.get('best', {}).get('affinity')}")


def test_a_recalled_grasp_of_an_object_no_hand_can_place_fails_at_once(system, tmp_path):
    """Memory recalls by the demonstration, the object's kind and about its size: a take on a
    12 cm cube is answered from a 6 cm cube's class (2x), one on a 13 cm cube (2.2x) gets a
    primary response of its own. Neither cube fits the open hand, and every hand would refuse
    them: both teaches fail at once, saying so, and the trainer does not retry."""
    take = json.loads(open("data/demos/cube.json").read())

    def teach(obj: str) -> dict:
        path = tmp_path / f"{obj.replace(':', '-')}.json"
        path.write_text(json.dumps(take | {"object": obj}))
        return system.teach(str(path))

    first = teach("cube:0.06")
    assert first["response"] == "primary" and first["stored"], first
    before = system.log().count("trying again in")
    for obj, response in [("cube:0.12", "secondary"), ("cube:0.13", "primary")]:
        out = teach(obj)
        assert out["response"] == response, out
        assert (out["class_id"] == first["class_id"]) is (response == "secondary"), out
        assert out["success"] is False and "too wide for the open hand" in json.dumps(out), out
    assert system.log().count("trying again in") == before, system.log()[-3000:]


def test_a_grasp_that_ran_and_failed_says_how_in_the_text_output(system, tmp_path):
    first = system.teach("data/demos/cube.json")
    assert first["success"], first
    icy = json.loads(open("data/demos/cube.json").read()) | {"object": "cube:0.05,friction=0.05"}
    path = tmp_path / "icy.json"
    path.write_text(json.dumps(icy))
    done = system.coda("teach", str(path))
    assert done.returncode == 1, done.stdout + done.stderr  # recalled, ran, and fell
    assert "response secondary  success False" in done.stdout, done.stdout
    said = [line for line in done.stdout.splitlines() if line.startswith("grasp failed: ")]
    assert len(said) == 1 and said[0][len("grasp failed: "):] in FAILURES, done.stdout
    # the failed recall starts a maturation of the class, and the teach says so
    assert f"memory is maturing class {first['class_id']} (antigen " in done.stdout, done.stdout
