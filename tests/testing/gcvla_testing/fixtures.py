"""The pytest fixtures of the Python suites (tests/python, tests/deploy):
the built binaries, the tiny package, gcvla_server subprocesses on free
loopback ports (always killed at teardown), replicas sharing a state key,
nginx in front of them from deploy/nginx/gcvla-grpc.conf, and the PyTorch
reference on the tiny package. Each suite's conftest.py imports them.

The binaries come from GCVLA_SERVER_BINARY, GCVLA_MODEL_BINARY and
GCVLA_CLIENT_BINARY, the build directory from GCVLA_BUILD_DIR (ctest sets
them), else from build/ (or build-py/) of the checkout; a test that needs
one that is neither is skipped.
"""

import os
import secrets
import subprocess

import pytest

from .processes import NginxProcess, ServerProcess

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..",
                                    ".."))


def _binary(env, relative):
    path = os.environ.get(env)
    if path:
        return path
    for build in ("build", "build-py"):
        candidate = os.path.join(REPO, build, relative)
        if os.path.exists(candidate):
            return candidate
    pytest.skip(f"{env} not set and {relative} not built")


@pytest.fixture(scope="session")
def server_binary():
    return _binary("GCVLA_SERVER_BINARY", "server/gcvla_server")


@pytest.fixture(scope="session")
def model_binary():
    return _binary("GCVLA_MODEL_BINARY", "models/gcvla-model")


@pytest.fixture(scope="session")
def client_binary():
    return _binary("GCVLA_CLIENT_BINARY", "client/gcvla_client")


@pytest.fixture(scope="session")
def build_dir():
    """The CMake build directory the binaries come from (GCVLA_BUILD_DIR,
    else build/ of the checkout)."""
    path = os.environ.get("GCVLA_BUILD_DIR") or os.path.join(REPO, "build")
    if not os.path.isdir(path):
        pytest.skip(f"GCVLA_BUILD_DIR not set and {path} does not exist")
    return path


@pytest.fixture(scope="session")
def work_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("gcvla"))


@pytest.fixture(scope="session")
def start_server(server_binary, work_dir):
    started = []

    def start(*args):
        server = ServerProcess(server_binary, args, work_dir)
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()


@pytest.fixture(scope="session")
def state_key_file(work_dir):
    """One HMAC key shared by replicas (mode 0600, as the server wants), so
    each continues the others' episodes."""
    path = os.path.join(work_dir, "state_keys.txt")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write("# test key\n" + secrets.token_hex(32) + "\n")
    return path


@pytest.fixture(scope="session")
def start_replicas(start_server, state_key_file):
    """start_replicas(n, *args) -> n servers sharing state_key_file, each
    with --access_log (ServerProcess.served counts its answers) and a
    metrics side port (ServerProcess.metric)."""

    def start(n, *args):
        return [start_server("--state_key_file", state_key_file,
                             "--access_log", "--intra_op_threads", "1",
                             "--metrics_address=127.0.0.1:0", *args)
                for _ in range(n)]

    return start


@pytest.fixture(scope="session")
def start_nginx(work_dir):
    """start_nginx([host:port, ...]) -> NginxProcess in front of them."""
    started = []

    def start(upstreams):
        directory = os.path.join(work_dir, f"nginx{len(started)}")
        proxy = NginxProcess(upstreams, directory)
        started.append(proxy)
        return proxy

    yield start
    for proxy in started:
        proxy.stop()


@pytest.fixture(scope="session")
def tiny_package(model_binary, work_dir):
    out = os.path.join(work_dir, "tiny")
    subprocess.run([model_binary, "init", "--config",
                    os.path.join(REPO, "models/configs/tiny.json"), "--seed",
                    "0", "--out", out], check=True, capture_output=True,
                   timeout=120)
    return out


@pytest.fixture(scope="session")
def server(start_server):
    """The embedded tiny default, as `gcvla_server` with no --model_dir."""
    return start_server("--intra_op_threads", "1")


@pytest.fixture(scope="session")
def reference(tiny_package):
    import torch
    torch.set_num_threads(1)
    import gcvla_ref
    policy, package = gcvla_ref.load_policy(tiny_package)
    return policy, package


# Largest |server - reference| per quantity, printed at the end of the run.
PARITY_MAX_DIFF = {}


def record_diff(name, value):
    PARITY_MAX_DIFF[name] = max(PARITY_MAX_DIFF.get(name, 0.0), float(value))


# Lines a test wants in the run's output whether it passes or not
# (test_failover.py: retries, statuses, who served what).
NOTES = []


def record_note(text):
    NOTES.append(text)


def pytest_terminal_summary(terminalreporter):
    for note in NOTES:
        terminalreporter.write_line(note)
    if PARITY_MAX_DIFF:
        terminalreporter.write_line("parity max |server - reference|: " + ", ".join(
            f"{k}={v:.3g}" for k, v in sorted(PARITY_MAX_DIFF.items())))
