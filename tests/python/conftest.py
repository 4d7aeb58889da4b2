"""Fixtures: the built binaries, the tiny package, and gcvla_server
subprocesses on free loopback ports (port 0; the port is read back from the
server's log), always killed at teardown; replicas sharing a state key, and
nginx in front of them from deploy/nginx/gcvla-grpc.conf.

Run from ctest (tests python_client_and_parity and python_failover), or by
hand:
  GCVLA_SERVER_BINARY=build/server/gcvla_server \
  GCVLA_MODEL_BINARY=build/models/gcvla-model \
  PYTHONPATH=client/python:models/python /usr/bin/python3 -m pytest -q tests/python
"""

import atexit
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

import pytest

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
for sub in ("client/python", "models/python", "tests/testing"):
    path = os.path.join(REPO, sub)
    if path not in sys.path:
        sys.path.insert(0, path)


def _binary(env, relative):
    path = os.environ.get(env)
    if path:
        return path
    for build in ("build", "build-py"):
        candidate = os.path.join(REPO, build, relative)
        if os.path.exists(candidate):
            return candidate
    pytest.skip(f"{env} not set and {relative} not built")


_LIVE = set()


def _kill_all():
    for proc in list(_LIVE):
        _stop(proc)


atexit.register(_kill_all)


def _stop(proc):
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=10)
    _LIVE.discard(proc)


# The child gets SIGKILL when pytest dies, even by SIGKILL (a ctest
# timeout), so no server outlives the run. util-linux's setpriv sets
# PR_SET_PDEATHSIG and execs the server: a Python preexec_fn would run
# Python code between fork and exec, which aborts or deadlocks once gRPC's
# threads are running in this process.
_DIE_WITH_PARENT = ["setpriv", "--pdeathsig", "KILL"]


_FLAGS_CACHE = {}


def _side_port_flags(binary):
    """Turns off the HTTP metrics side port where the binary has one: its
    fixed default port would make two test servers collide."""
    if binary not in _FLAGS_CACHE:
        help_text = subprocess.run([binary, "--helpfull"], capture_output=True,
                                   timeout=60).stdout.decode("utf-8",
                                                             "replace")
        _FLAGS_CACHE[binary] = (["--metrics_address="]
                                if "--metrics_address" in help_text else [])
    return _FLAGS_CACHE[binary]


class ServerProcess:
    """gcvla_server in its own process group, output to a log file (never
    to pytest's pipes, so a stray child cannot hold ctest's stdout)."""

    def __init__(self, binary, args, log_dir, ready_timeout_s=90.0):
        self._log = tempfile.NamedTemporaryFile(
            prefix="gcvla_server_", suffix=".log", dir=log_dir, delete=False)
        self.log_path = self._log.name
        self.proc = subprocess.Popen(
            _DIE_WITH_PARENT +
            [binary, "--listen", "127.0.0.1:0", "--grace_period_s", "1"] +
            _side_port_flags(binary) + list(args),
            stdin=subprocess.DEVNULL, stdout=self._log,
            stderr=subprocess.STDOUT, start_new_session=True)
        _LIVE.add(self.proc)
        try:
            self.port = self._wait_ready(ready_timeout_s)
        except BaseException:
            self.stop()
            raise
        self.address = f"127.0.0.1:{self.port}"
        side = re.search(r"metrics on http://\S+ \(port (\d+)\)", self.log())
        self.metrics_port = int(side.group(1)) if side else None

    def log(self):
        with open(self.log_path, "rb") as f:
            return f.read().decode("utf-8", "replace")

    def _wait_ready(self, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            text = self.log()
            if "SERVING" in text:
                return int(re.search(r"\(port (\d+)\)", text).group(1))
            if self.proc.poll() is not None:
                raise RuntimeError(f"gcvla_server exited with "
                                   f"{self.proc.returncode}:\n{text}")
            time.sleep(0.05)
        raise RuntimeError(f"gcvla_server not ready in {timeout_s} s:\n"
                           f"{self.log()}")

    @property
    def pid(self):
        """The server's own pid (setpriv execs it)."""
        return self.proc.pid

    def served(self, rpc="Act"):
        """Requests this server answered OK, by its --access_log lines."""
        return len(re.findall(rf"access {rpc} .* code=OK", self.log()))

    def metric(self, name):
        """The sum of a metric's samples on /metrics (the server needs
        --metrics_address=127.0.0.1:0)."""
        url = f"http://127.0.0.1:{self.metrics_port}/metrics"
        with urllib.request.urlopen(url, timeout=10) as reply:
            text = reply.read().decode()
        return sum(float(m.group(1)) for m in re.finditer(
            rf"^{re.escape(name)}(?:{{[^}}]*}})? (\S+)$", text, re.M))

    def kill(self):
        """SIGKILL, as a crashed or OOM-killed replica."""
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)

    def terminate(self):
        """SIGTERM: the server drains and exits (wait() for it)."""
        os.kill(self.proc.pid, signal.SIGTERM)

    def wait(self, timeout_s=60.0):
        return self.proc.wait(timeout=timeout_s)

    def stop(self):
        _stop(self.proc)
        self._log.close()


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


def nginx_binary():
    """nginx from PATH or /usr/sbin; the test fails without it."""
    found = shutil.which("nginx") or (
        "/usr/sbin/nginx" if os.access("/usr/sbin/nginx", os.X_OK) else None)
    if found is None:
        pytest.fail("nginx not found on PATH or in /usr/sbin: run "
                    "deploy/install-deps.sh (it installs nginx-light)",
                    pytrace=False)
    return found


# deploy/nginx/gcvla-grpc.conf made fit for a test (tests/testing/; the
# C++ failover test runs the same file as a script).
from nginx_test_config import nginx_config  # noqa: E402


def _free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class NginxProcess:
    """nginx in the foreground (one process) on a free loopback port, run
    from nginx_config() in its own directory; dies with pytest."""

    def __init__(self, upstreams, directory, ready_timeout_s=30.0):
        os.makedirs(directory, exist_ok=True)
        self.directory = directory
        # -e: errors before the config is read; then the config's own.
        self.error_log = os.path.join(directory, "startup.error.log")
        for attempt in range(5):  # the free port may be taken meanwhile
            self.port = _free_port()
            self.conf = os.path.join(directory, "nginx.conf")
            with open(self.conf, "w") as f:
                f.write(nginx_config(upstreams, self.port, directory))
            self._out = open(os.path.join(directory, "stderr.log"), "wb")
            self.proc = subprocess.Popen(
                _DIE_WITH_PARENT +
                [nginx_binary(), "-p", directory + "/", "-c", self.conf,
                 "-e", self.error_log, "-g",
                 "daemon off; master_process off;"],
                stdin=subprocess.DEVNULL, stdout=self._out,
                stderr=subprocess.STDOUT, start_new_session=True)
            _LIVE.add(self.proc)
            if self._wait_ready(ready_timeout_s):
                self.address = f"127.0.0.1:{self.port}"
                return
            self.stop()
        raise RuntimeError(f"nginx did not start:\n{self.log()}")

    def log(self):
        text = ""
        for path in (os.path.join(self.directory, "stderr.log"),
                     self.error_log,
                     os.path.join(self.directory, "gcvla-grpc.error.log")):
            if os.path.exists(path):
                with open(path, "rb") as f:
                    text += f.read().decode("utf-8", "replace")
        return text

    def _wait_ready(self, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                if "Address already in use" in self.log():
                    return False
                raise RuntimeError(f"nginx exited with "
                                   f"{self.proc.returncode}:\n{self.log()}")
            try:
                socket.create_connection(("127.0.0.1", self.port),
                                         timeout=1).close()
                return True
            except OSError:
                time.sleep(0.05)
        raise RuntimeError(f"nginx not listening in {timeout_s} s:\n"
                           f"{self.log()}")

    def stop(self):
        _stop(self.proc)
        self._out.close()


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
