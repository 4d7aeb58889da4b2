"""gcvla_server started with exactly what deploy/k8s and deploy/docker give it
(GCVLA_SERVER_BINARY, GCVLA_CLIENT_BINARY, GCVLA_MODEL_BINARY; ctest
deploy_manifests_live).

For each rendered kustomization (gcvla_testing.k8s_resolve) and for the Dockerfile's
ENTRYPOINT + CMD: the server's arguments as the manifests write them (the
ConfigMap's values substituted, Secret files generated at the manifests'
modes, the image's package generated with gcvla-model, free loopback ports
in place of the container ports). Then every probe run the way the kubelet
runs it (plaintext grpc.health.v1 Check, HTTP GET) until the startup probe
passes, readiness and liveness once, the PodMonitor's scrape (which must
carry the series the prometheus-adapter rules read), the image's
HEALTHCHECK script (through TLS and tokens where the overlay has them),
and SIGTERM: readiness fails within 5 s, exit 0 within --grace_period_s.
The example Secrets' placeholder values must stop the server at start-up.

gRPC health goes through grpcio with raw bytes (Debian has no
grpc_health.v1 module): the request is the empty message, SERVING is
the bytes 08 01. Every failure names the manifest, object, field and value.
"""
import collections
import os
import re
import secrets
import signal
import socket
import subprocess
import time
import urllib.error
import urllib.request

from gcvla_testing import k8s_resolve
from gcvla_testing.deploy_manifests import (
    DOCKER_DIR, FILE_FLAGS, K8S_DIR, REPO, Findings, adapter_rule_names,
    by_kind, dockerfile_facts, helpfull_flags, parse_flag_args, render_all,
    secret_mount, server_invocation)

# The binaries under test.
Binaries = collections.namedtuple("Binaries", "server client model_tool")

HEALTH_CHECK = "/grpc.health.v1.Health/Check"
SERVING = b"\x08\x01"  # HealthCheckResponse{status: SERVING}


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def http_status(url, timeout):
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return r.status, r.read().decode(errors="replace")
    except urllib.error.HTTPError as e:
        return e.code, ""
    except (urllib.error.URLError, OSError):
        return None, ""


def grpc_health(port, timeout):
    """What the kubelet's gRPC probe sees (plaintext): True when SERVING."""
    import grpc
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    try:
        check = channel.unary_unary(HEALTH_CHECK)
        return check(b"", timeout=timeout) == SERVING
    except grpc.RpcError:
        return False
    finally:
        channel.close()


class Server:
    """One gcvla_server child writing to a log file; killed on exit."""

    def __init__(self, argv, log_path):
        self.log_path = log_path
        self.log = open(log_path, "wb")
        self.process = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=self.log,
                                        stderr=subprocess.STDOUT, start_new_session=True)

    def output(self):
        with open(self.log_path, errors="replace") as f:
            return f.read()

    def stop(self):
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.log.close()


class LiveEnvironment:
    """Files the manifests point at, made for real in a temp dir."""

    def __init__(self, tmp, model_tool, baked_model_dir):
        self.tmp, self.model_tool = tmp, model_tool
        self.baked_model_dir, self._package, self._pki = baked_model_dir, None, None

    def package(self):
        if self._package is None:
            self._package = os.path.join(self.tmp, "models", "tiny")
            subprocess.run([self.model_tool, "init", "--config",
                            os.path.join(REPO, "models", "configs", "tiny.json"),
                            "--seed", "0", "--out", self._package],
                           check=True, capture_output=True, timeout=120)
        return self._package

    def pki(self):
        if self._pki is None:
            self._pki = os.path.join(self.tmp, "pki")
            subprocess.run(["sh", os.path.join(REPO, "tests", "testing", "make_test_certs.sh"),
                            self._pki], check=True, capture_output=True, timeout=120)
        return self._pki

    def secret_content(self, flag):
        if flag == "state_key_file":
            return secrets.token_hex(32) + "\n"
        if flag == "auth_token_file":
            return f"{secrets.token_hex(32)} client\n"
        name = {"tls_cert_file": "server.pem", "tls_key_file": "server.key",
                "tls_client_ca_file": "ca.pem"}[flag]
        with open(os.path.join(self.pki(), name)) as f:
            return f.read()

    def write(self, path, content, mode):
        local = os.path.join(self.tmp, "root" + path)
        os.makedirs(os.path.dirname(local), exist_ok=True)
        with open(local, "w") as f:
            f.write(content)
        os.chmod(local, mode)
        return local


def local_argv(values, live, modes, grpc_port, metrics_port, placeholders=None):
    """The server's argv with ports, the package and Secret files made local."""
    argv = []
    for flag, value in values.items():
        if flag == "listen":
            value = f"127.0.0.1:{grpc_port}"
        elif flag == "metrics_address":
            value = f"127.0.0.1:{metrics_port}"
        elif flag == "model_dir" and value == live.baked_model_dir:
            value = live.package()
        elif flag in FILE_FLAGS and value:
            content = (placeholders or {}).get(flag) or live.secret_content(flag)
            value = live.write(value, content, modes.get(flag, 0o440))
        argv.append(f"--{flag}={value}")
    return argv


def poll(predicate, timeout_s, period_s):
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() + period_s > deadline:
            return False
        time.sleep(period_s)


def run_probe(probe, port_map, timeout_cap=3.0):
    kind = "grpc" if "grpc" in probe else "http"
    timeout = min(probe.get("timeoutSeconds", 1), timeout_cap)
    if kind == "grpc":
        return grpc_health(port_map[probe["grpc"]["port"]], timeout)
    get = probe["httpGet"]
    status, _ = http_status(f"http://127.0.0.1:{port_map[get['port']]}{get.get('path', '/')}",
                            timeout)
    return status == 200


def describe_probe(probe):
    if "grpc" in probe:
        return f"grpc :{probe['grpc']['port']}"
    return f"GET :{probe['httpGet']['port']}{probe['httpGet'].get('path', '/')}"


def wait_for_startup(server, startup, port_map, metrics_port):
    """Polls the startup probe as the kubelet would, within its budget; gives
    up early once the server has exited, or has been ready (/readyz 200) for
    10 s while the probe still fails."""
    budget = min(startup.get("periodSeconds", 10) * startup.get("failureThreshold", 3), 120)
    deadline = time.monotonic() + budget
    ready_since = None
    while time.monotonic() < deadline and server.process.poll() is None:
        if run_probe(startup, port_map):
            return True
        if http_status(f"http://127.0.0.1:{metrics_port}/readyz", 1.0)[0] == 200:
            ready_since = ready_since or time.monotonic()
            if time.monotonic() - ready_since > 10:
                return False
        time.sleep(0.5)
    return False


def healthcheck(address, client_dir, env_extra=None):
    env = dict(os.environ, PATH=client_dir + os.pathsep + os.environ.get("PATH", ""))
    env.update(env_extra or {})
    r = subprocess.run(["bash", os.path.join(DOCKER_DIR, "healthcheck.sh"), address],
                       env=env, capture_output=True, text=True, timeout=30)
    return r.returncode, r.stderr.strip()


def secret_modes(spec, c, values):
    modes = {}
    for flag in FILE_FLAGS:
        if values.get(flag):
            _, volume, inner = secret_mount(spec, c, values[flag])
            secret = (volume or {}).get("secret") or {}
            mode = secret.get("defaultMode", 0o644)
            for item in secret.get("items") or []:
                if item.get("path") == inner:
                    mode = item.get("mode", mode)
            modes[flag] = mode
    return modes


def live_deployment(label, resources, binaries, live, findings):
    server_flags = helpfull_flags(binaries.server)
    invocation = server_invocation(resources, Findings(), server_flags, label)
    if invocation is None:
        findings.add(label, "Deployment", "", "", "cannot be rendered (see test_manifests.py)")
        return
    dep, c, values, env = invocation
    obj = f"Deployment/{dep.name}"
    spec = k8s_resolve.pod_spec(dep.doc)
    ports = {p["name"]: p["containerPort"] for p in c.get("ports") or []}
    grpc_port, metrics_port = free_port(), free_port()
    port_map = {ports.get("grpc"): grpc_port, ports.get("metrics"): metrics_port,
                "grpc": grpc_port, "metrics": metrics_port}
    modes = secret_modes(spec, c, values)
    argv = [binaries.server] + local_argv(values, live, modes, grpc_port, metrics_port)
    server = Server(argv, os.path.join(live.tmp, f"{label.replace('/', '_')}.log"))
    try:
        startup = c["startupProbe"]
        if not wait_for_startup(server, startup, port_map, metrics_port):
            findings.add(dep.origin, obj, "containers[0].startupProbe", startup,
                         f"never succeeded against the server these args start "
                         f"(exit status {server.process.poll()}); server log:\n"
                         f"{server.output()[-3000:]}")
            return
        print(f"test_manifests: live {label}: startupProbe {describe_probe(startup)} "
              f"passed")
        for name in ("readinessProbe", "livenessProbe"):
            if not run_probe(c[name], port_map):
                findings.add(dep.origin, obj, f"containers[0].{name}", c[name],
                             "fails against the running, warmed-up server")
            else:
                print(f"test_manifests: live {label}: {name} {describe_probe(c[name])} passed")
        check_scrape(resources, port_map, findings)
        tls_env = {}
        if values.get("tls_cert_file"):
            tls_env["GCVLA_HEALTH_TLS_CA_FILE"] = os.path.join(live.pki(), "ca.pem")
            if grpc_health(grpc_port, 2.0):
                findings.add(dep.origin, obj, "args --tls_cert_file", values["tls_cert_file"],
                             "a plaintext health check succeeded: the port is not TLS")
        rc, err = healthcheck(f"127.0.0.1:{grpc_port}", os.path.dirname(binaries.client), tls_env)
        if rc != 0:
            findings.add("deploy/docker/healthcheck.sh", label, "exit", rc,
                         f"unhealthy against a SERVING server: {err}")
        check_drain(server, c, values, port_map, dep, findings)
    finally:
        server.stop()


def check_scrape(resources, port_map, findings):
    wanted = set(adapter_rule_names().values())
    for pm in by_kind(resources, "PodMonitor"):
        for ep in (pm.doc.get("spec") or {}).get("podMetricsEndpoints") or []:
            url = f"http://127.0.0.1:{port_map[ep['port']]}{ep.get('path', '/metrics')}"
            status, text = http_status(url, 3.0)
            if status != 200:
                findings.add(pm.origin, f"PodMonitor/{pm.name}", "podMetricsEndpoints",
                             ep, f"GET answered {status}")
                continue
            exported = set(re.findall(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)[ {]", text, re.M))
            for series in sorted(wanted - exported):
                findings.add("deploy/k8s/prometheus-adapter/rules.yaml", "rules",
                             "seriesQuery", series, "the server's /metrics has no such series")


def check_drain(server, c, values, port_map, dep, findings):
    obj = f"Deployment/{dep.name}"
    grace = float(values.get("grace_period_s", "10"))
    started = time.monotonic()
    server.process.send_signal(signal.SIGTERM)
    if not poll(lambda: not run_probe(c["readinessProbe"], port_map)
                or server.process.poll() is not None, 5.0, 0.1):
        findings.add(dep.origin, obj, "containers[0].readinessProbe", c["readinessProbe"],
                     "still succeeds 5 s after SIGTERM: the pod would keep traffic while draining")
    try:
        rc = server.process.wait(timeout=grace + 10)
    except subprocess.TimeoutExpired:
        rc = None
    elapsed = time.monotonic() - started
    if rc != 0 or elapsed > grace + 2:
        findings.add(dep.origin, obj, "args --grace_period_s", grace,
                     f"SIGTERM with no calls in flight: exit {rc} after {elapsed:.1f} s")


def live_dockerfile(binaries, live, facts, findings):
    """ENTRYPOINT + CMD as the image runs them; then its HEALTHCHECK."""
    server_flags = helpfull_flags(binaries.server)
    values = parse_flag_args(facts["argv"][1:], "deploy/docker/Dockerfile",
                             "ENTRYPOINT + CMD", "args", server_flags, findings)
    grpc_port, metrics_port = free_port(), free_port()
    argv = [binaries.server] + local_argv(values, live, {}, grpc_port, metrics_port)
    server = Server(argv, os.path.join(live.tmp, "dockerfile.log"))
    address = f"127.0.0.1:{grpc_port}"
    try:
        if not poll(lambda: grpc_health(grpc_port, 1.0), 120, 0.5):
            findings.add("deploy/docker/Dockerfile", "ENTRYPOINT + CMD", "argv", facts["argv"],
                         f"the server never turned SERVING:\n{server.output()[-3000:]}")
            return
        rc, err = healthcheck(address, os.path.dirname(binaries.client))
        if rc != 0:
            findings.add("deploy/docker/Dockerfile", "HEALTHCHECK", "exit", rc,
                         f"unhealthy against a SERVING server: {err}")
        server.process.send_signal(signal.SIGTERM)
        server.process.wait(timeout=30)
        rc, _ = healthcheck(address, os.path.dirname(binaries.client))
        if rc == 0:
            findings.add("deploy/docker/Dockerfile", "HEALTHCHECK", "exit", rc,
                         "healthy with the server stopped")
    finally:
        server.stop()


def live_placeholders(label, resources, binaries, live, findings):
    """The example Secrets' placeholder values must stop the server."""
    server_flags = helpfull_flags(binaries.server)
    invocation = server_invocation(resources, Findings(), server_flags, label)
    if invocation is None:
        return
    dep, c, values, env = invocation
    spec = k8s_resolve.pod_spec(dep.doc)
    examples = {}
    for path in k8s_resolve.yaml_files(K8S_DIR):
        if path.endswith(".example.yaml"):
            for d in k8s_resolve.load_documents(path):
                if d.get("kind") == "Secret":
                    examples[d["metadata"]["name"]] = (os.path.relpath(path, REPO), d)
    groups = {}
    for flag in FILE_FLAGS:
        if not values.get(flag):
            continue
        _, volume, inner = secret_mount(spec, c, values[flag])
        secret = ((volume or {}).get("secret") or {})
        key = next((it["key"] for it in secret.get("items") or [] if it.get("path") == inner), inner)
        if secret.get("secretName") in examples:
            source, doc = examples[secret["secretName"]]
            content = (doc.get("stringData") or {}).get(key)
            if content is not None:
                groups.setdefault(secret["secretName"], (source, {}))[1][flag] = content
    for name, (source, placeholders) in sorted(groups.items()):
        grpc_port, metrics_port = free_port(), free_port()
        argv = [binaries.server] + local_argv(values, live, secret_modes(spec, c, values),
                                          grpc_port, metrics_port, placeholders)
        server = Server(argv, os.path.join(live.tmp, f"placeholder-{name}.log"))
        try:
            # Refused: the server exits; accepted: it turns ready.
            poll(lambda: server.process.poll() is not None or http_status(
                f"http://127.0.0.1:{metrics_port}/readyz", 1.0)[0] == 200, 90, 0.3)
            rc = server.process.poll()
        finally:
            server.stop()
        out = server.output()
        if rc in (0, None) or not any(f in out for f in placeholders):
            findings.add(source, f"Secret/{name}", "stringData", sorted(placeholders),
                         f"the placeholder did not stop the server at start-up "
                         f"(exit {rc}, expected a refusal naming --{', --'.join(placeholders)}): "
                         f"{out[-800:]}")


def test_the_server_serves_as_the_manifests_start_it(
        server_binary, client_binary, model_binary, tmp_path):
    binaries = Binaries(server_binary, client_binary, model_binary)
    static = Findings()
    server_flags = helpfull_flags(binaries.server)
    facts = dockerfile_facts(static, server_flags, helpfull_flags(binaries.client))
    rendered = render_all(static)
    static.check("test_manifests: live checks (manifests do not parse; see "
                 "test_manifests.py)")
    findings = Findings()
    live = LiveEnvironment(str(tmp_path), binaries.model_tool,
                           facts["model_dir"])
    live_dockerfile(binaries, live, facts, findings)
    for label, resources in rendered.items():
        findings.context = label
        started = time.monotonic()
        live_deployment(label, resources, binaries, live, findings)
        live_placeholders(label, resources, binaries, live, findings)
        print(f"test_manifests: live {label}: {time.monotonic() - started:.1f} s")
    findings.check("test_manifests: live checks")
