"""With no router listening, commands and services fail fast with an error naming the endpoint."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_clear_error_naming_the_endpoint_when_no_router_answers():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    for argv in (["-m", "coda.cli", "query", "memory/stats", "--connect", endpoint],
                 ["-m", "services.cloner", "--connect", endpoint]):
        done = subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True,
                              timeout=60)
        assert done.returncode != 0
        assert endpoint in done.stderr and "router" in done.stderr, done.stderr
