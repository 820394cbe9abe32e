"""coda.view: bus messages become Rerun entities; a saved .rrd read back holds them."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coda.view import LiveView, ViewError, open_recording, recording_contents
from shared.ranges import FINGERS


def _messages():
    antigen = np.array([[50.0, 3.0], [45.0, 2.0], [45.0, 2.0], [40.0, 1.5], [35.0, 1.0]])
    rng = np.random.default_rng(0)
    clones = antigen + rng.normal(0, 2, (30, 5, 2))
    rep = clones[:6]
    return [
        ("recall", {"antigen_id": "a1", "hit": False, "class_id": "c-1", "affinity": 3.2,
                    "antigen": antigen, "t_antigen": 1.0}),
        ("hand_state", {"hand": "hand-0", "seq": 7, "cmd_seq": 1, "t": 2.0,
                        "flex_deg": np.arange(5) * 10.0, "fsr_n": np.arange(5) * 0.5,
                        "palm_force_n": 0.0, "stalled": np.zeros(5, bool)}),
        ("antibodies", {"antigen_id": "a1", "class_id": "c-1", "antigen": antigen,
                        "antibodies": clones, "t_antigen": 1.0, "seed": 0}),
        ("repertoire", {"antigen_id": "a1", "class_id": "c-1", "antigen": antigen,
                        "t_antigen": 1.0, "antibodies": rep, "affinity": np.zeros(6),
                        "expected_reward": np.linspace(0.9, 0.95, 6),
                        "trial_success": np.array([1, 1, 1, 0, 1, 1], bool),
                        "trial_damage": np.zeros(6, bool), "trials": [], "best_index": 5,
                        "success_rate": 5 / 6, "generations": 1, "trials_used": 6}),
        ("outcome", {"antigen_id": "a1", "class_id": "c-1", "response": "primary",
                     "success": True, "latency_s": 2.5,
                     "best": {"angles_deg": rep[5, :, 0].tolist(),
                              "forces_n": rep[5, :, 1].tolist()},
                     "stages": {"learning_curve": [-10.0, -5.0, -2.0]}}),
    ]


def test_every_message_family_lands_under_its_entity(tmp_path):
    rrd = tmp_path / "teach.rrd"
    view = LiveView(open_recording(str(rrd)))
    for kind, msg in _messages():
        view.handle(kind, msg)
    view.close()
    del view
    got = recording_contents(rrd)
    assert got["/hand/hand-0/flex_deg/ring"]["Scalars:scalars"] == [[30.0]]
    assert got["/hand/hand-0/fsr_n/little"]["Scalars:scalars"] == [[2.0]]
    for finger in FINGERS:
        assert len(got[f"/clones/{finger}"]["Points2D:positions"][0]) == 30
        assert len(got[f"/repertoire/passed/{finger}"]["Points2D:positions"][0]) == 5
        assert len(got[f"/repertoire/failed/{finger}"]["Points2D:positions"][0]) == 1
    thumb = got["/antigen/thumb"]["Points2D:positions"][0]
    assert thumb == [[50.0, 3.0]]
    assert [v[0] for v in got["/sarsa/learning_curve"]["Scalars:scalars"]] == [-10.0, -5.0, -2.0]
    assert got["/recall/affinity_distance"]["Scalars:scalars"] == [[pytest.approx(3.2)]]
    assert got["/outcome/success"]["Scalars:scalars"] == [[1.0]]
    assert len(got["/rewards/expected"]["BarChart:values"]) == 1
    lines = " ".join(str(x) for x in got["/log"]["TextLog:text"])
    assert "cloned 30 antibodies" in lines and "primary response" in lines


@pytest.mark.skipif(shutil.which("rerun", path=os.path.dirname(sys.executable)) is None,
                    reason="the rerun CLI comes with rerun-sdk")
def test_the_rerun_cli_verifies_the_file(tmp_path):
    rrd = tmp_path / "teach.rrd"
    view = LiveView(open_recording(str(rrd)))
    for kind, msg in _messages():
        view.handle(kind, msg)
    view.close()
    del view
    cli = Path(sys.executable).with_name("rerun")
    done = subprocess.run([str(cli), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                          timeout=60, env=_no_analytics(tmp_path))
    assert done.returncode == 0, done.stderr


def _no_analytics(tmp: Path) -> dict:
    """An environment whose Rerun analytics config says off (`rerun analytics disable` writes
    the same file; rerun-sdk 0.46 has no environment variable for it)."""
    config, data = tmp / "xdg-config", tmp / "xdg-data"
    (config / "rerun").mkdir(parents=True)
    (config / "rerun" / "analytics.json").write_text(json.dumps({
        "analytics_enabled": False, "analytics_id": "coda-test", "metadata": {},
        "config_file_path": str(config / "rerun" / "analytics.json"),
        "data_dir_path": str(data / "rerun" / "analytics")}))
    return {**os.environ, "XDG_CONFIG_HOME": str(config), "XDG_DATA_HOME": str(data)}


def test_a_missing_directory_is_named(tmp_path):
    with pytest.raises(ViewError, match="no such directory"):
        open_recording(str(tmp_path / "nope" / "x.rrd"))


def test_a_recording_that_replaces_a_file_says_so(tmp_path, capsys):
    rrd = tmp_path / "teach.rrd"
    open_recording(str(rrd))
    assert "exists" not in capsys.readouterr().err
    rrd.write_bytes(b"an earlier recording")
    open_recording(str(rrd))
    assert f"--rrd {rrd} exists; this recording replaces it" in capsys.readouterr().err
