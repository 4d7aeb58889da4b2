"""The openpi websocket front door (issue #31) with the server's identity
flags: `Authorization: Api-Key <token>` (or Bearer) from --auth_token_file
with the gRPC roles (a missing or unknown key is refused 401 at the
upgrade, a key without the client role 403, each counted by outcome; the
key's tenant is the connection's in the scheduler), wss
with --tls_cert_file / --tls_key_file trusted through the test CA
(tests/testing/make_test_certs.sh), and client certificates required with
--tls_client_ca_file. /healthz needs no key."""

import os
import ssl
import subprocess
import urllib.request

import pytest
import websockets

from gcvla_testing.fixtures import REPO
from gcvla_testing.observations import libero_observation
from gcvla_testing.openpi_ws import WebsocketPolicyClient, ssl_context
from gcvla_testing.polling import wait_for

LIBERO = os.path.join(REPO, "deploy/openpi/libero.json")
CLIENT_KEY = "openpi-client-token-0123456789abcdef"
ADMIN_KEY = "openpi-admin-token-0123456789abcdef"
TENANT_KEY = "openpi-tenant-token-0123456789abcdef"


@pytest.fixture(scope="module")
def pki(work_dir):
    directory = os.path.join(work_dir, "openpi-pki")
    subprocess.run([os.path.join(REPO, "tests/testing/make_test_certs.sh"),
                    directory], check=True, capture_output=True, timeout=60)
    tokens = os.path.join(directory, "tokens.txt")
    with open(tokens, "w") as f:
        f.write(f"# test tokens\n{CLIENT_KEY} client\n{ADMIN_KEY} admin\n"
                f"{TENANT_KEY} client tenant=robots\n")
    os.chmod(tokens, 0o600)  # the server refuses a token file others read
    return lambda name: os.path.join(directory, name)


def openpi_server(start_server, tiny_package, pki, *extra):
    return start_server("--model_dir", tiny_package, "--openpi_listen",
                        "127.0.0.1:0", "--openpi_mapping", LIBERO,
                        "--metrics_address=127.0.0.1:0",
                        "--intra_op_threads", "1", "--tls_cert_file",
                        pki("server.pem"), "--tls_key_file", pki("server.key"),
                        "--auth_token_file", pki("tokens.txt"), *extra)


@pytest.fixture(scope="module")
def wss_server(start_server, tiny_package, pki):
    return openpi_server(start_server, tiny_package, pki)


@pytest.fixture(scope="module")
def mtls_server(start_server, tiny_package, pki):
    return openpi_server(start_server, tiny_package, pki,
                         "--tls_client_ca_file", pki("ca.pem"))


def connect(server, pki, ca="ca.pem", **kwargs):
    return WebsocketPolicyClient("127.0.0.1", server.openpi_port,
                                 ca_file=pki(ca), **kwargs)


def refused_status(server, pki, **kwargs):
    with pytest.raises(websockets.exceptions.InvalidStatusCode) as e:
        connect(server, pki, **kwargs)
    return e.value.status_code


def test_wss_with_an_api_key_is_served(wss_server, pki):
    obs, _, _ = libero_observation(11)
    with connect(wss_server, pki, api_key=CLIENT_KEY) as policy:
        assert policy.get_server_metadata()["mapping"] == "libero"
        assert [policy.infer(obs)["step"] for _ in range(2)] == [0, 1]


def test_bearer_is_accepted_too(wss_server, pki):
    obs, _, _ = libero_observation(12)
    with connect(wss_server, pki,
                 authorization=f"Bearer {CLIENT_KEY}") as policy:
        assert policy.infer(obs)["step"] == 0


def test_the_keys_tenant_is_the_connections_tenant(wss_server, pki):
    """The scheduler counts the steps under the token's tenant=."""
    def computed():
        return wss_server.metric("gcvla_tenant_requests_total",
                                 tenant="robots", outcome="computed")

    before = computed()
    obs, _, _ = libero_observation(14)
    with connect(wss_server, pki, api_key=TENANT_KEY) as policy:
        for _ in range(3):
            policy.infer(obs)
    wait_for(lambda: computed() - before == 3, "3 steps of tenant robots")


def test_missing_or_unknown_key_is_refused_401(wss_server, pki):
    before = wss_server.metric("gcvla_openpi_connections_total",
                               outcome="unauthenticated")
    assert refused_status(wss_server, pki) == 401
    assert refused_status(wss_server, pki, api_key=CLIENT_KEY + "x") == 401
    assert refused_status(wss_server, pki,
                          authorization=f"Basic {CLIENT_KEY}") == 401
    wait_for(lambda: wss_server.metric(
        "gcvla_openpi_connections_total",
        outcome="unauthenticated") - before == 3, "3 unauthenticated")


def test_a_key_without_the_client_role_is_refused_403(wss_server, pki):
    before = wss_server.metric("gcvla_openpi_connections_total",
                               outcome="forbidden")
    assert refused_status(wss_server, pki, api_key=ADMIN_KEY) == 403
    wait_for(lambda: wss_server.metric(
        "gcvla_openpi_connections_total", outcome="forbidden") - before == 1,
        "1 forbidden")


def test_a_client_trusting_another_ca_is_refused(wss_server, pki):
    with pytest.raises(ssl.SSLCertVerificationError):
        connect(wss_server, pki, ca="other_ca.pem", api_key=CLIENT_KEY)


def test_plain_ws_to_the_wss_port_is_refused(wss_server):
    with pytest.raises((websockets.exceptions.WebSocketException, OSError)):
        WebsocketPolicyClient("127.0.0.1", wss_server.openpi_port,
                              api_key=CLIENT_KEY)


def test_healthz_over_tls_needs_no_key(wss_server, pki):
    url = f"https://127.0.0.1:{wss_server.openpi_port}/healthz"
    with urllib.request.urlopen(url, timeout=30,
                                context=ssl_context(pki("ca.pem"))) as r:
        assert (r.status, r.read()) == (200, b"ok\n")


def test_mtls_needs_a_client_certificate(mtls_server, pki):
    obs, _, _ = libero_observation(13)
    with connect(mtls_server, pki, api_key=CLIENT_KEY,
                 cert_file=pki("client.pem"),
                 key_file=pki("client.key")) as policy:
        assert policy.infer(obs)["step"] == 0
    with pytest.raises((ssl.SSLError, OSError,
                        websockets.exceptions.WebSocketException)):
        with connect(mtls_server, pki, api_key=CLIENT_KEY) as policy:
            policy.infer(obs)
    with pytest.raises((ssl.SSLError, OSError,
                        websockets.exceptions.WebSocketException)):
        with connect(mtls_server, pki, api_key=CLIENT_KEY,
                     cert_file=pki("other_client.pem"),
                     key_file=pki("other_client.key")) as policy:
            policy.infer(obs)
