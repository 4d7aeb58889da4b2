"""The real gcvla_server with TLS, mTLS and bearer tokens, against the
Python client and the C++ CLI, with a PKI that openssl makes for this run
(tests/testing/make_test_certs.sh): secure clients are served, plaintext
clients and clients trusting another CA are not, roles are enforced, and
every refusal names the field or the rule."""

import os
import subprocess

import grpc
import pytest

import gcvla_client
from gcvla_client import PolicyClient, RetryPolicy
from gcvla_testing.fixtures import REPO
from gcvla_testing.observations import observation
CLIENT_TOKEN = "py-client-token-0123456789abcdef"
PRIORITY_TOKEN = "py-priority-token-0123456789abcdef"
NO_RETRY = RetryPolicy(max_attempts=1)


@pytest.fixture(scope="module")
def pki(work_dir):
    directory = os.path.join(work_dir, "pki")
    subprocess.run([os.path.join(REPO, "tests/testing/make_test_certs.sh"),
                    directory], check=True, capture_output=True, timeout=60)
    with open(os.path.join(directory, "tokens.txt"), "w") as f:
        f.write(f"# test tokens\n{CLIENT_TOKEN} client\n"
                f"{PRIORITY_TOKEN} client,priority\n")
    # The server refuses a token file others may read (docs/SECURITY.md).
    os.chmod(os.path.join(directory, "tokens.txt"), 0o600)
    with open(os.path.join(directory, "client.token"), "w") as f:
        f.write(CLIENT_TOKEN + "\n")
    return lambda name: os.path.join(directory, name)


@pytest.fixture(scope="module")
def mtls_server(start_server, pki):
    """mTLS and tokens: the most locked-down configuration."""
    return start_server(
        "--intra_op_threads", "1", "--tls_cert_file", pki("server.pem"),
        "--tls_key_file", pki("server.key"), "--tls_client_ca_file",
        pki("ca.pem"), "--auth_token_file", pki("tokens.txt"))


def secure_client(server, pki, token=CLIENT_TOKEN, **overrides):
    args = dict(tls_ca_file=pki("ca.pem"), tls_cert_file=pki("client.pem"),
                tls_key_file=pki("client.key"), auth_token=token,
                timeout=60, retry=NO_RETRY)
    args.update(overrides)
    return PolicyClient(server.address, **args)


def test_client_with_ca_cert_and_token_is_served(mtls_server, pki):
    images, state = observation(1)
    with secure_client(mtls_server, pki) as client:
        assert client.model_info().config_name == "tiny"
        r = client.act("secure-unary", images, state, "open the drawer",
                       seed=3)
        assert r.actions.shape == (10, 7) and r.step == 0
        with client.episode("secure-stream", stream=True) as ep:
            streamed = ep.act(images, state, "open the drawer", seed=3)
            ep.act(images, state, "open the drawer", seed=4)
        assert (streamed.actions == r.actions).all()
        assert ep.step == 2


def test_token_from_a_file_is_served(mtls_server, pki):
    with secure_client(mtls_server, pki, token=None,
                       auth_token_file=pki("client.token")) as client:
        assert client.model_info().config_name == "tiny"


def test_without_a_token_the_call_is_unauthenticated(mtls_server, pki):
    images, state = observation(1)
    with secure_client(mtls_server, pki, token=None) as client:
        with pytest.raises(gcvla_client.Unauthenticated) as e:
            client.act("no-token", images, state)
        assert e.value.message == ("authorization: missing; send metadata "
                                   "`authorization: Bearer <token>`")
        with pytest.raises(gcvla_client.Unauthenticated):
            client.model_info()


def test_an_unknown_token_is_unauthenticated(mtls_server, pki):
    with secure_client(mtls_server, pki, token=CLIENT_TOKEN + "x") as client:
        with pytest.raises(gcvla_client.Unauthenticated) as e:
            client.model_info()
        assert e.value.message == "authorization: unknown bearer token"


def test_priority_high_needs_the_priority_role(mtls_server, pki):
    images, state = observation(2)
    with secure_client(mtls_server, pki) as client:
        client.act("prio-normal", images, state, priority="normal")
        with pytest.raises(gcvla_client.PermissionDenied) as e:
            client.act("prio-high", images, state, priority="high")
        assert e.value.message == ("priority: PRIORITY_HIGH needs the "
                                   "priority role")
        with client.episode(stream=True, priority="high") as ep:
            with pytest.raises(gcvla_client.PermissionDenied):
                ep.act(images, state)
    with secure_client(mtls_server, pki, token=PRIORITY_TOKEN) as client:
        assert client.act("prio-high", images, state,
                          priority="high").step == 0


def test_health_needs_no_token(mtls_server, pki):
    credentials = grpc.ssl_channel_credentials(
        open(pki("ca.pem"), "rb").read(), open(pki("client.key"), "rb").read(),
        open(pki("client.pem"), "rb").read())
    with grpc.secure_channel(mtls_server.address, credentials) as channel:
        check = channel.unary_unary("/grpc.health.v1.Health/Check")
        assert check(b"", timeout=30) == b"\x08\x01"  # status: SERVING
        reflection = channel.unary_unary(
            "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo")
        with pytest.raises(grpc.RpcError) as e:
            reflection(b"\x3a\x00", timeout=30)
        assert e.value.code() == grpc.StatusCode.UNIMPLEMENTED


@pytest.mark.parametrize("case", ["plaintext", "other_ca", "no_client_cert",
                                  "client_cert_of_other_ca"])
def test_transport_that_does_not_verify_is_unavailable(mtls_server, pki, case):
    overrides = {
        "plaintext": dict(tls_ca_file=None, tls_cert_file=None,
                          tls_key_file=None, auth_token=None),
        "other_ca": dict(tls_ca_file=pki("other_ca.pem")),
        "no_client_cert": dict(tls_cert_file=None, tls_key_file=None),
        "client_cert_of_other_ca": dict(tls_cert_file=pki("other_client.pem"),
                                        tls_key_file=pki("other_client.key")),
    }[case]
    with secure_client(mtls_server, pki, **overrides) as client:
        with pytest.raises(gcvla_client.Unavailable):
            client.model_info(timeout=20)


def test_cli_over_mtls_with_a_token_file(mtls_server, pki, client_binary):
    base = [client_binary, "--address", mtls_server.address,
            "--tls_ca_file", pki("ca.pem"), "--tls_cert_file",
            pki("client.pem"), "--tls_key_file", pki("client.key"),
            "--timeout_ms", "60000", "--steps", "2", "--json"]
    run = subprocess.run(base + ["--auth_token_file", pki("client.token")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert len(run.stdout.strip().splitlines()) == 2
    refused = subprocess.run(base, capture_output=True, text=True,
                             timeout=120)
    assert refused.returncode == 1
    assert ("UNAUTHENTICATED: authorization: missing; send metadata "
            "`authorization: Bearer <token>`") in refused.stderr


def test_token_over_plaintext_loopback_with_a_warning(start_server, pki):
    server = start_server("--intra_op_threads", "1", "--auth_token_file",
                          pki("tokens.txt"))
    assert "WARNING: --auth_token_file without --tls_cert_file" in server.log()
    assert "reflection off" in server.log()
    with PolicyClient(server.address, auth_token=CLIENT_TOKEN,
                      timeout=60) as client:
        assert client.model_info().config_name == "tiny"
    with PolicyClient(server.address, timeout=60) as anonymous:
        with pytest.raises(gcvla_client.Unauthenticated):
            anonymous.model_info()


def test_client_refuses_a_token_over_plaintext_beyond_loopback():
    with pytest.raises(ValueError, match="a bearer token without tls_ca_file "
                       "is sent only to a loopback address, not to "
                       "'10.1.2.3:50051'"):
        PolicyClient("10.1.2.3:50051", auth_token=CLIENT_TOKEN)


def test_client_refuses_a_certificate_without_a_ca(pki):
    with pytest.raises(ValueError, match="tls_cert_file needs tls_ca_file"):
        PolicyClient("127.0.0.1:1", tls_cert_file=pki("client.pem"),
                     tls_key_file=pki("client.key"))
    with pytest.raises(ValueError, match="tls_ca_file /nonexistent/ca.pem: "
                       "cannot read"):
        PolicyClient("127.0.0.1:1", tls_ca_file="/nonexistent/ca.pem")


def test_server_refuses_a_bad_token_file_naming_file_and_line(start_server,
                                                               pki, work_dir):
    bad = os.path.join(work_dir, "bad_tokens.txt")
    with open(bad, "w") as f:
        f.write(f"{CLIENT_TOKEN} client\n{PRIORITY_TOKEN} client,root\n")
    os.chmod(bad, 0o600)  # so that its contents, not its mode, are refused
    with pytest.raises(RuntimeError) as e:
        start_server("--auth_token_file", bad)
    assert (f"auth_token_file {bad}:2: unknown role \"root\"; roles are "
            "client, priority, admin") in str(e.value)
