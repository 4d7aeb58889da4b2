"""The deploy files' hardening (issue 28 item 7), checked with the tools
that judge it: the systemd unit's sandbox by `systemd-analyze security`
(its exposure score held to the one docs/DEPLOY.md reports) and by its
directives; the base's NetworkPolicy against the Deployment it guards; the
closed-network warning; the digest pins; nginx's limits against the
server's own defaults (read from `gcvla_server --helpfull`) and by
`nginx -t`.

    GCVLA_SERVER_BINARY=build/server/gcvla_server \\
        /usr/bin/python3 -m pytest -q tests/deploy/test_hardening.py
"""

import os
import re
import shutil
import subprocess
import sys
import tempfile

import pytest
import yaml

from nginx_test_config import nginx_config

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))

UNIT = os.path.join(REPO, "deploy/systemd/gcvla-serve.service")
NGINX = os.path.join(REPO, "deploy/nginx/gcvla-grpc.conf")
BASE = os.path.join(REPO, "deploy/k8s/base")
OVERLAY = os.path.join(REPO, "deploy/k8s/overlays/example")
DOCKERFILE = os.path.join(REPO, "deploy/docker/Dockerfile")
# The exposure docs/DEPLOY.md reports for the unit; a change that raises it
# must say so there.
MAX_EXPOSURE = 1.4


def unit_directives():
    """[Service] directive -> [values], continuation lines joined."""
    directives, section, logical = {}, None, ""
    with open(UNIT) as f:
        for line in f.read().splitlines():
            if not logical and (not line.strip() or line.startswith("#")):
                continue
            if line.rstrip().endswith("\\"):
                logical += line.rstrip()[:-1] + " "
                continue
            logical += line
            if logical.startswith("["):
                section = logical.strip("[] ")
            elif section == "Service":
                key, _, value = logical.partition("=")
                directives.setdefault(key.strip(), []).append(value.strip())
            logical = ""
    return directives


def server_defaults():
    """flag -> default, from the built server's --helpfull."""
    binary = os.environ.get("GCVLA_SERVER_BINARY",
                            os.path.join(REPO, "build/server/gcvla_server"))
    assert os.access(binary, os.X_OK), f"{binary}: no server binary"
    text = subprocess.run([binary, "--helpfull"], capture_output=True,
                          text=True, timeout=60).stdout
    return dict(re.findall(r"--(\w+) \(.*?\);\s+default: \"?([^\";)]*)\"?;",
                           text, re.S))


def test_unit_sets_every_required_directive():
    d = unit_directives()
    for key, value in {"PrivateDevices": "yes", "ProtectKernelTunables": "yes",
                       "ProtectKernelModules": "yes", "ProtectKernelLogs": "yes",
                       "RestrictNamespaces": "yes", "UMask": "0077",
                       "ProtectSystem": "strict", "NoNewPrivileges": "yes",
                       "CapabilityBoundingSet": ""}.items():
        assert d.get(key) == [value], f"{key}={d.get(key)}, want {value!r}"
    for key in ("MemoryMax", "LimitNOFILE", "TasksMax"):
        assert d.get(key) and d[key][0] not in ("", "infinity"), key
    families = set(d["RestrictAddressFamilies"][0].split())
    assert families <= {"AF_INET", "AF_INET6", "AF_UNIX"}, families
    assert "@system-service" in d["SystemCallFilter"], d["SystemCallFilter"]


def test_rollout_log_dir_is_the_one_writable_path():
    d = unit_directives()
    flags = dict(re.findall(r"--(\w+)=(\S+)", d["ExecStart"][0]))
    log_dir = flags["rollout_log_dir"]
    assert d["ReadWritePaths"] == [log_dir]
    # systemd creates it (StateDirectory= is relative to /var/lib), owned
    # by the service user, before the server starts.
    assert d["StateDirectory"] == [os.path.relpath(log_dir, "/var/lib")]
    # Every secret file is one the server can read under the sandbox.
    for flag in ("tls_key_file", "auth_token_file", "state_key_file"):
        assert not flags[flag].startswith(("/home", "/root", "/tmp")), flag


def test_systemd_analyze_security_scores_the_unit():
    tool = shutil.which("systemd-analyze")
    assert tool, "systemd-analyze missing (deploy/install-deps.sh: systemd)"
    result = subprocess.run([tool, "security", "--offline=true", UNIT],
                            capture_output=True, text=True, timeout=60,
                            cwd=tempfile.gettempdir())
    match = re.search(r"Overall exposure level for gcvla-serve.service: "
                      r"([0-9.]+)", result.stdout)
    assert match, result.stdout + result.stderr
    exposure = float(match.group(1))
    print(f"systemd-analyze security: exposure {exposure}")
    assert exposure <= MAX_EXPOSURE, result.stdout


def load(path):
    with open(path) as f:
        return [doc for doc in yaml.safe_load_all(f) if doc]


def test_base_admits_only_the_proxy_and_prometheus():
    kustomization = load(os.path.join(BASE, "kustomization.yaml"))[0]
    assert "networkpolicy.yaml" in kustomization["resources"]
    policy = load(os.path.join(BASE, "networkpolicy.yaml"))[0]
    deployment = load(os.path.join(BASE, "deployment.yaml"))[0]
    pod_labels = deployment["spec"]["template"]["metadata"]["labels"]
    selector = policy["spec"]["podSelector"]["matchLabels"]
    assert selector.items() <= pod_labels.items()
    assert policy["spec"]["policyTypes"] == ["Ingress"]
    ports = {p["name"] for p in
             deployment["spec"]["template"]["spec"]["containers"][0]["ports"]}
    admitted = {}
    for rule in policy["spec"]["ingress"]:
        assert rule.get("from"), f"a rule without `from` admits all: {rule}"
        for port in rule["ports"]:
            assert port["port"] in ports, port
            admitted[port["port"]] = rule["from"]
    assert set(admitted) == {"grpc", "metrics"}
    proxy = admitted["grpc"][0]["podSelector"]["matchLabels"]
    assert proxy == {"app.kubernetes.io/name": "gcvla-proxy"}
    prometheus = admitted["metrics"][0]
    assert prometheus["podSelector"]["matchLabels"] == {
        "app.kubernetes.io/name": "prometheus"}
    assert "namespaceSelector" in prometheus


def test_base_says_loudly_it_is_for_a_closed_network():
    with open(os.path.join(BASE, "kustomization.yaml")) as f:
        assert "FOR A CLOSED NETWORK ONLY" in f.read()
    deployment = load(os.path.join(BASE, "deployment.yaml"))[0]
    args = deployment["spec"]["template"]["spec"]["containers"][0]["args"]
    assert not any(a.startswith(("--tls_", "--auth_token_file"))
                   for a in args), "the base is the plaintext one"
    note = deployment["metadata"]["annotations"][
        "gcvla.dev/transport-security"]
    assert "closed network only" in note


def test_images_are_pinned_where_the_build_can_pin_them():
    overlay = load(os.path.join(OVERLAY, "kustomization.yaml"))[0]
    (image,) = overlay["images"]
    assert re.fullmatch(r"sha256:[0-9a-f]{64}", image["digest"]), image
    assert "newTag" not in image, "a tag next to a digest is ignored"
    with open(DOCKERFILE) as f:
        text = f.read()
    bases = re.findall(r"^FROM (\S+)", text, re.M)
    assert len(bases) == 2
    if not all("@sha256:" in b for b in bases):
        # Not pinned: the file must say why and how (no registry here).
        assert "no registry is" in text and "RepoDigests" in text


def nginx_directives(text):
    return re.findall(r"^\s*([a-z_0-9]+)\s+([^;{]*);", text, re.M)


def test_nginx_limits_match_the_server():
    defaults = server_defaults()
    with open(NGINX) as f:
        text = f.read()
    d = {}
    for key, value in nginx_directives(text):
        d.setdefault(key, []).append(value.strip())
    assert d["http2_max_concurrent_streams"] == [
        defaults["max_concurrent_streams"]]
    # An idle stream: the server closes it first, with its own status
    # (--stream_idle_timeout_s), and nginx gives up on it within 10 s more.
    stream_idle_s = float(defaults["stream_idle_timeout_s"])
    for key in ("grpc_read_timeout", "client_body_timeout",
                "grpc_send_timeout", "send_timeout"):
        (value,) = d[key]
        assert value.endswith("s"), (key, value)
        assert stream_idle_s < int(value[:-1]) <= stream_idle_s + 10, (
            key, value, stream_idle_s)
    # A client connection without streams: the server's idle bound.
    idle_s = int(defaults["max_connection_idle_s"])
    assert f"{idle_s}s" in d["keepalive_timeout"], d["keepalive_timeout"]
    zones = {re.search(r"zone=(\w+)", z).group(1)
             for z in d["limit_req_zone"] + d["limit_conn_zone"]}
    used = {v.split()[0] for v in d["limit_conn"]} | {
        re.search(r"zone=(\w+)", v).group(1) for v in d["limit_req"]}
    assert zones == used and len(used) == 2, (zones, used)


def test_nginx_accepts_the_config():
    nginx = shutil.which("nginx") or "/usr/sbin/nginx"
    assert os.access(nginx, os.X_OK), "nginx missing (deploy/install-deps.sh)"
    with tempfile.TemporaryDirectory() as directory:
        path = os.path.join(directory, "nginx.conf")
        with open(path, "w") as f:
            f.write(nginx_config(["127.0.0.1:1"], 1, directory))
        result = subprocess.run([nginx, "-t", "-c", path], capture_output=True,
                                text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "obsolete" not in result.stderr, result.stderr


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
