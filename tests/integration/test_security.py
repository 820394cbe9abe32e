"""The secure profile (`coda up --secure`) with a real router and the real services: a normal
teach succeeds, and rogue clients (no credentials, wrong credentials, valid credentials of
the wrong role) can neither put an outcome, forge a hand, nor put antigens; every denial is a
line of the router's log (issue 17)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
import time
import uuid

import pytest
import zenoh

from shared import codec
from shared.bus import BusConfig, BusError, open_session
from conftest import ROOT, System

pytestmark = pytest.mark.timeout(150)


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    sys_ = System(tmp_path_factory.mktemp("secure"), extra=["--secure"]).start()
    sys_.secret = sys_.data_dir / "secure"
    yield sys_
    code = sys_.stop()
    assert code == 0, "coda up exited %s:\n%s" % (code, sys_.log())


def bus(system, user: str | None, path=None) -> BusConfig:
    """A client of the system logging in as `user` (its file of the profile), or with the
    given configuration file, or with no credentials at all."""
    if user is not None:
        path = system.secret / f"{user}.json5"
    return BusConfig(
        connect=[system.endpoint], prefix=system.prefix, zenoh_file=str(path) if path else None
    )


def coda(system, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "CODA_PREFIX": system.prefix,
        "CODA_CONNECT": system.endpoint,
        "CODA_ZENOH_CONFIG": str(system.secret / "client.json5"),
    }
    return subprocess.run(
        [sys.executable, "-m", "coda.cli", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


class Watch:
    """A subscriber, logged in as a role that may read `key`, recording what arrives."""

    def __init__(self, session: zenoh.Session, key: str):
        self.keys: list[str] = []
        self._got = threading.Event()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        self.keys.append(str(sample.key_expr))
        self._got.set()

    def wait(self, timeout: float) -> bool:
        return self._got.wait(timeout)


def wait_log(system, text: str, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in system.log():
            return True
        time.sleep(0.1)
    return False


def test_a_teach_succeeds_under_the_secure_profile(secure):
    done = coda(secure, "teach", "data/demos/cube.json", "--json")
    assert done.returncode == 0, done.stdout + done.stderr + secure.log()
    outcome = json.loads(done.stdout)
    assert outcome["response"] == "primary" and outcome["success"] and outcome["stored"]
    # the normal teach needed nothing that the access control refused
    assert "denied" not in secure.log(), secure.log()


def test_credentials_are_owner_only(secure):
    assert stat.S_IMODE(secure.secret.stat().st_mode) == 0o700
    # coda up made the data dir itself, owner-only, so memory has nothing to warn about
    assert stat.S_IMODE(secure.data_dir.stat().st_mode) == 0o700
    assert "may read or write" not in secure.log()
    files = list(secure.secret.iterdir())
    assert {"users.txt", "router.json5", "client.json5", "hand.json5"} <= {f.name for f in files}
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    assert "password" not in " ".join(secure.argv)


def test_stats_names_the_file_not_where_it_lies(secure):
    done = coda(secure, "query", "memory/stats", "--json")
    assert done.returncode == 0, done.stderr
    stats = json.loads(done.stdout)[0]["value"]
    assert stats["file"] == "memory.sqlite" and "path" not in stats
    assert str(secure.data_dir) not in done.stdout


def test_no_or_wrong_credentials_cannot_connect(secure, tmp_path):
    with pytest.raises(BusError, match="refused this session .*this session used no credentials"):
        open_session(bus(secure, None))
    assert wait_log(secure, "denied: UsrPwd extension - Recv InitSyn. Expected extension")
    wrong = tmp_path / "wrong.json5"
    wrong.write_text(
        json.dumps({"transport": {"auth": {"usrpwd": {"user": "trainer", "password": "guess"}}}})
    )
    with pytest.raises(BusError, match=f"used the credentials in {wrong}"):
        open_session(bus(secure, None, wrong))
    assert wait_log(secure, "denied: UsrPwd extension - Recv OpenSyn. Invalid password")


def test_the_wrong_role_cannot_put_outcomes_or_antigens(secure):
    p = secure.prefix
    with (
        open_session(bus(secure, "memory")) as observer,
        open_session(bus(secure, "glove")) as glove,
        open_session(bus(secure, "trainer")) as trainer,
        open_session(bus(secure, "client")) as client,
    ):
        outcomes = Watch(observer, f"{p}/outcome/*")
        antigens = Watch(observer, f"{p}/antigen/**")
        time.sleep(0.5)
        # the check sees what the right role puts (memory rejects the junk and goes on)
        trainer.put(f"{p}/outcome/probe-{uuid.uuid4().hex[:6]}", b"\x80")
        assert outcomes.wait(5.0), "the trainer's outcome did not arrive"
        outcomes.keys.clear()
        forged = codec.encode({"schema": "outcome", "v": 1, "class_id": "c-000001"})
        glove.put(f"{p}/outcome/forged", forged)
        client.put(f"{p}/outcome/forged", forged)
        trainer.put(f"{p}/antigen/glove/999", b"\x80")
        client.put(f"{p}/antigen/glove/998", b"\x80")
        glove.put(f"{p}/antigen/another-glove/997", b"\x80")  # a glove only as itself
        time.sleep(2.0)
        assert outcomes.keys == [] and antigens.keys == []
    log = secure.log()
    for user, key in [
        ("glove", f"{p}/outcome/forged"),
        ("client", f"{p}/outcome/forged"),
        ("trainer", f"{p}/antigen/glove/999"),
        ("client", f"{p}/antigen/glove/998"),
        ("glove", f"{p}/antigen/another-glove/997"),
    ]:
        assert any(
            "denied" in line and f"Username({user})" in line and f"Put (ingress) on {key}" in line
            for line in log.splitlines()
        ), f"no denial of {user}'s put on {key} in the router's log"


def test_the_wrong_role_cannot_forge_a_hand(secure):
    p = secure.prefix
    fake = f"fake-{uuid.uuid4().hex[:6]}"
    with (
        open_session(bus(secure, "glove")) as glove,
        open_session(bus(secure, "hand")) as hand,
        open_session(bus(secure, "evaluator")) as evaluator,
    ):
        decls = [
            glove.liveliness().declare_token(f"{p}/alive/hand/{fake}"),
            glove.declare_queryable(f"{p}/hand/{fake}/trial", lambda q: q.reply(q.key_expr, b"")),
            glove.declare_queryable(f"{p}/hand/*/scene", lambda q: q.reply(q.key_expr, b"")),
            # a real hand's credentials serve only its own id
            hand.liveliness().declare_token(f"{p}/alive/hand/{fake}-2"),
            hand.declare_queryable(f"{p}/hand/{fake}-2/trial", lambda q: q.reply(q.key_expr, b"")),
        ]
        time.sleep(1.0)
        alive = {
            str(r.ok.key_expr)
            for r in evaluator.liveliness().get(f"{p}/alive/hand/*", timeout=2.0)
            if r.ok is not None
        }
        assert alive == {f"{p}/alive/hand/hand"}
        for hand_id in (fake, f"{fake}-2"):
            replies = list(evaluator.get(f"{p}/hand/{hand_id}/trial", payload=b"", timeout=1.5))
            assert replies == [], f"a forged hand {hand_id} answered trials"
        for d in decls:
            d.undeclare()
    log = secure.log()
    for user, what in [
        ("glove", f"Liveliness Token (ingress) on {p}/alive/hand/{fake}"),
        ("glove", f"Queryable (ingress) on {p}/hand/{fake}/trial"),
        ("hand", f"Liveliness Token (ingress) on {p}/alive/hand/{fake}-2"),
        ("hand", f"Queryable (ingress) on {p}/hand/{fake}-2/trial"),
    ]:
        assert any(
            "denied" in line and f"Username({user})" in line and what in line
            for line in log.splitlines()
        ), f"no denial of {user}: {what} in the router's log:\n" + "\n".join(
            line for line in log.splitlines() if "denied" in line and fake in line
        )
