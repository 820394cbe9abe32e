"""The glove source's flags are checked before it starts (exit 2, one line naming the flag or
file), the reading flags reach the serial capture, and a reader that dies ends the process."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from services.glove import service
from services.glove.service import main
from shared.keys import Keys
from shared.runner import parse_service_args, service_parser

ROOT = Path(__file__).resolve().parents[3]
DEMO = str(ROOT / "data" / "demos" / "cube-p1.csv")


def test_a_negative_person_seed_is_refused_before_anything_starts(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--person", "-1", "--teacher", "cube:0.05"])
    assert info.value.code == 2
    assert "--person must be an integer >= 0, got -1" in capsys.readouterr().err


@pytest.fixture
def files(tmp_path):
    badcal = tmp_path / "badcal.json"
    badcal.write_text(json.dumps({"schema": "wrong", "v": 1}))
    plain = tmp_path / "plain.csv"  # a recording that names no object
    plain.write_text("\n".join(
        line for line in open(DEMO).read().splitlines() if not line.startswith("# object")
    ) + "\n")
    return {"badcal": str(badcal), "plain": str(plain)}


@pytest.mark.parametrize(
    "argv, said",
    [
        (["--teacher", "cub:0.05"], "--teacher cub:0.05: object spec 'cub:0.05': unknown shape"),
        (["--file", DEMO, "--object", "cub:0.05"], "--object cub:0.05: object spec"),
        (["--file", "{plain}"], "plain.csv names no object; pass --object SPEC"),
        (["--file", "/no/such.csv", "--object", "cube:0.05"], "/no/such.csv: no such file"),
        (["--port", "/dev/ttyNOPE"], "--port needs --object SPEC"),
        (["--port", "/dev/ttyNOPE", "--object", "cub:0.05"], "--object cub:0.05: object spec"),
        (
            ["--port", "/dev/ttyNOPE", "--object", "cube:0.05", "--calibration", "{badcal}"],
            "badcal.json: schema 'wrong' is not 'coda.glove.calibration'",
        ),
        (["--port", "/dev/x", "--object", "cube:0.05", "--grip-force", "-1"],
         "--grip-force must be a number >= 0, got -1.0"),
        (["--port", "/dev/x", "--object", "cube:0.05", "--mapping", "m.json"],
         "--mapping is for reading a --file"),
        (["--teacher", "cube:0.05", "--object", "cube:0.05"], "--object goes with --port"),
        (["--file", DEMO, "--min-duration", "30"], "no stable window"),
        (["--rearm", "-1"], "--rearm must be a number >= 0"),
    ],
)
def test_a_bad_start_stops_the_service_before_it_starts(argv, said, files, capsys):
    """The check `main` runs before the service starts (in-process: a regression would
    start the service, whose exit would end the test run)."""
    argv = [a.format(**files) for a in argv]
    parser = service_parser("glove", "test")
    service.add_args(parser)
    args = parse_service_args(parser, argv)
    with pytest.raises(SystemExit) as info:
        service._check(args)
    err = capsys.readouterr().err
    assert info.value.code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("python -m services.glove: error: ") and said in err, err


def test_the_service_runs_the_check_before_it_starts():
    done = subprocess.run(
        [sys.executable, "-m", "services.glove", "--connect", "tcp/127.0.0.1:1", "--port",
         "/dev/ttyNOPE"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )
    assert done.returncode == 2
    assert done.stderr == "python -m services.glove: error: --port needs --object SPEC: a live " \
        "glove cannot say what it grasps\n"


def parse(argv: list[str]) -> argparse.Namespace:
    parser = service_parser("glove", "test")
    service.add_args(parser)
    args = parse_service_args(parser, argv)
    service._prepare(args)
    return args


def test_the_reading_flags_reach_the_serial_capture_and_the_file():
    args = parse(["--port", "/dev/ttyACM0", "--object", "cube:0.05", "--grip-force", "0",
                  "--rest", "0.5", "--max-bad", "0.1", "--choose", "last"])
    calibration, config = args.glove_take
    assert calibration is None
    assert (config.grip_force_n, config.rest_s, config.max_bad_share, config.choose) == (
        0.0, 0.5, 0.1, "last")
    args = parse(["--file", DEMO, "--threshold", "2"])
    ex, warnings = args.glove_take
    assert ex.object == "cube:0.05" and ex.person == "p1"
    assert warnings and "glitch frame" in warnings[0]  # logged once the service runs


def test_a_config_file_sets_the_serial_glove_as_coda_up_passes_it(tmp_path):
    """`coda up --service-config glove=glove.toml` gives the service `--config glove.toml`;
    docs/glove.md's example: the port, the object and a reading flag by its own name."""
    toml = tmp_path / "glove.toml"
    toml.write_text('port = "/dev/ttyACM0"\nobject = "cube:0.05"\ngrip-force = 0\nrearm = 2\n')
    args = parse(["--config", str(toml)])
    assert (args.port, args.object, args.rearm) == ("/dev/ttyACM0", "cube:0.05", 2.0)
    assert args.glove_take[1].grip_force_n == 0.0


class FakeService:
    """What GloveSource and build use of shared.runner.Service."""

    def __init__(self):
        self.keys = Keys("t")
        self.instance = "g1"
        self.stop_event = threading.Event()
        self.queries, self.sent, self.timers = {}, [], []
        self.stopped = False

    def hand_over(self, consumer, settled_by):
        return lambda antigen_id, key, msg: self.sent.append(msg)

    def queryable(self, key, schema, handler):
        self.queries[key] = handler

    def every(self, period, fn):
        self.timers.append(fn)

    def stop(self):
        self.stopped = True
        self.stop_event.set()


def test_a_serial_reader_that_dies_ends_the_process_with_exit_1(monkeypatch, caplog):
    """The service must not stay live with no reader: it logs why and exits 1 (through the
    clean stop's teardown, or after a grace if that is held up), and `coda up` restarts it."""
    exits = []
    monkeypatch.setattr(service, "_exit", exits.append)
    monkeypatch.setattr(service, "EXIT_GRACE_S", 0.0)

    def boom(args, svc, source):
        raise RuntimeError("a bug in the reader")

    monkeypatch.setattr(service, "serial_loop", boom)
    svc = FakeService()
    args = parse(["--port", "/dev/ttyACM0", "--object", "cube:0.05"])
    teardown = service.build(args, svc)
    thread = next(t for t in threading.enumerate() if t.name == "serial-glove")
    thread.join(5)
    assert svc.stopped and exits == [1]
    assert "the serial glove reader failed; exiting to be restarted" in caplog.text
    assert "a bug in the reader" in caplog.text
    teardown()  # what the clean stop runs
    assert exits == [1, 1]


def test_a_demo_request_that_names_no_object_is_refused():
    from shared import schemas

    svc = FakeService()
    service.build(parse([]), svc)
    on_demo = svc.queries[svc.keys.glove_demo("g1")]
    with pytest.raises(schemas.MessageError, match="no object"):
        on_demo({"posture": np.zeros((5, 2))})
    assert svc.sent == []


@pytest.mark.parametrize(
    "setting, argv, said",
    [
        ('object = "cub:0.05"', [], "config file {toml} key object cub:0.05: object spec"),
        ("grip-force = -1", [], "config file {toml} key grip-force must be a number >= 0"),
        ('object = "cube:0.05"', ["--object", "cub:0.05"], "error: --object cub:0.05: object"),
        # typed with the file's own value: what was typed is named
        ('object = "cub:0.05"', ["--object", "cub:0.05"], "error: --object cub:0.05: object"),
        ("grip-force = -1", ["--grip-force=-1"], "error: --grip-force must be a number >= 0"),
    ],
)
def test_a_bad_value_in_a_settings_file_is_named_by_the_file_and_key(
    setting, argv, said, tmp_path, capsys
):
    """Under `coda up --service-config glove=glove.toml` nobody typed --object: the error
    names where the value came from, and a flag given as well (flags win, even with the
    file's own value) is named as such."""
    toml = tmp_path / "glove.toml"
    toml.write_text(f'port = "/dev/ttyNOPE"\nobject = "cube:0.05"\n{setting}\n'.replace(
        'object = "cube:0.05"\nobject', "object"))
    parser = service_parser("glove", "test")
    service.add_args(parser)
    args = parse_service_args(parser, ["--config", str(toml), *argv])
    with pytest.raises(SystemExit) as info:
        service._check(args)
    assert info.value.code == 2
    assert said.format(toml=toml) in capsys.readouterr().err


def test_a_settings_file_s_value_that_is_not_the_fault_is_not_blamed(tmp_path, capsys):
    """The port in the file is fine; what is missing is an object: the message stays."""
    toml = tmp_path / "glove.toml"
    toml.write_text('port = "/dev/ttyNOPE"\n')
    parser = service_parser("glove", "test")
    service.add_args(parser)
    args = parse_service_args(parser, ["--config", str(toml)])
    with pytest.raises(SystemExit) as info:
        service._check(args)
    err = capsys.readouterr().err
    assert info.value.code == 2 and "error: --port needs --object SPEC" in err, err
