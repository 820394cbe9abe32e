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
