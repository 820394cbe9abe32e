"""A real router and the six real services, started with `coda up` on a free loopback port and
a unique prefix; readiness by liveliness tokens; teardown by SIGINT with exit codes checked."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def put_batch(session, bus, antigen_id: str, antigen, antibodies, **extra) -> None:
    """One cloner's batch put as the cloner puts it (cube:0.05, seed 1 unless given)."""
    import zenoh

    from shared import codec, schemas

    fields = {"class_id": "c-x", "object": "cube:0.05", "seed": 1, **extra}
    session.put(
        bus.keys.antibodies(antigen_id),
        codec.encode(
            schemas.make(
                "antibodies",
                antigen_id=antigen_id,
                antigen=antigen,
                antibodies=antibodies,
                t_antigen=time.time(),
                **fields,
            )
        ),
        congestion_control=zenoh.CongestionControl.BLOCK,
    )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# 3 episodes, always run (skip_if_held 0), so the tests see the episodes whatever held
TRAINER_TOML = "[grasp.grip]\nepisodes = 3\nskip_if_held = 0\n"


class System:
    """`coda up` in its own process group, its output collected for failure reports."""

    def __init__(
        self,
        tmp: Path,
        hands: int = 1,
        evaluators: int = 1,
        extra: list[str] = (),
        data_dir: Path | None = None,
        transport: str = "tcp",
    ):
        self.port = free_port()
        self.endpoint = f"{transport}/127.0.0.1:{self.port}"
        self.prefix = f"test-{uuid.uuid4().hex[:8]}"
        self.data_dir = data_dir or tmp / "data"
        # a smaller primary response, as the Procs tests' FAST: 3 grip episodes, not 12
        self.trainer_config = tmp / "trainer.toml"
        self.trainer_config.write_text(TRAINER_TOML)
        self.lines: list[str] = []
        self.ready = threading.Event()
        self.argv = [
            sys.executable,
            "-m",
            "coda.cli",
            "up",
            "--prefix",
            self.prefix,
            "--listen",
            self.endpoint,
            "--data-dir",
            str(self.data_dir),
            "--hands",
            str(hands),
            "--evaluators",
            str(evaluators),
            "--service-config",
            f"trainer={self.trainer_config}",
            *extra,
        ]
        self.proc: subprocess.Popen | None = None

    def launch(self) -> System:
        """Start `coda up` without waiting for it to be ready."""
        self.proc = subprocess.Popen(
            self.argv,
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()
        return self

    def start(self, timeout: float = 60.0) -> System:
        self.launch()
        if not self.ready.wait(timeout):
            self.stop()
            raise AssertionError("coda up not ready:\n" + self.log())
        return self

    def _read(self) -> None:
        for line in iter(self.proc.stdout.readline, ""):
            self.lines.append(line)
            if line.startswith("coda up: ready"):
                self.ready.set()

    def log(self) -> str:
        return "".join(self.lines[-400:])

    def stop(self, timeout: float = 20.0) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill()
                raise AssertionError(
                    "coda up did not stop within %.0f s:\n%s" % (timeout, self.log())
                ) from None
        self.reader.join(timeout=5)
        return self.proc.returncode

    def kill(self) -> None:
        """Backstop for a failed test: `coda up`'s process group."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except OSError:
            pass
        self.proc.wait()

    def coda(self, *args: str, timeout: float = 180.0) -> subprocess.CompletedProcess:
        """Run a `coda` command against this system."""
        env = {**os.environ, "CODA_PREFIX": self.prefix, "CODA_CONNECT": self.endpoint}
        return subprocess.run(
            [sys.executable, "-m", "coda.cli", *args],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    def teach(self, demo: str, *extra: str) -> dict:
        done = self.coda("teach", demo, "--json", *extra)
        assert done.returncode in (0, 1), done.stderr + "\n" + self.log()
        try:
            return json.loads(done.stdout)
        except ValueError:
            raise AssertionError(
                f"teach printed no JSON:\n{done.stdout}\n{done.stderr}\n{self.log()}"
            ) from None

    def bus(self):
        """A BusConfig for an independent client of this system (the test process)."""
        from shared.bus import BusConfig

        return BusConfig(connect=[self.endpoint], prefix=self.prefix)


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    sys_ = System(tmp_path_factory.mktemp("coda")).start()
    yield sys_
    code = sys_.stop()
    assert code == 0, "coda up exited %s:\n%s" % (code, sys_.log())


@pytest.fixture
def wait_for():
    def wait(predicate, timeout: float = 10.0, what: str = "condition"):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(0.1)
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")

    return wait


class Procs:
    """A router and individual services started one by one (for killing and restarting)."""

    def __init__(self, tmp: Path):
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.prefix = f"test-{uuid.uuid4().hex[:8]}"
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = self.tmp / f"{name}.log"
        self.logs[name] = log
        proc = subprocess.Popen(
            argv, cwd=ROOT, stdout=open(log, "a"), stderr=subprocess.STDOUT, start_new_session=True
        )
        self.procs[name] = proc
        return proc

    def router(self) -> subprocess.Popen:
        proc = self.start(
            "router", [sys.executable, "-m", "coda.cli", "router", "--listen", self.endpoint]
        )
        from coda.launcher import wait_port

        wait_port(self.endpoint, 15)
        return proc

    def service(self, service: str, instance: str, *extra: str) -> subprocess.Popen:
        return self.start(
            instance,
            [
                sys.executable,
                "-m",
                f"services.{service}",
                "--prefix",
                self.prefix,
                "--connect",
                self.endpoint,
                "--id",
                instance,
                *extra,
            ],
        )

    def stop(self, name: str, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                raise AssertionError(
                    f"{name} did not stop within {timeout} s:\n{self.log(name)}"
                ) from None
        return proc.returncode

    def log(self, name: str) -> str:
        return self.logs[name].read_text()[-6000:] if name in self.logs else ""

    def close(self) -> None:
        for name in list(self.procs):
            if self.procs[name].poll() is None:
                os.killpg(self.procs[name].pid, signal.SIGKILL)
                self.procs[name].wait()

    def bus(self):
        from shared.bus import BusConfig

        return BusConfig(connect=[self.endpoint], prefix=self.prefix)


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    p.router()
    yield p
    p.close()
