"""Helpers more than one unit-test module needs."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
from hypothesis import settings

ROOT = Path(__file__).resolve().parents[2]

# `make test` draws the same examples on every run, so that a commit's result repeats;
# CODA_HYPOTHESIS=explore draws new ones, as it did when it found that a map carrying the
# codec's array key came back as a malformed array.
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("CODA_HYPOTHESIS", "repeatable"))


@pytest.fixture(scope="session")
def compose_services():
    """`docker compose config` of docker-compose.yml with the given override files, as the
    services it resolves to; `env`, if given, is the whole environment besides PATH."""
    import compose  # the binary inside it: its Python wrapper drops the exit code

    binary = Path(compose.__file__).parent / "docker-compose"

    def services(*files: str, env: dict[str, str] | None = None) -> dict:
        args = []
        for f in ("docker-compose.yml", *files):
            args += ["-f", str(ROOT / f)]
        done = subprocess.run(
            [str(binary), *args, "config", "--format", "json"],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=60,
            env=None if env is None else {"PATH": "/usr/bin:/bin", **env},
        )
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)["services"]

    return services
