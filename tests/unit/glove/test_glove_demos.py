"""The shipped demonstrations and the `coda glove` command."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coda.cli_glove import register
from services.glove.recording import extract
from shared.objects import parse_object_spec

ROOT = Path(__file__).resolve().parents[3]
DEMOS = ROOT / "data" / "demos"
SHAPES = ("cube", "hexprism", "sphere", "cylinder")
SHIPPED = sorted(DEMOS.glob("*.csv")) + sorted(DEMOS.glob("*.json"))


def test_every_object_has_three_people_and_an_antigen():
    names = {p.name for p in SHIPPED}
    for shape in SHAPES:
        assert {f"{shape}-p{k}.csv" for k in (1, 2, 3)} <= names
        assert f"{shape}.json" in names
    assert (DEMOS / "README.md").exists()


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_extract_works_on_every_shipped_demo(path):
    ex = extract(path)
    assert ex.antigen.shape == (5, 2) and np.all(np.isfinite(ex.antigen))
    spec = parse_object_spec(ex.object)
    assert path.name.startswith(spec.shape)
    assert ex.person and ex.glove
    if path.suffix == ".csv":
        assert path.read_text().startswith(f"# object: {ex.object}\n")
        assert ex.window.duration_s >= 1.0
        assert ex.antigen[:, 1].sum() > 3.0  # gripping


def test_json_antigen_is_its_p1_recording():
    for shape in SHAPES:
        recorded = extract(DEMOS / f"{shape}-p1.csv").antigen
        shipped = extract(DEMOS / f"{shape}.json").antigen
        np.testing.assert_allclose(shipped, recorded, atol=0.006)


def test_make_demos_is_deterministic(tmp_path):
    subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_demos.py"), "--out", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    made = sorted(p.name for p in tmp_path.iterdir())
    assert made == sorted(p.name for p in DEMOS.iterdir() if p.is_file())
    for name in made:
        assert (tmp_path / name).read_bytes() == (DEMOS / name).read_bytes(), name


def test_make_demos_writes_other_people_on_other_objects(tmp_path):
    args = ["--out", str(tmp_path), "--people", "4", "--objects", "cube:0.045", "sphere:0.03"]
    subprocess.run([sys.executable, str(ROOT / "scripts" / "make_demos.py"), *args],
                   check=True, capture_output=True)
    assert sorted(p.name for p in tmp_path.glob("*.csv")) == ["cube-p4.csv", "sphere-p4.csv"]
    ex = extract(tmp_path / "sphere-p4.csv")
    assert ex.object == "sphere:0.03" and ex.person == "p4"
    assert "| p4 |" in (tmp_path / "README.md").read_text()


def cli(argv):
    parser = argparse.ArgumentParser(prog="coda")
    sub = parser.add_subparsers(dest="command", required=True)
    glove_sub = register(sub)
    args = parser.parse_args(argv)
    return args.func(args), glove_sub


def test_cli_extract_table_and_json(capsys):
    code, glove_sub = cli(["glove", "extract", str(DEMOS / "cube-p2.csv")])
    out = capsys.readouterr().out
    assert code == 0 and "stable window" in out and "thumb" in out and "cube:0.05" in out
    assert set(glove_sub.choices) == {"extract", "synth", "calibrate"}
    code, _ = cli(["glove", "extract", str(DEMOS / "cube-p2.csv"), "--json", "--threshold", "2"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0 and len(data["angles_deg"]) == 5 and data["window"]["duration_s"] > 1
    assert data["object"] == "cube:0.05"


def test_cli_extract_error_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,thumb_deg\n0,1\n")
    code, _ = cli(["glove", "extract", str(bad)])
    err = capsys.readouterr().err
    assert code == 2 and f"{bad}:1:" in err and "missing column" in err
    code, _ = cli(["glove", "extract", str(DEMOS / "cube-p1.csv"), "--min-duration", "30"])
    assert code == 2 and "no stable window" in capsys.readouterr().err
    code, _ = cli(["glove", "extract", str(DEMOS / "cube-p1.csv"), "--min-duration", "-1"])
    assert code == 2
    code, _ = cli(
        ["glove", "extract", str(DEMOS / "cube-p1.csv"), "--mapping", str(tmp_path / "x")]
    )
    assert code == 2 and "cannot read mapping" in capsys.readouterr().err
