"""A short-lived client of a running system: what `coda teach`, `coda query` and the benchmark
use. Opens its own session (never before forking), waits with bounded timeouts only.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from typing import Any
from collections.abc import Callable

import numpy as np
import zenoh

from shared import codec, schemas
from shared.bus import BusConfig, open_session
from shared.handclient import live_instances
from shared.keys import ANY


class ClientError(RuntimeError):
    """The running system did not answer as expected; the message says what was missing."""


def decode_reply(payload: bytes) -> Any:
    """A reply payload as a value: msgpack map, else JSON, else text."""
    try:
        return codec.decode(payload)
    except codec.CodecError:
        pass
    try:
        return json.loads(payload)
    except ValueError:
        return payload.decode("utf-8", "replace")


class Client:
    def __init__(self, bus: BusConfig):
        self.bus = bus
        self.keys = bus.keys
        self.session = open_session(bus)

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def alive(self, service: str | None = None, timeout: float = 2.0) -> list[tuple[str, str]]:
        found = []
        for reply in self.session.liveliness().get(self.keys.alive_all(service), timeout=timeout):
            if reply.ok is not None:
                found.append(self.keys.alive_instance(str(reply.ok.key_expr)))
        return sorted(found)

    def wait_alive(self, wanted: dict[str, int], timeout: float) -> list[tuple[str, str]]:
        """Block until each service has at least wanted[service] live instances."""
        deadline = time.monotonic() + timeout
        while True:
            found = self.alive()
            counts: dict[str, int] = {}
            for service, _ in found:
                counts[service] = counts.get(service, 0) + 1
            missing = {s: n for s, n in wanted.items() if counts.get(s, 0) < n}
            if not missing:
                return found
            if time.monotonic() > deadline:
                raise ClientError(
                    "services not live after %.0f s: %s"
                    % (
                        timeout,
                        ", ".join(f"{s} ({counts.get(s, 0)}/{n})" for s, n in missing.items()),
                    )
                )
            time.sleep(0.2)

    def query(
        self, selector: str, timeout: float = 5.0, payload: bytes | None = None
    ) -> list[dict]:
        """Every reply to a get, decoded; ClientError when the reply set is empty."""
        out = []
        extra = {"encoding": codec.MSGPACK} if payload is not None else {}
        t0 = time.monotonic()
        for reply in self.session.get(selector, timeout=timeout, payload=payload, **extra):
            if reply.ok is not None:
                out.append(
                    {
                        "key": str(reply.ok.key_expr),
                        "ok": True,
                        "value": decode_reply(reply.ok.payload.to_bytes()),
                    }
                )
            else:
                out.append(
                    {"key": None, "ok": False, "value": decode_reply(reply.err.payload.to_bytes())}
                )
        if not out:
            if time.monotonic() - t0 < 0.5 * timeout:  # the router knew at once: none serves it
                if not self.alive(timeout=1.0):  # nothing at all under this prefix
                    raise ClientError(
                        f"nothing answers {selector}: no service is live under prefix "
                        f"{self.keys.prefix!r} (is `coda up` running with this --prefix? it "
                        "prints its prefix when it starts)"
                    )
                raise ClientError(
                    f"nothing answers {selector}: no service serves that key (the keys are in "
                    "docs/architecture.md; `coda query supervisor/status` lists what runs)"
                )
            raise ClientError(f"no reply to {selector} within {timeout:g} s")
        return out

    def teach(
        self,
        posture: np.ndarray,
        object_spec: str,
        timeout: float = 120.0,
        on_event: Callable[[str, dict], None] | None = None,
        gone_after_s: float = 5.0,
        router_grace_s: float = 30.0,
        ack_timeout_s: float = 15.0,
        on_quiet: Callable[[str | None, dict | None, float], None] | None = None,
        quiet_s: float = 10.0,
        **meta: Any,
    ) -> dict:
        """Hand a demonstration to a live glove source; return its outcome once memory has
        acknowledged storing it (`stored` true, or false with `stored_reason`). Fails early,
        naming the service, when one the demonstration needs has no live instance for
        gone_after_s (or the router for router_grace_s) rather than wait out `timeout`.
        on_quiet(last kind, its message, seconds, trouble) is called every quiet_s without news,
        so a caller can say the teach is waiting, not hung, and what already looks wrong
        (LiveWatch.trouble) before the teach gives up on it."""
        events: queue.Queue = queue.Queue()
        watched = ("recall", "antibodies", "repertoire", "outcome", "stored")
        subs = []
        for kind in watched:

            def on_sample(sample: zenoh.Sample, kind=kind) -> None:
                try:
                    events.put((kind, schemas.parse(sample.payload.to_bytes(), kind)))
                except schemas.MessageError:
                    pass

            subs.append(self.session.declare_subscriber(getattr(self.keys, kind)(ANY), on_sample))
        watch = LiveWatch(self, NEEDED, gone_after_s, router_grace_s)
        try:
            gloves = self._wait_instances("glove", 5.0)
            if not gloves:
                watch.refuse_given_up(("glove",))
                raise ClientError(
                    f"no live glove source under {self.keys.alive_all('glove')}; "
                    "is `coda up` running with this --prefix?"
                )
            watch.refuse_given_up(NEEDED)
            request = schemas.make(
                "demo_request",
                posture=np.asarray(posture, float),
                object=object_spec,
                **{k: v for k, v in meta.items() if v},
            )
            replies = self.query(self.keys.glove_demo(gloves[0]), payload=codec.encode(request))
            reply = replies[0]
            if not reply["ok"]:
                raise ClientError(
                    f"glove source refused the demonstration: {reply['value'].get('reason')}"
                )
            antigen_id = reply["value"]["antigen_id"]
            if on_event:
                on_event("antigen", reply["value"])
            return self._await_outcome(
                antigen_id, events, watch, timeout, ack_timeout_s, on_event, on_quiet, quiet_s
            )
        finally:
            watch.close()
            for sub in subs:
                sub.undeclare()

    def _await_outcome(
        self,
        antigen_id,
        events,
        watch,
        timeout,
        ack_timeout_s,
        on_event,
        on_quiet=None,
        quiet_s: float = 10.0,
    ) -> dict:
        deadline = time.monotonic() + timeout
        outcome: dict | None = None
        ack_by = None
        next_ask = time.monotonic() + ASK_EVERY_S
        last: tuple[str | None, dict | None] = (None, None)  # the last message, for on_quiet
        heard = next_quiet = time.monotonic()
        while True:
            now = time.monotonic()
            # once the outcome is in, only memory (whose acknowledgement is awaited) matters
            watched = None if outcome is None else ("memory",)
            if on_quiet and now - next_quiet >= quiet_s:
                next_quiet = now
                on_quiet(*last, now - heard, watch.trouble(watched))
            if outcome is not None and now > ack_by:
                return _stored(
                    outcome,
                    False,
                    f"memory did not acknowledge storing the outcome within {ack_timeout_s:g} s",
                )
            if outcome is None and now > deadline:
                raise ClientError(f"no outcome for antigen {antigen_id} within {timeout:g} s")
            watch.check(watched)  # ClientError naming a service gone for good
            if now >= next_ask:  # a message missed while the router was away: ask memory
                next_ask = now + ASK_EVERY_S
                ack = self._stored_record(antigen_id)
                if ack is not None and ack.get("stored") and outcome is not None:
                    return _stored(outcome, True)
                if ack is not None and ack.get("stored") and ack.get("outcome"):
                    return _stored(dict(ack["outcome"]), True)
            try:
                kind, msg = events.get(timeout=0.2)
            except queue.Empty:
                continue
            if msg.get("antigen_id") != antigen_id:
                continue
            if kind == "stored":
                if outcome is not None or not msg["stored"]:
                    out = _stored(outcome or _unrecorded(msg), msg["stored"], msg.get("reason"))
                    if msg.get("maturing"):  # the failed recall made memory start one
                        out["maturing"] = msg["maturing"]
                    return out
                continue
            if kind == "outcome" and outcome is not None:
                continue  # sent again until memory acknowledged it (a memory restart): once
            last, heard = (kind, msg), time.monotonic()
            next_quiet = heard
            if on_event:
                on_event(kind, msg)
            if kind == "outcome":
                outcome = msg
                ack_by = time.monotonic() + ack_timeout_s
                next_ask = time.monotonic() + 2.0

    def _wait_instances(self, service: str, timeout: float) -> list[str]:
        """Live instances of `service`, asked again for up to `timeout`: a session just
        opened on a busy router can miss the tokens on its first get."""
        deadline = time.monotonic() + timeout
        while True:
            found = live_instances(self.session, self.keys, service)
            if found or time.monotonic() > deadline:
                return found
            time.sleep(0.2)

    def _stored_record(self, antigen_id: str) -> dict | None:
        """memory/stored?antigen=ID, or None when memory does not answer."""
        try:
            replies = self.query(self.keys.memory("stored") + f"?antigen={antigen_id}", timeout=2.0)
        except (ClientError, zenoh.ZError):
            return None
        for reply in replies:
            if reply["ok"] and isinstance(reply["value"], dict):
                return reply["value"]
        return None


# What a demonstration needs live until its outcome is stored (the glove only to hand it in).
NEEDED = ("memory", "cloner", "evaluator", "trainer", "hand")
ASK_EVERY_S = 5.0
# How long a teach waits on a service that its supervisor says it is restarting.
RESTART_GRACE_S = 30.0


def _stored(outcome: dict, stored: bool, reason: str | None = None) -> dict:
    """The outcome as a teach reports it: a success only when memory holds it."""
    out = dict(outcome, stored=bool(stored), success=bool(outcome.get("success")) and stored)
    if reason:
        out["stored_reason"] = reason
    return out


def _unrecorded(ack: dict) -> dict:
    """What a teach reports when memory could not even record the demonstration."""
    return {
        "antigen_id": ack["antigen_id"],
        "class_id": ack.get("class_id"),
        "response": None,
        "success": False,
    }


class LiveWatch:
    """Liveliness of the services a demonstration needs, as tokens come and go. A service is
    gone when none of its instances has been live for `gone_after_s` while this client has a
    router (a second hand covers the first), unless `coda up` says it is starting it again
    (up to RESTART_GRACE_S: memory takes about 5 s to start); with no router at all, the
    router is what is gone, after `router_grace_s`."""

    def __init__(self, client: Client, services, gone_after_s: float, router_grace_s: float):
        self.client = client
        self.services = tuple(services)
        self.gone_after_s = gone_after_s
        self.router_grace_s = router_grace_s
        self.live: dict[str, set[str]] = {s: set() for s in self.services}
        self.since: dict[str, float] = {}  # service -> when its last instance left
        self.no_router_since: float | None = None
        self._lock = threading.Lock()
        keys = client.keys
        self._sub = client.session.liveliness().declare_subscriber(
            keys.alive_all(), self._on_token, history=True
        )
        start = time.monotonic()
        for service, inst in client.alive(timeout=2.0):
            if service in self.live:
                self.live[service].add(inst)
        for service in self.services:
            if not self.live[service]:
                self.since.setdefault(service, start)

    def _on_token(self, sample: zenoh.Sample) -> None:
        service, inst = self.client.keys.alive_instance(str(sample.key_expr))
        if service not in self.live:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.live[service].add(inst)
                self.since.pop(service, None)
            else:
                self.live[service].discard(inst)
                if not self.live[service]:
                    self.since.setdefault(service, time.monotonic())

    def check(self, only: tuple[str, ...] | None = None) -> None:
        """ClientError if the router, or a watched service (of `only`, if given), has been
        gone for longer than its grace."""
        now = time.monotonic()
        if not self.client.session.info.routers_zid():
            self.no_router_since = self.no_router_since or now
            if now - self.no_router_since > self.router_grace_s:
                raise ClientError(
                    f"lost the router at {', '.join(self.client.bus.connect)} "
                    f"{now - self.no_router_since:.0f} s ago and it has not come back"
                )
            return
        self.no_router_since = None
        with self._lock:
            gone = [
                s for s, t in self.since.items()
                if now - t > self.gone_after_s and (only is None or s in only)
            ]
        for service in gone:
            if self.client.alive(service, timeout=1.0):  # a token missed: it is back
                with self._lock:
                    self.since.pop(service, None)
                continue
            if now - self.since[service] < RESTART_GRACE_S and self._restarting(service):
                continue  # coda up is bringing it back: a slow start is not a loss
            raise ClientError(
                f"{service} is not live: no instance for {now - self.since[service]:.0f} s "
                "and none came back, so this demonstration cannot finish"
            )

    def trouble(self, only: tuple[str, ...] | None = None) -> str | None:
        """What looks wrong now, as check() last saw it, before any grace has run out: no
        router, or the needed service (of `only`, if given) whose instances left first."""
        now = time.monotonic()
        if self.no_router_since is not None:
            return (
                f"no router at {', '.join(self.client.bus.connect)} for "
                f"{now - self.no_router_since:.0f} s (the teach gives up after "
                f"{self.router_grace_s:.0f} s)"
            )
        with self._lock:
            left = sorted((t, s) for s, t in self.since.items() if only is None or s in only)
        if left:
            return f"{left[0][1]} has had no live instance for {now - left[0][0]:.0f} s"
        return None

    def refuse_given_up(self, services) -> None:
        """Before anything is sent: a needed service with no live instance that its supervisor
        has given up on (`failed`, past its restart limit) will not come back, so the
        demonstration would only leave a class pending in memory. Refuse it, naming the
        service. A service that is starting, or has no supervisor, is left to `check`."""
        with self._lock:
            missing = [s for s in services if not self.live.get(s)]
        for service in missing:
            children = self._children(service)
            if children and all(c.get("state") == "failed" for c in children.values()):
                if self.client.alive(service, timeout=1.0):
                    continue  # an instance outside the supervisor serves it
                name, child = next(iter(children.items()))
                raise ClientError(
                    f"{service} is not live: `coda up` has given up on {name} (failed after "
                    f"{child.get('restarts', 0)} restarts, last exit {child.get('last_exit')}); "
                    "the demonstration was not sent. Restart `coda up` (its log says why "
                    f"{name} kept exiting)"
                )

    def _children(self, service: str) -> dict[str, dict]:
        """The supervisor's status entries of this service's children ({} with none)."""
        try:
            replies = self.client.query(self.client.keys.supervisor(), timeout=1.0)
        except (ClientError, zenoh.ZError):
            return {}  # no supervisor
        found = {}
        for reply in replies:
            children = (reply["value"] or {}).get("children", {}) if reply["ok"] else {}
            for name, child in children.items():
                if name == service or name.startswith(service + "-"):
                    found[name] = child if isinstance(child, dict) else {}
        return found

    def _restarting(self, service: str) -> bool:
        """Does a supervisor (`coda up`) say it is starting this service again right now?"""
        now = time.time()
        for child in self._children(service).values():
            state = child.get("state")
            young = now - float(child.get("started") or 0.0) < RESTART_GRACE_S
            if state in ("starting", "restarting") or (state == "running" and young):
                return True
        return False

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


def outcome_view(msg: dict) -> dict:
    """The outcome as printed by `coda teach --json` (DESIGN §5 fields first)."""
    keep = (
        "response",
        "class_id",
        "antigen_id",
        "success",
        "latency_s",
        "best",
        "repertoire_size",
        "repertoire_success_rate",
        "object",
        "stored",
        "stored_reason",
        "maturing",
        "trial",
        "execution",
        "stages",
    )
    view = {k: msg[k] for k in keep if k in msg}
    return codec.to_jsonable(view)
