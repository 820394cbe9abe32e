"""`coda bench headroom`: its direct command is the grasp benchmark's `coda-no-sarsa` on the
same placements, and a failed placement is searched over antibodies and grip moves."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from coda.bench_grasp import person_demonstration, run_case
from coda.bench_headroom import (
    SEQUENCES,
    _best_single,
    _pick_rank,
    bench_headroom,
    headroom_case,
    headroom_markdown,
)

ROOT = Path(__file__).resolve().parents[3]
# A thin, slippery fragile cylinder of the fragile split, by its person: the direct command
# drops it at the first placement, so the search runs.
THIN = "cylinder:0.011x0.052,mass=0.016,friction=0.35,break=5.5"


def test_direct_is_the_grasp_benchmark_s_and_a_failed_placement_is_searched():
    antigen = person_demonstration(THIN, 302)
    case = {"object": THIN, "set": "p302", "antigen": antigen, "repertoire": 0, "seeds": 2}
    row = headroom_case(case)
    bench = run_case(case | {"methods": ["coda-no-sarsa"]})[0]
    assert row["direct"] == bench["outcomes"]
    assert not row["direct"][0], "the case no longer fails at its first placement"
    assert row["tried"] >= len(SEQUENCES)  # every sequence unless one held first
    for k, ok in enumerate(row["direct"]):
        assert row["reachable"][k] == (row["by_antibody"][k] or row["by_moves"][k])
        if ok:
            assert row["reachable"][k] and row["found"][k] is None
        elif row["reachable"][k]:
            assert row["found"][k].startswith("antibody ") or row["found"][k].split("+")[0] in (
                "tighten", "loosen", "thumb_up", "thumb_down")


def test_every_antibody_at_every_placement_gives_the_same_search_and_the_best_single():
    antigen = person_demonstration(THIN, 302)
    case = {"object": THIN, "set": "p302", "antigen": antigen, "repertoire": 0, "seeds": 2}
    plain = headroom_case(case)
    row = headroom_case(case | {"every": True})
    every = row["every_antibody"]
    assert len(every) == row["antibodies"] and all(len(held) == 2 for held in every)
    assert every[row["best_index"]] == row["direct"] == plain["direct"]
    # the search reads the matrix instead of trialling again: the same answers
    for k in ("by_antibody", "by_moves", "reachable", "found"):
        assert row[k] == plain[k], k
    for p, ok in enumerate(row["direct"]):
        if not ok:
            assert row["by_antibody"][p] == any(held[p] for held in every)
    assert "every_antibody" not in plain


def test_the_best_single_antibody_is_the_one_that_held_most_and_ties_are_no_gain():
    every = [[True, False, False], [True, True, False], [False, True, True]]
    assert _best_single(every, every[0]) == [True, True, False]  # the first of the most
    assert _best_single(every, every[1]) == every[1]  # the best ties: no gain
    assert _pick_rank(every, 0) == 3 and _pick_rank(every, 1) == 1 and _pick_rank(every, -1) is None


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="unknown split 'nope'"):
        bench_headroom("nope")
    with pytest.raises(ValueError, match="--repertoires, --seeds and --persons must be at le"):
        bench_headroom("dev", seeds=0)
    with pytest.raises(ValueError, match="got 1, 10 and -1"):
        bench_headroom("easy", persons=-1)
    run = subprocess.run([sys.executable, "-m", "coda.cli", "bench", "headroom", "--split",
                          "nope"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode != 0 and "nope" in run.stderr
    demo = str(ROOT / "data" / "demos" / "cube-p2.csv")
    run = subprocess.run([sys.executable, "-m", "coda.cli", "bench", "headroom", "--demo", demo,
                          "--split", "dev"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "--split chooses a split's cases, and --demo" in run.stderr


def test_the_markdown_names_the_bound_and_the_failed_cases():
    runs = [{"object": "cube", "set": "p1", "repertoire": 0, "direct": [True, False],
             "by_antibody": [True, True], "by_moves": [True, False], "reachable": [True, True],
             "found": [None, "antibody 4"], "tried": 3}]
    s = {"rate": 0.5, "low": 0.0, "high": 1.0}
    gain = {"minus_direct": 0.5, "minus_direct_low": 0.0, "minus_direct_high": 1.0}
    data = {"split": "dev", "repertoires": 1, "seeds": 2, "sequences": ["tighten"], "runs": runs,
            "summary": {"direct": s, "by_antibody": s | gain, "by_moves": s | gain,
                        "reachable": s | gain}}
    md = headroom_markdown(data)
    assert "upper bound" in md and "+50.0 [+0.0, +100.0]" in md
    assert "cube p1 (repertoire 0)" in md and "antibody 4" in md and "1/2" in md
    assert "hindsight per repertoire" not in md
    data["summary"]["best_single"] = s | gain
    data["runs"][0]["pick_rank"] = 2
    md = headroom_markdown(data)
    assert "chosen in hindsight per repertoire" in md and "in 0 of 1 repertoires" in md


def _headroom(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "coda.cli", "bench", "headroom", *argv],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_a_demonstration_file_of_the_users_own(tmp_path):
    import json

    before = (ROOT / "docs" / "RESULTS.md").read_text()
    run = _headroom("--demo", str(ROOT / "data" / "demos" / "cube-p2.csv"), "--seeds", "1",
                    "--results", str(tmp_path / "R.md"))
    assert run.returncode == 0, run.stderr
    assert (ROOT / "docs" / "RESULTS.md").read_text() == before
    data = json.loads((tmp_path / "results" / "headroom-demo.json").read_text())
    assert data["split"] == "demo" and len(data["runs"]) == 1
    assert data["runs"][0]["set"] == "demo:cube-p2.csv" and data["runs"][0]["object"] == "cube:0.05"
    assert "On the demonstration files" in (tmp_path / "R.md").read_text()
    missing = _headroom("--demo", str(tmp_path / "nope.csv"), "--results", str(tmp_path / "X.md"))
    assert missing.returncode != 0 and "nope.csv" in missing.stderr
    # a section of its own, beside the split's and the demo's
    mine = _headroom("--demo", str(ROOT / "data" / "demos" / "cube-p2.csv"), "--seeds", "1",
                     "--section", "headroom-mine", "--results", str(tmp_path / "R.md"))
    assert mine.returncode == 0, mine.stderr
    assert (tmp_path / "results" / "headroom-mine.json").exists()
    text = (tmp_path / "R.md").read_text()
    assert "<!-- bench:headroom-mine -->" in text and "<!-- bench:headroom-demo -->" in text
    for name in ("headroom-dev", "grasp-mine", "Mine"):
        bad = _headroom("--section", name, "--results", str(tmp_path / "Y.md"))
        assert bad.returncode != 0 and "--section must be headroom-NAME" in bad.stderr, name
        assert not (tmp_path / "Y.md").exists()  # refused before any search


def test_the_command_line_offers_the_benchmark_s_splits():
    from coda.bench_grasp import SPLITS
    from coda.cli_bench import GRASP_SPLITS

    assert GRASP_SPLITS == SPLITS
    grasp = subprocess.run(
        [sys.executable, "-m", "coda.cli", "bench", "grasp", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout
    said = " ".join(grasp.split("--split")[2].split("--persons")[0].split())  # its help text
    for split in SPLITS:
        assert f"{split}:" in said, split  # each split says what it is
