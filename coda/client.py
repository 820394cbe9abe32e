"""A short-lived client of a running system: what `coda teach`, `coda query` and the benchmark
use. Opens its own session (never before forking), waits with bounded timeouts only.
"""

from __future__ import annotations

import json
import queue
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
        for reply in self.session.get(selector, timeout=timeout, payload=payload):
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
            raise ClientError(f"no reply to {selector} within {timeout:g} s")
        return out

    def teach(
        self,
        posture: np.ndarray,
        object_spec: str,
        timeout: float = 120.0,
        on_event: Callable[[str, dict], None] | None = None,
        **meta: Any,
    ) -> dict:
        """Hand a demonstration to a live glove source and wait for its outcome."""
        events: queue.Queue = queue.Queue()
        watched = {
            "recall": "recall",
            "antibodies": "antibodies",
            "repertoire": "repertoire",
            "outcome": "outcome",
        }
        subs = []
        for kind, schema in watched.items():
            key = getattr(self.keys, kind)(ANY)

            def on_sample(sample: zenoh.Sample, kind=kind, schema=schema) -> None:
                try:
                    events.put((kind, schemas.parse(sample.payload.to_bytes(), schema)))
                except schemas.MessageError:
                    pass

            subs.append(self.session.declare_subscriber(key, on_sample))
        try:
            gloves = live_instances(self.session, self.keys, "glove")
            if not gloves:
                raise ClientError(
                    f"no live glove source under {self.keys.alive_all('glove')}; "
                    "is `coda up` running with this --prefix?"
                )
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
            deadline = time.monotonic() + timeout
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ClientError(f"no outcome for antigen {antigen_id} within {timeout:g} s")
                try:
                    kind, msg = events.get(timeout=min(left, 0.5))
                except queue.Empty:
                    continue
                if msg.get("antigen_id") != antigen_id:
                    continue
                if on_event:
                    on_event(kind, msg)
                if kind == "outcome":
                    return msg
        finally:
            for sub in subs:
                sub.undeclare()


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
        "trial",
        "execution",
        "stages",
    )
    view = {k: msg[k] for k in keep if k in msg}
    return codec.to_jsonable(view)
