"""`coda glove replay` reads its FILE exactly as `coda teach` reads DEMO, and the glove
source its --file: the same flags, the same refusals (exit 2, nothing sent), an object
required, glitch frames warned about; and the request it hands the glove source carries the
file's person."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coda.cli import build_parser
from services.glove.recording import extract
from shared import schemas
from services.glove import service
from shared.keys import Keys
from shared.runner import parse_service_args, service_parser

ROOT = Path(__file__).resolve().parents[3]
DEMOS = ROOT / "data" / "demos"


def run(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


class FakeClient:
    """The bus as `coda glove replay` sees it: one live glove source that takes anything."""

    sent: list[dict] = []

    def __init__(self, config):
        self.keys, self.session = Keys(config.prefix), None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def query(self, key, payload):
        FakeClient.sent.append(schemas.parse(payload, "demo_request"))
        return [{"ok": True, "key": key, "value": {"antigen_id": "g1-0000-0", "seq": 0}}]


@pytest.fixture
def bus(monkeypatch):
    FakeClient.sent = []
    monkeypatch.setattr("coda.client.Client", FakeClient)
    monkeypatch.setattr("shared.handclient.live_instances", lambda *a, **k: ["g1"])
    return FakeClient.sent


@pytest.fixture
def files(tmp_path):
    text = (DEMOS / "cube-p2.csv").read_text()
    noobj = tmp_path / "noobj.csv"
    noobj.write_text("".join(ln for ln in text.splitlines(True) if not ln.startswith("# object")))
    theirs = tmp_path / "theirs.csv"  # another glove's column names: needs --mapping
    theirs.write_text(text.replace("t,thumb_deg", "time,thumb_deg"))
    mapping = tmp_path / "map.json"
    mapping.write_text('{"columns": {"t": "time"}}')
    return {"noobj": str(noobj), "theirs": str(theirs), "map": str(mapping)}


@pytest.mark.parametrize(
    "argv",
    [
        ["{noobj}"],
        ["/no/such/take.csv"],
        [str(DEMOS / "README.md")],
        ["{theirs}"],
        [str(DEMOS / "cube-p1.csv"), "--max-bad", "0.001"],
        [str(DEMOS / "cube-p1.csv"), "--object", "cub:0.05"],
    ],
)
def test_replay_refuses_what_teach_refuses_with_the_same_line(argv, files, bus, capsys):
    argv = [a.format(**files) for a in argv]
    assert run(["teach", *argv]) == 2
    teach = capsys.readouterr().err.strip().splitlines()[-1]
    assert run(["glove", "replay", *argv]) == 2
    replay = capsys.readouterr().err.strip().splitlines()[-1]
    assert teach.startswith("coda teach: ") and replay.startswith("coda glove replay: ")
    assert replay.removeprefix("coda glove replay: ") == teach.removeprefix("coda teach: ")
    assert bus == []  # nothing published: no phantom class of no object in memory
    # the glove source's --file reads through the same function, before it starts
    parser = service_parser("glove", "test")
    service.add_args(parser)
    args = parse_service_args(parser, ["--file", *argv])
    with pytest.raises(SystemExit) as info:
        service._check(args)
    assert info.value.code == 2
    source = capsys.readouterr().err.strip().splitlines()[-1]
    assert source.removeprefix("python -m services.glove: error: ") == teach.removeprefix(
        "coda teach: "
    )


def test_replay_hands_over_the_object_person_and_reading_flags(files, bus, capsys):
    assert run(["glove", "replay", str(DEMOS / "sphere-p2.csv")]) == 0
    out, err = capsys.readouterr()
    assert "published antigen g1-0000-0" in out
    assert "warning: " in err and "glitch frame" in err  # as teach warns
    (request,) = bus
    assert request["object"] == "sphere:0.027" and request["person"] == "p2"
    assert request["source"] == "sphere-p2.csv" and request["posture"].shape == (5, 2)
    bus.clear()
    argv = ["glove", "replay", files["theirs"], "--mapping", files["map"], "--grip-force", "0.5"]
    assert run(argv) == 0, capsys.readouterr().err
    assert bus[0]["object"] == "cube:0.05" and bus[0]["person"] == "p2"
    bus.clear()
    assert run(["glove", "replay", files["noobj"], "--object", "cube:0.045"]) == 0
    assert bus[0]["object"] == "cube:0.045"
    np.testing.assert_array_equal(bus[0]["posture"], extract(DEMOS / "cube-p2.csv").antigen)


def test_replay_wait_names_itself_in_its_refusals(capsys):
    assert run(["glove", "replay", "/no/such.csv", "--wait"]) == 2
    assert capsys.readouterr().err.startswith("coda glove replay: /no/such.csv: no such file")


def test_object_replaces_a_file_s_bad_object_line_for_every_reader(files, bus, capsys, tmp_path):
    """--object replaces the object the file names, which is then not checked (docs/glove.md):
    teach, replay and the glove source's --file all take the file."""
    bad = tmp_path / "bad.csv"
    bad.write_text((DEMOS / "cube-p2.csv").read_text().replace("# object: cube:0.05",
                                                              "# object: cubcube:0.05"))
    assert "cubcube" in bad.read_text()
    assert run(["teach", str(bad)]) == 2  # without --object it is refused, naming the file
    assert "bad.csv" in capsys.readouterr().err
    assert run(["glove", "replay", str(bad), "--object", "cube:0.05"]) == 0
    assert bus[-1]["object"] == "cube:0.05"
    parser = service_parser("glove", "test")
    service.add_args(parser)
    args = parse_service_args(parser, ["--file", str(bad), "--object", "cube:0.05"])
    service._check(args)
    assert args.glove_take[0].object == "cube:0.05"


def test_extract_refuses_a_bad_object_with_teach_s_line(capsys):
    demo = str(DEMOS / "cube-p1.csv")
    assert run(["teach", demo, "--object", "cub:0.05"]) == 2
    teach = capsys.readouterr().err.strip().splitlines()[-1]
    assert run(["glove", "extract", demo, "--object", "cub:0.05"]) == 2
    extract = capsys.readouterr().err.strip().splitlines()[-1]
    assert extract.removeprefix("coda glove extract: ") == teach.removeprefix("coda teach: ")
