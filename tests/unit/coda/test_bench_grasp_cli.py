"""`coda bench grasp` on a demonstration file and on an object of the user's: the table comes
out for those only, beside the run (the project's docs/RESULTS.md is not touched), and bad
arguments are named."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def _bench(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "coda.cli", "bench", "grasp", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_a_demonstration_file_of_the_users_own(tmp_path):
    before = (ROOT / "docs" / "RESULTS.md").read_text()
    out = tmp_path / "R.md"
    run = _bench("--demo", str(ROOT / "data" / "demos" / "cube-p2.csv"), "--seeds", "2",
                 "--results", str(out))
    assert run.returncode == 0, run.stderr
    assert (ROOT / "docs" / "RESULTS.md").read_text() == before
    data = json.loads((tmp_path / "results" / "grasp.json").read_text())
    assert data["sets"] == ["demo:cube-p2.csv"] and data["objects"] == ["cube:0.05"]
    methods = {r["method"] for r in data["rows"]}
    assert methods == {"coda", "coda-no-sarsa", "raw", "random", "cma-es"}
    assert all(r["set"] == "demo:cube-p2.csv" for r in data["rows"])
    assert "| cube:0.05 | demo:cube-p2.csv |" in out.read_text()


def test_bad_arguments_are_named():
    for argv, says in [
        (["--sets", "dirty"], "unknown demonstration set"),
        (["--object", "cube:big"], "object spec 'cube:big'"),
        (["--demo", "/no/such/file.csv"], "/no/such/file.csv"),
        (["--repertoires", "0"], "--repertoires must be at least 1"),
        (["--section", "Unseen objects"], "--section must be grasp-NAME"),
        (["--section", "grasp-repertoires"], "--section must be grasp-NAME"),
    ]:
        run = _bench(*argv, "--seeds", "1")
        assert run.returncode != 0 and says in run.stderr, (argv, run.stderr)


def test_several_repertoires_average_into_one_row_per_method_in_their_own_section(tmp_path):
    out = tmp_path / "R.md"
    run = _bench("--demo", str(ROOT / "data" / "demos" / "cube-p2.csv"), "--seeds", "2",
                 "--repertoires", "2", "--results", str(out))
    assert run.returncode == 0, run.stderr
    data = json.loads((tmp_path / "results" / "grasp-repertoires.json").read_text())
    assert data["repertoires"] == 2
    rows = {r["method"]: r for r in data["rows"]}
    assert len(rows) == len(data["rows"]) == 5  # one per method, not one per repertoire
    coda = rows["coda"]
    assert len(coda["executed_success_by_repertoire"]) == 2
    assert coda["executed_success"] == sum(coda["executed_success_by_repertoire"]) / 2
    text = out.read_text()
    assert "<!-- bench:grasp-repertoires -->" in text and "<!-- bench:grasp -->" not in text
    assert "from each of 2 repertoire seeds" in text


def test_a_named_section_sits_beside_the_benchmarks_own(tmp_path):
    out = tmp_path / "R.md"
    out.write_text("<!-- bench:grasp -->\n## the benchmark's table\n<!-- /bench:grasp -->\n")
    run = _bench("--object", "cube:0.045", "--sets", "clean", "--seeds", "1",
                 "--section", "grasp-unseen", "--results", str(out))
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    assert "## the benchmark's table" in text  # left as it was
    assert "<!-- bench:grasp-unseen -->\n## Grasp quality: grasp-unseen" in text
    assert "| cube:0.045 | clean |" in text
    data = json.loads((tmp_path / "results" / "grasp-unseen.json").read_text())
    assert {r["object"] for r in data["rows"]} == {"cube:0.045"}
