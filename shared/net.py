"""Where a Zenoh endpoint listens, and whether something listens there, for the launcher's
wait for its router and a client's reason for a refused session."""

from __future__ import annotations

import socket

_LISTEN = "0A"  # the TCP state of a listening socket in /proc/net/tcp
_LOOPBACK = ("localhost", "::1")


def endpoint_address(endpoint: str) -> tuple[str, int]:
    """tcp/127.0.0.1:7447 -> ("127.0.0.1", 7447)."""
    try:
        _, addr = endpoint.split("/", 1)
        host, port = addr.rsplit(":", 1)
        return host.strip("[]"), int(port)
    except ValueError:
        raise ValueError(f"endpoint {endpoint!r} must look like tcp/HOST:PORT") from None


def listening(host: str, port: int, local: bool = False) -> bool:
    """Something listens at host:port. On this host (`local`, or a loopback address) the
    kernel's socket table says so without connecting: a connect that sends nothing makes a
    TLS router log a failed handshake. Elsewhere, or without /proc, a connect."""
    if local or host in _LOOPBACK or host.startswith("127."):
        ports = listening_ports()
        if ports is not None:
            return port in ports
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def listening_ports() -> set[int] | None:
    """The ports of this network namespace's listening TCP sockets, or None without
    /proc/net/tcp (not Linux)."""
    ports: set[int] = set()
    found = False
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as f:
                lines = f.read().splitlines()[1:]
        except OSError:  # no tcp6 where IPv6 is off
            continue
        found = True
        for line in lines:
            fields = line.split()
            if len(fields) > 3 and fields[3] == _LISTEN:
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports if found else None
