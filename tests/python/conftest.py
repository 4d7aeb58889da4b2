"""Fixtures: the built binaries, the tiny package, and gcvla_server
subprocesses on free loopback ports (port 0; the port is read back from the
server's log), always killed at teardown.

Run from ctest (test python_client_and_parity), or by hand:
  GCVLA_SERVER_BINARY=build/server/gcvla_server \
  GCVLA_MODEL_BINARY=build/models/gcvla-model \
  PYTHONPATH=client/python:models/python /usr/bin/python3 -m pytest -q tests/python
"""

import atexit
import os
import re
import signal
import subprocess
import sys
import tempfile
import time

import pytest

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
for sub in ("client/python", "models/python"):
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


def pytest_terminal_summary(terminalreporter):
    if PARITY_MAX_DIFF:
        terminalreporter.write_line("parity max |server - reference|: " + ", ".join(
            f"{k}={v:.3g}" for k, v in sorted(PARITY_MAX_DIFF.items())))
