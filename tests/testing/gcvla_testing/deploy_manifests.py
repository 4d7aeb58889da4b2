"""deploy/k8s and deploy/docker as the deploy suites read them: the
kustomizations rendered (k8s_resolve), the server's invocation in the
Deployment (ConfigMap values substituted, flags checked against the binary's
--helpfull), the Dockerfile's stages, ENTRYPOINT + CMD and HEALTHCHECK, and
Findings, which collect each problem with the manifest, object, field and
value at fault. tests/deploy/test_manifests.py checks them statically,
test_manifests_live.py runs the server with them. Stdlib + PyYAML."""

import json
import os
import re
import subprocess

import pytest

from . import k8s_resolve

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..",
                                    ".."))
K8S_DIR = os.path.join(REPO, "deploy", "k8s")
DOCKER_DIR = os.path.join(REPO, "deploy", "docker")
DOCKERFILE = os.path.join(DOCKER_DIR, "Dockerfile")
ADAPTER_RULES = os.path.join(K8S_DIR, "prometheus-adapter", "rules.yaml")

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

    def check(self, what):
        """Fails the test listing every problem, if there is one."""
        if self.items:
            pytest.fail(f"{what}: {len(self.items)} problem(s):\n" +
                        "\n".join("  - " + item for item in self.items),
                        pytrace=False)
        print(f"{what}: OK")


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


def by_kind(resources, kind):
    return [r for r in resources if r.kind == kind]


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


def secret_mount(spec, c, path):
    """(mount, volume, file inside the mount) holding path, or Nones."""
    volumes = {v.get("name"): v for v in spec.get("volumes") or []}
    for m in c.get("volumeMounts") or []:
        root = m.get("mountPath", "").rstrip("/") + "/"
        if path.startswith(root):
            return m, volumes.get(m.get("name")), path[len(root):]
    return None, None, None


def adapter_rule_names():
    names = {}
    if not os.path.exists(ADAPTER_RULES):
        return names
    for rule in (k8s_resolve.load_documents(ADAPTER_RULES)[0].get("rules") or []):
        series = re.match(r"^'?([a-zA-Z_:][a-zA-Z0-9_:]*)", rule.get("seriesQuery", ""))
        name = (rule.get("name") or {}).get("as") or (series.group(1) if series else None)
        names[name] = series.group(1) if series else None
    return names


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
