"""Whether a router listens, seen without connecting to it on this host: a connect that
sends nothing made a TLS router log a failed handshake at every `coda up`."""

import ipaddress
import socket
import ssl
import threading

import pytest
import trustme

from coda.launcher import wait_port
from shared.net import endpoint_address, listening, listening_sockets, speaks_tls


@pytest.fixture
def listener():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        s.setblocking(False)
        yield s


def nothing_connected(s: socket.socket) -> bool:
    try:
        s.accept()[0].close()
    except BlockingIOError:
        return True
    return False


def test_a_local_listener_is_seen_without_a_connection(listener):
    port = listener.getsockname()[1]
    assert (ipaddress.ip_address("127.0.0.1"), port) in listening_sockets()
    assert listening("127.0.0.1", port) and listening("localhost", port, local=True)
    wait_port(f"tls/127.0.0.1:{port}", 2)
    assert nothing_connected(listener)


def test_a_closed_port_is_not_listening(listener):
    port = listener.getsockname()[1]
    listener.close()
    assert port not in {bound for _, bound in listening_sockets()}
    assert not listening("127.0.0.1", port)
    with pytest.raises(RuntimeError, match=f"did not listen on tcp/127.0.0.1:{port}"):
        wait_port(f"tcp/127.0.0.1:{port}", 0.2)


def test_endpoints_are_parsed_or_named():
    assert endpoint_address("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)
    assert endpoint_address("tls/[::1]:7448") == ("::1", 7448)
    with pytest.raises(ValueError, match="'udp/nowhere' must look like tcp/HOST:PORT"):
        endpoint_address("udp/nowhere")


def test_a_listener_on_another_address_of_the_port_is_not_the_router():
    """127.0.0.2:P (or [::1]:P) listening does not make 127.0.0.1:P a router."""
    with socket.socket() as other:
        other.bind(("127.0.0.2", 0))
        other.listen()
        port = other.getsockname()[1]
        assert (ipaddress.ip_address("127.0.0.2"), port) in listening_sockets()
        assert listening("127.0.0.2", port) and not listening("127.0.0.1", port)


def test_a_wildcard_listener_serves_loopback():
    with socket.socket() as anywhere:
        anywhere.bind(("0.0.0.0", 0))
        anywhere.listen()
        anywhere.setblocking(False)
        port = anywhere.getsockname()[1]
        assert listening("127.0.0.1", port, local=True) and nothing_connected(anywhere)


def test_a_tls_listener_is_told_from_a_plain_one(listener):
    ca = trustme.CA()
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ca.issue_cert("127.0.0.1").configure_cert(context)
    with socket.socket() as tls:
        tls.bind(("127.0.0.1", 0))
        tls.listen()

        def serve():
            conn, _ = tls.accept()
            try:
                context.wrap_socket(conn, server_side=True).close()
            except (OSError, ssl.SSLError):
                conn.close()

        server = threading.Thread(target=serve, daemon=True)
        server.start()
        assert speaks_tls("127.0.0.1", tls.getsockname()[1])
        server.join(5)
    listener.setblocking(True)
    plain = threading.Thread(target=lambda: listener.accept()[0].close(), daemon=True)
    plain.start()  # accepts and hangs up, as a listener that does not speak TLS would
    assert not speaks_tls("127.0.0.1", listener.getsockname()[1])
    plain.join(5)
