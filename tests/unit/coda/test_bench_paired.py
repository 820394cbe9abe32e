"""coda bench paired: one method of two grasp runs, on the cases and placements both ran."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from coda.bench_grasp import paired_runs


def _run(outcomes: dict, method: str = "coda") -> dict:
    return {
        "command": "coda bench grasp ...",
        "runs": [
            {"object": o, "set": s, "repertoire": r, "method": method, "outcomes": out}
            for (o, s, r), out in outcomes.items()
        ],
    }


def test_the_difference_is_paired_on_the_shared_cases_and_repertoires():
    a = _run({("egg", "p1", 0): [1, 1, 1, 1], ("egg", "p1", 1): [1, 1, 0, 0],
              ("bottle", "p3", 0): [1, 1, 1, 1], ("duck", "p2", 0): [0, 0, 0, 0]})
    b = _run({("egg", "p1", 0): [1, 0, 1, 0], ("bottle", "p3", 0): [0, 0, 0, 0],
              ("apple", "p4", 0): [1, 1, 1, 1]}, method="coda-no-sarsa")
    got = paired_runs(a, b, "coda", "coda-no-sarsa")
    assert got["cases"] == 2 and got["repertoires"] == [0] and got["placements"] == 4
    assert [(c["object"], c["a"], c["b"]) for c in got["per_case"]] == [
        ("egg", 1.0, 0.5), ("bottle", 1.0, 0.0)]
    mean, lo, hi = got["difference"]
    assert mean == pytest.approx(0.75) and 0 < lo <= mean <= hi <= 1.0


def test_runs_that_share_nothing_are_refused_naming_why():
    a = _run({("egg", "p1", 0): [1, 1]})
    with pytest.raises(ValueError, match="share no case"):
        paired_runs(a, _run({("egg", "p2", 0): [1, 1]}))
    with pytest.raises(ValueError, match="run B has no rows of method 'coda-table'"):
        paired_runs(a, a, "coda", "coda-table")
    with pytest.raises(ValueError, match="different numbers of placements"):
        paired_runs(a, _run({("egg", "p1", 0): [1, 1, 1]}))


def test_the_command_writes_its_section(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_run({("egg", "p1", 0): [1, 1, 1, 0]})))
    b.write_text(json.dumps(_run({("egg", "p1", 0): [0, 1, 0, 0]})))
    out = tmp_path / "R.md"
    run = subprocess.run(
        [sys.executable, "-m", "coda.cli", "bench", "paired", "--a", str(a), "--b", str(b),
         "--label-a", "rule on", "--label-b", "rule off", "--section", "paired-rule",
         "--results", str(out)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    assert "<!-- bench:paired-rule -->" in text and "A minus B +50.0 points" in text
    assert "| egg | p1 | 75% | 25% | +50 |" in text
    bad = subprocess.run(
        [sys.executable, "-m", "coda.cli", "bench", "paired", "--a", str(tmp_path / "no.json"),
         "--b", str(b)], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "no.json" in bad.stderr


def test_several_runs_against_one_give_one_row_each(tmp_path):
    base = tmp_path / "base.json"
    base.write_text(json.dumps(_run({("egg", "p1", 0): [1, 1, 0, 0]})))
    files = []
    for name, rules, out in [("off", {"ablate": ["squeeze"]}, [1, 1, 1, 1]),
                             ("on", {"enable": ["preshape"]}, [0, 0, 0, 0])]:
        f = tmp_path / f"{name}.json"
        f.write_text(json.dumps(_run({("egg", "p1", 0): out}) | rules))
        files += ["--a", str(f)]
    out = tmp_path / "R.md"
    run = subprocess.run(
        [sys.executable, "-m", "coda.cli", "bench", "paired", *files, "--b", str(base),
         "--label-b", "defaults", "--section", "paired-rules", "--results", str(out)],
        capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    assert "| without squeeze | 1 x 1 x 4 | 100.0% | 50.0% | +50.0 [" in text
    assert "| with preshape | 1 x 1 x 4 | 0.0% | 50.0% | -50.0 [" in text
    bad = subprocess.run(
        [sys.executable, "-m", "coda.cli", "bench", "paired", *files, "--b", str(base),
         "--label-a", "one"], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "1 --label-a for 2 --a" in bad.stderr
