"""The CLI never guesses: out-of-range values are errors naming value and range, negative
numbers parse, missing directories are named, every option says what it is for, and each
benchmark takes only its own options."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from coda.cli import build_parser

ROOT = Path(__file__).resolve().parents[3]


def _coda(*argv: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "coda.cli", *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("argv, says", [
    (["--posture", "-10,20,30,40,50"], "thumb angle -10 deg is outside the range 0..90 deg"),
    (["--posture=-10,20,30,40,50"], "thumb angle -10 deg is outside the range 0..90 deg"),
    (["--posture", "10,20,100,40,50"], "middle angle 100 deg is outside the range 0..90 deg"),
    (["--posture", "10,20,30,40,50:1,1,1,1,-1"],
     "little force limit -1 N is outside the range 0..20 N"),
    (["--posture", "10,20,30,40,50:1,1,25,1,1"],
     "middle force limit 25 N is outside the range 0..20 N"),
    (["--posture", "10,20,30,40,50", "--jitter", "-0.01"], "--jitter -0.01 m is outside"),
    (["--posture", "10,20,30,40,50", "--seed", "-1"], "--seed must be 0 or more"),
    (["--posture", "10,20,30,40,50:"], "no forces after ':'; give 5"),
])
def test_out_of_range_trial_inputs_are_errors(argv, says):
    run = _coda("sim", "trial", *argv)
    assert run.returncode == 2 and says in run.stderr, run.stderr


def test_a_snapshot_into_a_missing_directory_names_it(tmp_path):
    run = _coda("sim", "snapshot", "--posture", "10,20,30,40,50",
                "--png", str(tmp_path / "no-such-dir" / "x.png"))
    assert run.returncode == 2
    assert f"no such directory {tmp_path / 'no-such-dir'}" in run.stderr
    assert not (tmp_path / "no-such-dir").exists()


def test_report_on_a_missing_directory_names_it(tmp_path):
    run = _coda("report", str(tmp_path / "no-such-dir"))
    assert run.returncode == 2 and "no such directory" in run.stderr, run.stderr


def _actions(parser: argparse.ArgumentParser, path=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _actions(sub, (*path, name))
        elif not isinstance(action, argparse._HelpAction):
            yield path, action


def test_every_option_has_help():
    # `coda up` and `coda router` are another part's; glove serve passes its flags through
    missing = [
        f"coda {' '.join(path)} {'/'.join(a.option_strings) or a.dest}"
        for path, a in _actions(build_parser())
        if path[:1] not in (("up",), ("router",)) and not a.help
        and a.dest != "service_args"
    ]
    assert not missing, missing


def test_each_benchmark_has_only_its_own_options():
    run = _coda("bench", "sim", "--seeds", "3")
    assert run.returncode == 2 and "unrecognized arguments: --seeds" in run.stderr
    run = _coda("bench", "faults", "--quick")
    assert run.returncode == 2 and "unrecognized arguments: --quick" in run.stderr
    names = {"sim", "immune", "sarsa", "grasp", "speed", "faults"}
    bench = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    subs = next(a for a in bench.choices["bench"]._actions
                if isinstance(a, argparse._SubParsersAction))
    assert names <= set(subs.choices)
    grasp = {o for a in subs.choices["grasp"]._actions for o in a.option_strings}
    sim = {o for a in subs.choices["sim"]._actions for o in a.option_strings}
    assert {"--seeds", "--demo", "--sets", "--section", "--results", "--json"} <= grasp
    assert "--seeds" not in sim and {"--trials", "--quick", "--results"} <= sim


def test_adding_a_benchmark_is_a_decorator(monkeypatch):
    from coda import cli_bench

    monkeypatch.setattr(cli_bench, "BENCHES", dict(cli_bench.BENCHES))

    @cli_bench.bench("memory", "memory store", lambda p: p.add_argument("--classes", type=int,
                                                                          help="classes"))
    def _memory(args):
        return "Memory", {"classes": args.classes}, "| classes |\n|---|\n| 3 |"

    args = build_parser().parse_args(["bench", "memory", "--classes", "3"])
    assert args.which == "memory" and args.classes == 3


def test_a_quick_benchmark_writes_under_runs_not_docs(tmp_path):
    before = (ROOT / "docs" / "RESULTS.md").read_text()
    run = _coda("bench", "immune", "--quick", "--trials", "2", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert (ROOT / "docs" / "RESULTS.md").read_text() == before
    made = list((tmp_path / "runs").glob("bench-immune-*/RESULTS.md"))
    assert len(made) == 1
    assert list(made[0].parent.glob("results/immune.json"))
    text = made[0].read_text()
    assert "(quick run)" in text and "| 10,000 |" in text
    assert "bench immune: [1/2] clone and evaluate N = 500" in run.stderr  # progress
    assert "docs/RESULTS.md is left as it was" in run.stderr


def test_a_reader_that_stops_early_gets_no_traceback():
    """`coda sim objects | head -1`: here the reader has gone before the first write."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        run = subprocess.run([sys.executable, "-m", "coda.cli", "sim", "objects"], cwd=ROOT,
                             stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write_end)
    assert run.returncode == 141
    assert "Traceback" not in run.stderr and "BrokenPipeError" not in run.stderr, run.stderr


@pytest.mark.parametrize("argv", [
    ["query", "memory/stats", "--timeout", "-1"],
    ["query", "memory/stats", "--timeout", "nan"],
    ["teach", "data/demos/cube-p1.csv", "--timeout", "0"],
    ["glove", "replay", "data/demos/cube-p1.csv", "--timeout", "-5"],
])
def test_a_wait_must_be_seconds_above_zero_before_anything_is_sent(argv):
    run = _coda(*argv)
    assert run.returncode == 2 and "must be a number of seconds above 0" in run.stderr, run.stderr
    assert "Traceback" not in run.stderr and "published" not in run.stdout + run.stderr


@pytest.mark.parametrize("argv", [
    ["teach", "data/demos/cube-p1.csv", "--object", ""],
    ["glove", "extract", "data/demos/cube-p1.csv", "--object", " "],
    ["glove", "replay", "data/demos/cube-p1.csv", "--object", ""],
])
def test_an_empty_object_is_refused_not_taken_for_the_files(argv):
    run = _coda(*argv)
    assert run.returncode == 2 and "an empty object spec" in run.stderr, run.stderr


@pytest.mark.parametrize("selector, says", [
    ("memory/class/", "empty chunks are forbidden"),
    ("memory//stats", "empty chunks are forbidden"),
    ("memory/sta*", "`*` may only be preceded by `/` or `$`"),
])
def test_a_selector_that_is_no_key_expression_is_refused_before_connecting(selector, says):
    run = _coda("query", selector, "--connect", "tcp/127.0.0.1:9", "--timeout", "1")
    assert run.returncode == 2, run.stderr
    assert f"coda query: invalid selector 'coda/{selector}': " in run.stderr and says in run.stderr
    assert "Traceback" not in run.stderr and ".rs:" not in run.stderr


@pytest.mark.parametrize("command", [["query", "memory/stats"], ["teach", "x.csv"]])
def test_a_bad_prefix_is_a_usage_error_on_every_command(command):
    run = _coda(*command, "--prefix", "a/*")
    assert run.returncode == 2, run.stderr
    assert "argument --prefix: key prefix 'a/*' must be chunks of" in run.stderr
    assert "Traceback" not in run.stderr


@pytest.mark.parametrize("argv, says", [
    (["--hands", "-1"], "argument --hands: must be 0 or more, got -1"),
    (["--evaluators", "-2"], "argument --evaluators: must be 0 or more, got -2"),
    (["--hands", "two"], "argument --hands: expected a whole number, got 'two'"),
])
def test_up_refuses_a_negative_number_of_processes(argv, says):
    run = _coda("up", *argv)
    assert run.returncode == 2 and says in run.stderr, run.stderr


@pytest.mark.parametrize("command", [["query", "memory/stats"], ["teach", "x.csv"], ["view"]])
def test_a_zenoh_config_that_is_not_a_file_is_a_usage_error(command, tmp_path):
    run = _coda(*command, "--zenoh-config", str(tmp_path / "missing.json5"))
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    assert f"argument --zenoh-config: {tmp_path / 'missing.json5'}: no such file" in run.stderr
    run = _coda(*command, "--zenoh-config", str(tmp_path))
    assert run.returncode == 2 and "is a directory, not a Zenoh configuration file" in run.stderr


@pytest.mark.parametrize("words", [("glove", "serve"), ("hand", "serve")])
def test_serve_takes_its_services_flags_with_or_without_a_double_dash(words):
    from coda.cli import pass_through

    parser = build_parser()
    plain = parser.parse_args(pass_through([*words, "--port", "/dev/ttyACM0", "--baud", "9600"]))
    dashed = parser.parse_args(pass_through([*words, "--", "--port", "/dev/ttyACM0"]))
    assert [a for a in plain.service_args if a != "--"] == ["--port", "/dev/ttyACM0",
                                                            "--baud", "9600"]
    assert [a for a in dashed.service_args if a != "--"] == ["--port", "/dev/ttyACM0"]
    assert pass_through([*words, "--help"]) == [*words, "--help"]  # coda's own help
    assert pass_through(["sim", "trial", "--seed", "1"]) == ["sim", "trial", "--seed", "1"]


def test_glove_serve_without_double_dash_reaches_the_service():
    run = _coda("glove", "serve", "--port", "/dev/ttyACM0")  # the service's own check answers
    assert run.returncode == 2 and "--port needs --object SPEC" in run.stderr, run.stderr
