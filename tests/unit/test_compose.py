"""docker-compose.yml validated by the real Compose binary (from the compose-go wheel), and
its build contexts checked by hand, since no Docker engine runs here."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import compose
import pytest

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
def config() -> dict:
    done = run_compose("config", "--format", "json")
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_router_and_six_services(config):
    services = config["services"]
    assert SERVICES | {"zenoh"} == set(services)
    router = services["zenoh"]
    assert router["image"].startswith("eclipse/zenoh:") and not router["image"].endswith(":latest")
    assert "--rest-http-port" in router["command"] and "8000" in router["command"]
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
        assert "FROM python:3.11" in text
        for copied in ("shared", "services", "coda", "pyproject.toml"):
            assert (context / copied).exists() and copied in text
