"""`docker compose up`, for real: a Docker engine, the image built from the lock, the seven
containers, a teach through them from the host, memory on its volume (issue 18); and the
secure profile (docker-compose.secure.yml): non-root containers, one credential file each,
no REST plugin.

Where no engine runs, one is started (Debian's docker.io and debootstrap installed with apt
when missing and running as root) and stopped again by its pid at the end. Docker Hub is not
needed: the base is a Debian bookworm made with debootstrap, the packages come from a
wheelhouse made on the host from the same lock, and the router is `coda router` from the
project's image (docker-compose.local.yml). The engine's data root, the base image and the
wheelhouse stay on the machine between runs. With CI=true this test never skips.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import compose
import pytest

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = Path(compose.__file__).parent / "docker-compose"
CACHE = Path(os.environ.get("CODA_DOCKER_CACHE", "/var/cache/coda-docker"))
SOCKET = "unix:///run/coda-docker.sock"
BASE = "coda-base:bookworm"
IMAGE = "coda-grasp:latest"
SERVICES = ("zenoh", "memory", "hand", "cloner", "evaluator", "trainer", "glove")


def _cannot(reason: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(f"compose test cannot run in CI: {reason}")
    pytest.skip(reason)


def _run(*argv: str, timeout: float = 600, env: dict | None = None, check: bool = True):
    done = subprocess.run(
        list(argv), capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env
    )
    if check and done.returncode != 0:
        raise AssertionError(f"{' '.join(argv)} exited {done.returncode}:\n{done.stderr[-4000:]}")
    return done


def _docker_cli() -> str | None:
    return "/usr/bin/docker" if Path("/usr/bin/docker").exists() else shutil.which("docker")


class Engine:
    """A Docker engine to talk to: the machine's own if one answers, else one of ours."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None
        self.had_bridge = Path("/sys/class/net/docker0").exists()
        self.env = dict(os.environ)
        self.cli = _docker_cli()

    def docker(self, *args: str, timeout: float = 600, check: bool = True):
        return _run(self.cli, *args, timeout=timeout, env=self.env, check=check)

    def _answers(self) -> bool:
        return self.docker("info", timeout=20, check=False).returncode == 0

    def start(self) -> Engine:
        if self.cli and self._answers():
            return self
        if os.geteuid() != 0:
            _cannot("no Docker engine runs and this is not root, so none can be started")
        if not shutil.which("dockerd") or not shutil.which("debootstrap"):
            if not shutil.which("apt-get"):
                _cannot("no dockerd and no apt-get to install Debian's docker.io")
            apt = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
            _run("apt-get", "update", "-qq", timeout=300, env=apt, check=False)
            _run("apt-get", "install", "-y", "-qq", "docker.io", "debootstrap", env=apt)
            self.cli = _docker_cli()
        self.env["DOCKER_HOST"] = SOCKET
        if self._answers():  # ours, left by an earlier run that was killed
            return self
        CACHE.mkdir(parents=True, exist_ok=True)
        for driver in ("overlay2", "vfs"):  # vfs works everywhere, and is slow
            log = open(CACHE / f"dockerd-{driver}.log", "w")
            self.proc = subprocess.Popen(
                [
                    "dockerd",
                    f"--storage-driver={driver}",
                    f"--data-root={CACHE / ('docker-' + driver)}",
                    "--exec-root=/run/coda-docker",
                    f"--pidfile=/run/coda-docker-{driver}.pid",
                    f"-H={SOCKET}",
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and self.proc.poll() is None:
                if self._answers():
                    return self
                time.sleep(0.5)
            self.stop()
        _cannot(f"dockerd did not start (see {CACHE}/dockerd-*.log)")
        return self

    def stop(self) -> None:
        """Stop the engine this test started (by its pid), never one it found running."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        if not self.had_bridge and Path("/sys/class/net/docker0").exists():
            _run("ip", "link", "delete", "docker0", check=False)  # the engine's, not the host's


def _base_image(engine: Engine) -> None:
    if engine.docker("image", "inspect", BASE, check=False).returncode == 0:
        return
    tar = CACHE / "bookworm-rootfs.tar"
    if not tar.exists():
        rootfs = CACHE / "rootfs"
        shutil.rmtree(rootfs, ignore_errors=True)
        _run(
            "debootstrap",
            "--variant=minbase",
            "--include=python3,python3-venv,ca-certificates",
            "bookworm",
            str(rootfs),
            timeout=900,
        )
        _run("tar", "-C", str(rootfs), "-cf", str(tar) + ".part", ".")
        os.replace(str(tar) + ".part", tar)
        shutil.rmtree(rootfs, ignore_errors=True)
    with open(tar, "rb") as f:
        done = subprocess.run(
            [engine.cli, "import", "-", BASE], stdin=f, env=engine.env, capture_output=True
        )
    assert done.returncode == 0, done.stderr.decode()[-2000:]


def _wheelhouse() -> None:
    """`make wheelhouse`: pip skips what is already there."""
    _run(
        sys.executable,
        "-m",
        "pip",
        "download",
        "--quiet",
        "--require-hashes",
        "--only-binary=:all:",
        "-r",
        "requirements.runtime.lock",
        "-d",
        "wheelhouse",
        timeout=900,
    )


@pytest.fixture(scope="module")
def engine():
    if not COMPOSE.is_file():
        _cannot(f"the Compose binary is missing at {COMPOSE}")
    eng = Engine().start()
    try:
        t0 = time.monotonic()
        _base_image(eng)
        _wheelhouse()
        eng.docker(
            "build",
            "-q",
            "--build-arg",
            f"BASE={BASE}",
            "--build-arg",
            "WHEELHOUSE=wheelhouse",
            "-t",
            IMAGE,
            ".",
            timeout=1500,
        )
        print(f"image ready in {time.monotonic() - t0:.0f} s")
        yield eng
    finally:
        eng.stop()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


LOCAL = ("docker-compose.yml", "docker-compose.local.yml")
SECURE = ("docker-compose.yml", "docker-compose.secure.yml", "docker-compose.local.yml")


class Project:
    """One compose project (a unique name, a free port) on the local-router profile, or on
    the given compose files; `login` is the CLI's Zenoh configuration, if it needs one."""

    def __init__(
        self,
        engine: Engine,
        files: tuple[str, ...] = LOCAL,
        env: dict | None = None,
        login: Path | None = None,
    ) -> None:
        self.engine = engine
        self.name = f"coda-ci-{uuid.uuid4().hex[:6]}"
        self.port = _free_port()
        self.env = {**engine.env, "CODA_PORT": str(self.port), **(env or {})}
        self.files = [arg for f in files for arg in ("-f", f)]
        self.login = login

    def compose(self, *args: str, timeout: float = 600, check: bool = True):
        return _run(
            str(COMPOSE),
            "-p",
            self.name,
            *self.files,
            *args,
            timeout=timeout,
            env=self.env,
            check=check,
        )

    def states(self) -> dict[str, str]:
        done = self.engine.docker(
            "ps",
            "-a",
            "--filter",
            f"label=com.docker.compose.project={self.name}",
            "--format",
            '{{.Label "com.docker.compose.service"}}\t{{.Status}}',
        )
        return dict(line.split("\t", 1) for line in done.stdout.splitlines() if "\t" in line)

    def wait_healthy(self, timeout: float = 300) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            states = self.states()
            if all("(healthy)" in states.get(s, "") for s in SERVICES):
                return time.monotonic() - t0
            time.sleep(2)
        raise AssertionError(f"not all healthy after {timeout:g} s: {self.states()}\n{self.logs()}")

    def logs(self) -> str:
        return self.compose("logs", "--tail", "30", check=False).stdout[-8000:]

    def coda(
        self, *args: str, timeout: float = 240, login: bool = True
    ) -> subprocess.CompletedProcess:
        env = {
            **os.environ,
            "CODA_CONNECT": f"tcp/127.0.0.1:{self.port}",
            "CODA_PREFIX": "coda",
        }
        env.pop("CODA_ZENOH_CONFIG", None)
        if login and self.login is not None:
            env["CODA_ZENOH_CONFIG"] = str(self.login)
        return _run(sys.executable, "-m", "coda.cli", *args, timeout=timeout, env=env, check=False)

    def classes(self) -> set[str]:
        done = self.coda("query", "memory/classes", "--json", timeout=30)
        if done.returncode != 0:
            return set()
        return {c["id"] for c in json.loads(done.stdout)[0]["value"]["classes"]}

    def container(self, service: str) -> str:
        done = self.engine.docker(
            "ps",
            "-q",
            "--filter",
            f"label=com.docker.compose.project={self.name}",
            "--filter",
            f"label=com.docker.compose.service={service}",
        )
        return done.stdout.split()[0]


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(1)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


# the engine, the base and the image are made in the first test's setup: minutes, not seconds
@pytest.mark.timeout(1800)
def test_the_image_holds_exactly_the_locked_packages(engine):
    from packaging.markers import Marker

    locked = {}
    for line in (ROOT / "requirements.runtime.lock").read_text().splitlines():
        if "==" not in line or line.startswith((" ", "#")):
            continue
        pin, _, marker = line.rstrip(" \\").partition(";")
        name, version = pin.strip().split("==")
        if not marker.strip() or Marker(marker.strip()).evaluate():
            locked[name.lower().replace("_", "-")] = version.strip()
    done = engine.docker("run", "--rm", IMAGE, "cat", "/app/installed.txt")
    installed = {}
    for line in done.stdout.splitlines():
        name, _, version = line.partition("==")
        installed[name.lower().replace("_", "-")] = version
    assert installed == locked


@pytest.mark.timeout(1200)
def test_compose_up_teach_restart_and_keep_memory_on_its_volume(engine):
    project = Project(engine)
    try:
        project.compose("up", "-d", "--no-build", timeout=600)
        took = project.wait_healthy()
        print(f"up to healthy in {took:.0f} s")

        # a shipped demonstration from the host, through the published router port
        class_id = _teach(project)["class_id"]
        assert class_id in project.classes()

        project.compose("restart", "memory", timeout=300)
        project.wait_healthy()
        assert class_id in _wait(project.classes, 60, "memory to answer after its restart")

        # a service container whose process dies is restarted by compose (restart policy)
        cloner = project.container("cloner")
        pid = int(engine.docker("inspect", "-f", "{{.State.Pid}}", cloner).stdout)
        os.kill(pid, signal.SIGKILL)

        def restarted() -> bool:
            out = engine.docker("inspect", "-f", "{{.RestartCount}}", cloner, check=False)
            return out.returncode == 0 and int(out.stdout.strip() or 0) >= 1

        _wait(restarted, 120, "compose to restart the killed cloner")
        project.wait_healthy()

        # down without -v, up again: the memory store is still on its volume
        project.compose("down", timeout=300)
        project.compose("up", "-d", "--no-build", timeout=600)
        project.wait_healthy()
        assert class_id in _wait(project.classes, 60, "memory to answer after down and up")
    finally:
        project.compose("down", "-v", "--remove-orphans", timeout=300, check=False)


def _teach(project: Project) -> dict:
    """A shipped demonstration from the host; a grasp can miss, so a second one is allowed."""
    outcomes = []
    for demo in ("data/demos/cube.json", "data/demos/cylinder.json"):
        done = project.coda("teach", demo, "--json")
        assert done.stdout.strip(), done.stderr + project.logs()
        outcomes.append(json.loads(done.stdout))
        if outcomes[-1]["success"]:
            break
    assert outcomes[-1]["success"] is True and outcomes[-1]["stored"] is True, outcomes
    return outcomes[-1]


@pytest.mark.timeout(1200)
def test_the_secure_profile_one_credential_per_container_no_root_no_rest(engine, tmp_path):
    """docker-compose.secure.yml (with the local router): every container runs as uid 10001
    and holds only its own file under /secure, the router has no REST plugin, a teach as
    `client` from the host is stored, and a client without credentials is refused."""
    from coda import secure

    creds = tmp_path / "compose-secure"
    assert secure.main(["compose", str(creds)]) == 0
    project = Project(
        engine, SECURE, env={"CODA_SECURE_DIR": str(creds)}, login=creds / "client.json5"
    )
    try:
        project.compose("up", "-d", "--no-build", timeout=600)
        took = project.wait_healthy()
        print(f"secure profile up to healthy in {took:.0f} s")

        mounted = secure.compose_mounted("/secure")
        for service in SERVICES:
            cid = project.container(service)
            ids = engine.docker("exec", cid, "id", "-u").stdout.strip()
            ids += ":" + engine.docker("exec", cid, "id", "-g").stdout.strip()
            assert ids == "10001:10001", (service, ids)
            listing = engine.docker("exec", cid, "ls", "-A", "/secure").stdout.split()
            assert sorted(listing) == sorted(p.name for p in mounted[service]), service
        # what a compromised hand could reach: its own password, nothing else
        hand = project.container("hand")
        for other in ("memory.json5", "trainer.json5", "users.txt", "router.json5"):
            done = engine.docker("exec", hand, "cat", f"/secure/{other}", check=False)
            assert done.returncode != 0 and "password" not in done.stdout, other

        # no REST plugin: nothing published, nothing listening on 8000 in the router
        router = project.container("zenoh")
        assert "8000" not in engine.docker("port", router).stdout
        listening = set()
        for table in ("/proc/net/tcp", "/proc/net/tcp6"):
            done = engine.docker("exec", router, "cat", table, check=False)
            for row in done.stdout.splitlines()[1:]:
                local, state = row.split()[1], row.split()[3]
                if state == "0A":  # LISTEN
                    listening.add(int(local.rsplit(":", 1)[1], 16))
        assert 7447 in listening and 8000 not in listening, listening

        outcome = _teach(project)  # memory stores it on its volume, as uid 10001
        assert outcome["class_id"] in project.classes()
        refused = project.coda("query", "memory/stats", "--json", timeout=60, login=False)
        assert refused.returncode != 0, refused.stdout
    finally:
        project.compose("down", "-v", "--remove-orphans", timeout=300, check=False)
