#!/usr/bin/python3
"""gcvla_server's /metrics against the real Prometheus tools.

  prometheus_test.py promtool SERVER CLIENT PROMTOOL
      a live scrape passes `promtool check metrics` (exit 0, no lint output).
  prometheus_test.py prometheus SERVER CLIENT PROMETHEUS
      a real Prometheus (loopback, temp storage, 1 s scrapes) sees the
      traffic: sum(gcvla_requests_total) reaches the count sent.

Stdlib only. Every child writes to a file in a temp dir (never to our
stdout, which would keep ctest waiting) and is killed on the way out.
"""
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request

STEPS = 6  # Act requests sent by the client, plus 1 GetModelInfo it makes


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def http_get(url, timeout=2.0):
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return r.status, r.read().decode(), r.headers.get("Content-Type")
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode(), e.headers.get("Content-Type")
    except (urllib.error.URLError, OSError):
        return None, "", None


def wait_for(predicate, timeout_s, what, process=None):
    """Polls `predicate` until it holds; fails at once if `process` exits."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        if process is not None and process.poll() is not None:
            raise AssertionError(
                f"exited with {process.returncode} while waiting for {what}")
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class Children:
    """Starts processes into a temp dir; kills and reaps them all on exit."""

    def __init__(self, tmp):
        self.tmp, self.procs = tmp, []

    def start(self, name, argv):
        log = open(os.path.join(self.tmp, name + ".log"), "wb")
        p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log,
                             stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append((name, p, log))
        return p

    def log(self, name):
        with open(os.path.join(self.tmp, name + ".log"), errors="replace") as f:
            return f.read()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for name, p, log in self.procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            log.close()
        if exc[0] is not None:
            for name, _, _ in self.procs:
                print(f"---- {name} log ----\n{self.log(name)[-4000:]}")


def logged_port(children, name, pattern):
    """The port a child printed in a line matching `pattern`, else None."""
    match = re.search(pattern, children.log(name))
    return int(match.group(1)) if match else None


def start_server(children, server_binary):
    """gcvla_server on ports it picks itself (port 0, read back from its
    log), so no other process can take them between choosing and binding."""
    server = children.start("gcvla_server", [
        server_binary, "--listen", "127.0.0.1:0",
        "--metrics_address=127.0.0.1:0", "--max_queue_delay_us=0"])
    ports = {}

    def started():
        ports["grpc"] = logged_port(children, "gcvla_server",
                                    r"listening on \S+ \(port (\d+)\)")
        ports["metrics"] = logged_port(children, "gcvla_server",
                                       r"metrics on http://\S+ \(port (\d+)\)")
        return ports["grpc"] and ports["metrics"] and http_get(
            f"http://127.0.0.1:{ports['metrics']}/readyz")[0] == 200

    wait_for(started, 60, "gcvla_server /readyz 200", server)
    return f"127.0.0.1:{ports['grpc']}", f"http://127.0.0.1:{ports['metrics']}"


def start_prometheus(children, prometheus, config, tmp):
    """Prometheus on a free port; a port another process took between our
    choosing it and Prometheus binding it is chosen again (three tries)."""
    for attempt in range(3):
        port = free_port()
        name = f"prometheus{attempt}"
        proc = children.start(name, [
            prometheus, f"--config.file={config}",
            f"--storage.tsdb.path={os.path.join(tmp, name)}",
            f"--web.listen-address=127.0.0.1:{port}",
            "--storage.tsdb.retention.time=1h"])
        base = f"http://127.0.0.1:{port}"
        try:
            wait_for(lambda: http_get(base + "/-/ready")[0] == 200, 60,
                     "prometheus /-/ready", proc)
            return base
        except AssertionError:
            if "address already in use" not in children.log(name):
                raise
    raise AssertionError("prometheus: no free port in three tries")


def send_traffic(children, client_binary, grpc_address):
    client = children.start("gcvla_client", [
        client_binary, "--address", grpc_address, f"--steps={STEPS}",
        "--timeout_ms=30000"])
    assert client.wait(timeout=60) == 0, children.log("gcvla_client")


def check_promtool(tmp, server_binary, client_binary, promtool):
    with Children(tmp) as children:
        grpc_address, base = start_server(children, server_binary)
        send_traffic(children, client_binary, grpc_address)
        status, body, content_type = http_get(base + "/metrics")
        assert status == 200, status
        assert content_type == "text/plain; version=0.0.4; charset=utf-8", \
            content_type
        assert 'gcvla_requests_total{rpc="Act",code="OK"} %d' % STEPS in body
        check = subprocess.run([promtool, "check", "metrics"], input=body,
                               capture_output=True, text=True, timeout=60)
        print(f"promtool check metrics: exit {check.returncode}, "
              f"{len(body.splitlines())} lines checked")
        assert check.returncode == 0, check.stdout + check.stderr
        assert check.stdout.strip() == "" and check.stderr.strip() == "", \
            check.stdout + check.stderr


def query(prometheus_base, expr):
    url = prometheus_base + "/api/v1/query?" + urllib.parse.urlencode(
        {"query": expr})
    status, body, _ = http_get(url)
    if status != 200:
        return None
    result = json.loads(body)["data"]["result"]
    return float(result[0]["value"][1]) if result else None


def check_prometheus(tmp, server_binary, client_binary, prometheus):
    with Children(tmp) as children:
        grpc_address, base = start_server(children, server_binary)
        config = os.path.join(tmp, "prometheus.yml")
        with open(config, "w") as f:
            f.write(f"""global:
  scrape_interval: 1s
  evaluation_interval: 1s
scrape_configs:
  - job_name: gcvla
    static_configs:
      - targets: ["{base[len('http://'):]}"]
""")
        prom = start_prometheus(children, prometheus, config, tmp)
        send_traffic(children, client_binary, grpc_address)
        expected = STEPS + 1  # the Acts and the client's GetModelInfo
        start = time.monotonic()
        wait_for(lambda: query(prom, "sum(gcvla_requests_total)") == expected,
                 60, f"sum(gcvla_requests_total) == {expected} in Prometheus")
        up = query(prom, 'up{job="gcvla"}')
        acts = query(prom, 'gcvla_requests_total{rpc="Act",code="OK"}')
        print(f"prometheus: sum(gcvla_requests_total) == {expected} after "
              f"{time.monotonic() - start:.1f} s; up == {up}; Act OK == {acts}")
        assert up == 1 and acts == STEPS, (up, acts)
        check_dashboard_queries(prom)


def check_dashboard_queries(prom):
    """Every expression of the shipped Grafana dashboard parses and runs."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..",
                        "deploy", "grafana", "gcvla-dashboard.json")
    with open(path) as f:
        dashboard = json.load(f)
    exprs = [t["expr"] for p in dashboard["panels"] for t in p["targets"]]
    for expr in exprs:
        concrete = expr.replace("$__rate_interval", "1m").replace("$job", ".*")
        url = prom + "/api/v1/query?" + urllib.parse.urlencode(
            {"query": concrete})
        status, body, _ = http_get(url)
        assert status == 200, f"{concrete}: HTTP {status}: {body}"
    print(f"prometheus: all {len(exprs)} dashboard queries evaluate")


def main():
    mode, server_binary, client_binary, tool = sys.argv[1:5]
    for path in (server_binary, client_binary, tool):
        assert os.access(path, os.X_OK), f"{path} is missing or not executable"
    with tempfile.TemporaryDirectory(prefix=f"gcvla_{mode}_") as tmp:
        if mode == "promtool":
            check_promtool(tmp, server_binary, client_binary, tool)
        elif mode == "prometheus":
            check_prometheus(tmp, server_binary, client_binary, tool)
        else:
            raise SystemExit(f"unknown mode {mode}")
    print(f"{mode}: PASS")


if __name__ == "__main__":
    main()
