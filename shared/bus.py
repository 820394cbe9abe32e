"""Opening a Zenoh session from flags and environment (the zenoh-python examples' common.py).

Defaults: client mode connecting to the local router on tcp/127.0.0.1:7447, multicast
scouting off, a short reconnect retry so services come back on their own after a router
restart. Environment: CODA_PREFIX, CODA_CONNECT, CODA_LISTEN, CODA_MODE, CODA_ZENOH_CONFIG.

Any other Zenoh setting passes through as zenoh-python's examples do: `--zenoh-config FILE`
(a Zenoh JSON5 configuration, applied first), then CODA's own flags, then each
`--cfg KEY:VALUE` in order (KEY a Zenoh config path such as `transport/auth/usrpwd/user`,
VALUE JSON5), so a `--cfg` overrides everything before it. Credentials of the secure profile
(deploy/secure/) travel in a `--zenoh-config` file, never on a command line.
"""

from __future__ import annotations

import argparse
import json
import os
import re
from dataclasses import dataclass, field

import zenoh

from shared.codec import MAX_MESSAGE_BYTES
from shared.keys import DEFAULT_PREFIX, Keys
from shared.net import endpoint_address, listening, speaks_tls

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MAX_RX_BYTES = MAX_MESSAGE_BYTES + 1024 * 1024  # the codec's limit, and room for the framing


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
    zenoh_file: str | None = None  # a Zenoh JSON5 configuration, applied first
    cfg: list[tuple[str, str]] = field(default_factory=list)  # (KEY, JSON5 VALUE), applied last

    def __post_init__(self) -> None:
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"--mode must be client, peer or router, got {self.mode!r}")
        Keys(self.prefix)
        for endpoint in [*self.connect, *self.listen]:
            if "/" not in endpoint:
                raise ValueError(f"endpoint {endpoint!r} must look like tcp/HOST:PORT")
        if self.zenoh_file is not None and not os.path.isfile(self.zenoh_file):
            raise ValueError(f"--zenoh-config {self.zenoh_file}: no such file")
        self.cfg = [parse_cfg(c) if isinstance(c, str) else tuple(c) for c in self.cfg]

    def child_args(self) -> list[str]:
        """The passthrough flags, as a child process of `coda up` takes them."""
        out = ["--zenoh-config", self.zenoh_file] if self.zenoh_file else []
        for key, value in self.cfg:
            out += ["--cfg", f"{key}:{value}"]
        return out

    @property
    def keys(self) -> Keys:
        return Keys(self.prefix)

    def zenoh_config(self) -> zenoh.Config:
        """The file (if any), then CODA's settings, then each --cfg; ValueError names a bad
        file or setting."""
        conf = zenoh.Config()
        if self.zenoh_file:
            try:
                conf = zenoh.Config.from_file(self.zenoh_file)
            except zenoh.ZError as exc:
                raise ValueError(f"--zenoh-config {self.zenoh_file}: {zenoh_reason(exc)}") from None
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
        # Zenoh's own limit (1 GiB) brought down to the codec's, with room for the framing: a
        # larger message is dropped by the transport, before it is buffered and copied whole
        conf.insert_json5("transport/link/rx/max_message_size", json.dumps(MAX_RX_BYTES))
        for key, value in self.cfg:
            try:
                conf.insert_json5(key, value)
            except zenoh.ZError as exc:
                raise ValueError(f"--cfg {key}:{value}: {zenoh_reason(exc)}") from None
        return conf


def parse_cfg(text: str) -> tuple[str, str]:
    """`KEY:VALUE` (zenoh-python's examples' --cfg) as (KEY, VALUE); ValueError if no colon.

    VALUE is JSON5: `--cfg 'transport/auth/usrpwd/user:"hand-1"'`, `--cfg id:'"aa01"'`."""
    key, sep, value = str(text).partition(":")
    if not sep or not key.strip() or not value.strip():
        raise ValueError(f"--cfg {text!r} must look like KEY:VALUE (VALUE in JSON5)")
    return key.strip().strip("/"), value.strip()


def access_control_on(conf: zenoh.Config) -> bool:
    """Whether a configuration enables Zenoh's access control (the router logs denials)."""
    try:
        return json.loads(conf.get_json("access_control/enabled")) is True
    except (zenoh.ZError, ValueError):
        return False


def add_bus_args(parser: argparse.ArgumentParser) -> None:
    """The shared flags of every program that talks to the bus."""
    env = os.environ
    parser.add_argument(
        "--prefix",
        type=_prefix,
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
    add_zenoh_args(parser)


def _prefix(text: str) -> str:
    """--prefix checked as the keys check it, so a bad one is a usage error (exit 2), not a
    traceback when the first key is built."""
    from shared.keys import Keys

    try:
        Keys(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """--zenoh-config and --cfg: any Zenoh setting (TLS, credentials, access control...)."""
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE.json5",
        type=_zenoh_file,
        default=os.environ.get("CODA_ZENOH_CONFIG") or None,
        help="a Zenoh configuration file applied before the other flags (env "
        "CODA_ZENOH_CONFIG); e.g. the client.json5 that `coda up --secure` writes",
    )
    parser.add_argument(
        "--cfg",
        metavar="KEY:VALUE",
        action="append",
        default=[],
        type=_cfg_arg,
        help="any Zenoh setting, applied last, repeatable; VALUE is JSON5, e.g. "
        "--cfg 'transport/auth/usrpwd/user:\"me\"'",
    )


def _zenoh_file(text: str) -> str:
    """--zenoh-config (or CODA_ZENOH_CONFIG, its default) names a file that is there: a usage
    error, not a traceback when the first session opens."""
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} is a directory, not a Zenoh configuration file")
    if not os.path.isfile(text):
        raise argparse.ArgumentTypeError(
            f"{text}: no such file (from --zenoh-config or CODA_ZENOH_CONFIG)"
        )
    return text


def _cfg_arg(text: str) -> tuple[str, str]:
    try:
        return parse_cfg(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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
        zenoh_file=getattr(args, "zenoh_config", None),
        cfg=list(getattr(args, "cfg", None) or []),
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
        conf = config.zenoh_config()
    except ValueError as exc:
        raise BusError(str(exc)) from None
    try:
        return zenoh.open(conf)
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
            if _probe(listening, where.split(",")[0].strip()):
                message = f"the Zenoh router at {where} refused this session ({_refusal(config)})"
        else:
            message = (
                f"could not reach a Zenoh router at {where} ({reason}); "
                "is `coda up` or `coda router` running?"
            )
        raise BusError(message) from None


def _refusal(config: BusConfig) -> str:
    """What to check when a router that listens refused the session: the transport if the
    endpoints are TLS (a CA it does not trust) or the listener speaks TLS to a `tcp/` client,
    else the credentials, naming the file this process logged in with."""
    if any(e.startswith(("tls/", "quic/")) for e in config.connect):
        return (
            "a TLS handshake that failed? check that the router listens on tls/ at this port "
            "and that --cfg transport/link/tls/root_ca_certificate names its CA"
        )
    plain = next((e for e in config.connect if e.startswith("tcp/")), None)
    if plain is not None and _probe(speaks_tls, plain):
        return (
            f"it speaks TLS at this port: connect with tls/{plain[4:]} and --cfg "
            "transport/link/tls/root_ca_certificate naming its CA; see deploy/secure/README.md"
        )
    used = f"the credentials in {config.zenoh_file}" if config.zenoh_file else "no credentials"
    return (
        f"wrong or missing credentials? this session used {used}; a secure system needs "
        "--zenoh-config with its own file (DATA_DIR/secure/<user>.json5; the CLI's is "
        "client.json5), and a TLS listener a tls/ endpoint; see deploy/secure/README.md"
    )


def _probe(check, endpoint: str) -> bool:
    """`check(host, port)` at an endpoint (`listening`: a refused session is then not a
    missing router; `speaks_tls`); False for an endpoint that names no host and port."""
    try:
        return check(*endpoint_address(endpoint))
    except ValueError:
        return False
