"""`coda up --view --rrd FILE`: the live view as one more supervised child of `coda up`."""

from __future__ import annotations

import json

from conftest import System

from coda.view import recording_contents


def test_coda_up_view_records_a_teach_and_stops_with_coda_up(tmp_path, wait_for):
    rrd = tmp_path / "up.rrd"
    system = System(tmp_path, extra=["--view", "--rrd", str(rrd)]).start()
    try:
        status = system.coda("query", "supervisor/status", "--json")
        assert status.returncode == 0, status.stderr
        children = json.loads(status.stdout)[0]["value"]["children"]
        assert children["view"]["state"] == "running"
        # running is not yet subscribed: on a loaded machine the view could miss the clones
        wait_for(lambda: "coda view: watching" in system.log(), 60, "the view to subscribe")
        outcome = system.teach("data/demos/cube.json")
        assert outcome["stored"] is True
    finally:
        code = system.stop()
    assert code == 0, system.log()
    got = recording_contents(rrd)
    assert got["/outcome/success"]["Scalars:scalars"], sorted(got)
    assert len(got["/clones/thumb"]["Points2D:positions"][0]) == 500


def test_rrd_without_view_or_into_a_missing_directory_is_refused_in_one_line(tmp_path):
    for extra, why in (
        (["--rrd", str(tmp_path / "x.rrd")], "--rrd FILE goes with --view"),
        (["--view", "--rrd", str(tmp_path / "nope" / "x.rrd")], "no such directory"),
    ):
        system = System(tmp_path, extra=extra)
        done = system.coda(*system.argv[3:], timeout=60)
        assert done.returncode == 2 and why in done.stderr, done.stderr
        assert "Traceback" not in done.stderr
