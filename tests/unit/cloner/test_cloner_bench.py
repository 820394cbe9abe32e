"""The immune benchmark runs on a small N and reports positive, consistent rates."""

from __future__ import annotations

import json

import pytest

from services.cloner.bench import bench_immune


def test_bench_immune_reports_rates_per_n():
    out = bench_immune(n_values=(50, 500), seed=1, repeats=1)
    json.dumps(out)
    assert [r["n"] for r in out["results"]] == [50, 500]
    for r in out["results"]:
        assert r["clone_s"] > 0 and r["eval_s"] > 0
        assert r["clones_per_s"] == pytest.approx(r["n"] / r["clone_s"])
        assert r["evals_per_s"] == pytest.approx(r["n"] / r["eval_s"])
