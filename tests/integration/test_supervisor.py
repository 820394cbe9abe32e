"""`coda up` as a supervisor, with real processes and a real router: its children die with it
(kill -9 included), a killed child is restarted and counted in `supervisor/status`, a child
that keeps exiting is given up on, a child that exits during startup fails `coda up` at once,
and a busy port or an absent router is one line without a traceback."""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from coda.client import Client, ClientError
from coda.launcher import RestartPolicy, Supervisor, free_port, reaper_main
from conftest import System

ROOT = Path(__file__).resolve().parents[2]


class Up(System):
    """`coda up` launched at once, with a backstop that kills every process of its prefix."""

    def __init__(self, tmp: Path, *extra: str, data_dir: Path | None = None):
        super().__init__(tmp, extra=list(extra), data_dir=data_dir)
        self.launch()

    def wait_ready(self, timeout: float = 90.0) -> Up:
        assert self.ready.wait(timeout), "coda up not ready:\n" + self.log()
        return self

    def stop(self, timeout: float = 30.0) -> int:
        return super().stop(timeout)

    def kill(self) -> None:
        for pid in pids_with(self.prefix):
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        super().kill()


def alive(pid: int) -> bool:
    """The pid is a process that has not exited (a zombie has exited)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def pids_with(text: str) -> list[int]:
    """Live processes whose command line contains `text` (not this one)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read()
        except OSError:
            continue
        if text.encode() in cmd and alive(int(entry)):
            found.append(int(entry))
    return found


def status(client: Client) -> dict:
    replies = client.query(client.keys.supervisor(), timeout=5.0)
    assert replies[0]["ok"], replies
    return replies[0]["value"]


def poll(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def test_kill_9_of_coda_up_leaves_no_child_alive_after_10_s(tmp_path):
    up = Up(tmp_path).wait_ready()
    try:
        with Client(up.bus()) as client:
            children = status(client)["children"]
        pids = {name: c["pid"] for name, c in children.items()}
        assert set(pids) == {"router", "memory", "hand", "cloner", "evaluator", "trainer", "glove"}
        assert all(alive(p) for p in pids.values()), pids
        up.proc.kill()
        t0 = time.monotonic()
        up.proc.wait()

        def none_left():
            return not [n for n, p in pids.items() if alive(p)] and not pids_with(up.prefix)

        try:
            poll(none_left, 10.0, "every child of coda up to exit")
        except AssertionError:
            left = {n: p for n, p in pids.items() if alive(p)}
            raise AssertionError(f"still alive after 10 s: {left}\n{up.log()}") from None
        assert time.monotonic() - t0 < 10.0
    finally:
        up.kill()


def test_a_killed_service_is_restarted_counted_and_live_again(tmp_path):
    up = Up(tmp_path).wait_ready()
    try:
        with Client(up.bus()) as client:
            before = status(client)["children"]["cloner"]
            assert before["state"] == "running" and before["restarts"] == 0
            tokens: queue.Queue = queue.Queue()
            sub = client.session.liveliness().declare_subscriber(
                client.keys.alive_all("cloner"), lambda s: tokens.put(s.kind)
            )
            os.kill(before["pid"], signal.SIGKILL)

            def restarted():
                c = status(client)["children"]["cloner"]
                return c if c["state"] == "running" and c["pid"] != before["pid"] else None

            after = poll(restarted, 20.0, "the cloner to be restarted")
            assert after["restarts"] == 1 and after["last_exit"] == -9, after
            assert alive(after["pid"])
            kinds = [tokens.get(timeout=20.0), tokens.get(timeout=20.0)]
            assert kinds == [zenoh.SampleKind.DELETE, zenoh.SampleKind.PUT], kinds
            sub.undeclare()
            others = status(client)["children"]
            assert all(c["state"] == "running" for c in others.values()), others
            assert all(c["restarts"] == 0 for n, c in others.items() if n != "cloner"), others
        line = "coda up: cloner exited (code -9); restart 1 in 0.5 s\n"
        assert line in up.lines, up.log()
        env = {**os.environ, "CODA_PREFIX": up.prefix, "CODA_CONNECT": up.endpoint}
        done = subprocess.run(
            [sys.executable, "-m", "coda.cli", "query", "supervisor/status", "--json"],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr
        shown = json.loads(done.stdout)[0]["value"]["children"]["cloner"]
        assert shown["restarts"] == 1 and shown["pid"] == after["pid"], shown
        assert up.stop() == 0, up.log()
        last = up.lines[-1]
        assert last.startswith("coda up: stopped memory=0, hand=0, cloner=0"), up.log()
        assert last.rstrip().endswith("router=0"), up.log()  # services first, router last
        assert not pids_with(up.prefix)
    finally:
        up.kill()


def _kill_until_given_up(client, name: str) -> None:
    """SIGKILL a child, again once it is restarted: past a restart limit of 1, it is failed."""
    first = status(client)["children"][name]["pid"]
    os.kill(first, signal.SIGKILL)
    second = poll(
        lambda: (
            (status(client)["children"][name]["pid"] or first) != first
            and status(client)["children"][name]["pid"]
        ),
        20.0,
        f"{name} to be restarted",
    )
    os.kill(second, signal.SIGKILL)
    assert poll(
        lambda: status(client)["children"][name]["state"] == "failed",
        20.0,
        f"{name} to be marked failed",
    )


def test_a_child_that_keeps_exiting_is_given_up_on_and_the_others_keep_running(tmp_path):
    """...and a teach that needs it is refused at once, naming it, with nothing sent."""
    up = Up(tmp_path, "--restart-limit", "1", "--backoff-initial", "0.2").wait_ready()
    demo = np.array([[40, 1.0], [50, 1.0], [50, 1.0], [50, 1.0], [50, 1.0]])
    try:
        with Client(up.bus()) as client:
            _kill_until_given_up(client, "trainer")
            t0 = time.monotonic()
            with pytest.raises(ClientError, match=r"trainer is not live: `coda up` has given up"
                               r" on trainer \(failed after 1 restarts, last exit -9\).*not sent"):
                client.teach(demo, "cube:0.05", timeout=60)
            assert time.monotonic() - t0 < 15  # not the evaluator's work, then a timeout
            classes = client.query(client.keys.memory("classes"))[0]["value"]
            assert classes["n"] == 0, classes  # nothing was sent

            _kill_until_given_up(client, "glove")
            with pytest.raises(ClientError, match=r"glove is not live: `coda up` has given up"):
                client.teach(demo, "cube:0.05", timeout=60)
            children = status(client)["children"]
            assert children["glove"]["restarts"] == 1 and children["glove"]["pid"] is None
            running = {n for n, c in children.items() if c["state"] == "running"}
            assert running == {"router", "memory", "hand", "cloner", "evaluator"}
            assert {s for s, _ in client.alive()} >= {"memory", "hand", "evaluator"}
        assert any("glove exited (code -9); more than 1 restarts" in x for x in up.lines), up.log()
        assert up.stop() == 6, up.log()  # stopped cleanly, but a child had failed
        assert "glove=-9 (failed)" in up.lines[-1], up.log()
        assert "trainer=-9 (failed)" in up.lines[-1], up.log()
    finally:
        up.kill()


def test_a_child_exiting_during_startup_fails_coda_up_at_once_naming_it(tmp_path):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    t0 = time.monotonic()
    up = Up(tmp_path, "--ready-timeout", "60", data_dir=not_a_dir)
    try:
        code = up.proc.wait(40)
        took = time.monotonic() - t0
        up.reader.join(timeout=5)
        assert code == 4, up.log()
        assert took < 40
        failure = [x for x in up.lines if x.startswith("coda up: memory exited during startup")]
        assert len(failure) == 1, up.log()
        assert "(code " in failure[0] and failure[0].strip().endswith(
            [x for x in up.lines if x.startswith("[memory")][-1].split("] ", 1)[1].strip()
        ), up.log()
        assert not up.ready.is_set()
        poll(lambda: not pids_with(up.prefix), 10.0, "the other children to be stopped")
        # the others, stopped while some still import, die quietly (SIGTERM, not SIGINT)
        assert not any("Traceback" in x or "KeyboardInterrupt" in x for x in up.lines), up.log()
    finally:
        up.kill()


def test_a_busy_port_is_one_line_and_a_non_zero_exit_for_up_and_router(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        for argv in (
            ["up", "--listen", endpoint, "--data-dir", str(tmp_path / "d"), "--prefix", "busy"],
            ["router", "--listen", endpoint],
        ):
            done = subprocess.run(
                [sys.executable, "-m", "coda.cli", *argv],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=60,
            )
            out = (done.stdout + done.stderr).strip().splitlines()
            assert done.returncode != 0, out
            assert len(out) == 1, out
            assert (
                out[0] == f"coda {argv[0]}: {endpoint} is already in use "
                "(another coda up or router?)"
            ), out
    assert not (tmp_path / "d").exists()  # nothing was started


def test_no_router_is_one_sentence_naming_the_endpoint_without_rust_paths():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    done = subprocess.run(
        [sys.executable, "-m", "coda.cli", "query", "memory/stats", "--connect", endpoint],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert lines == [
        f"coda query: could not reach a Zenoh router at {endpoint} within 3 s; "
        "is `coda up` or `coda router` running?"
    ], lines


def test_the_supervisor_restarts_a_plain_process_then_gives_up(capsys):
    sup = Supervisor(RestartPolicy(backoff_initial_s=0.05, limit=2), reaper=False)
    child = sup.start("quitter", [sys.executable, "-c", "import sys; sys.exit(3)"])
    try:
        poll(lambda: (sup.step(), child.book.state == "failed")[1], 20.0, "the give-up")
        assert child.book.restarts == 2 and child.book.last_exit == 3
        assert sup.status()["children"]["quitter"]["state"] == "failed"
        assert sup.stop() == {"quitter": 3}
    finally:
        if child.proc.poll() is None:
            child.proc.kill()
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "coda up: quitter exited (code 3); restart 1 in 0.05 s"
    assert err[-1].startswith("coda up: quitter exited (code 3); more than 2 restarts within 60 s")


def test_the_reaper_sigkills_a_child_that_ignores_its_death_signal():
    stubborn = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import signal, time; signal.signal(15, signal.SIG_IGN); "
            "print('ok', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert stubborn.stdout.readline() == "ok\n"
        stubborn.send_signal(signal.SIGTERM)  # what the kernel sends when coda up dies
        import io

        t0 = time.monotonic()
        assert reaper_main(io.StringIO(f"pids {stubborn.pid}\n"), grace_s=0.5) == 0
        assert stubborn.wait(5) == -signal.SIGKILL
        assert time.monotonic() - t0 < 5
    finally:
        if stubborn.poll() is None:
            stubborn.kill()
