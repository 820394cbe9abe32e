"""The far side of `coda bench speed`'s bus comparison, in its own process as every service is.

`python -m coda.bench_peer ROLE MODE --connect EP --prefix P --tag T`, ROLE one of
hand (answer every command on <P>/hand/<T>/cmd with a state on <P>/hand/<T>/state, the
hand service's closed-loop protocol without its physics), sink (count messages of --kind on
<P>/bench/<T>/stream and signal <P>/bench/<T>/done, with its CPU time, after every --count)
or server (a queryable on <P>/bench/<T>/get, the memory store's pattern), MODE one of:

- bytes: raw zenoh-python moving bytes that are never decoded (the transport alone);
- codec: raw zenoh-python written by hand for the same messages, with the same codec
  (shared.codec), decoding what arrives and checking nothing;
- checked: the same hand-written zenoh-python, validating every message on arrival with
  `schemas.parse` as DESIGN §3 asks of every service, so the least any zenoh-python program
  doing CODA's job must do;
- coda: a `shared.runner.Service`: every message decoded, validated and dispatched one
  handler at a time, every message sent built by `schemas.make` (validated) first.

It prints `ready` once declared and runs until its stdin closes.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import numpy as np

from shared import codec, schemas
from shared.bus import BusConfig, open_session
from shared.runner import Service

ROLES = ("hand", "sink", "server")
MODES = ("bytes", "codec", "checked", "coda")


def keys(prefix: str, tag: str) -> dict[str, str]:
    base = f"{prefix}/bench/{tag}"
    return {n: f"{base}/{n}" for n in ("stream", "done", "get")}


def state_fields(hand: str, cmd_seq: int, angles) -> dict:
    """The hand_state answering command `cmd_seq`, as the fields of the message."""
    return {
        "hand": hand,
        "seq": cmd_seq,
        "cmd_seq": cmd_seq,
        "t": time.time(),
        "flex_deg": np.asarray(angles, float),
        "fsr_n": np.full(5, 1.0),
        "palm_force_n": 0.0,
        "stalled": np.zeros(5, bool),
    }


def unchecked(schema: str, fields: dict) -> dict:
    """The message hand-written zenoh-python would send: the same map, no validation."""
    return {"schema": schema, "v": schemas.VERSIONS[schema], **fields}


def cpu_reading() -> bytes:
    """The sink's `done`: this process's CPU seconds so far, so that the driver can tell what
    each burst cost the receiving side whatever the scheduler did meanwhile."""
    return repr(time.process_time()).encode()


def arrived(mode: str, data: bytes, schema: str) -> dict | None:
    """What each way does with a message that arrives by hand: nothing (bytes), decode it
    (codec), or decode and validate it (checked)."""
    if mode == "bytes":
        return None
    return codec.decode(data) if mode == "codec" else schemas.parse(data, schema)


def close(svc: Service) -> None:
    """Undeclare what a bench process declared by hand and close its session."""
    svc.stop()
    for d in svc._declared:
        d.undeclare()
    svc.session.close()


def reply_message() -> dict:
    return schemas.make("scene_reply", hand="h", action="lift", result={"success": True})


def serve(role: str, mode: str, bus: BusConfig, tag: str, count: int, kind: str) -> None:
    k = keys(bus.prefix, tag)
    cmd_keys = {"cmd": bus.keys.hand_cmd(tag), "state": bus.keys.hand_state(tag)}
    svc = Service("bench-peer", bus)
    svc.session = session = open_session(bus)
    got = [0]
    if mode == "coda":
        if role == "hand":
            send_state = svc.publisher(cmd_keys["state"])

            def on_cmd(m: dict) -> None:
                fields = state_fields(tag, m["seq"], m["angles_deg"])
                send_state(schemas.make("hand_state", **fields))

            svc.subscribe(cmd_keys["cmd"], "hand_cmd", on_cmd)
        elif role == "sink":

            def on_batch(m: dict) -> None:
                got[0] += 1
                if count and got[0] % count == 0:  # a bare signal, outside what is measured
                    svc.session.put(k["done"], cpu_reading())

            svc.subscribe(k["stream"], kind, on_batch)
        else:
            reply = reply_message()
            svc.queryable(k["get"], lambda q: svc.reply(q, reply))
        threading.Thread(target=svc._worker, daemon=True).start()
    else:
        raw = mode == "bytes"

        if role == "hand":
            out = session.declare_publisher(cmd_keys["state"])
            fixed = codec.encode(unchecked("hand_state", state_fields(tag, 0, np.zeros(5))))

            def on_cmd(sample) -> None:
                if raw:
                    out.put(fixed)
                    return
                m = arrived(mode, sample.payload.to_bytes(), "hand_cmd")
                state = state_fields(tag, m["seq"], m["angles_deg"])
                out.put(codec.encode(unchecked("hand_state", state)))

            svc._declared += [out, session.declare_subscriber(cmd_keys["cmd"], on_cmd)]
        elif role == "sink":
            done_pub = session.declare_publisher(k["done"])

            def on_batch(sample) -> None:
                arrived(mode, sample.payload.to_bytes(), kind)
                got[0] += 1
                if count and got[0] % count == 0:
                    done_pub.put(cpu_reading())

            svc._declared += [done_pub, session.declare_subscriber(k["stream"], on_batch)]
        else:
            msg = reply_message()
            reply = codec.encode(msg)

            def on_get(query) -> None:
                query.reply(query.key_expr, reply if raw else codec.encode(msg))

            svc._declared.append(session.declare_queryable(k["get"], on_get))
    print("ready", flush=True)
    sys.stdin.read()  # until the driver closes our stdin
    close(svc)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m coda.bench_peer")
    p.add_argument("role", choices=ROLES)
    p.add_argument("mode", choices=MODES)
    p.add_argument("--connect", required=True)
    p.add_argument("--prefix", required=True)
    p.add_argument("--tag", required=True)
    p.add_argument("--count", type=int, default=0, help="sink: messages before `done`")
    p.add_argument("--kind", default="antibodies", choices=("antibodies", "hand_state"))
    a = p.parse_args(argv)
    serve(a.role, a.mode, BusConfig(connect=[a.connect], prefix=a.prefix), a.tag, a.count, a.kind)
    return 0


if __name__ == "__main__":
    sys.stdout.flush()
    raise SystemExit(main())
