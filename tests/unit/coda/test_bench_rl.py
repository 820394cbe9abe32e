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
