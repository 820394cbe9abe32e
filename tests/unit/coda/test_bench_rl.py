"""The PPO baseline's bookkeeping (coda.bench_rl): step budgets and the pooled curve. PPO itself
is a benchmark (`coda bench grasp --methods ppo`), not a test."""

from __future__ import annotations

import pytest

from coda.bench_rl import curve_summary, ppo_checkpoints


def test_checkpoints_are_sorted_distinct_multiples_of_the_rollout():
    assert ppo_checkpoints([8192, 2048, 8192]) == [2048, 8192]
    for bad in ([], [1024], [2048, 3000]):
        with pytest.raises(ValueError, match="multiples of 2048"):
            ppo_checkpoints(bad)


def _row(obj, person, rep, oks):
    curve = [
        {"env_steps": 2048 * (k + 1), "trials": 100 * (k + 1), "ok": ok,
         "broken": [False] * len(ok)}
        for k, ok in enumerate(oks)
    ]
    return {"object": obj, "set": person, "repertoire": rep, "curve": curve}


def test_the_curve_pools_every_case_at_each_checkpoint():
    rows = [
        _row("egg", "p1", 0, [[False, False], [True, False]]),
        _row("bun", "p1", 0, [[False, False], [True, True]]),
    ]
    points = curve_summary(rows)
    assert [p["env_steps"] for p in points] == [2048, 4096]
    assert [p["trials"] for p in points] == [100, 200]
    assert points[0]["executed_success"] == 0.0 and points[1]["executed_success"] == 0.75
    assert points[1]["low"] <= 0.75 <= points[1]["high"]
    assert curve_summary([]) == []


def _summary(method, rate, trials):
    return {"method": method, "executed_success": rate, "low": rate - 0.1, "high": rate + 0.1,
            "broken": 0.0, "trials": trials}


def test_efficiency_puts_ppo_beside_coda_and_names_missing_runs(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]

    def bench(*argv):
        return subprocess.run(
            [sys.executable, "-m", "coda.cli", "bench", "efficiency", "--splits", "dev",
             "--from", str(tmp_path), "--results", str(tmp_path / "out" / "R.md"), *argv],
            cwd=root, capture_output=True, text=True, timeout=120,
        )

    run = bench()
    assert run.returncode != 0 and "grasp-dev.json is missing" in run.stderr, run.stderr
    grasp = {"objects": ["egg", "bun"], "seeds": 10, "summary": [
        _summary("coda", 0.7, 48), _summary("fixed", 0.8, 0), _summary("random", 0.75, 48)]}
    (tmp_path / "grasp-dev.json").write_text(json.dumps(grasp))
    run = bench()
    assert run.returncode != 0 and "grasp-ppo-dev.json is missing" in run.stderr
    assert "--methods ppo" in run.stderr  # says how to make it
    ppo = {"objects": ["bun", "egg"], "seeds": 10, "ppo_curve": [
        {"env_steps": 2048, "trials": 1000, "executed_success": 0.05, "low": 0.0, "high": 0.1,
         "broken": 0.0}]}
    (tmp_path / "grasp-ppo-dev.json").write_text(json.dumps(ppo))
    run = bench()
    assert run.returncode == 0, run.stderr
    text = (tmp_path / "out" / "R.md").read_text()
    assert "| ppo | 0 | 1000 | 2048 | 5.0% [0.0, 10.0] |" in text
    assert "| coda | 1 | 48 |  | 70.0% [60.0, 80.0] |" in text and "| fixed |" not in text
    assert "| random | 0 | 48 |" in text  # random search ignores the demonstration
    assert (tmp_path / "out" / "img" / "efficiency.png").stat().st_size > 1000
    ppo["seeds"] = 5
    (tmp_path / "grasp-ppo-dev.json").write_text(json.dumps(ppo))
    run = bench()
    assert run.returncode != 0 and "other objects or placements" in run.stderr


def test_an_executed_policy_says_why_each_failed_placement_failed():
    """PPO's rows get the same *Why the failed placements failed* counts as every other
    method: the env's reason, or `never lifted` where the episode limit came first."""
    import gymnasium as gym
    import numpy as np

    import coda  # noqa: F401  (registers coda/HandGrasp-v0)
    from coda.bench_rl import NEVER_LIFTED, execute_policy
    from services.hand import ENV_ID
    from shared.ranges import FAILURES

    class Still:  # a policy that holds the hand open, lifting or not
        def __init__(self, lift: float) -> None:
            self.lift = lift

        def predict(self, obs, deterministic=True):
            return np.array([-1, -1, -1, -1, -1, self.lift], np.float32), None

    env = gym.make(ENV_ID, obj="cube:0.05", max_episode_steps=3)
    try:
        waits = execute_policy(Still(-1.0), env, [1, 2])
        lifts = execute_policy(Still(1.0), env, [1])
    finally:
        env.close()
    assert waits["ok"] == [False, False] and waits["failure"] == [NEVER_LIFTED] * 2
    assert lifts["ok"] == [False] and lifts["failure"] == ["not touched"]
    assert "not touched" in FAILURES and NEVER_LIFTED not in FAILURES
