"""Opening a Zenoh session from flags and environment (the zenoh-python examples' common.py).

Defaults: client mode connecting to the local router on tcp/127.0.0.1:7447, multicast
scouting off, a short reconnect retry so services come back on their own after a router
restart. Environment: CODA_PREFIX, CODA_CONNECT, CODA_LISTEN, CODA_MODE.
"""

from __future__ import annotations

import argparse
import json
import os
import re
from dataclasses import dataclass, field

import zenoh

from shared.keys import DEFAULT_PREFIX, Keys

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class BusError(RuntimeError):
    """The bus could not be reached; the message names the endpoint."""


@dataclass
class BusConfig:
    mode: str = "client"
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    listen: list[str] = field(default_factory=list)
    prefix: str = DEFAULT_PREFIX
    multicast: bool = False
    timeout_ms: int = 3000
    retry_ms: int = 200

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"--mode must be client, peer or router, got {self.mode!r}")
        Keys(self.prefix)
        for endpoint in [*self.connect, *self.listen]:
            if "/" not in endpoint:
                raise ValueError(f"endpoint {endpoint!r} must look like tcp/HOST:PORT")

    @property
    def keys(self) -> Keys:
        return Keys(self.prefix)

    def zenoh_config(self) -> zenoh.Config:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen or self.mode != "client":
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        conf.insert_json5("connect/timeout_ms", json.dumps(self.timeout_ms))
        retry = {
            "period_init_ms": self.retry_ms,
            "period_max_ms": max(self.retry_ms, 500),
            "period_increase_factor": 1.5,
        }
        conf.insert_json5("connect/retry", json.dumps(retry))
        if self.mode == "router":
            conf.insert_json5("connect/exit_on_failure", "false")
        return conf


def add_bus_args(parser: argparse.ArgumentParser) -> None:
    """The shared flags of every program that talks to the bus."""
    env = os.environ
    parser.add_argument(
        "--prefix",
        default=env.get("CODA_PREFIX", DEFAULT_PREFIX),
        help="key prefix (env CODA_PREFIX, default %(default)s)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        help=f"endpoint to connect to, repeatable (env CODA_CONNECT, comma-separated; "
        f"default {DEFAULT_ENDPOINT})",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=None,
        help="endpoint to listen on, repeatable (env CODA_LISTEN)",
    )
    parser.add_argument(
        "--mode",
        default=env.get("CODA_MODE", "client"),
        choices=("client", "peer", "router"),
        help="Zenoh mode (default %(default)s)",
    )
    parser.add_argument(
        "--multicast", action="store_true", help="enable multicast scouting (off by default)"
    )


def _split(values: list[str] | None, env_name: str, default: list[str]) -> list[str]:
    if values:
        return [e for v in values for e in v.split(",") if e]
    env = os.environ.get(env_name)
    if env:
        return [e for e in env.split(",") if e]
    return list(default)


def config_from_args(args: argparse.Namespace) -> BusConfig:
    return BusConfig(
        mode=args.mode,
        connect=_split(
            args.connect, "CODA_CONNECT", [] if args.mode == "router" else [DEFAULT_ENDPOINT]
        ),
        listen=_split(args.listen, "CODA_LISTEN", []),
        prefix=args.prefix,
        multicast=args.multicast,
    )


_RUST_SOURCE = re.compile(r"\s*\bat \S+\.rs:\d+\.?")


def zenoh_reason(exc: Exception) -> str:
    """A zenoh error as text without the Rust source paths (`at /root/.cargo/...rs:388.`) and
    the `Single(...)` wrappers it carries."""
    text = _RUST_SOURCE.sub("", str(exc))
    text = re.sub(r"Single\(([^()]*)\)", r"\1", text)
    return " ".join(text.split()).rstrip(". ")


def open_session(config: BusConfig) -> zenoh.Session:
    """zenoh.open, with a one-sentence error that names the endpoint (no Rust paths)."""
    try:
        return zenoh.open(config.zenoh_config())
    except zenoh.ZError as exc:
        where = ", ".join(config.listen if config.mode == "router" else config.connect)
        reason = zenoh_reason(exc)
        if "Address already in use" in reason:
            message = f"{where} is already in use (another coda up or router?)"
        elif config.mode == "router":
            message = f"could not listen on {where}: {reason}"
        elif "Unable to connect" in reason:
            message = (
                f"could not reach a Zenoh router at {where} within {config.timeout_ms / 1000:g} s;"
                " is `coda up` or `coda router` running?"
            )
        else:
            message = (
                f"could not reach a Zenoh router at {where} ({reason}); "
                "is `coda up` or `coda router` running?"
            )
        raise BusError(message) from None
