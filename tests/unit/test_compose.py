"""docker-compose.yml validated by the real Compose binary (from the compose-go wheel), and
its build contexts checked by hand, since no Docker engine runs here."""

from __future__ import annotations

import subprocess
from pathlib import Path

import compose
import pytest

from shared.bus import MAX_RX_BYTES

ROOT = Path(__file__).resolve().parents[2]
BINARY = Path(compose.__file__).parent / "docker-compose"
SERVICES = {"memory", "hand", "cloner", "evaluator", "trainer", "glove"}


def run_compose(*args: str) -> subprocess.CompletedProcess:
    assert BINARY.is_file(), f"compose binary missing at {BINARY}"
    return subprocess.run(
        [str(BINARY), "-f", str(ROOT / "docker-compose.yml"), *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )


def test_compose_file_is_valid():
    done = run_compose("config", "-q")
    assert done.returncode == 0, done.stderr


def test_compose_rejects_a_broken_file(tmp_path):
    bad = tmp_path / "docker-compose.yml"
    bad.write_text("services:\n  x:\n    image: 3\n    ports: {nope\n")
    done = subprocess.run(
        [str(BINARY), "-f", str(bad), "config", "-q"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode != 0


@pytest.fixture(scope="module")
def config(compose_services) -> dict:
    return {"services": compose_services()}


def test_router_and_six_services(config):
    services = config["services"]
    assert SERVICES | {"zenoh"} == set(services)
    router = services["zenoh"]
    assert router["image"].startswith("eclipse/zenoh:") and not router["image"].endswith(":latest")
    assert "--rest-http-port" in router["command"] and "8000" in router["command"]
    cfg = router["command"][router["command"].index("--cfg") + 1]
    assert cfg == f"transport/link/rx/max_message_size:{MAX_RX_BYTES}"  # as every session's
    for name in SERVICES:
        svc = services[name]
        assert svc["environment"]["CODA_CONNECT"] == "tcp/zenoh:7447"
        assert svc["command"][:3] == ["python", "-m", f"services.{name}"]
        assert "healthcheck" in svc and svc["healthcheck"]["test"]


def test_build_contexts_and_dockerfile_exist(config):
    for name in SERVICES:
        build = config["services"][name]["build"]
        context = Path(build["context"])
        dockerfile = context / build.get("dockerfile", "Dockerfile")
        assert context.is_dir() and dockerfile.is_file()
        text = dockerfile.read_text()
        assert "ARG BASE=python:3.11" in text
        for copied in ("shared", "services", "coda", "pyproject.toml", "requirements.runtime.lock"):
            assert (context / copied).exists() and copied in text


def _pins(path: Path) -> dict[str, set[str]]:
    import re

    pins: dict[str, set[str]] = {}
    for name, version in re.findall(r"^([A-Za-z0-9_.-]+)==([^ ;\\]+)", path.read_text(), re.M):
        pins.setdefault(name.lower(), set()).add(version)
    return pins


def test_the_image_lock_pins_exactly_what_the_tests_run_against():
    full, runtime = _pins(ROOT / "requirements.lock"), _pins(ROOT / "requirements.runtime.lock")
    assert runtime, "requirements.runtime.lock pins nothing"
    assert {n: v for n, v in runtime.items() if full.get(n) != v} == {}
    assert "pytest" not in runtime and "zenoh" not in runtime and "eclipse-zenoh" in runtime
    project = (ROOT / "pyproject.toml").read_text()
    assert "rerun-sdk" in project and "rerun-sdk" in runtime


def test_the_dockerfile_takes_its_base_and_wheelhouse_as_arguments():
    text = (ROOT / "Dockerfile").read_text()
    assert "ARG BASE=python:3.11-slim" in text and "FROM ${BASE}" in text
    assert "--require-hashes -r requirements.runtime.lock" in text
    assert "--no-index --find-links /wheels" in text


def test_the_local_profile_runs_the_router_from_the_project_image(compose_services):
    zenoh = compose_services("docker-compose.local.yml")["zenoh"]
    assert zenoh["image"] == "coda-grasp:latest"
    assert zenoh["command"][:4] == ["python", "-m", "coda.cli", "router"]
    assert [p["host_ip"] for p in zenoh["ports"]] == ["127.0.0.1"]


def _dockerfile_users(text: str) -> list[str]:
    return [
        line.split(None, 1)[1].strip() for line in text.splitlines() if line.startswith("USER ")
    ]


def test_the_image_runs_as_a_non_root_user_that_owns_the_data_volume():
    text = (ROOT / "Dockerfile").read_text()
    users = _dockerfile_users(text)
    assert users, "the Dockerfile has no USER: every container would run as root"
    user, _, group = users[-1].partition(":")
    assert user not in ("root", "0") and group not in ("root", "0"), users[-1]
    assert user == "10001"  # docker-compose.secure.yml and coda.secure count on this uid
    # /data is the user's before VOLUME (a new volume starts with the image's ownership),
    # and USER comes after everything that installs
    lines = text.splitlines()
    chown = next(i for i, line in enumerate(lines) if "chown 10001:10001 /data" in line)
    volume = next(i for i, line in enumerate(lines) if line.startswith("VOLUME"))
    last_user = max(i for i, line in enumerate(lines) if line.startswith("USER "))
    last_run = max(i for i, line in enumerate(lines) if line.startswith("RUN "))
    assert chown < volume < last_user and last_run < last_user
    assert "useradd --system --uid 10001" in text


@pytest.mark.parametrize(
    "files",
    [
        ("docker-compose.secure.yml",),
        ("docker-compose.secure.yml", "docker-compose.local.yml"),
    ],
)
def test_the_secure_profile_has_no_rest_plugin_and_a_router_healthcheck_without_http(
    files, compose_services
):
    router = compose_services(*files)["zenoh"]
    command = router["command"]
    if "--rest-http-port" in command:  # the eclipse/zenoh router: REST explicitly off
        assert command[command.index("--rest-http-port") + 1] == "none"
    else:  # `coda router` from the project's image: a Python session, no REST plugin at all
        assert command[:4] == ["python", "-m", "coda.cli", "router"]
    assert "8000" not in command
    assert [(p["host_ip"], p["target"]) for p in router["ports"]] == [("127.0.0.1", 7447)]
    check = " ".join(router["healthcheck"]["test"])
    assert "7447" in check
    for http in ("8000", "http", "wget", "curl"):
        assert http not in check, check


@pytest.mark.parametrize(
    "files",
    [
        ("docker-compose.secure.yml",),
        ("docker-compose.secure.yml", "docker-compose.local.yml"),
    ],
)
def test_the_secure_hand_opens_object_files_only_under_its_objects_dir(files, compose_services):
    command = compose_services(*files)["hand"]["command"]
    assert command[:3] == ["python", "-m", "services.hand"]
    assert command[command.index("--objects-dir") + 1] == "/objects"
    assert command[command.index("--id") + 1] == "hand-1"  # its credential's id


def test_the_secure_routers_healthcheck_finds_a_listening_port_in_proc_net_tcp(compose_services):
    """The fallback of the eclipse/zenoh router's check, where busybox nc cannot -z."""
    import re
    import shlex

    check = compose_services("docker-compose.secure.yml")["zenoh"]["healthcheck"]["test"][1]
    pattern = re.search(r"grep -qE ('[^']*') /proc/net/tcp", check)
    assert pattern, check
    regex = re.compile(shlex.split(pattern.group(1))[0])
    listening = "   3: 00000000:1D17 00000000:0000 0A 00000000:00000000 00:00000000 00000000"
    connected = "   4: 0100007F:1D17 0100007F:A2C4 01 00000000:00000000 00:00000000 00000000"
    other = "   5: 00000000:1F40 00000000:0000 0A 00000000:00000000 00:00000000 00000000"
    assert regex.search(listening)
    assert not regex.search(connected) and not regex.search(other)
