"""Ctrl-C stops a `coda` command with one line and exit 130, not a traceback; a teach says
whether its demonstration was already sent (it goes on without the command). A flag a
subcommand does not take gets that subcommand's usage and a hint, not the top usage."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def _as_from_a_terminal() -> None:
    """Ctrl-C as a terminal's command gets it: a test run in the background (`make test &`,
    CI) starts with SIGINT ignored, which Python and its children would inherit."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _interrupted(argv: list[str], ready: str, stream: str = "stdout", then_s: float = 0.5):
    """Run `coda ARGV`, send SIGINT once `ready` is printed on `stream` (past its imports), to
    its whole process group, as a terminal's Ctrl-C does (worker processes get it too)."""
    proc = subprocess.Popen([sys.executable, "-m", "coda.cli", *argv], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, preexec_fn=_as_from_a_terminal)
    seen = ""
    deadline = time.monotonic() + 60
    while ready not in seen and time.monotonic() < deadline:
        seen += getattr(proc, stream).readline()
    time.sleep(then_s)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(argv, proc.returncode, out, seen + err)


def test_ctrl_c_in_a_teach_before_anything_was_sent_is_one_line():
    run = _interrupted(["teach", "data/demos/cube-p1.csv", "--connect", "tcp/127.0.0.1:9",
                        "--timeout", "60"], "waiting for memory")
    assert run.returncode == 130, run.stderr
    assert "Traceback" not in run.stderr, run.stderr
    assert "coda teach: interrupted before the glove source said it took" in run.stderr


def test_ctrl_c_in_a_long_command_is_one_line():
    run = _interrupted(["bench", "grasp", "--object", "cube:0.05", "--sets", "clean",
                        "--methods", "coda", "--repertoires", "2", "--workers", "2"],
                       "bench grasp: [1/2]", "stderr", then_s=2.5)  # the workers are in a case
    assert run.returncode == 130 and "Traceback" not in run.stderr, run.stderr
    assert "SpawnPoolWorker" not in run.stderr, run.stderr  # the workers ignore Ctrl-C
    assert "\ncoda bench: interrupted\n" in run.stderr, run.stderr
    assert "leaked semaphore" not in run.stderr, run.stderr  # the pool is let go before exit


def test_an_unknown_flag_gets_its_subcommands_usage_and_a_hint():
    for argv, says in [
        (["teach", "x.csv", "--jsno"], "--jsno: did you mean --json?"),
        (["bench", "grasp", "--sedes", "3"], "did you mean --seeds?"),
        (["up", "--config", "t.toml"], "--service-config SERVICE=FILE"),
        (["view", "teach.rrd"], ".venv/bin/rerun FILE"),
    ]:
        run = subprocess.run([sys.executable, "-m", "coda.cli", *argv], cwd=ROOT,
                             capture_output=True, text=True, timeout=60)
        assert run.returncode == 2 and says in run.stderr, (argv, run.stderr)
        command = " ".join(a for a in argv[:2] if not a.startswith("-") and "." not in a)
        assert f"usage: coda {command}" in run.stderr, run.stderr
