"""The README's "Using it" commands and docs/memory.md's query examples, run as written
against a real `coda up` (a wrong example fails here), with `coda view` watching the teach
and saving what it saw to an .rrd that is read back."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

from coda.view import recording_contents
from services.hand.model import HandParams

ROOT = Path(__file__).resolve().parents[2]


def _block(path: Path, heading: str) -> list[str]:
    """The `coda` lines of the first code block after `heading`, comments dropped."""
    text = path.read_text()
    after = text[text.index(heading):]
    block = re.search(r"```[a-z]*\n(.*?)```", after, re.S).group(1)
    lines = []
    for line in block.splitlines():
        m = re.match(r"\s*(?:\.venv/bin/)?coda (.*)", line)
        if m:
            lines.append(re.sub(r"\s+#.*$", "", m.group(1)).strip())
    return lines


def _examples_with_answers(path: Path) -> list[tuple[str, str]]:
    """docs/memory.md: (`coda query ...`, the `-> ...` line under it)."""
    text = path.read_text()
    return re.findall(r"^coda (query .*)\n\s+-> (.*)$", text, re.M)


def test_readme_commands_run_and_coda_view_records_the_teach(system, tmp_path):
    rrd = tmp_path / "teach.rrd"
    env = {**os.environ, "CODA_PREFIX": system.prefix, "CODA_CONNECT": system.endpoint}
    view = subprocess.Popen(
        [sys.executable, "-m", "coda.cli", "view", "--rrd", str(rrd), "--outcomes", "1",
         "--duration", "240"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert "watching" in view.stderr.readline()  # subscribed before the teach starts
        commands = _block(ROOT / "README.md", "## Using it")
        assert any(c.startswith("teach ") for c in commands)
        for command in commands:
            if command.split()[0] in ("up", "view"):  # up already; view runs above
                continue
            done = system.coda(*shlex.split(command), timeout=240)
            assert done.returncode == 0, (command, done.stdout, done.stderr, system.log())
        out, err = view.communicate(timeout=60)
    finally:
        if view.poll() is None:
            view.kill()
            view.wait(10)
    assert view.returncode == 0, err
    assert "1 outcome" in out
    got = recording_contents(rrd)
    assert len(got["/clones/thumb"]["Points2D:positions"][0]) == 500  # DESIGN: N = 500
    assert "/repertoire/passed/index" in got or "/repertoire/failed/index" in got
    assert got["/outcome/success"]["Scalars:scalars"]
    assert len(got["/sarsa/learning_curve"]["Scalars:scalars"]) > 10
    hands = [e for e in got if re.fullmatch(r"/hand/[^/]+/flex_deg/thumb", e)]
    assert hands, sorted(got)
    flex = got[hands[0]]["Scalars:scalars"]
    lo, hi = HandParams().joint_limit_deg  # shakes may push a loaded finger to its stop
    assert len(flex) > 5 and all(lo - 2.0 <= v[0] <= hi + 2.0 for v in flex)
    assert max(v[0] for v in flex) > 10.0  # the thumb closed during the grasp
    assert got[hands[0].replace("flex_deg", "fsr_n")]["Scalars:scalars"]


def test_memory_doc_query_examples_answer_as_shown(system):
    examples = _examples_with_answers(ROOT / "docs" / "memory.md")
    assert len(examples) >= 4
    deadline = time.monotonic() + 60
    for command, answer in examples:
        argv = shlex.split(command.replace("'coda/", f"'{system.prefix}/"))
        done = system.coda(*argv, timeout=30)
        said = done.stdout + done.stderr
        if answer.startswith(("400", "404")):
            code, _, text = answer.partition(" ")
            assert done.returncode == 1 and text.split(":", 1)[-1].strip()[:30] in said, (
                command, said)
        else:
            while done.returncode != 0 and time.monotonic() < deadline:  # memory ready
                time.sleep(1)
                done = system.coda(*argv, timeout=30)
            assert done.returncode == 0, (command, said)
