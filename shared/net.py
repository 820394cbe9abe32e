"""Where a Zenoh endpoint listens, and whether something listens there, for the launcher's
wait for its router and a client's reason for a refused session."""

from __future__ import annotations

import ipaddress
import socket

_LISTEN = "0A"  # the TCP state of a listening socket in /proc/net/tcp
_LOOPBACK = ("localhost", "::1")
Address = ipaddress.IPv4Address | ipaddress.IPv6Address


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
    kernel's socket table is read first, without connecting: a connect that sends nothing
    makes a TLS router log a failed handshake. A connect decides what the table does not
    show (another host, no /proc, a table that lists nothing)."""
    if (local or host in _LOOPBACK or host.startswith("127.")) and _in_table(host, port):
        return True
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def _in_table(host: str, port: int) -> bool:
    try:
        wanted = {ipaddress.ip_address(info[4][0].split("%")[0])
                  for info in socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)}
    except (OSError, ValueError):
        return False
    for address, bound in listening_sockets():
        if bound == port and (address.is_unspecified or address in wanted
                              or getattr(address, "ipv4_mapped", None) in wanted):
            return True
    return False


def listening_sockets() -> list[tuple[Address, int]]:
    """(address, port) of this network namespace's listening TCP sockets, from
    /proc/net/tcp and tcp6; none where there is no /proc (not Linux)."""
    out = []
    for table, size in (("/proc/net/tcp", 4), ("/proc/net/tcp6", 16)):
        try:
            with open(table) as f:
                lines = f.read().splitlines()[1:]
        except OSError:  # no tcp6 where IPv6 is off
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 3 and fields[3] == _LISTEN:
                address, bound = fields[1].rsplit(":", 1)
                out.append((_address(address, size), int(bound, 16)))
    return out


def _address(text: str, size: int) -> Address:
    """The kernel's hex address: 32-bit words, each in host (little-endian) byte order."""
    raw = bytes.fromhex(text)
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, size, 4))
    return ipaddress.ip_address(words)


def speaks_tls(host: str, port: int, timeout: float = 1.0) -> bool:
    """The listener at host:port completes a TLS handshake (its certificate unchecked): a
    `tcp/` client refused there should connect with `tls/`."""
    import ssl

    context = ssl.create_default_context()
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    try:
        with socket.create_connection((host, port), timeout=timeout) as raw:
            with context.wrap_socket(raw, server_hostname=host):
                return True
    except (OSError, ssl.SSLError):  # SSLError is an OSError; named for the reader
        return False
