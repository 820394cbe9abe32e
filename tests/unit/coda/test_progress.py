"""coda.progress: each step of a long job says what runs, how far, and the estimate."""

from __future__ import annotations

import io

from coda import progress


def test_steps_count_and_estimate_off_a_terminal():
    out = io.StringIO()
    with progress.job("bench x", stream=out):
        progress.step("first part", total=3)
        progress.step("second part")
        progress.step("third part")
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("bench x: [1/3] first part (0 s so far")
    assert lines[1].startswith("bench x: [2/3] second part") and "left)" in lines[1]
    assert lines[3].startswith("bench x: done in")


def test_step_without_a_job_is_silent(capsys):
    progress.step("nothing open")
    assert capsys.readouterr() == ("", "")


def test_a_job_that_fails_never_says_done():
    out = io.StringIO()
    try:
        with progress.job("bench x", stream=out):
            raise SystemExit("coda bench x: --seeds must be >= 1")  # a bad flag, no step yet
    except SystemExit:
        pass
    assert out.getvalue() == ""
    try:
        with progress.job("bench x", stream=out):
            progress.step("first part", total=2)
            raise ValueError("a bad spec halfway")
    except ValueError:
        pass
    assert out.getvalue().splitlines()[-1].startswith("bench x: stopped after")


def test_each_steps_through_outputs_and_ends_without_an_estimate():
    out = io.StringIO()
    with progress.job("bench x", stream=out):
        got = list(progress.each(["a", "b", "c"], iter([1, 2, 3]), lambda c: f"case {c}"))
    lines = out.getvalue().splitlines()
    assert got == [("a", 1), ("b", 2), ("c", 3)]
    assert [line.split(" (")[0] for line in lines[:3]] == [
        "bench x: [1/3] case a", "bench x: [2/3] case b", "bench x: [3/3] case c"]
    assert lines[3].startswith("bench x: done in") and len(lines) == 4


def test_a_second_run_of_steps_is_counted_from_one_again():
    out = io.StringIO()
    with progress.job("bench x", stream=out):
        list(progress.each(["a", "b"], iter([1, 2]), lambda c: f"case {c}"))
        list(progress.each(["p"], iter([3]), lambda c: f"ppo {c}"))
    lines = out.getvalue().splitlines()
    assert lines[2].startswith("bench x: [1/1] ppo p (")  # not [3/1]
    assert lines[3].startswith("bench x: done in")
