"""`coda report RUN_DIR`: the pictures from saved teach records, as `make demo` writes them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from coda.report import _load, save_record

ROOT = Path(__file__).resolve().parents[3]
PNG = b"\x89PNG\r\n\x1a\n"


def _report(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "coda.cli", "report", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def _records(run_dir: Path) -> None:
    rng = np.random.default_rng(0)
    antigen = np.column_stack([rng.uniform(20, 60, 5), rng.uniform(0.5, 3, 5)])
    repertoire = antigen + rng.normal(0, 2, (10, 5, 2))
    events = {
        "recall": {"antigen": antigen},
        "antibodies": {"antibodies": antigen + rng.normal(0, 5, (200, 5, 2))},
        "repertoire": {"antibodies": repertoire, "expected_reward": rng.uniform(0.8, 1, 10),
                       "trial_success": np.arange(10) % 3 != 0, "trial_damage": np.zeros(10, bool),
                       "best_index": 1},
    }
    best = {"angles_deg": repertoire[1, :, 0].tolist(), "forces_n": repertoire[1, :, 1].tolist()}
    primary = {"object": "cube:0.05", "response": "primary", "success": True, "best": best,
               "stages": {"learning_curve": np.linspace(-20, -3, 50).tolist()}}
    save_record(run_dir, 0, "cube-p1.csv", events, primary)
    secondary = {"object": "cube:0.05", "response": "secondary", "success": True, "best": best}
    save_record(run_dir, 1, "cube-p2.csv", {"recall": {"antigen": antigen}}, secondary)


def test_records_keep_what_the_figures_need(tmp_path):
    _records(tmp_path)
    first, second = _load(tmp_path)
    assert first["clones"].shape == (200, 5, 2) and first["repertoire"].shape == (10, 5, 2)
    assert first["trial_success"].tolist() == (np.arange(10) % 3 != 0).tolist()
    assert first["meta"]["response"] == "primary" and len(first["learning_curve"]) == 50
    assert "clones" not in second and second["meta"]["response"] == "secondary"


def test_report_writes_every_picture_into_the_run_directory(tmp_path):
    _records(tmp_path)
    run = _report(str(tmp_path))
    assert run.returncode == 0, run.stderr
    # the secondary response gets its own picture; one grasp render per object
    names = {"teach-00-clones.png", "teach-01-recall.png", "rewards.png", "learning.png",
             "teach-00-grasp.png"}
    assert {Path(line).name for line in run.stdout.split()} == names | {"index.html"}
    for name in names:
        assert (tmp_path / name).read_bytes()[:8] == PNG, name


def test_index_html_references_only_valid_pngs_and_the_numbers(tmp_path):
    import re
    import struct

    _records(tmp_path)
    run = _report(str(tmp_path))
    assert run.returncode == 0, run.stderr
    page = (tmp_path / "index.html").read_text()
    images = re.findall(r'<img src="([^"]+)"', page)
    assert len(images) == 5
    for name in images:
        data = (tmp_path / name).read_bytes()
        assert data[:8] == PNG and data[12:16] == b"IHDR", name
        width, height = struct.unpack(">II", data[16:24])
        assert width > 100 and height > 100, name
        assert b"IEND" in data[-12:], name  # not cut short
    assert "cube-p1.csv" in page and "primary" in page and "secondary" in page
    assert "affinity distance" in page


def test_captions_name_object_person_response_and_outcome():
    from coda.report import caption, robust_limits

    text = caption({"demo": "cube-p1.csv", "object": "cube:0.05", "person": "p1",
                    "response": "secondary", "success": False})
    assert text == "cube-p1.csv: cube:0.05, person p1, secondary response, grasp failed"
    values = np.r_[np.full(100, 2.0) + np.linspace(0, 1, 100), 19.5]  # one outlier at 19.5 N
    lo, hi = robust_limits(values, 0.0, 20.0, 0.5)
    assert hi < 5 and lo >= 0.0
    lo, hi = robust_limits(np.array([45.0]), 0.0, 90.0, 3.0)  # one square, not a 1-deg zoom
    assert hi - lo == 6.0


def test_report_on_a_missing_directory_names_it(tmp_path):
    run = _report(str(tmp_path / "gone"), "--no-snapshots")
    assert run.returncode == 2 and "no such directory" in run.stderr


def test_report_without_records_says_so(tmp_path):
    run = _report(str(tmp_path), "--no-snapshots")
    assert run.returncode == 2
    assert str(tmp_path) in run.stderr and "make demo" in run.stderr
