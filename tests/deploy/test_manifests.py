#!/usr/bin/python3
"""deploy/k8s and deploy/docker checked against the real gcvla_server's flags.

  test_manifests.py static --server BIN --client BIN
      parses every YAML under deploy/k8s, resolves each kustomization (base,
      overlays) with k8s_resolve.py, and checks the rendered objects and
      deploy/docker/Dockerfile: every flag exists in `--helpfull`, ConfigMap
      keys exist and are used, probes and Services point at declared ports
      that match --listen / --metrics_address, Secret mounts cover every
      file flag with a mode the server accepts, HPA, PDB and PodMonitor
      select the Deployment's pods, the security context is the hardened one.
  test_manifests.py kustomize
      the hand resolution equals `kubectl kustomize` / `kustomize build`
      (exit 77, skipped, when neither is installed).

test_manifests_live.py starts the server with the same arguments. Every
failure names the manifest, the object, the field and the value.
Stdlib + PyYAML (Debian's /usr/bin/python3).
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import k8s_resolve  # noqa: E402

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
K8S_DIR = os.path.join(REPO, "deploy", "k8s")
DOCKER_DIR = os.path.join(REPO, "deploy", "docker")
DOCKERFILE = os.path.join(DOCKER_DIR, "Dockerfile")
ADAPTER_RULES = os.path.join(K8S_DIR, "prometheus-adapter", "rules.yaml")
SKIPPED = 77

# Flags whose value is a file the server reads at start-up (docs/SECURITY.md).
FILE_FLAGS = ("tls_cert_file", "tls_key_file", "tls_client_ca_file",
              "auth_token_file", "state_key_file")
TLS_FLAGS = ("tls_cert_file", "tls_key_file", "tls_client_ca_file")
# What the metrics side port serves (docs/METRICS.md); `live` GETs them.
SIDE_PORT_PATHS = ("/metrics", "/healthz", "/readyz")
WILDCARD_HOSTS = ("0.0.0.0", "[::]", "::")


class Findings:
    """Collects failures; each names manifest, object, field and value."""

    def __init__(self):
        self.items = []
        self.context = ""  # the kustomization being checked, when any

    def add(self, origin, obj, field, value, message):
        where = f"[{self.context}] " if self.context else ""
        self.items.append(f"{where}{origin}: {obj}: {field} = {value!r}: {message}")

    def report(self, what):
        if not self.items:
            print(f"test_manifests: {what}: OK")
            return 0
        print(f"test_manifests: {what}: {len(self.items)} problem(s):")
        for item in self.items:
            print("  - " + item)
        return 1


# ---- the binaries' flags ----------------------------------------------------

def helpfull_flags(binary):
    """{flag: default text} from `binary --helpfull` (which exits 1)."""
    out = subprocess.run([binary, "--helpfull"], capture_output=True,
                         text=True, timeout=60).stdout
    flags, current = {}, None
    for line in out.splitlines():
        m = re.match(r"^    --([A-Za-z0-9_]+) \(", line)
        if m:
            current = m.group(1)
            flags[current] = ""
        if current:
            d = re.search(r"default: (.*?);", line)
            if d:
                flags[current] = d.group(1).strip('"')
    if "listen" not in flags and "address" not in flags:
        raise SystemExit(f"{binary} --helpfull listed no known flag:\n{out[:2000]}")
    return flags


def known_flag(name, flags):
    if name in flags:
        return True
    # absl: --noFLAG sets a boolean FLAG to false.
    return name.startswith("no") and flags.get(name[2:]) in ("true", "false")


def host_port(address):
    host, _, port = address.rpartition(":")
    return host, int(port) if port.isdigit() else None


# ---- the Dockerfile ---------------------------------------------------------

def parse_dockerfile(path):
    """[(stage base image, stage alias, [(INSTRUCTION, rest, line)])]."""
    stages, logical, start = [], "", 0
    with open(path) as f:
        lines = f.read().splitlines()
    instructions = []
    for number, line in enumerate(lines, 1):
        if not logical and (not line.strip() or line.lstrip().startswith("#")):
            continue
        if logical and line.lstrip().startswith("#"):
            continue  # comment lines inside a continuation are dropped
        if not logical:
            start = number
        if line.rstrip().endswith("\\"):
            logical += line.rstrip()[:-1] + " "
            continue
        logical += line
        keyword, _, rest = logical.strip().partition(" ")
        instructions.append((keyword.upper(), rest.strip(), start))
        logical = ""
    for keyword, rest, number in instructions:
        if keyword == "FROM":
            parts = rest.split()
            alias = parts[2] if len(parts) >= 3 and parts[1].upper() == "AS" else None
            stages.append((parts[0], alias, []))
        elif stages:
            stages[-1][2].append((keyword, rest, number))
    return stages


def exec_form(rest, where, findings):
    try:
        argv = json.loads(rest)
    except json.JSONDecodeError:
        argv = None
    if not isinstance(argv, list) or not all(isinstance(a, str) for a in argv):
        findings.add("deploy/docker/Dockerfile", where, "form", rest,
                     "must be the JSON exec form [\"...\"] (a shell form runs "
                     "under /bin/sh, which would be PID 1 and swallow SIGTERM)")
        return []
    return argv


def parse_flag_args(args, origin, obj, field, flags, findings):
    """{flag: value} from `--flag=value` arguments; reports unknown ones."""
    values = {}
    for i, arg in enumerate(args):
        m = re.match(r"^--([A-Za-z0-9_]+)(?:=(.*))?$", arg, re.S)
        if not m:
            findings.add(origin, obj, f"{field}[{i}]", arg,
                         "not a --flag=value argument")
            continue
        name, value = m.group(1), m.group(2)
        if not known_flag(name, flags):
            findings.add(origin, obj, f"{field}[{i}]", arg,
                         f"--{name} is not a gcvla_server flag (not in --helpfull)")
            continue
        if value is None:
            if flags.get(name) not in ("true", "false"):
                findings.add(origin, obj, f"{field}[{i}]", arg,
                             "write --flag=value in one argument (the next "
                             "argument would be read as its value)")
            value = "true"
        if name in values:
            findings.add(origin, obj, f"{field}[{i}]", arg,
                         f"--{name} is given twice (the last one wins silently)")
        values[name] = value
    return values


def dockerfile_facts(findings, server_flags, client_flags):
    """Checks the Dockerfile; returns what the manifests must agree with."""
    origin = "deploy/docker/Dockerfile"
    stages = parse_dockerfile(DOCKERFILE)
    facts = {"uid": None, "ports": set(), "argv": [], "model_dir": None,
             "healthcheck": []}
    if len(stages) < 2:
        findings.add(origin, "FROM", "stages", len(stages),
                     "expected a builder stage and a runtime stage")
        return facts
    if not stages[0][0].startswith("debian:bookworm"):
        findings.add(origin, "FROM (builder)", "image", stages[0][0],
                     "the builder must be Debian bookworm (deploy/install-deps.sh)")
    if stages[-1][0] != "debian:bookworm-slim":
        findings.add(origin, "FROM (runtime)", "image", stages[-1][0],
                     "the runtime stage must be debian:bookworm-slim")
    check_builder_copies(stages[0], findings)
    final = {}
    for keyword, rest, _ in stages[-1][2]:
        final.setdefault(keyword, []).append(rest)
    user = (final.get("USER") or [""])[-1]
    uid = user.split(":")[0]
    if not uid.isdigit() or int(uid) == 0:
        findings.add(origin, "USER", "uid", user,
                     "must be a numeric non-root uid (Kubernetes' runAsNonRoot "
                     "cannot verify a user name)")
    else:
        facts["uid"] = int(uid)
    for rest in final.get("EXPOSE", []):
        for port in rest.split():
            facts["ports"].add(int(port.split("/")[0]))
    entrypoint = exec_form((final.get("ENTRYPOINT") or ["[]"])[-1], "ENTRYPOINT", findings)
    cmd = exec_form((final.get("CMD") or ["[]"])[-1], "CMD", findings)
    argv = entrypoint + cmd
    facts["argv"] = argv
    if not argv or argv[0] != "/usr/local/bin/gcvla_server":
        findings.add(origin, "ENTRYPOINT", "[0]", argv[:1],
                     "must run /usr/local/bin/gcvla_server (where build.sh stages it)")
        return facts
    values = parse_flag_args(argv[1:], origin, "ENTRYPOINT + CMD", "args",
                             server_flags, findings)
    ports = {}
    for flag in ("listen", "metrics_address"):
        host, port = host_port(values.get(flag, server_flags.get(flag, "")))
        ports[flag] = port
        if host not in WILDCARD_HOSTS:
            findings.add(origin, "ENTRYPOINT", f"--{flag}", values.get(flag),
                         "must listen on all interfaces (0.0.0.0): the default "
                         "is loopback, unreachable through a published port")
        if port not in facts["ports"]:
            findings.add(origin, "EXPOSE", "ports", sorted(facts["ports"]),
                         f"--{flag} port {port} is not EXPOSEd")
    extra = facts["ports"] - set(ports.values())
    if extra:
        findings.add(origin, "EXPOSE", "ports", sorted(extra),
                     "EXPOSEd but no server flag listens there")
    facts["model_dir"] = values.get("model_dir", "")
    with open(os.path.join(DOCKER_DIR, "build.sh")) as f:
        staged = f.read()
    if not facts["model_dir"]:
        findings.add(origin, "CMD", "--model_dir", "",
                     "empty: the embedded model writes its package to $TMPDIR "
                     "first, which a read-only root filesystem refuses")
    elif "$rootfs" + facts["model_dir"] not in staged:
        findings.add(origin, "CMD", "--model_dir", facts["model_dir"],
                     "build.sh stages no package there")
    check_healthcheck(final, ports["listen"], facts, client_flags, findings)
    return facts


def check_builder_copies(builder, findings):
    """Every source folder CMake adds is copied, and not .dockerignored."""
    import fnmatch
    origin = "deploy/docker/Dockerfile"
    copied = set()
    for keyword, rest, _ in builder[2]:
        if keyword == "COPY" and not rest.startswith("--from"):
            copied.update(p.rstrip("/") for p in rest.split()[:-1])
    with open(os.path.join(REPO, "CMakeLists.txt")) as f:
        subdirs = re.findall(r"^\s*add_subdirectory\((\w+)\)", f.read(), re.M)
    for sub in subdirs:
        if sub != "tests" and sub not in copied:
            findings.add(origin, "COPY (builder)", "sources", sorted(copied),
                         f"CMakeLists.txt adds {sub}/, which is not copied: the "
                         f"image build would fail at configure")
    ignore = os.path.join(DOCKER_DIR, "Dockerfile.dockerignore")
    patterns = []
    if os.path.exists(ignore):
        with open(ignore) as f:
            patterns = [l.strip() for l in f if l.strip() and not l.startswith("#")]
    for path in sorted(copied):
        files = [path] if os.path.isfile(os.path.join(REPO, path)) else [
            os.path.relpath(os.path.join(d, n), REPO)
            for d, _, names in os.walk(os.path.join(REPO, path)) for n in names]
        for file in files:
            for pattern in patterns:
                parts = file.split("/")
                prefixes = ["/".join(parts[:i]) for i in range(1, len(parts) + 1)]
                if any(fnmatch.fnmatchcase(p, pattern) for p in prefixes):
                    findings.add("deploy/docker/Dockerfile.dockerignore", "pattern",
                                 pattern, file, "drops a file the builder COPYs")


def check_healthcheck(final, listen_port, facts, client_flags, findings):
    origin = "deploy/docker/Dockerfile"
    rest = (final.get("HEALTHCHECK") or [""])[-1]
    if " CMD " not in " " + rest:
        findings.add(origin, "HEALTHCHECK", "CMD", rest, "missing")
        return
    argv = exec_form(rest.split("CMD", 1)[1].strip(), "HEALTHCHECK CMD", findings)
    facts["healthcheck"] = argv
    if argv[:1] != ["/usr/local/bin/gcvla-healthcheck"]:
        findings.add(origin, "HEALTHCHECK", "CMD[0]", argv[:1],
                     "must be /usr/local/bin/gcvla-healthcheck (build.sh stages "
                     "deploy/docker/healthcheck.sh there)")
    elif len(argv) > 1 and host_port(argv[1])[1] != listen_port:
        findings.add(origin, "HEALTHCHECK", "CMD[1]", argv[1],
                     f"checks a port other than --listen's {listen_port}")
    with open(os.path.join(DOCKER_DIR, "healthcheck.sh")) as f:
        script = f.read()
    # The gcvla_client flags the script passes (its args=(...) lines).
    used = set()
    for line in script.splitlines():
        if re.search(r"\bargs\+?=\(", line):
            used.update(re.findall(r"--([a-z_]+)", line))
    if not used:
        findings.add("deploy/docker/healthcheck.sh", "gcvla_client", "args", "",
                     "no args=(...) line with gcvla_client flags found")
    for flag in sorted(used):
        if flag not in client_flags:
            findings.add("deploy/docker/healthcheck.sh", "gcvla_client", "flag",
                         "--" + flag, "not a gcvla_client flag (not in --helpfull)")


# ---- a rendered kustomization ----------------------------------------------

def by_kind(resources, kind):
    return [r for r in resources if r.kind == kind]


def selects(selector_labels, pod_labels):
    return bool(selector_labels) and all(
        pod_labels.get(k) == v for k, v in selector_labels.items())


def cpu_cores(quantity):
    q = str(quantity)
    return float(q[:-1]) / 1000 if q.endswith("m") else float(q)


def expand_env(args, env, origin, obj, findings, field):
    """Kubernetes' $(VAR) expansion; an undefined VAR stays literal (an error)."""
    out = []
    for i, arg in enumerate(args):
        def substitute(m):
            if m.group(0) == "$$":
                return "$"
            if m.group(1) in env:
                return env[m.group(1)]
            findings.add(origin, obj, f"{field}[{i}]", arg,
                         f"$({m.group(1)}) is defined by no env/envFrom entry: "
                         f"the server would get it literally")
            return m.group(0)
        out.append(re.sub(r"\$\$|\$\(([A-Za-z_][A-Za-z0-9_]*)\)", substitute, arg))
    return out


def container_env(container, configmaps, origin, obj, findings, used_keys):
    env = {}
    for i, source in enumerate(container.get("envFrom") or []):
        ref = source.get("configMapRef")
        if not ref:
            continue
        cm = configmaps.get(ref.get("name"))
        if cm is None:
            findings.add(origin, obj, f"envFrom[{i}].configMapRef.name",
                         ref.get("name"), "no such ConfigMap in this kustomization")
            continue
        for key, value in (cm.doc.get("data") or {}).items():
            env[source.get("prefix", "") + key] = str(value)
            used_keys.setdefault(ref["name"], set())
    for i, entry in enumerate(container.get("env") or []):
        name = entry.get("name")
        if "value" in entry:
            env[name] = expand_env([str(entry["value"])], env, origin, obj,
                                   findings, f"env[{i}].value")[0]
        ref = (entry.get("valueFrom") or {}).get("configMapKeyRef")
        if ref:
            cm = configmaps.get(ref.get("name"))
            data = (cm.doc.get("data") or {}) if cm else None
            if data is None or ref.get("key") not in data:
                findings.add(origin, obj, f"env[{i}].valueFrom.configMapKeyRef",
                             f"{ref.get('name')}/{ref.get('key')}",
                             "no such ConfigMap key: the pod would not start")
            else:
                env[name] = str(data[ref["key"]])
                used_keys.setdefault(ref["name"], set()).add(ref["key"])
    return env


def server_invocation(resources, findings, server_flags, label):
    """(Deployment, container, {flag: value}, env) of the rendered set."""
    deployments = by_kind(resources, "Deployment")
    if len(deployments) != 1:
        findings.add(label, "Deployment", "count", len(deployments), "expected one")
        return None
    dep = deployments[0]
    obj = f"Deployment/{dep.name}"
    spec = k8s_resolve.pod_spec(dep.doc) or {}
    containers = spec.get("containers") or []
    if len(containers) != 1:
        findings.add(dep.origin, obj, "containers", len(containers), "expected one")
        return None
    c = containers[0]
    configmaps = {r.name: r for r in by_kind(resources, "ConfigMap")}
    used_keys = {}
    env = container_env(c, configmaps, dep.origin, obj, findings, used_keys)
    args = expand_env([str(a) for a in c.get("args") or []], env, dep.origin,
                      obj, findings, "containers[0].args")
    # Which ConfigMap keys the args (and env values) actually reference.
    raw = " ".join(str(a) for a in c.get("args") or [])
    for source in c.get("envFrom") or []:
        name = (source.get("configMapRef") or {}).get("name")
        if name in configmaps:
            for key in (configmaps[name].doc.get("data") or {}):
                if f"$({source.get('prefix', '')}{key})" in raw:
                    used_keys.setdefault(name, set()).add(key)
    for name, cm in configmaps.items():
        for key in sorted(set(cm.doc.get("data") or {}) - used_keys.get(name, set())):
            findings.add(cm.origin, f"ConfigMap/{name}", f"data.{key}",
                         cm.doc["data"][key],
                         "referenced by no $(KEY) in the Deployment's args nor "
                         "by a configMapKeyRef: setting it changes nothing")
    command = c.get("command") or []
    if command != ["/usr/local/bin/gcvla_server"]:
        findings.add(dep.origin, obj, "containers[0].command", command,
                     "must be [/usr/local/bin/gcvla_server] (the image's binary)")
    values = parse_flag_args(args, dep.origin, obj, "containers[0].args",
                             server_flags, findings)
    return dep, c, values, env


def check_rendered(label, resources, facts, server_flags, example_secrets, findings):
    for r in resources:
        for field in ("apiVersion", "kind"):
            if not r.doc.get(field):
                findings.add(r.origin, repr(r), field, None, "missing")
        if not (r.doc.get("metadata") or {}).get("name"):
            findings.add(r.origin, repr(r), "metadata.name", None, "missing")
    invocation = server_invocation(resources, findings, server_flags, label)
    if invocation is None:
        return
    dep, c, values, env = invocation
    obj = f"Deployment/{dep.name}"
    spec = k8s_resolve.pod_spec(dep.doc)
    pod_labels = (dep.doc["spec"]["template"].get("metadata") or {}).get("labels") or {}
    if not selects((dep.doc["spec"].get("selector") or {}).get("matchLabels"), pod_labels):
        findings.add(dep.origin, obj, "spec.selector.matchLabels",
                     dep.doc["spec"].get("selector"), "does not select the pod template's labels")
    ports = {p.get("name"): p.get("containerPort") for p in c.get("ports") or []}
    numbers = set(ports.values())
    listen = {}
    for flag, port_name in (("listen", "grpc"), ("metrics_address", "metrics")):
        host, port = host_port(values.get(flag, server_flags.get(flag, "")))
        listen[flag] = port
        if host not in WILDCARD_HOSTS:
            findings.add(dep.origin, obj, f"args --{flag}", values.get(flag),
                         "must listen on all interfaces: the kubelet's probes, "
                         "Services and Prometheus connect to the pod IP")
        if ports.get(port_name) != port:
            findings.add(dep.origin, obj, f"containers[0].ports[{port_name}]",
                         ports.get(port_name),
                         f"must be declared, named {port_name}, = --{flag} port {port}")
    if facts["ports"] and numbers != facts["ports"]:
        findings.add(dep.origin, obj, "containers[0].ports", sorted(numbers),
                     f"differ from the image's EXPOSE {sorted(facts['ports'])}")
    tls = any(values.get(f) for f in TLS_FLAGS)
    check_probes(dep, c, ports, listen, tls, findings)
    check_resources(dep, c, values, env, findings)
    check_security(dep, spec, c, facts, findings)
    check_secret_files(dep, spec, c, values, example_secrets, findings)
    check_lifecycle(dep, spec, c, values, findings)
    if values.get("model_dir", "") == "":
        findings.add(dep.origin, obj, "args --model_dir", values.get("model_dir"),
                     "empty: the embedded model writes its package to $TMPDIR "
                     "first, which readOnlyRootFilesystem refuses")
    elif facts["model_dir"] and values["model_dir"].startswith("/opt/gcvla") \
            and values["model_dir"] != facts["model_dir"]:
        findings.add(dep.origin, obj, "args --model_dir", values["model_dir"],
                     f"the image holds only {facts['model_dir']}")
    check_services(resources, pod_labels, ports, findings)
    check_scaling(resources, dep, pod_labels, findings)
    check_monitoring(resources, pod_labels, ports, listen, findings)


def probe_target(probe, ports):
    """('grpc', port) or ('http', port, path) or (kind, None)."""
    if "grpc" in probe:
        return ("grpc", probe["grpc"].get("port"))
    if "httpGet" in probe:
        port = probe["httpGet"].get("port")
        return ("http", ports.get(port, port), probe["httpGet"].get("path", "/"))
    return (next(iter(set(probe) & {"tcpSocket", "exec"}), "none"), None)


def check_probes(dep, c, ports, listen, tls, findings):
    obj = f"Deployment/{dep.name}"
    for name in ("startupProbe", "readinessProbe", "livenessProbe"):
        probe = c.get(name)
        field = f"containers[0].{name}"
        if not probe:
            findings.add(dep.origin, obj, field, None, "missing")
            continue
        target = probe_target(probe, ports)
        if target[0] == "grpc":
            port = probe["grpc"].get("port")
            if not isinstance(port, int):
                findings.add(dep.origin, obj, f"{field}.grpc.port", port,
                             "the gRPC probe takes a port number, not a name")
            elif port != listen["listen"]:
                findings.add(dep.origin, obj, f"{field}.grpc.port", port,
                             f"is not --listen's port {listen['listen']}")
            if tls:
                findings.add(dep.origin, obj, f"{field}.grpc", probe["grpc"],
                             "the kubelet's gRPC probe connects in plaintext and "
                             "the server has TLS: use httpGet /readyz on the metrics port")
            if name == "livenessProbe":
                findings.add(dep.origin, obj, field, probe,
                             "liveness must not follow readiness (a warming-up or "
                             "draining pod would be killed): httpGet /healthz")
        elif target[0] == "http":
            _, port, path = target
            if port != listen["metrics_address"]:
                findings.add(dep.origin, obj, f"{field}.httpGet.port",
                             probe["httpGet"].get("port"),
                             f"is not the metrics port ({listen['metrics_address']}), "
                             f"the only HTTP port")
            if path not in SIDE_PORT_PATHS:
                findings.add(dep.origin, obj, f"{field}.httpGet.path", path,
                             f"the side port serves only {SIDE_PORT_PATHS}")
            wanted = "/healthz" if name == "livenessProbe" else "/readyz"
            if path != wanted:
                findings.add(dep.origin, obj, f"{field}.httpGet.path", path,
                             f"{name} over HTTP must be {wanted}")
        else:
            findings.add(dep.origin, obj, field, probe,
                         "use a grpc (grpc.health.v1) or httpGet probe")
    startup = c.get("startupProbe") or {}
    budget = startup.get("periodSeconds", 10) * startup.get("failureThreshold", 3)
    if budget < 120:
        findings.add(dep.origin, obj, "containers[0].startupProbe", startup,
                     f"allows {budget} s for model load and warm-up; give >= 120 s")


def check_resources(dep, c, values, env, findings):
    obj = f"Deployment/{dep.name}"
    res = c.get("resources") or {}
    for kind in ("requests", "limits"):
        for resource in ("cpu", "memory"):
            if resource not in (res.get(kind) or {}):
                findings.add(dep.origin, obj, f"containers[0].resources.{kind}.{resource}",
                             None, "missing (the HPA's CPU target needs requests.cpu)")
    threads = values.get("intra_op_threads", "0")
    workers = values.get("num_workers", "1")
    if not threads.isdigit() or int(threads) < 1:
        findings.add(dep.origin, obj, "args --intra_op_threads", threads,
                     "set it (>= 1): 0 sizes libtorch's pool from the node's "
                     "cores, not the container's CPU limit")
        return
    limit = (res.get("limits") or {}).get("cpu")
    if limit is not None and workers.isdigit() and \
            int(workers) * int(threads) > cpu_cores(limit) + 1e-9:
        findings.add(dep.origin, obj, "containers[0].resources.limits.cpu", limit,
                     f"below --num_workers x --intra_op_threads = "
                     f"{workers} x {threads}: the threads would be throttled")
    if "OPENBLAS_NUM_THREADS" in env and env["OPENBLAS_NUM_THREADS"] != "1":
        findings.add(dep.origin, obj, "env OPENBLAS_NUM_THREADS",
                     env["OPENBLAS_NUM_THREADS"],
                     "should be 1: the server runs OpenBLAS on one thread "
                     "(models/compute_threads.h); more only starts idle threads")


def check_security(dep, spec, c, facts, findings):
    obj = f"Deployment/{dep.name}"
    pod = spec.get("securityContext") or {}
    ctr = c.get("securityContext") or {}
    want = [
        ("spec.securityContext.runAsNonRoot", pod.get("runAsNonRoot") or ctr.get("runAsNonRoot"), True),
        ("containers[0].securityContext.readOnlyRootFilesystem", ctr.get("readOnlyRootFilesystem"), True),
        ("containers[0].securityContext.allowPrivilegeEscalation", ctr.get("allowPrivilegeEscalation"), False),
        ("spec.securityContext.seccompProfile.type",
         (pod.get("seccompProfile") or ctr.get("seccompProfile") or {}).get("type"), "RuntimeDefault"),
    ]
    for field, value, expected in want:
        if value != expected:
            findings.add(dep.origin, obj, field, value, f"must be {expected}")
    if "ALL" not in ((ctr.get("capabilities") or {}).get("drop") or []):
        findings.add(dep.origin, obj, "containers[0].securityContext.capabilities.drop",
                     (ctr.get("capabilities") or {}).get("drop"), "must include ALL")
    if ctr.get("privileged"):
        findings.add(dep.origin, obj, "containers[0].securityContext.privileged",
                     True, "must not be privileged")
    uid = ctr.get("runAsUser", pod.get("runAsUser"))
    if facts["uid"] is not None and uid != facts["uid"]:
        findings.add(dep.origin, obj, "spec.securityContext.runAsUser", uid,
                     f"differs from the image's USER {facts['uid']}")


def secret_mount(spec, c, path):
    """(mount, volume, file inside the mount) holding path, or Nones."""
    volumes = {v.get("name"): v for v in spec.get("volumes") or []}
    for m in c.get("volumeMounts") or []:
        root = m.get("mountPath", "").rstrip("/") + "/"
        if path.startswith(root):
            return m, volumes.get(m.get("name")), path[len(root):]
    return None, None, None


def check_secret_files(dep, spec, c, values, example_secrets, findings):
    obj = f"Deployment/{dep.name}"
    pod = spec.get("securityContext") or {}
    volumes = {v.get("name") for v in spec.get("volumes") or []}
    for i, m in enumerate(c.get("volumeMounts") or []):
        if m.get("name") not in volumes:
            findings.add(dep.origin, obj, f"containers[0].volumeMounts[{i}].name",
                         m.get("name"), "no such volume")
    if values.get("tls_cert_file") and not values.get("tls_key_file"):
        findings.add(dep.origin, obj, "args --tls_key_file", None,
                     "--tls_cert_file needs --tls_key_file")
    for flag in FILE_FLAGS:
        path = values.get(flag)
        if not path:
            continue
        field = f"args --{flag}"
        mount, volume, inner = secret_mount(spec, c, path)
        if mount is None or volume is None or "secret" not in volume:
            findings.add(dep.origin, obj, field, path,
                         "is under no volumeMount of a Secret volume")
            continue
        if not mount.get("readOnly"):
            findings.add(dep.origin, obj, f"volumeMounts[{mount['name']}].readOnly",
                         mount.get("readOnly"), "mount Secrets read-only")
        secret = volume["secret"]
        items = secret.get("items")
        mode = secret.get("defaultMode", 0o644)
        key = inner
        if items is not None:
            item = next((it for it in items if it.get("path") == inner), None)
            if item is None:
                findings.add(dep.origin, obj, f"volumes[{volume['name']}].secret.items",
                             [it.get("path") for it in items],
                             f"project no {inner!r}, which --{flag}={path} reads")
                continue
            key, mode = item.get("key"), item.get("mode", mode)
        if mode & 0o007:
            findings.add(dep.origin, obj, f"volumes[{volume['name']}].secret.defaultMode",
                         f"{mode:04o}", f"world-accessible: --{flag} holds a secret "
                         f"(and the server refuses a world-readable --state_key_file)")
        if not (pod.get("fsGroup") is not None and mode & 0o040):
            findings.add(dep.origin, obj, f"volumes[{volume['name']}].secret.defaultMode",
                         f"{mode:04o}", f"files are owned by root: uid "
                         f"{pod.get('runAsUser')} reads --{flag} only through "
                         f"spec.securityContext.fsGroup and a group-readable mode (0440)")
        name = secret.get("secretName")
        known = example_secrets.get(name)
        if known is None:
            findings.add(dep.origin, obj, f"volumes[{volume['name']}].secret.secretName",
                         name, "defined neither in the kustomization nor in a "
                         "*.example.yaml under deploy/k8s: nobody knows its keys")
        elif key not in known:
            findings.add(dep.origin, obj, f"volumes[{volume['name']}] key", key,
                         f"Secret {name} has keys {sorted(known)}")


def prestop_seconds(c):
    pre = (c.get("lifecycle") or {}).get("preStop") or {}
    if "sleep" in pre:
        return int(pre["sleep"].get("seconds", 0))
    command = (pre.get("exec") or {}).get("command") or []
    if len(command) == 2 and command[0].endswith("sleep"):
        return int(command[1])
    return 0


def check_lifecycle(dep, spec, c, values, findings):
    obj = f"Deployment/{dep.name}"
    grace = float(values.get("grace_period_s", "10"))
    sleep = prestop_seconds(c)
    termination = spec.get("terminationGracePeriodSeconds", 30)
    if termination < sleep + grace + 2:
        findings.add(dep.origin, obj, "spec.terminationGracePeriodSeconds", termination,
                     f"must exceed preStop {sleep} s + --grace_period_s {grace:g} s "
                     f"(+2), or SIGKILL cuts the drain short")


def check_services(resources, pod_labels, ports, findings):
    services = by_kind(resources, "Service")
    headless = [s for s in services if (s.doc.get("spec") or {}).get("clusterIP") == "None"]
    cluster_ip = [s for s in services if (s.doc.get("spec") or {}).get("clusterIP") != "None"
                  and (s.doc.get("spec") or {}).get("type", "ClusterIP") == "ClusterIP"]
    if len(headless) != 1 or len(cluster_ip) != 1:
        findings.add("deploy/k8s", "Service", "kinds",
                     [(s.name, (s.doc.get("spec") or {}).get("clusterIP")) for s in services],
                     "expected one headless (clusterIP: None) and one ClusterIP Service")
    for s in services:
        spec = s.doc.get("spec") or {}
        obj = f"Service/{s.name}"
        if not selects(spec.get("selector"), pod_labels):
            findings.add(s.origin, obj, "spec.selector", spec.get("selector"),
                         f"does not select the pods (labels {pod_labels})")
        for i, p in enumerate(spec.get("ports") or []):
            target = p.get("targetPort", p.get("port"))
            if target not in ports and target not in ports.values():
                findings.add(s.origin, obj, f"spec.ports[{i}].targetPort", target,
                             f"no such container port (declared: {ports})")
        if spec.get("clusterIP") == "None" and spec.get("publishNotReadyAddresses"):
            findings.add(s.origin, obj, "spec.publishNotReadyAddresses", True,
                         "clients would dial warming-up and draining pods")


def check_scaling(resources, dep, pod_labels, findings):
    hpas = by_kind(resources, "HorizontalPodAutoscaler")
    if len(hpas) != 1:
        findings.add("deploy/k8s", "HorizontalPodAutoscaler", "count", len(hpas), "expected one")
        return
    hpa = hpas[0]
    obj = f"HorizontalPodAutoscaler/{hpa.name}"
    spec = hpa.doc.get("spec") or {}
    ref = spec.get("scaleTargetRef") or {}
    if (ref.get("apiVersion"), ref.get("kind"), ref.get("name")) != ("apps/v1", "Deployment", dep.name):
        findings.add(hpa.origin, obj, "spec.scaleTargetRef", ref,
                     f"must target apps/v1 Deployment {dep.name}")
    if "replicas" in dep.doc["spec"]:
        findings.add(dep.origin, f"Deployment/{dep.name}", "spec.replicas",
                     dep.doc["spec"]["replicas"],
                     "the HPA owns the count: every apply would reset it")
    kinds = [m.get("type") for m in spec.get("metrics") or []]
    pods_metrics = [(m.get("pods") or {}).get("metric", {}).get("name")
                    for m in spec.get("metrics") or [] if m.get("type") == "Pods"]
    cpu = [m for m in spec.get("metrics") or [] if m.get("type") == "Resource"
           and (m.get("resource") or {}).get("name") == "cpu"]
    if not pods_metrics or not cpu:
        findings.add(hpa.origin, obj, "spec.metrics", kinds,
                     "needs a Pods metric (serving load) and a Resource cpu fallback")
    rules = adapter_rule_names()
    for name in pods_metrics:
        if name not in rules:
            findings.add(hpa.origin, obj, "spec.metrics[].pods.metric.name", name,
                         f"no prometheus-adapter rule serves it "
                         f"(deploy/k8s/prometheus-adapter/rules.yaml: {sorted(rules)})")
    low, high = spec.get("minReplicas", 1), spec.get("maxReplicas")
    if high is None or low > high:
        findings.add(hpa.origin, obj, "spec.minReplicas/maxReplicas", (low, high),
                     "need minReplicas <= maxReplicas")
    pdbs = by_kind(resources, "PodDisruptionBudget")
    if len(pdbs) != 1:
        findings.add("deploy/k8s", "PodDisruptionBudget", "count", len(pdbs), "expected one")
        return
    pdb = pdbs[0]
    pspec = pdb.doc.get("spec") or {}
    obj = f"PodDisruptionBudget/{pdb.name}"
    if not selects((pspec.get("selector") or {}).get("matchLabels"), pod_labels):
        findings.add(pdb.origin, obj, "spec.selector", pspec.get("selector"),
                     "does not select the pods")
    if ("minAvailable" in pspec) == ("maxUnavailable" in pspec):
        findings.add(pdb.origin, obj, "spec", pspec, "give minAvailable or maxUnavailable")
    if isinstance(pspec.get("minAvailable"), int) and pspec["minAvailable"] >= low:
        findings.add(pdb.origin, obj, "spec.minAvailable", pspec["minAvailable"],
                     f">= the HPA's minReplicas {low}: no node could ever be drained")
    if isinstance(pspec.get("maxUnavailable"), int) and low - pspec["maxUnavailable"] < 1:
        findings.add(hpa.origin, f"HorizontalPodAutoscaler/{hpa.name}", "spec.minReplicas", low,
                     f"with the PDB's maxUnavailable {pspec['maxUnavailable']} a drain "
                     f"may take every replica")


def adapter_rule_names():
    names = {}
    if not os.path.exists(ADAPTER_RULES):
        return names
    for rule in (k8s_resolve.load_documents(ADAPTER_RULES)[0].get("rules") or []):
        series = re.match(r"^'?([a-zA-Z_:][a-zA-Z0-9_:]*)", rule.get("seriesQuery", ""))
        name = (rule.get("name") or {}).get("as") or (series.group(1) if series else None)
        names[name] = series.group(1) if series else None
    return names


def check_adapter_rules(findings):
    origin = "deploy/k8s/prometheus-adapter/rules.yaml"
    for i, rule in enumerate(k8s_resolve.load_documents(ADAPTER_RULES)[0].get("rules") or []):
        query = rule.get("metricsQuery", "")
        for needed in ("<<.LabelMatchers>>", "<<.GroupBy>>"):
            if needed not in query:
                findings.add(origin, f"rules[{i}]", "metricsQuery", query,
                             f"lacks {needed}: the adapter could not select per pod")
        overrides = (rule.get("resources") or {}).get("overrides") or {}
        if (overrides.get("pod") or {}).get("resource") != "pod":
            findings.add(origin, f"rules[{i}]", "resources.overrides.pod", overrides,
                         "the pod label must map to the pod resource (Pods metrics)")


def check_monitoring(resources, pod_labels, ports, listen, findings):
    monitors = by_kind(resources, "PodMonitor") + by_kind(resources, "ServiceMonitor")
    if not monitors:
        findings.add("deploy/k8s", "PodMonitor", "count", 0,
                     "nothing scrapes the metrics port (the HPA's metric needs it)")
    for pm in by_kind(resources, "PodMonitor"):
        obj = f"PodMonitor/{pm.name}"
        spec = pm.doc.get("spec") or {}
        if not selects((spec.get("selector") or {}).get("matchLabels"), pod_labels):
            findings.add(pm.origin, obj, "spec.selector", spec.get("selector"),
                         "does not select the pods")
        for i, ep in enumerate(spec.get("podMetricsEndpoints") or []):
            if ports.get(ep.get("port")) != listen["metrics_address"]:
                findings.add(pm.origin, obj, f"spec.podMetricsEndpoints[{i}].port",
                             ep.get("port"), "must name the metrics container port")
            if ep.get("path", "/metrics") != "/metrics":
                findings.add(pm.origin, obj, f"spec.podMetricsEndpoints[{i}].path",
                             ep.get("path"), "the metrics are at /metrics")


def example_secret_keys(resources):
    """{Secret name: keys} from the rendered set and every *.example.yaml."""
    keys = {}
    docs = [r.doc for r in resources if r.kind == "Secret"]
    for path in k8s_resolve.yaml_files(K8S_DIR):
        if path.endswith(".example.yaml"):
            docs += [d for d in k8s_resolve.load_documents(path) if d.get("kind") == "Secret"]
    for d in docs:
        keys[d["metadata"]["name"]] = set(d.get("data") or {}) | set(d.get("stringData") or {})
    return keys


def render_all(findings):
    """{kustomization dir (relative): [Resource]} for every kustomization."""
    rendered = {}
    for path in k8s_resolve.yaml_files(K8S_DIR):
        try:
            k8s_resolve.load_documents(path)
        except k8s_resolve.ResolveError as e:
            findings.add(os.path.relpath(path, REPO), "file", "YAML", "", str(e))
    for d in k8s_resolve.kustomization_dirs(K8S_DIR):
        label = os.path.relpath(d, REPO)
        try:
            rendered[label] = k8s_resolve.build(d, REPO)
        except k8s_resolve.ResolveError as e:
            findings.add(label, "kustomization", "build", "", str(e))
    return rendered


def run_static(args):
    findings = Findings()
    server_flags = helpfull_flags(args.server)
    client_flags = helpfull_flags(args.client)
    facts = dockerfile_facts(findings, server_flags, client_flags)
    check_adapter_rules(findings)
    rendered = render_all(findings)
    if not rendered:
        findings.add("deploy/k8s", "kustomization", "count", 0, "none found")
    for label, resources in rendered.items():
        findings.context = label
        check_rendered(label, resources, facts, server_flags,
                       example_secret_keys(resources), findings)
    findings.context = ""
    print(f"test_manifests: rendered {', '.join(f'{k} ({len(v)} objects)' for k, v in rendered.items())}")
    return findings.report("static checks")


# ---- kustomize cross-check --------------------------------------------------

def normalized(docs):
    """Documents as JSON values (octal 0440 and 288 compare equal), sorted."""
    values = [json.loads(json.dumps(d, sort_keys=True)) for d in docs]
    return sorted(values, key=lambda d: (d.get("kind", ""), d.get("metadata", {}).get("name", "")))


def run_kustomize():
    import yaml
    tool = None
    if shutil.which("kustomize"):
        tool = ["kustomize", "build"]
    elif shutil.which("kubectl"):
        tool = ["kubectl", "kustomize"]
    if tool is None:
        print("test_manifests: neither kustomize nor kubectl is installed: skipped")
        return SKIPPED
    findings = Findings()
    for d in k8s_resolve.kustomization_dirs(K8S_DIR):
        label = os.path.relpath(d, REPO)
        r = subprocess.run(tool + [d], capture_output=True, text=True, timeout=120)
        if r.returncode != 0:
            findings.add(label, "kustomization", " ".join(tool), r.returncode, r.stderr.strip())
            continue
        theirs = normalized([x for x in yaml.safe_load_all(r.stdout) if x])
        ours = normalized([res.doc for res in k8s_resolve.build(d, REPO)])
        if theirs != ours:
            for a, b in zip(theirs, ours):
                if a != b:
                    findings.add(label, f"{a.get('kind')}/{a.get('metadata', {}).get('name')}",
                                 "rendered", "",
                                 f"{' '.join(tool)} gives\n{json.dumps(a, indent=1)[:3000]}\n"
                                 f"the resolver gives\n{json.dumps(b, indent=1)[:3000]}")
            if len(theirs) != len(ours):
                findings.add(label, "kustomization", "objects", (len(theirs), len(ours)),
                             f"{' '.join(tool)} vs the resolver")
    return findings.report(f"resolver == {' '.join(tool)}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("mode", choices=("static", "kustomize"))
    parser.add_argument("--server")
    parser.add_argument("--client")
    args = parser.parse_args()
    if args.mode == "kustomize":
        return run_kustomize()
    if not args.server or not args.client:
        parser.error("--server and --client are required")
    return run_static(args)


if __name__ == "__main__":
    sys.exit(main())
