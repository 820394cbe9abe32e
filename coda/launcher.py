"""`coda up` and `coda router`: the router and the six services as supervised local processes.

`coda up` is a small supervisor, as supervisord or systemd would be (docs/architecture.md,
"Supervision"):
- children die with it however it dies (the death pact: PR_SET_PDEATHSIG, plus the reaper);
- a child that exits after the system is ready is restarted with exponential backoff, and
  given up on past a start limit while the others keep running (RestartPolicy, ChildBook);
- a child that exits during startup fails `coda up` at once, naming it and its last log line;
- its status (pids, states, restarts, exit codes) answers a get on `<p>/supervisor/status`.
Only Ctrl-C or SIGTERM stops everything: the services first, the router last, each with SIGTERM
and a bounded wait (a child still importing when `coda up` gives up on its start dies of it
quietly, where SIGINT printed a KeyboardInterrupt traceback from the import). Children are
started and restarted from the main thread only (the death signal fires when the thread that
forked dies); the status queryable runs on a zenoh thread and only reads the books under a
lock.
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import errno
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from shared.net import endpoint_address, listening

if TYPE_CHECKING:  # the reaper imports this module and must stay light: no zenoh at import
    from shared.bus import BusConfig

SERVICE_ORDER = ("memory", "hand", "hand-bridge", "cloner", "evaluator", "trainer", "glove")
MODULES = {"hand-bridge": "hand.bridge"}  # a service's module under services/, if not its name
STATES = ("starting", "running", "restarting", "failed", "stopped")


def wait_port(endpoint: str, timeout: float) -> None:
    host, port = endpoint_address(endpoint)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if listening(host, port, local=True):
            return
        time.sleep(0.05)
    raise RuntimeError(f"router did not listen on {endpoint} within {timeout:g} s")


def listen_problem(endpoint: str) -> str | None:
    """Why the router could not listen on `endpoint` (bound and released at once), or None.

    SO_REUSEADDR as the router's listener has it, so that a port left in TIME_WAIT by the
    last `coda up` is free and only a live listener counts as busy."""
    if not endpoint.startswith("tcp/"):
        return None
    host, port = endpoint_address(endpoint)
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        return f"cannot listen on {endpoint}: {exc.strerror or exc}"
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return f"{endpoint} is already in use (another coda up or router?)"
            return f"cannot listen on {endpoint}: {exc.strerror or exc}"
    return None


# --- restart policy and bookkeeping: plain values, no processes (tests/unit/coda) ---


@dataclass(frozen=True)
class RestartPolicy:
    """When an exited child is started again (supervisord's backoff, systemd's start limit).

    The n-th quick restart in a row waits backoff_initial_s * backoff_factor**n, at most
    backoff_max_s; a child that ran stable_after_s or longer before it exited starts the
    count again. More than `limit` restarts within window_s gives up on that child."""

    backoff_initial_s: float = 0.5
    backoff_factor: float = 2.0
    backoff_max_s: float = 10.0
    stable_after_s: float = 30.0
    limit: int = 5
    window_s: float = 60.0

    def __post_init__(self) -> None:
        if not 0 < self.backoff_initial_s <= self.backoff_max_s:
            raise ValueError("restart backoff must satisfy 0 < initial <= max")
        if self.backoff_factor < 1:
            raise ValueError("restart backoff factor must be >= 1")
        if self.limit < 0 or self.window_s <= 0 or self.stable_after_s <= 0:
            raise ValueError("restart limit must be >= 0 and its window and stable time > 0")

    def delay(self, streak: int) -> float:
        """Seconds before the restart that follows `streak` quick restarts in a row."""
        return min(self.backoff_max_s, self.backoff_initial_s * self.backoff_factor**streak)


@dataclass
class ChildBook:
    """One child's supervision record: state, pid, restarts, last exit code, start time.

    Times are passed in (monotonic `now`, wall-clock `wall`) so that the policy is a pure
    function of the events."""

    name: str
    policy: RestartPolicy = field(default_factory=RestartPolicy)
    state: str = "starting"
    pid: int | None = None
    restarts: int = 0
    last_exit: int | None = None
    started: float | None = None
    restart_at: float | None = None
    _started_mono: float = 0.0
    _streak: int = 0
    _recent: list[float] = field(default_factory=list)

    def on_start(self, pid: int, now: float, wall: float) -> None:
        self.state, self.pid, self.started = "running", pid, wall
        self._started_mono, self.restart_at = now, None

    def on_exit(self, code: int, now: float) -> float | None:
        """Record an exit; the delay before its restart, or None when the start limit is hit
        (the child is then `failed` and stays down)."""
        self.last_exit, self.pid = code, None
        if now - self._started_mono >= self.policy.stable_after_s:
            self._streak = 0
        self._recent = [t for t in self._recent if now - t < self.policy.window_s]
        if len(self._recent) >= self.policy.limit:
            self.state, self.restart_at = "failed", None
            return None
        delay = self.policy.delay(self._streak)
        self._streak += 1
        self._recent.append(now)
        self.restarts += 1
        self.state, self.restart_at = "restarting", now + delay
        return delay

    def due(self, now: float) -> bool:
        return self.state == "restarting" and self.restart_at is not None and now >= self.restart_at

    def on_stop(self, code: int | None) -> None:
        if code is not None:
            self.last_exit = code
        if self.state != "failed":
            self.state = "stopped"
        self.pid, self.restart_at = None, None

    def view(self) -> dict:
        """The status entry of this child (`coda query supervisor/status`)."""
        return {
            "pid": self.pid,
            "state": self.state,
            "restarts": self.restarts,
            "last_exit": self.last_exit,
            "started": self.started,
        }


# --- children die with `coda up` ---

PR_SET_PDEATHSIG = 1
DEATH_SIGNAL = signal.SIGTERM
REAP_AFTER_S = 7.0


def death_pact(sig: int = DEATH_SIGNAL) -> Callable[[], None] | None:
    """A Popen preexec_fn (run in the child between fork and exec) that has the kernel send
    `sig` to the child when `coda up` dies, however it dies (kill -9, OOM killer, a crash).

    Why SIGTERM and not SIGKILL: every service and the router stop cleanly on SIGTERM in
    about 2-4 s (liveliness token withdrawn, queues drained, memory's transaction finished);
    SIGKILL would cut a memory write or a hand mid-trial for no gain. (The kernel sends it
    again as each of `coda up`'s threads exits, since the parent is a thread: a child sees
    it a few times within milliseconds, which a handler must take as one request.) SIGTERM
    alone is not certain (a wedged child may never run its handler, and no parent is left
    to escalate), so the reaper (reaper_main) SIGKILLs whatever is still there
    REAP_AFTER_S = 7 s later: every child is gone within 10 s with no cooperation from it.
    Libc and prctl are resolved here, in the parent, so that the child only makes the call
    (no dlopen after fork).
    The pid recorded now guards the race where `coda up` died before prctl ran: the child
    was then already reparented, and exits instead of running unsupervised. Linux only;
    elsewhere None (children then rely on the reaper alone)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    parent = os.getpid()

    def pact() -> None:
        if prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0 or os.getppid() != parent:
            os._exit(1)

    return pact


def _cmdline(pid: int) -> bytes | None:
    """The process's command line, None once it is gone (a zombie has an empty one)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read() or None
    except OSError:
        return None


def reaper_main(stdin=None, grace_s: float = REAP_AFTER_S) -> int:
    """The reaper: a tiny process in a session of its own that outlives `coda up` by design.

    `coda up` writes `pids P1 P2 ...` on its stdin whenever its children change and `done`
    after a clean stop. End of input without `done` means `coda up` died: the children have
    had their death signal (SIGTERM) from the kernel; whatever of them is still there after
    grace_s is SIGKILLed by process group. A pid is killed only while its command line is
    the one recorded, so a reused pid is never hit."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watched: dict[int, bytes | None] = {}
    for line in stdin or sys.stdin:
        words = line.split()
        if words[:1] == ["done"]:
            return 0
        if words[:1] == ["pids"]:
            pids = [int(w) for w in words[1:]]
            watched = {p: watched.get(p) or _cmdline(p) for p in pids}
    watched = {p: c for p, c in watched.items() if c}
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline and any(_cmdline(p) == c for p, c in watched.items()):
        time.sleep(0.1)
    killed = []
    for pid, cmd in watched.items():
        if _cmdline(pid) == cmd:
            try:
                os.killpg(pid, signal.SIGKILL)
                killed.append(pid)
            except OSError:
                pass
    if killed:
        try:  # after the kills: stderr may have died with `coda up` (a closed terminal)
            print(
                f"coda up (reaper): SIGKILL to {killed}, alive {grace_s:g} s after coda up died",
                file=sys.stderr,
                flush=True,
            )
        except OSError:
            pass
    return 0


class Reaper:
    """The parent's end of the reaper: tells it the live pids, and `done` on a clean stop."""

    def __init__(self) -> None:
        root = Path(__file__).resolve().parents[1]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "coda.launcher", "--reap"],
            cwd=root,
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
        )

    def tell(self, line: str) -> None:
        try:
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()
        except (OSError, ValueError):  # the reaper is gone: the death signal still holds
            pass

    def close(self) -> None:
        self.tell("done")
        try:
            self.proc.stdin.close()
            self.proc.wait(2.0)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()


# --- the supervisor ---


@dataclass
class Child:
    name: str
    argv: list[str]
    book: ChildBook
    env: dict = field(default_factory=dict)
    proc: subprocess.Popen | None = None
    pump: threading.Thread | None = None
    lines: collections.deque = field(default_factory=lambda: collections.deque(maxlen=20))

    def last_line(self) -> str:
        if self.pump is not None:
            self.pump.join(timeout=1.0)  # the rest of what it wrote before it exited
        for line in reversed(self.lines):
            if line.strip():
                return line.strip()
        return "(no output)"


def _pump(child: Child, stream, out) -> None:
    for line in iter(stream.readline, ""):
        child.lines.append(line)
        out.write(f"[{child.name:<10}] {line}")
        out.flush()
    stream.close()


class Supervisor:
    """The children of `coda up`, each with its book; every method but status() is called
    from the main thread only."""

    def __init__(
        self, policy: RestartPolicy | None = None, log_stream=None, err_stream=None, reaper=True
    ):
        self.policy = policy or RestartPolicy()
        self.children: dict[str, Child] = {}
        self.out = log_stream or sys.stdout
        self.err = err_stream or sys.stderr
        self.lock = threading.Lock()
        self.reaper = Reaper() if reaper else None
        self._pact = death_pact()

    def start(self, name: str, argv: list[str], env: dict | None = None) -> Child:
        child = Child(name, argv, ChildBook(name, self.policy), dict(env or {}))
        self.children[name] = child
        self._spawn(child)
        return child

    def _spawn(self, child: Child) -> None:
        assert threading.current_thread() is threading.main_thread(), "spawn from main thread"
        proc = subprocess.Popen(
            child.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,  # Ctrl-C reaches only `coda up`, which stops in order
            preexec_fn=self._pact,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **child.env},
        )
        with self.lock:
            child.proc = proc
            child.book.on_start(proc.pid, time.monotonic(), time.time())
        child.pump = threading.Thread(
            target=_pump, args=(child, proc.stdout, self.out), daemon=True
        )
        child.pump.start()
        self._tell_reaper()

    def _tell_reaper(self) -> None:
        if self.reaper:
            live = [c.proc.pid for c in self.children.values() if c.book.state == "running"]
            self.reaper.tell("pids " + " ".join(map(str, live)))

    def exited(self) -> list[Child]:
        """Children that were running and have exited since the last look."""
        return [
            c
            for c in self.children.values()
            if c.book.state == "running" and c.proc is not None and c.proc.poll() is not None
        ]

    def step(self, now: float | None = None) -> None:
        """Restart what exited (with backoff) and what is due; one line for each event."""
        now = time.monotonic() if now is None else now
        for child in self.exited():
            code = child.proc.returncode
            with self.lock:
                delay = child.book.on_exit(code, now)
            if delay is None:
                p = self.policy
                print(
                    f"coda up: {child.name} exited (code {code}); more than {p.limit} restarts "
                    f"within {p.window_s:g} s, giving up on it (the others keep running)",
                    file=self.err,
                    flush=True,
                )
            else:
                print(
                    f"coda up: {child.name} exited (code {code}); "
                    f"restart {child.book.restarts} in {delay:g} s",
                    file=self.err,
                    flush=True,
                )
            self._tell_reaper()
        for child in self.children.values():
            if child.book.due(now):
                self._spawn(child)
                print(
                    f"coda up: {child.name} restarted (pid {child.proc.pid})",
                    file=self.err,
                    flush=True,
                )

    def failed(self) -> list[Child]:
        return [c for c in self.children.values() if c.book.state == "failed"]

    def status(self, **extra) -> dict:
        """The reply to `<p>/supervisor/status`: every child's book, plus `extra` fields."""
        with self.lock:
            children = {name: c.book.view() for name, c in self.children.items()}
        return {**extra, "children": children, "t": time.time()}

    def stop(self, timeout: float = 10.0) -> dict[str, int | None]:
        """SIGTERM to services (then the router), wait, SIGKILL stragglers; exit codes by name
        (a child that was not running keeps its last one)."""
        codes: dict[str, int | None] = {}
        services = [c for c in self.children.values() if c.name != "router"]
        routers = [c for c in self.children.values() if c.name == "router"]
        for group in (services, routers):
            running = [c for c in group if c.proc is not None and c.book.state == "running"]
            for c in running:
                if c.proc.poll() is None:
                    c.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout
            for c in running:
                try:
                    c.proc.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    try:
                        os.killpg(c.proc.pid, signal.SIGKILL)
                    except OSError:
                        pass
                    c.proc.wait()
            for c in group:
                code = c.proc.returncode if c in running else None
                with self.lock:
                    c.book.on_stop(code)
                codes[c.name] = c.book.last_exit
        for c in self.children.values():
            if c.pump is not None:
                c.pump.join(timeout=1.0)
        if self.reaper:
            self.reaper.close()
        return codes


class StopFlag:
    """Set by a signal handler, polled by the main thread: a plain attribute, no lock.

    threading.Event is not safe here: its set() takes the lock that wait() holds for a
    moment on each poll, and a signal handled in that moment deadlocks the main thread on
    itself (seen: the router stuck until the reaper's SIGKILL after `coda up` died)."""

    def __init__(self) -> None:
        self.flag = False

    def set(self, *_: object) -> None:
        self.flag = True

    def is_set(self) -> bool:
        return self.flag

    def wait(self, timeout: float) -> bool:
        if not self.flag:
            time.sleep(timeout)
        return self.flag


def service_argv(
    service: str, prefix: str, connect: str, instance: str, extra: list[str]
) -> list[str]:
    return [
        sys.executable,
        "-m",
        f"services.{MODULES.get(service, service)}",
        "--prefix",
        prefix,
        "--connect",
        connect,
        "--id",
        instance,
        *extra,
    ]


def service_config_files(pairs: list[str]) -> dict[str, str]:
    """`coda up --service-config SERVICE=FILE`: the settings file (a service's own
    `--config`, JSON or TOML) each named service's instances get. ValueError names a bad
    pair, an unknown service or a missing file."""
    out: dict[str, str] = {}
    for pair in pairs:
        service, sep, path = pair.partition("=")
        if not sep or not service or not path:
            raise ValueError(f"--service-config {pair!r}: expected SERVICE=FILE")
        if service not in SERVICE_ORDER:
            raise ValueError(f"--service-config {pair!r}: unknown service {service!r}; "
                             f"known: {', '.join(SERVICE_ORDER)}")
        if Path(path).is_dir():
            raise ValueError(f"--service-config {pair!r}: {path} is a directory, not a file")
        if not Path(path).is_file():
            raise ValueError(f"--service-config {pair!r}: no such file {path}")
        if service in out:  # a service takes one --config: the second would silently win
            raise ValueError(f"--service-config {pair!r}: {service} already has "
                             f"{out[service]}; give a service one file")
        out[service] = str(Path(path).resolve())
    return out


@dataclass
class Settings:
    """The Zenoh settings each child of `coda up` gets: the user's --zenoh-config and --cfg,
    and under --secure its own credentials (a file per child, never on a command line)."""

    zenoh_file: str | None = None
    cfg: list[tuple[str, str]] = field(default_factory=list)
    secure: object | None = None  # coda.secure.Profile

    def argv(self, user: str) -> list[str]:
        """The passthrough flags of child `user` (`router` for the router)."""
        path = self.zenoh_file
        if self.secure is not None:
            path = str(
                self.secure.router_config if user == "router" else self.secure.client_config(user)
            )
        out = ["--zenoh-config", path] if path else []
        for key, value in self.cfg:
            out += ["--cfg", f"{key}:{value}"]
        return out


def secure_profile(args: argparse.Namespace, wanted: dict[str, list[str]]):
    """`coda up --secure`: credentials for every child, the CLI (`client`) and this
    supervisor, the router's password dictionary and access control, all owner-only in
    DATA_DIR/secure. Passwords of an earlier run are kept, so the CLI's file stays valid."""
    from coda import secure

    # a data dir made here is owner-only, as memory asks of it (one already there is left)
    Path(args.data_dir).mkdir(parents=True, exist_ok=True, mode=0o700)
    directory = Path(args.data_dir) / secure.SECURE_DIR
    members = secure.up_members(wanted)
    profile = secure.write_profile(
        directory,
        args.prefix,
        members,
        passwords=secure.read_passwords(directory),
        base=args.zenoh_config,
    )
    if args.zenoh_config:  # each child's file starts from the user's settings too
        for m in members:
            path = profile.client_config(m.user)
            path.write_text(
                secure.client_json5(m.user, profile.passwords[m.user], args.zenoh_config)
            )
    return profile


def policy_from_args(args: argparse.Namespace) -> RestartPolicy:
    return RestartPolicy(
        backoff_initial_s=args.backoff_initial,
        backoff_max_s=args.backoff_max,
        stable_after_s=args.stable_after,
        limit=args.restart_limit,
        window_s=args.restart_window,
    )


def _startup_failure(sup: Supervisor) -> str | None:
    """One line for the first child that exited before `coda up: ready`, or None."""
    for child in sup.exited():
        return (
            f"coda up: {child.name} exited during startup (code {child.proc.returncode}): "
            f"{child.last_line()}"
        )
    return None


def up(args: argparse.Namespace) -> int:
    """Start router + services, wait for every liveliness token, supervise until Ctrl-C.

    Exit codes: 2 bad flags, 3 the router cannot listen, 4 not ready (a child exited during
    startup, or the ready timeout), 6 a child failed or did not stop cleanly, 0 otherwise."""
    from shared import codec
    from shared.bus import BusConfig, BusError
    from shared.runner import setup_logging

    setup_logging("up")
    listen = args.listen or "tcp/127.0.0.1:7447"
    wanted = {
        "memory": 1,
        "hand": args.hands,
        "hand-bridge": len(getattr(args, "hand_port", None) or []),
        "cloner": 1,
        "evaluator": args.evaluators,
        "trainer": 1,
        "glove": 1,
    }
    instances = {
        s: [f"{s}-{i + 1}" if wanted[s] > 1 else s for i in range(wanted[s])] for s in SERVICE_ORDER
    }
    try:
        policy = policy_from_args(args)
        rrd = getattr(args, "rrd", None)
        if rrd and not getattr(args, "view", False):
            raise ValueError("--rrd FILE goes with --view")
        if rrd and not Path(rrd).resolve().parent.is_dir():
            raise ValueError(f"--rrd {rrd}: no such directory {Path(rrd).resolve().parent}")
        problem = None if args.no_router else listen_problem(listen)
        cfg = list(getattr(args, "cfg", None) or [])
        user_file = getattr(args, "zenoh_config", None)
        BusConfig(connect=[listen], prefix=args.prefix, zenoh_file=user_file, cfg=cfg)
        settings = Settings(user_file, cfg)
        service_configs = service_config_files(getattr(args, "service_config", None) or [])
        if getattr(args, "secure", False):
            settings.secure = secure_profile(args, instances)
        own = settings.argv("supervisor")
        bus = BusConfig(
            connect=[listen],
            prefix=args.prefix,
            zenoh_file=own[1] if own[:1] == ["--zenoh-config"] else None,
            cfg=cfg,
        )
    except (ValueError, OSError) as exc:
        print(f"coda up: {exc}", file=sys.stderr)
        return 2
    if problem:
        print(f"coda up: {problem}", file=sys.stderr)
        return 3
    stop = StopFlag()
    signal.signal(signal.SIGINT, stop.set)
    signal.signal(signal.SIGTERM, stop.set)
    sup = Supervisor(policy)
    ready = False
    client = None
    code = 0
    try:
        if not args.no_router:
            sup.start(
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
                    *settings.argv("router"),
                ],
            )
            code = _wait_router(sup, listen, min(args.ready_timeout, 15.0), stop)
        if not code and not stop.is_set():
            if settings.secure is not None:
                print(
                    f"coda up: secure profile in {settings.secure.directory}; clients log in "
                    f"with --zenoh-config {settings.secure.client_config('client')} "
                    "(or CODA_ZENOH_CONFIG)",
                    flush=True,
                )
            for service in SERVICE_ORDER:
                for instance in instances[service]:
                    extra = ["--data-dir", args.data_dir] if service == "memory" else []
                    if service == "hand" and settings.secure is not None:
                        # a hand anyone on the bus may ask for trials opens no file of its host
                        extra += ["--objects-dir", os.path.join(args.data_dir, "objects")]
                    if service == "hand-bridge":
                        extra += ["--port", args.hand_port[instances[service].index(instance)]]
                    if service in service_configs:
                        extra += ["--config", service_configs[service]]
                    extra += settings.argv(instance)
                    sup.start(instance, service_argv(service, args.prefix, listen, instance, extra))
            from coda.client import Client

            client = Client(bus)
            key = bus.keys.supervisor()

            def on_status(query) -> None:
                status = sup.status(prefix=args.prefix, router=listen, ready=ready)
                try:
                    query.reply(key, codec.encode(status), encoding=codec.MSGPACK)
                except Exception as exc:  # a zenoh thread: report, never raise into it
                    print(f"coda up: status reply failed: {exc}", file=sys.stderr, flush=True)

            client.session.declare_queryable(key, on_status)
            code = _wait_ready(
                sup, client, wanted, args.ready_timeout, stop, secure=settings.secure is not None
            )
        if not code and not stop.is_set():
            ready = True
            if getattr(args, "view", False):  # a child like the others: it dies with coda up
                view = ["--rrd", args.rrd] if getattr(args, "rrd", None) else []
                sup.start(
                    "view",
                    [
                        sys.executable,
                        "-m",
                        "coda.cli",
                        "view",
                        "--prefix",
                        args.prefix,
                        "--connect",
                        listen,
                        *view,
                        *settings.argv("client"),
                    ],
                )
            names = ", ".join(c.name for c in sup.children.values())
            print(
                f"coda up: ready, {len(sup.children)} processes ({names}) under "
                f"{args.prefix}/alive/**; router {listen}; status {bus.keys.supervisor()}; "
                "Ctrl-C stops",
                flush=True,
            )
            while not stop.wait(0.2):
                sup.step()
    except BusError as exc:
        print(f"coda up: {exc}", file=sys.stderr)
        code = 3
    finally:
        if client is not None:
            client.close()
        codes = sup.stop()
    bad = {n: c for n, c in codes.items() if c != 0}
    failed = [c.name for c in sup.failed()]
    print(
        "coda up: stopped "
        + ", ".join(f"{n}={c}" + (" (failed)" if n in failed else "") for n, c in codes.items()),
        flush=True,
    )
    return code or (6 if bad or failed else 0)


def _wait_router(sup: Supervisor, listen: str, timeout: float, stop: StopFlag) -> int:
    host, port = endpoint_address(listen)
    deadline = time.monotonic() + timeout
    while not stop.is_set():
        failure = _startup_failure(sup)
        if failure:
            print(failure, file=sys.stderr, flush=True)
            return 3
        if listening(host, port, local=True):
            return 0
        if time.monotonic() > deadline:
            print(
                f"coda up: router did not listen on {listen} within {timeout:g} s",
                file=sys.stderr,
                flush=True,
            )
            return 3
        time.sleep(0.05)
    return 0


def _wait_ready(sup, client, wanted: dict[str, int], timeout: float, stop, secure=False) -> int:
    """Until every wanted liveliness token is there; a child exiting fails at once. Under
    --secure a child may run and say ready while the router drops its token (an access
    control that denies it): only the router's log says so, and the message points there."""
    deadline = time.monotonic() + timeout
    while not stop.is_set():
        failure = _startup_failure(sup)
        if failure:
            print(failure, file=sys.stderr, flush=True)
            return 4
        counts: dict[str, int] = {}
        for service, _ in client.alive(timeout=1.0):
            counts[service] = counts.get(service, 0) + 1
        missing = {s: n for s, n in wanted.items() if counts.get(s, 0) < n}
        if not missing:
            return 0
        if time.monotonic() > deadline:
            gone = ", ".join(f"{s} ({counts.get(s, 0)}/{n})" for s, n in missing.items())
            hint = (
                "; under --secure a running service's token the access control denies is "
                "dropped by the router, whose log (`coda router: denied: ...`) names the rule"
                if secure
                else ""
            )
            print(
                f"coda up: services not live after {timeout:g} s: {gone}{hint}",
                file=sys.stderr,
                flush=True,
            )
            return 4
        stop.wait(0.2)
    return 0


def router(args: argparse.Namespace) -> int:
    """A Zenoh session in router mode: the local router (there is no zenohd on PyPI)."""
    import logging

    from shared.bus import BusConfig, BusError, access_control_on, open_session
    from shared.runner import setup_logging

    listen = args.listen or "tcp/127.0.0.1:7447"
    stop = StopFlag()
    signal.signal(signal.SIGINT, stop.set)
    signal.signal(signal.SIGTERM, stop.set)
    try:
        bus = BusConfig(
            mode="router",
            connect=list(args.connect or []),
            listen=[listen],
            prefix=args.prefix,
            zenoh_file=getattr(args, "zenoh_config", None),
            cfg=list(getattr(args, "cfg", None) or []),
        )
        guarded = access_control_on(bus.zenoh_config())
    except ValueError as exc:
        print(f"coda router: {exc}", file=sys.stderr, flush=True)
        return 3
    if guarded:
        log_denials()
    setup_logging("router")
    try:
        problem = listen_problem(listen)
        if problem:
            raise BusError(problem)
        session = open_session(bus)
    except BusError as exc:
        print(f"coda router: {exc}", file=sys.stderr, flush=True)
        return 3
    logging.getLogger("coda").info(
        "router listening on %s%s",
        listen,
        " (authentication and access control on; denials are logged)" if guarded else "",
    )
    while not stop.wait(0.2):
        pass
    session.close()
    try:
        sys.stdout.flush()
    except OSError:  # `coda up` died and took the pipe with it: exit all the same
        pass
    os._exit(0)


# Zenoh logs what its access control refuses at TRACE (zenoh::net::routing::interceptor::
# access_control: "... Username(hand-1) ... is unauthorized to Put (ingress) on coda/outcome/x")
# and a refused login at DEBUG (zenoh_transport::unicast::establishment::accept: "UsrPwd
# extension - Recv OpenSyn. Invalid password."), each among many lines of the same level.
DENIAL_LOG = (
    "warn,zenoh::net::routing::interceptor::access_control=trace,"
    "zenoh_transport::unicast::establishment::accept=debug"
)
_DENIED = ("is unauthorized to", "UsrPwd extension - Recv")
_CACHING = re.compile(r"(ThreadId\(\d+\)).*ACL \((\w+)\): caching permissions for `([^`]*)`")
_DECISION = re.compile(r"(ThreadId\(\d+\)).* is (?:un)?authorized to .* \((\w+)\) on (\S+)$")
_FACE = re.compile(r"\b([0-9a-f]{8,32}) on (\S+) is (?:un)?authorized")
_CACHED = re.compile(r"Using cached result: ([0-9a-f]{8,32}) is")
_KINDS = 9  # message kinds Zenoh evaluates when it fills its cache for one key and flow


class DenialFilter:
    """What the router's log shows of Zenoh's lines: each denial once, as `denied: ...`,
    warnings and errors as they are, nothing else.

    When Zenoh first sees a key on a face it evaluates every message kind for it and logs
    each verdict (`caching permissions for ...` and nine lines after it, in that thread);
    those are not messages that were dropped, so they are skipped."""

    REPEAT_S = 5.0  # an identical denial within this of the one shown is counted, not shown

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._cache: dict[tuple[str, str, str], int] = {}
        self._faces: dict[str, str] = {}  # zid -> "Interface(lo)+Username(hand-1)+..."
        self._clock = clock
        self._last: str | None = None  # the denial last shown, when, and its repeats since
        self._last_at = 0.0
        self._repeats = 0

    def _once(self, denial: str) -> str | None:
        """A flood of one denial (a client retrying a wrong password, a peer putting where it
        may not thousands of times a second) is one line, then a count of its repeats."""
        now = self._clock()
        if denial == self._last and now - self._last_at < self.REPEAT_S:
            self._repeats += 1
            return None
        count = self._repeats
        self._last, self._last_at, self._repeats = denial, now, 0
        if count:
            times = "time" if count == 1 else "times"
            return f"coda router: (the denial before repeated {count} more {times})\n{denial}"
        return denial

    def __call__(self, line: str) -> str | None:
        text = re.sub(r"\x1b\[[0-9;]*m", "", line).rstrip()
        face = _FACE.search(text)
        if face:
            self._faces[face.group(1)] = face.group(2)
        else:  # a verdict from Zenoh's cache names the zid only: say who it is
            text = _CACHED.sub(
                lambda m: f"{m.group(1)} on {self._faces.get(m.group(1), '?')} is", text
            )
        m = _CACHING.search(text)
        if m:
            self._cache[m.groups()] = _KINDS
            return None
        m = _DECISION.search(text)
        if m and self._cache.get(m.groups()):
            self._cache[m.groups()] -= 1
            return None
        if any(mark in text for mark in _DENIED):
            what = text.split(": ", 1)[-1] if ": " in text else text
            what = re.sub(r"\s*at /\S+\.rs:\d+\.?", "", what)
            return self._once(f"coda router: denied: {what}")
        if " WARN " in text or " ERROR " in text:
            return text
        return None


def log_denials() -> None:
    """Route Zenoh's own log (fds 1 and 2) through a DenialFilter, so that every refused login and
    every message access control drops is one line of the router's log. RUST_LOG, when
    set, is used as it is and not filtered."""
    import zenoh

    if os.environ.get("RUST_LOG"):
        zenoh.init_log_from_env_or("warn")
        return
    read_fd, write_fd = os.pipe()
    saved_out, saved_err = os.dup(1), os.dup(2)
    for fd in (1, 2):  # Zenoh's log goes to stdout; Python's own output keeps its streams
        os.dup2(write_fd, fd)
    os.close(write_fd)
    sys.stdout = os.fdopen(saved_out, "w", buffering=1)
    sys.stderr = os.fdopen(saved_err, "w", buffering=1)

    def pump() -> None:
        shown_line = DenialFilter()
        with os.fdopen(read_fd, errors="replace") as lines:
            for line in lines:
                shown = shown_line(line)
                if shown:
                    try:
                        sys.stderr.write(shown + "\n")
                    except OSError:
                        pass

    threading.Thread(target=pump, name="zenoh-log", daemon=True).start()
    os.environ["RUST_LOG"] = DENIAL_LOG
    zenoh.init_log_from_env_or("warn")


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
        from shared.bus import BusConfig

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


if __name__ == "__main__" and sys.argv[1:] == ["--reap"]:
    sys.exit(reaper_main())
