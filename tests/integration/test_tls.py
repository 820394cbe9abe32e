"""`coda up --listen tls/...` with a real router and the six real services: the TLS settings
pass through to every process (docs: deploy/secure/README.md, *TLS*), a teach succeeds over
it, and a client that does not trust the CA is refused naming the TLS handshake; one that
speaks plain TCP to it is told to connect with tls/.
The certificates are made by trustme: a CA and a leaf it signed."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import trustme

from shared.bus import BusConfig, BusError, open_session
from conftest import ROOT, System

pytestmark = pytest.mark.timeout(150)


@pytest.fixture(scope="module")
def tls(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tls")
    ca = trustme.CA()
    leaf = ca.issue_cert("127.0.0.1", "localhost")
    ca.cert_pem.write_to_path(str(tmp / "ca.pem"))
    leaf.cert_chain_pems[0].write_to_path(str(tmp / "router.pem"))
    leaf.private_key_pem.write_to_path(str(tmp / "router-key.pem"))
    cfg = [
        f'transport/link/tls/listen_certificate:"{tmp / "router.pem"}"',
        f'transport/link/tls/listen_private_key:"{tmp / "router-key.pem"}"',
        f'transport/link/tls/root_ca_certificate:"{tmp / "ca.pem"}"',
    ]
    sys_ = System(tmp, transport="tls", extra=[a for c in cfg for a in ("--cfg", c)])
    sys_.ca = tmp / "ca.pem"
    sys_.start()
    yield sys_
    code = sys_.stop()
    assert code == 0, "coda up exited %s:\n%s" % (code, sys_.log())


def test_a_teach_succeeds_over_tls(tls):
    env = {**os.environ, "CODA_PREFIX": tls.prefix, "CODA_CONNECT": tls.endpoint}
    done = subprocess.run(
        [sys.executable, "-m", "coda.cli", "teach", "data/demos/cube.json", "--json",
         "--cfg", f'transport/link/tls/root_ca_certificate:"{tls.ca}"'],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr + tls.log()
    outcome = json.loads(done.stdout)
    assert outcome["response"] == "primary" and outcome["success"] and outcome["stored"]
    assert f"router {tls.endpoint}" in tls.log()


def test_a_client_that_does_not_trust_the_ca_is_refused_naming_tls(tls, tmp_path):
    other = trustme.CA()
    other.cert_pem.write_to_path(str(tmp_path / "other-ca.pem"))
    conf = tmp_path / "other.json5"
    conf.write_text(json.dumps(
        {"transport": {"link": {"tls": {"root_ca_certificate": str(tmp_path / "other-ca.pem")}}}}
    ))
    untrusting = BusConfig(connect=[tls.endpoint], prefix=tls.prefix, zenoh_file=str(conf))
    with pytest.raises(BusError, match="refused this session .a TLS handshake that failed"):
        open_session(untrusting)


def test_a_plain_tcp_client_at_the_tls_port_is_refused(tls):
    plain = BusConfig(connect=[f"tcp/127.0.0.1:{tls.port}"], prefix=tls.prefix)
    with pytest.raises(BusError, match=f"refused this session .it speaks TLS at this port: "
                       f"connect with tls/127.0.0.1:{tls.port} "):
        open_session(plain)
