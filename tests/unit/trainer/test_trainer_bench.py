"""The SARSA benchmark runs and reports its figures (small sizes; no timing assertions)."""

from __future__ import annotations

from services.trainer.bench import bench_cliff, bench_markdown, bench_models


def test_bench_parts_report_figures():
    cliff = bench_cliff(seeds=(0,), episodes=100)
    assert {r["algorithm"] for r in cliff} == {"sarsa", "qlearning"}
    models = bench_models(seed=0, runs=20, trials=8)
    assert len(models) == 4
    for row in models:
        assert row["train_s"] > 0 and row["td_updates"] > 0 and row["updates_per_s"] > 0
        assert row["damage_crossings_learning"] == 0
        assert row["damage_crossings_learning_unshielded"] >= 0
        assert row["closed_loop"]["damage_runs"] == 0
        assert 0.0 <= row["closed_loop"]["reach_rate"] <= 1.0
    text = bench_markdown({"cliff": cliff, "models": models})
    assert text.count("\n") >= 8 and "| sarsa |" in text
