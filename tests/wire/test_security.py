"""TLS and user/password authentication switched on from WireConfig, with real zenoh sessions."""

from __future__ import annotations

import shutil
import subprocess
import time

import pytest
import zenoh

from common.wire.session import WireConfig, free_tcp_endpoint, open_session


def delivered(sender: zenoh.Session, receiver: zenoh.Session, timeout: float = 10.0) -> bool:
    """Put on a test key until the receiver's subscriber sees it (links come up asynchronously)."""
    got: list[bytes] = []
    subscriber = receiver.declare_subscriber("planrl/security/probe", lambda sample: got.append(1))
    deadline = time.monotonic() + timeout
    while not got and time.monotonic() < deadline:
        sender.put("planrl/security/probe", b"x")
        time.sleep(0.02)
    subscriber.undeclare()
    return bool(got)


def test_password_is_required_when_the_router_has_a_dictionary(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("actor:secret\n")
    endpoint = free_tcp_endpoint()
    with open_session(WireConfig(mode="router", listen=(endpoint,), auth_dictionary_file=str(users))):
        for password in ("wrong", None):
            credentials = {"auth_user": "actor", "auth_password": password} if password else {}
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                open_session(WireConfig(mode="client", connect=(endpoint,), client_wait_s=0, **credentials))
        good = WireConfig(mode="client", connect=(endpoint,), client_wait_s=0, auth_user="actor", auth_password="secret")
        with open_session(good) as first, open_session(good) as second:
            assert delivered(first, second)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make test certificates")
def test_tls_endpoints_carry_data_with_the_ca_from_the_config(tmp_path):
    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=tmp_path, check=True, capture_output=True)

    openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "1",
            "-subj", "/CN=planrl-test-ca")
    openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "key.pem", "-out", "req.csr", "-subj", "/CN=localhost")
    (tmp_path / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    openssl("x509", "-req", "-in", "req.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", "cert.pem", "-days", "1", "-extfile", "ext.cnf")
    endpoint = free_tcp_endpoint().replace("tcp/127.0.0.1", "tls/localhost")
    ca = str(tmp_path / "ca.pem")
    router = WireConfig(mode="router", listen=(endpoint,), tls_root_ca=ca,
                        tls_certificate=str(tmp_path / "cert.pem"), tls_private_key=str(tmp_path / "key.pem"))
    client = WireConfig(mode="client", connect=(endpoint,), tls_root_ca=ca, client_wait_s=0)
    with open_session(router), open_session(client) as first, open_session(client) as second:
        assert delivered(first, second)
    plain = WireConfig(mode="client", connect=(endpoint.replace("tls/", "tcp/"),), client_wait_s=0)
    with open_session(router), pytest.raises(zenoh.ZError):
        open_session(plain)
