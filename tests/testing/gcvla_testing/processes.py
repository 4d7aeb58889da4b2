"""gcvla_server and nginx as test subprocesses: each in its own process
group, on a free loopback port (the server's port 0 read back from its
log), its output in a log file, killed when the test run ends or dies."""

import atexit
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import urllib.request

import pytest

# deploy/nginx/gcvla-grpc.conf made fit for a test (tests/testing/; the
# C++ failover test runs the same file as a script).
from nginx_test_config import nginx_config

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

# The start-up lines that give the ports the server bound (port 0 asked).
_LISTENING = re.compile(r"gcvla_server: listening on \S+ \(port (\d+)\)")
_OPENPI_LISTENING = re.compile(
    r"gcvla_server: openpi websocket listening on \S+ \(port (\d+)\)")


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
        # --openpi_listen: the websocket front door's own port (printed
        # before SERVING), else None.
        openpi = _OPENPI_LISTENING.search(self.log())
        self.openpi_port = int(openpi.group(1)) if openpi else None

    def log(self):
        with open(self.log_path, "rb") as f:
            return f.read().decode("utf-8", "replace")

    def _wait_ready(self, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            text = self.log()
            if "SERVING" in text:
                return int(_LISTENING.search(text).group(1))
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

    def metric(self, name, **labels):
        """The sum of a metric's samples on /metrics (the server needs
        --metrics_address=127.0.0.1:0); with labels, of the samples that
        carry each label="value" given."""
        url = f"http://127.0.0.1:{self.metrics_port}/metrics"
        with urllib.request.urlopen(url, timeout=10) as reply:
            text = reply.read().decode()
        wanted = {f'{k}="{v}"' for k, v in labels.items()}
        return sum(float(m.group(2)) for m in re.finditer(
            rf"^{re.escape(name)}(?:{{([^}}]*)}})? (\S+)$", text, re.M)
            if wanted <= set((m.group(1) or "").split(",")))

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


def nginx_binary():
    """nginx from PATH or /usr/sbin; the test fails without it."""
    found = shutil.which("nginx") or (
        "/usr/sbin/nginx" if os.access("/usr/sbin/nginx", os.X_OK) else None)
    if found is None:
        pytest.fail("nginx not found on PATH or in /usr/sbin: run "
                    "deploy/install-deps.sh (it installs nginx-light)",
                    pytrace=False)
    return found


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
