"""`coda bench grasp` on a demonstration file and on an object of the user's: the table comes
out for those only, beside the run (the project's docs/RESULTS.md is not touched), every
method named, intervals reported, and bad arguments are named."""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
ALL = {"coda", "coda-no-sarsa", "coda-table", "raw", "fixed", "posture-only", "retarget", "random",
       "cma-es"}


def _bench(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "coda.cli", "bench", "grasp", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )


def test_a_demonstration_file_of_the_users_own(tmp_path):
    before = (ROOT / "docs" / "RESULTS.md").read_text()
    out = tmp_path / "R.md"
    run = _bench("--demo", str(ROOT / "data" / "demos" / "cube-p2.csv"), "--seeds", "2",
                 "--repertoires", "2", "--results", str(out))
    assert run.returncode == 0, run.stderr
    assert (ROOT / "docs" / "RESULTS.md").read_text() == before
    data = json.loads((tmp_path / "results" / "grasp.json").read_text())
    assert data["sets"] == ["demo:cube-p2.csv"] and data["objects"] == ["cube:0.05"]
    assert {r["method"] for r in data["rows"]} == ALL
    assert len(data["rows"]) == len(ALL)  # one row per method, over both repertoires
    coda = next(r for r in data["rows"] if r["method"] == "coda")
    assert len(coda["outcomes"]) == 2 and all(len(o) == 2 for o in coda["outcomes"])
    assert coda["executed_success"] == np.mean(coda["outcomes"])
    from coda.bench_grasp import NO_GRASP
    from shared.ranges import FAILURES

    for r in data["rows"]:  # every failed placement has its reason, by both execution paths
        failed = sum(not ok for rep in r["outcomes"] for ok in rep)
        assert sum(r["failures"].values()) == failed, r["method"]
        assert set(r["failures"]) <= {*FAILURES, NO_GRASP}, r["failures"]
    summary = {s["method"]: s for s in data["summary"]}
    assert set(summary) == ALL
    for s in summary.values():
        assert 0 <= s["low"] <= s["executed_success"] <= s["high"] <= 1
        assert 0 <= s["broken"] <= 1
    assert "coda_minus_low" in summary["fixed"] and "coda_minus" not in summary["coda"]
    text = out.read_text()
    assert "| cube:0.05 | demo:cube-p2.csv |" in text and "[95 % CI]" in text


def test_bad_arguments_are_named(tmp_path):
    bad_object = tmp_path / "bad-object.json"
    bad_object.write_text('{"angles_deg": [10, 20, 30, 40, 50], "forces_n": [1, 1, 1, 1, 1], '
                          '"object": "torus:1"}')
    cases = [
        (["--sets", "dirty"], "unknown demonstration set"),
        (["--object", "cube:big"], "object spec 'cube:big'"),
        (["--demo", "/no/such/file.csv"], "/no/such/file.csv"),
        (["--repertoires", "0"], "--repertoires must be at least 1"),
        (["--methods", "coda,ppo2"], "unknown method(s) ['ppo2']"),
        (["--ablate", "squeeze,magic"], "unknown rule group 'magic'; the trainer's: "),
        (["--ablate", "relese_on_break"], "the evaluator's: closure_drift, confirmation,"),
        (["--ablate", "confirmation", "--enable", "confirmation"], "confirmation given to both"),
        (["--enable", "magic"], "unknown rule group 'magic'"),
        (["--ablate", "balance", "--enable", "balance"], "balance given to both --ablate and"),
        (["--ablate", "push-floor", "--enable", "push_floor"], "push_floor given to both"),
        (["--split", "dev", "--persons", "9"], "--persons must be 1..4"),
        (["--persons", "-1"], "--persons must be at least 1"),
        (["--section", "Unseen objects"], "--section must be grasp-NAME"),
        (["--section", "grasp-test"], "--section must be grasp-NAME"),
        (["--demo", "x.csv", "--max-bad", "1.5"], "--max-bad"),
        (["--demo", str(bad_object)], "bad-object.json: the object it names: object spec"),
        (["--demo", "x.csv", "--split", "test"], "--split chooses a split's cases, and --demo"),
        (["--demo", "x.csv", "--quick"], "--quick chooses a split's cases"),
        (["--workers", "0"], "--workers: must be 1 or more, got 0"),
        (["--demo", "x.csv", "--demo", "x.csv"], "--demo x.csv is given twice"),
        (["--trial-budget", "0"], "--trial-budget: must be 1 or more, got 0"),
        (["--methods", ""], "--methods: an empty method name"),
        (["--methods", "coda,raw,coda"], "--methods names coda more than once"),
        (["--json", str(tmp_path)], f"--json {tmp_path} is a directory"),
        (["--results", str(tmp_path)], f"--results {tmp_path} is a directory"),
        (["--results", str(bad_object / "R.md")], "bad-object.json is not a directory"),
    ]
    with ThreadPoolExecutor(2) as pool:  # each is a process start: two at a time, on two cores
        runs = list(pool.map(lambda case: _bench(*case[0], "--seeds", "1"), cases))
    for (argv, says), run in zip(cases, runs):
        assert run.returncode == 2 and says in run.stderr, (argv, run.stderr)
        assert "done in" not in run.stderr  # refused before any work


def test_object_replaces_the_one_a_demonstration_names_without_reading_it(tmp_path):
    from coda.bench_grasp import demo_cases

    take = json.loads((ROOT / "data" / "demos" / "cube.json").read_text())
    path = tmp_path / "take.json"
    path.write_text(json.dumps(take | {"object": "cube:0.05,mass=0.1,mass=0.2"}))
    ((obj, label, antigen),) = demo_cases([str(path)], "cube:0.04")
    assert obj == "cube:0.04" and label == "demo:take.json" and antigen.shape == (5, 2)


def test_a_catalogue_object_by_name_in_its_own_section(tmp_path):
    out = tmp_path / "R.md"
    own = "<!-- bench:grasp-dev -->\n## the benchmark's table\n<!-- /bench:grasp-dev -->\n"
    out.write_text(own)
    run = _bench("--split", "dev", "--object", "strawberry", "--seeds", "1", "--repertoires", "1",
                 "--methods", "raw,fixed", "--section", "grasp-mine", "--results", str(out))
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    assert "## the benchmark's table" in text  # left as it was
    assert "<!-- bench:grasp-mine -->\n## Grasp quality: grasp-mine" in text
    assert "| strawberry | p1 |" in text
    data = json.loads((tmp_path / "results" / "grasp-mine.json").read_text())
    assert {r["object"] for r in data["rows"]} == {"strawberry"}
    assert {r["method"] for r in data["rows"]} == {"raw", "fixed"}


def test_ppo_is_optional_and_its_missing_extra_or_bad_budget_is_named():
    import importlib.util

    from coda.bench_grasp import METHODS

    assert "ppo" not in METHODS  # the default run never needs the rl extra
    run = _bench("--methods", "ppo", "--ppo-steps", "1000", "--seeds", "1")
    assert run.returncode != 0
    if importlib.util.find_spec("stable_baselines3") is None:
        assert "pip install '.[rl]'" in run.stderr, run.stderr
    else:
        assert "--ppo-steps must be multiples of 2048" in run.stderr, run.stderr
    run = _bench("--methods", "ppo", "--ppo-steps", "2k", "--seeds", "1")
    assert run.returncode != 0 and "--ppo-steps takes whole numbers" in run.stderr


def test_a_rule_switched_on_reaches_coda_and_its_table(tmp_path):
    run = _bench("--split", "dev", "--object", "block", "--seeds", "1", "--repertoires", "1",
                 "--methods", "coda,coda-table", "--enable", "preshape", "--section",
                 "grasp-on", "--results", str(tmp_path / "R.md"))
    assert run.returncode == 0, run.stderr
    assert "rule group(s) preshape switched on" in (tmp_path / "R.md").read_text()
    data = json.loads((tmp_path / "results" / "grasp-on.json").read_text())
    assert data["enable"] == ["preshape"] and data["ablate"] == []
    assert {r["method"] for r in data["rows"]} == {"coda", "coda-table"}
    (coda,) = [r for r in data["runs"] if r["method"] == "coda"]
    # the block's best antibody held on all seven placements: no grip episodes, 48 trials
    assert coda["grip_episodes_held"] == [] and coda["trials"] == 48


def test_an_evaluator_rule_switched_off_reaches_the_repertoire_and_its_table(tmp_path):
    run = _bench("--split", "dev", "--object", "block", "--seeds", "1", "--repertoires", "1",
                 "--methods", "coda-no-sarsa", "--ablate", "confirmation", "--section",
                 "grasp-off", "--results", str(tmp_path / "R.md"))
    assert run.returncode == 0, run.stderr
    assert "rule group(s) confirmation switched off" in (tmp_path / "R.md").read_text()
    data = json.loads((tmp_path / "results" / "grasp-off.json").read_text())
    assert data["ablate"] == ["confirmation"]
    (row,) = data["runs"]
    # with the defaults the block's search spends all 48 trials, confirmation included (the
    # test above); without it, its four generations of ten
    assert row["trials"] == 40


def test_the_algorithm_reaches_both_tables_and_is_recorded(tmp_path):
    # the egg (dev person 1): its best antibody drops on some placement, so the episodes run
    run = _bench("--split", "dev", "--object", "egg", "--seeds", "1", "--repertoires", "1",
                 "--methods", "coda", "--algorithm", "qlearning", "--section", "grasp-q",
                 "--results", str(tmp_path / "R.md"))
    assert run.returncode == 0, run.stderr
    assert "CODA's tables learnt by qlearning." in (tmp_path / "R.md").read_text()
    data = json.loads((tmp_path / "results" / "grasp-q.json").read_text())
    assert data["algorithm"] == "qlearning"
    (row,) = data["runs"]
    assert len(row["grip_episodes_held"]) == 12  # the grip table learnt on the hand
    assert row["trials"] == 60  # the evaluator's 48 and the 12 episodes
    run = _bench("--algorithm", "td0", "--seeds", "1")
    assert run.returncode == 2 and "invalid choice: 'td0'" in run.stderr


def test_two_files_of_one_name_are_two_cases(tmp_path):
    """a/take.csv and b/take.csv, two recordings, are labelled by their paths and never
    pooled into one case; a file whose name is its own keeps the short label."""
    from coda.bench_grasp import demo_cases

    demos = ROOT / "data" / "demos"
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, b = tmp_path / "a" / "take.csv", tmp_path / "b" / "take.csv"
    a.write_bytes((demos / "cube-p2.csv").read_bytes())
    b.write_bytes((demos / "sphere-p2.csv").read_bytes())
    cases = demo_cases([str(a), str(b), str(demos / "cube-p1.csv")])
    assert [label for _, label, _ in cases] == [f"demo:{a}", f"demo:{b}", "demo:cube-p1.csv"]
    assert [obj for obj, _, _ in cases] == ["cube:0.05", "sphere:0.027", "cube:0.05"]
    assert not np.allclose(cases[0][2], cases[1][2])


def test_the_table_says_why_the_failed_placements_failed():
    from coda.bench_grasp import _failures_markdown, summarise

    def row(method, outcomes, failures):
        return {"object": "cube:0.05", "set": "p1", "repertoire": 0, "method": method,
                "outcomes": outcomes, "broken": 0.0, "damage": 0.0, "failures": failures}

    rows = [row("coda", [True, True, False, True], {"dropped in the hold": 1}),
            row("fixed", [False, False, False, True], {"not lifted": 2, "broken": 1})]
    summary = summarise(rows, ["coda", "fixed"])
    assert summary[1]["failures"] == {"not lifted": 2, "broken": 1}
    assert summary[1]["placements"] == 4
    text = _failures_markdown({"summary": summary})
    assert "| method | broken | not lifted | dropped in the hold |" in text  # FAILURES order
    assert "| fixed | 25.0% | 50.0% |  |" in text and "| coda |  |  | 25.0% |" in text
    assert _failures_markdown({"summary": summarise([dict(rows[0], failures={})], ["coda"])}) == ""


def test_a_smaller_trial_budget_reaches_the_evaluator_and_the_search_baselines(tmp_path):
    """--trial-budget is the evaluator's --selection.trial_budget; any --selection.* or
    --grasp.* flag sets CODA for the run as it sets the service, and the table says so."""
    run = _bench("--split", "dev", "--object", "block", "--seeds", "1", "--repertoires", "1",
                 "--selection.top_k", "0", "--methods", "coda-no-sarsa")
    assert run.returncode == 2 and "--selection.top_k 0: top_k must be" in run.stderr, run.stderr
    run = _bench("--split", "dev", "--object", "block", "--seeds", "1", "--repertoires", "1",
                 "--methods", "coda-no-sarsa,random", "--trial-budget", "12", "--section",
                 "grasp-small", "--results", str(tmp_path / "R.md"))
    assert run.returncode == 0, run.stderr
    text = (tmp_path / "R.md").read_text()
    assert "CODA's settings for the run: `--selection.trial_budget 12`" in text
    data = json.loads((tmp_path / "results" / "grasp-small.json").read_text())
    assert data["settings"] == {"--selection.trial_budget": "12"}
    trials = {r["method"]: r["trials"] for r in data["runs"]}
    assert trials["coda-no-sarsa"] == 12 and trials["random"] >= 12, trials
