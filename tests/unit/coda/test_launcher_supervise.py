"""The restart policy of `coda up` as plain values: backoff, its reset, the start limit and the
status entry, with times passed in (no processes, no clock)."""

from __future__ import annotations

import io
import subprocess
import sys

import pytest

from coda.launcher import ChildBook, RestartPolicy, death_pact, listen_problem, reaper_main


def test_backoff_doubles_from_half_a_second_to_a_cap_of_ten():
    policy = RestartPolicy()
    assert [policy.delay(n) for n in range(7)] == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0]


def test_policy_rejects_settings_that_make_no_sense():
    for bad in (
        dict(backoff_initial_s=0),
        dict(backoff_initial_s=20, backoff_max_s=10),
        dict(backoff_factor=0.5),
        dict(limit=-1),
        dict(window_s=0),
    ):
        with pytest.raises(ValueError):
            RestartPolicy(**bad)


def test_an_exit_schedules_a_restart_after_the_backoff_and_counts_it():
    book = ChildBook("hand-2")
    book.on_start(101, now=0.0, wall=1000.0)
    assert book.view() == {
        "pid": 101,
        "state": "running",
        "restarts": 0,
        "last_exit": None,
        "started": 1000.0,
    }
    assert book.on_exit(-9, now=5.0) == 0.5
    assert (book.state, book.pid, book.restarts, book.last_exit) == ("restarting", None, 1, -9)
    assert not book.due(5.4)
    assert book.due(5.5)
    book.on_start(102, now=5.5, wall=1005.5)
    assert book.view()["pid"] == 102 and book.view()["state"] == "running"
    assert not book.due(100.0)


def test_quick_exits_back_off_further_and_a_stable_run_resets_the_backoff():
    book = ChildBook("cloner")
    now, delays = 0.0, []
    for pid in range(3):
        book.on_start(pid, now, now)
        now += 1.0
        delays.append(book.on_exit(1, now))
        now += delays[-1]
    assert delays == [0.5, 1.0, 2.0]
    book.on_start(9, now, now)
    now += 31.0  # ran past stable_after_s
    assert book.on_exit(1, now) == 0.5
    assert book.restarts == 4


def test_more_than_five_restarts_within_a_minute_gives_up_on_the_child():
    book = ChildBook("memory")
    now = 0.0
    for i in range(5):
        book.on_start(i, now, now)
        now += 0.1
        assert book.on_exit(1, now) is not None
        now += 0.1
    book.on_start(5, now, now)
    assert book.on_exit(1, now + 0.1) is None
    assert (book.state, book.restarts, book.last_exit, book.pid) == ("failed", 5, 1, None)
    assert not book.due(1e9)
    book.on_stop(None)
    assert book.state == "failed"  # a stop does not hide that it had failed


def test_restarts_older_than_the_window_no_longer_count_toward_the_limit():
    book = ChildBook("glove", RestartPolicy(limit=2, window_s=60.0))
    now = 0.0
    for _ in range(2):
        book.on_start(1, now, now)
        now += 1
        assert book.on_exit(1, now) is not None
    book.on_start(1, now, now)
    assert book.on_exit(1, now + 70.0) is not None  # the first two left the window
    assert book.state == "restarting" and book.restarts == 3


def test_a_limit_of_zero_never_restarts():
    book = ChildBook("trainer", RestartPolicy(limit=0))
    book.on_start(1, 0.0, 0.0)
    assert book.on_exit(0, 1.0) is None and book.state == "failed"


def test_a_clean_stop_records_the_exit_code_and_stopped():
    book = ChildBook("router")
    book.on_start(7, 0.0, 0.0)
    book.on_stop(0)
    assert book.view()["state"] == "stopped" and book.view()["last_exit"] == 0
    assert book.view()["pid"] is None


def test_the_reaper_leaves_everything_alone_after_a_clean_stop():
    assert reaper_main(io.StringIO("pids 999999999\ndone\n"), grace_s=0.0) == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux")
def test_the_death_pact_is_a_preexec_function_on_linux():
    assert callable(death_pact())


def test_a_port_being_listened_on_is_named_busy_in_one_line():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        assert listen_problem(endpoint) == (
            f"{endpoint} is already in use (another coda up or router?)"
        )
    assert listen_problem(endpoint) is None


def test_the_stop_flag_takes_repeated_signals_as_one_stop_without_a_lock():
    from coda.launcher import StopFlag

    stop = StopFlag()
    assert not stop.wait(0.0) and not stop.is_set()
    for _ in range(3):  # the death signal arrives once per exiting thread of `coda up`
        stop.set(15, None)
    assert stop.is_set() and stop.wait(10.0)  # set: no sleep


def test_service_config_files_name_what_is_wrong(tmp_path):
    from coda.launcher import service_config_files

    toml = tmp_path / "trainer.toml"
    toml.write_text("[grasp.grip]\nepisodes = 3\n")
    assert service_config_files([f"trainer={toml}"]) == {"trainer": str(toml.resolve())}
    with pytest.raises(ValueError, match="expected SERVICE=FILE"):
        service_config_files(["trainer"])
    with pytest.raises(ValueError, match="unknown service 'trainr'; known: memory, hand"):
        service_config_files([f"trainr={toml}"])
    with pytest.raises(ValueError, match="no such file"):
        service_config_files([f"trainer={tmp_path / 'missing.toml'}"])
    with pytest.raises(ValueError, match="is a directory, not a file"):
        service_config_files([f"trainer={tmp_path}"])
    with pytest.raises(ValueError, match="trainer already has .*; give a service one file"):
        service_config_files([f"trainer={toml}", f"trainer={toml}"])


def test_coda_up_refuses_a_bad_service_config_before_starting_anything(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "coda.cli", "up", "--listen", "tcp/127.0.0.1:1",
         "--service-config", "trainer=" + str(tmp_path / "none.toml")],
        capture_output=True, text=True, timeout=60,
    )
    assert done.returncode == 2, done.stderr
    assert "--service-config" in done.stderr and "no such file" in done.stderr


class _NoExits:
    def exited(self):
        return []


class _Tokens:
    def __init__(self, live):
        self.live = live

    def alive(self, timeout=1.0):
        return self.live


class _Flag:
    def is_set(self):
        return False

    def wait(self, s):
        return False


@pytest.mark.parametrize("secure", [False, True])
def test_not_ready_names_who_is_missing_and_under_secure_where_a_denial_shows(secure, capsys):
    from coda.launcher import _wait_ready

    tokens = _Tokens([("cloner", "cloner-1"), ("hand", "hand-1")])
    code = _wait_ready(_NoExits(), tokens, {"cloner": 1, "hand": 2}, 0.0, _Flag(), secure=secure)
    err = capsys.readouterr().err
    assert code == 4 and "services not live after 0 s: hand (1/2)" in err
    assert "cloner" not in err.split("services not live")[1]
    assert ("coda router: denied" in err) is secure
