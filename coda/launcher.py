"""`coda up` and `coda router`: the router and the six services as separate local processes.

Children are started before this process opens any Zenoh session (a process that forks after
zenoh.open hangs); each child's log lines are prefixed with its name; Ctrl-C or SIGTERM stops
the services first, the router last, each with SIGINT and a bounded wait.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

from pathlib import Path

from shared.bus import BusConfig, open_session
from shared.runner import setup_logging

SERVICE_ORDER = ("memory", "hand", "cloner", "evaluator", "trainer", "glove")


def endpoint_address(endpoint: str) -> tuple[str, int]:
    """tcp/127.0.0.1:7447 -> ("127.0.0.1", 7447)."""
    try:
        _, addr = endpoint.split("/", 1)
        host, port = addr.rsplit(":", 1)
        return host.strip("[]"), int(port)
    except ValueError:
        raise ValueError(f"endpoint {endpoint!r} must look like tcp/HOST:PORT") from None


def wait_port(endpoint: str, timeout: float) -> None:
    host, port = endpoint_address(endpoint)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"router did not listen on {endpoint} within {timeout:g} s")


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    threads: list[threading.Thread] = field(default_factory=list)


def _pump(stream, name: str, out) -> None:
    width = 10
    for line in iter(stream.readline, ""):
        out.write(f"[{name:<{width}}] {line}")
        out.flush()
    stream.close()


class Launcher:
    def __init__(self, log_stream=None):
        self.children: list[Child] = []
        self.out = log_stream or sys.stdout

    def start(self, name: str, argv: list[str], env: dict | None = None) -> Child:
        child = Child(name, argv)
        child.proc = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
        )
        t = threading.Thread(target=_pump, args=(child.proc.stdout, name, self.out), daemon=True)
        t.start()
        child.threads.append(t)
        self.children.append(child)
        return child

    def dead(self) -> list[Child]:
        return [c for c in self.children if c.proc.poll() is not None]

    def stop(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGINT to services (then the router), wait, SIGKILL stragglers; exit codes by name."""
        codes: dict[str, int] = {}
        services = [c for c in self.children if c.name != "router"]
        routers = [c for c in self.children if c.name == "router"]
        for group in (services, routers):
            for c in group:
                if c.proc.poll() is None:
                    c.proc.send_signal(signal.SIGINT)
            deadline = time.monotonic() + timeout
            for c in group:
                try:
                    c.proc.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                    c.proc.wait()
                codes[c.name] = c.proc.returncode
        for c in self.children:
            for t in c.threads:
                t.join(timeout=1.0)
        return codes


def service_argv(
    service: str, prefix: str, connect: str, instance: str, extra: list[str]
) -> list[str]:
    return [
        sys.executable,
        "-m",
        f"services.{service}",
        "--prefix",
        prefix,
        "--connect",
        connect,
        "--id",
        instance,
        *extra,
    ]


def up(args: argparse.Namespace) -> int:
    """Start router + services, wait for every liveliness token, serve until Ctrl-C."""
    setup_logging("up")
    listen = args.listen or "tcp/127.0.0.1:7447"
    launcher = Launcher()
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    if not args.no_router:
        launcher.start(
            "router",
            [
                sys.executable,
                "-m",
                "coda.cli",
                "router",
                "--listen",
                listen,
                "--prefix",
                args.prefix,
            ],
        )
        try:
            wait_port(listen, 10.0)
        except RuntimeError as exc:
            print(f"coda up: {exc}", file=sys.stderr)
            launcher.stop()
            return 3
    wanted = {
        "memory": 1,
        "hand": args.hands,
        "cloner": 1,
        "evaluator": args.evaluators,
        "trainer": 1,
        "glove": 1,
    }
    for service in SERVICE_ORDER:
        for i in range(wanted[service]):
            extra = ["--data-dir", args.data_dir] if service == "memory" else []
            instance = f"{service}-{i + 1}" if wanted[service] > 1 else service
            launcher.start(
                instance if wanted[service] > 1 else service,
                service_argv(service, args.prefix, listen, instance, extra),
            )
    bus = BusConfig(connect=[listen], prefix=args.prefix)
    session = None
    code = 0
    try:
        from coda.client import Client, ClientError

        client = Client(bus)
        session = client
        try:
            found = client.wait_alive(wanted, args.ready_timeout)
        except ClientError as exc:
            print(f"coda up: {exc}", file=sys.stderr)
            code = 4
        else:
            names = ", ".join(f"{s}/{i}" for s, i in found)
            print(
                f"coda up: ready, {len(found)} services live under {args.prefix}/alive/** "
                f"({names}); router {listen}; Ctrl-C stops",
                flush=True,
            )
            while not stop.wait(0.5):
                if launcher.dead():
                    gone = ", ".join(
                        f"{c.name} (exit {c.proc.returncode})" for c in launcher.dead()
                    )
                    print(f"coda up: stopped because a process exited: {gone}", file=sys.stderr)
                    code = 5
                    break
    finally:
        if session is not None:
            session.close()
        codes = launcher.stop()
    bad = {n: c for n, c in codes.items() if c != 0}
    print("coda up: stopped " + ", ".join(f"{n}={c}" for n, c in codes.items()), flush=True)
    return code or (6 if bad else 0)


def router(args: argparse.Namespace) -> int:
    """A Zenoh session in router mode: the local router (there is no zenohd on PyPI)."""
    setup_logging("router")
    listen = args.listen or "tcp/127.0.0.1:7447"
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    bus = BusConfig(
        mode="router", connect=list(args.connect or []), listen=[listen], prefix=args.prefix
    )
    session = open_session(bus)
    import logging

    logging.getLogger("coda").info("router listening on %s", listen)
    stop.wait()
    session.close()
    sys.stdout.flush()
    os._exit(0)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class UpProcess:
    """`coda up` started in the background on a free loopback port (the demo, the benchmarks):
    its output copied to `log_path` and to `echo` for lines it selects, ready when it says so."""

    def __init__(
        self,
        prefix: str,
        data_dir: Path | str,
        hands: int = 1,
        log_path: Path | str | None = None,
        echo=None,
    ):
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.prefix = prefix
        self.lines: list[str] = []
        self.ready = threading.Event()
        self.log_path = Path(log_path) if log_path else None
        self.echo = echo
        root = Path(__file__).resolve().parents[1]
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "coda.cli",
                "up",
                "--prefix",
                prefix,
                "--listen",
                self.endpoint,
                "--data-dir",
                str(data_dir),
                "--hands",
                str(hands),
            ],
            cwd=root,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        log = open(self.log_path, "w") if self.log_path else None
        try:
            for line in iter(self.proc.stdout.readline, ""):
                self.lines.append(line)
                if log:
                    log.write(line)
                    log.flush()
                if line.startswith("coda up: ready"):
                    self.ready.set()
                if self.echo:
                    self.echo(line)
        finally:
            if log:
                log.close()

    def wait_ready(self, timeout: float = 90.0) -> None:
        if not self.ready.wait(timeout):
            self.stop()
            raise RuntimeError("coda up did not become ready:\n" + "".join(self.lines[-50:]))

    def bus(self) -> BusConfig:
        return BusConfig(connect=[self.endpoint], prefix=self.prefix)

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        return self.proc.returncode
