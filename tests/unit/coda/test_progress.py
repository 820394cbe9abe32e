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
