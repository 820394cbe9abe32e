"""Selection on the real hand simulator: from a demonstration the robot hand cannot execute as
shown (the person's hand is bigger, so the glove reads too open a grasp) to a repertoire of
postures that pass the grasp trial, within the default trial budget."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.cloner.cloning import CloneConfig, clone
from services.evaluator.selection import (
    Confirmation,
    SelectionConfig,
    closure_drift,
    select,
    sensed_postures,
)
from services.glove.recording import extract
from services.hand.sim import HandSim
from shared.affinity import affinity
from shared.reward import RewardConfig

DEMOS = Path(__file__).resolve().parents[3] / "data" / "demos"


@pytest.fixture(scope="module")
def sim():
    hand = HandSim()
    yield hand
    hand.close()


def _passed(result: dict) -> bool:
    return bool(result["success"] and not result["damage"])


def _run(sim: HandSim, obj: str, seed: int):
    """run_trials on the simulator, a fresh placement seed per trial (as the evaluator does)."""
    counter = [0]

    def run_trials(postures: np.ndarray) -> list[dict]:
        out = []
        for posture in postures:
            out.append(sim.trial(obj, posture, seed=seed + counter[0]).to_dict())
            counter[0] += 1
        return out

    return run_trials, counter


_TAUGHT: dict[tuple[str, int], tuple] = {}


def _teach(sim: HandSim, demo: str, seed: int = 0, cached: bool = True):
    """(extraction, repertoire, trials run) of clone + select with the defaults on `sim`."""
    if cached and (demo, seed) in _TAUGHT:
        return _TAUGHT[demo, seed]
    ex = extract(DEMOS / demo)
    run_trials, counter = _run(sim, ex.object, seed)
    rng = np.random.default_rng(seed)
    rep = select(ex.antigen, clone(ex.antigen, CloneConfig(), rng), run_trials, rng=rng)
    _TAUGHT[demo, seed] = (ex, rep, counter[0])
    return _TAUGHT[demo, seed]


@pytest.mark.parametrize("demo", ["cube-p1.csv", "sphere-p1.csv"])
def test_a_failing_demonstration_yields_a_repertoire_that_grasps(sim, demo):
    ex = extract(DEMOS / demo)
    raw = [sim.trial(ex.object, ex.antigen, seed=s).to_dict() for s in range(3)]
    assert not any(_passed(r) for r in raw), "the raw demonstration should fail on the robot hand"

    _, rep, ran = _teach(sim, demo)
    cfg = SelectionConfig()
    assert rep.trials_used == ran <= cfg.trial_budget == 48
    assert len(rep) == cfg.m
    assert rep.passed.sum() >= cfg.m // 2, rep.history
    assert rep.passed[rep.best_index]
    # the best held on the confirmation placements too, not on one lucky seed
    assert rep.confirm_trials[rep.best_index] >= 1
    assert rep.confirm_passed[rep.best_index] == rep.confirm_trials[rep.best_index]
    # and what the hand sensed on each confirmation it passed is kept for the trainer
    readings = rep.trial_results[rep.best_index]["confirm_readings"]
    assert len(readings) == rep.confirm_passed[rep.best_index]
    assert all(len(r["flex_deg"]) == len(r["fsr_n"]) == 5 for r in readings)
    # every repertoire antibody is still within the affinity threshold of the demonstration
    assert np.all(affinity(rep.antibodies, ex.antigen) <= cfg.affinity_threshold + 1e-9)
    # the robot hand had to close further than the person's glove read
    assert rep.best[0, 0] > ex.antigen[0, 0] + 10.0
    np.testing.assert_array_equal(rep.trial_success, [r["success"] for r in rep.trial_results])
    assert np.all(np.isfinite(rep.sensed_reward))


def test_the_best_antibody_grasps_on_fresh_placements(sim):
    ex, rep, _ = _teach(sim, "cube-p1.csv")
    fresh = [sim.trial(ex.object, rep.best, seed=10_000 + k).to_dict() for k in range(5)]
    assert all(_passed(r) for r in fresh)


def test_the_sensing_of_an_open_grasp_asks_the_fingers_to_close(sim):
    ex = extract(DEMOS / "cube-p1.csv")
    result = sim.trial(ex.object, ex.antigen, seed=0).to_dict()
    sensed = sensed_postures([result])
    drift = closure_drift(sensed, ex.antigen, 10.0, RewardConfig())[0]
    # no fingertip pressed as hard as demonstrated: every finger is asked to close, none to open
    lo, _ = RewardConfig().band(ex.antigen)
    short = sensed[0, :, 1] < lo
    assert short.any()
    assert np.all(drift[short, 0] > 0) and np.all(drift[:, 0] >= 0)
    assert np.all(drift[:, 1] == 0)


def test_selection_on_the_simulator_is_seeded(sim):
    _, a, _ = _teach(sim, "cube-p1.csv")
    _, b, _ = _teach(sim, "cube-p1.csv", cached=False)
    np.testing.assert_array_equal(a.antibodies, b.antibodies)
    assert a.best_index == b.best_index and a.trials_used == b.trials_used


def test_bench_evaluates_a_demonstration_end_to_end(sim):
    from services.evaluator.bench import evaluate_demo, markdown

    cfg = SelectionConfig(top_k=4, trial_budget=6, confirmation=Confirmation(rounds=((1, 2),)))
    row = evaluate_demo(DEMOS / "cube-p1.csv", None, CloneConfig(n=100), cfg, None, 0, sim, 3)
    assert row["object"] == "cube:0.05" and row["raw_demo_passed"] is False
    assert row["trials_used"] <= 6 and row["repertoire_size"] == 4
    assert 0.0 <= row["repertoire_success_rate"] <= 1.0
    assert row["executed_success_rate"] in (0.0, 1 / 3, 2 / 3, 1.0)
    assert np.asarray(row["best"]).shape == (5, 2) and row["wall_s"] > 0
    assert "cube-p1.csv" in markdown({"rows": [row]})
