"""docs/glove.md says what the code does: the keys a JSON antigen may carry, how far apart
the shipped demonstrations are, and how to put one's own glove on a running system (the
glove service's flags, its glove.toml example as `coda up --service-config` passes it)."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import pytest

from services.glove import service
from services.glove.calibration import Calibration
from services.glove.recording import _JSON_INFO_KEYS, extract
from shared.affinity import affinity
from shared.runner import parse_service_args, service_parser

ROOT = Path(__file__).resolve().parents[3]
DOC = (ROOT / "docs" / "glove.md").read_text()
SHAPES = ("cube", "hexprism", "sphere", "cylinder")


def section(title: str) -> str:
    start = DOC.index(f"\n## {title}\n")
    end = DOC.find("\n## ", start + 1)
    return DOC[start:end]


def test_the_json_antigen_keys_the_doc_lists_are_the_codes():
    text = re.search(r"its extra keys \((.*?)\) are\s+accepted", DOC, re.S).group(1)
    listed = re.findall(r"`([a-z_]+)`", text.split(";")[0])
    assert tuple(listed) == _JSON_INFO_KEYS


def test_the_distances_between_the_shipped_demos_are_current():
    pairs = {}
    for p in (1, 2, 3):
        antigen = {s: extract(ROOT / "data" / "demos" / f"{s}-p{p}.csv").antigen for s in SHAPES}
        for a, b in itertools.combinations(SHAPES, 2):
            pairs[(p, a, b)] = float(affinity(antigen[a], antigen[b]))
    text = re.sub(r"\s+", " ", section("The synthetic teacher"))
    lo, hi = min(pairs.values()), max(pairs.values())
    assert f"lie {lo:.2f}..{hi:.2f} apart in Eq. 4 units" in text
    names = {"cube": "cube", "hexprism": "hexagonal prism", "sphere": "sphere",
             "cylinder": "cylinder"}
    for (p, a, b), d in sorted(pairs.items(), key=lambda kv: kv[1])[:3]:
        assert f"{names[a]} vs {names[b]} ({d:.2f}, person {p})" in text
    cube_cylinder = [d for (_, a, b), d in pairs.items() if (a, b) == ("cube", "cylinder")]
    assert f"furthest ({min(cube_cylinder):.2f}..{max(cube_cylinder):.2f})" in text
    readme = (ROOT / "data" / "demos" / "README.md").read_text()
    for p in (1, 2, 3):
        row = " | ".join(f"{pairs[(p, a, b)]:.2f}" for a, b in itertools.combinations(SHAPES, 2))
        assert f"| p{p} | {row} |" in readme


def test_every_glove_service_flag_is_documented():
    parser = service_parser("glove", "test")
    service.add_args(parser)
    common = {a for a in service_parser("glove", "test")._option_string_actions}
    own = [f for f in parser._option_string_actions if f.startswith("--") and f not in common]
    text = section("Your own glove on a running system")
    missing = [f for f in own if f"`{f}" not in text]
    assert missing == []
    assert "### `coda glove replay`" in text and "coda glove serve -- --port" in text


def test_the_glove_toml_example_starts_the_serial_glove(tmp_path, monkeypatch):
    toml = re.search(r"```toml\n(# glove\.toml\n.*?)```", DOC, re.S).group(1)
    assert "port = " in toml and "object = " in toml
    assert "coda up --service-config glove=glove.toml" in DOC
    (tmp_path / "glove.toml").write_text(toml)
    Calibration.nominal().save(tmp_path / "cal.json")
    monkeypatch.chdir(tmp_path)  # paths in it are relative to where coda up runs
    parser = service_parser("glove", "test")
    service.add_args(parser)
    args = parse_service_args(parser, ["--config", "glove.toml"])  # what coda up passes
    service._prepare(args)
    assert args.port == "/dev/ttyACM0" and args.object == "cube:0.05"
    assert isinstance(args.glove_take[0], Calibration)


@pytest.mark.parametrize("key, value", [("grip-force", "0"), ("rest", "0")])
def test_a_reading_flag_is_a_glove_toml_key_by_its_flag_name(tmp_path, key, value):
    (tmp_path / "g.toml").write_text(f'port = "/dev/x"\nobject = "cube:0.05"\n{key} = {value}\n')
    parser = service_parser("glove", "test")
    service.add_args(parser)
    args = parse_service_args(parser, ["--config", str(tmp_path / "g.toml")])
    service._prepare(args)
    config = args.glove_take[1]
    assert {"grip-force": config.grip_force_n, "rest": config.rest_s}[key] == float(value)
