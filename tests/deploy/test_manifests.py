"""deploy/k8s and deploy/docker checked against the real gcvla_server's
flags (GCVLA_SERVER_BINARY, GCVLA_CLIENT_BINARY; ctest deploy_manifests).

Parses every YAML under deploy/k8s, resolves each kustomization (base,
overlays) with gcvla_testing.k8s_resolve, and checks the rendered objects
and deploy/docker/Dockerfile: every flag exists in `--helpfull`, ConfigMap
keys exist and are used, probes and Services point at declared ports that
match --listen / --metrics_address, Secret mounts cover every file flag
with a mode the server accepts, HPA, PDB and PodMonitor select the
Deployment's pods, the security context is the hardened one.
test_manifests_live.py starts the server with the same arguments,
test_kustomize_matches.py compares the resolution with kustomize's. Every
failure names the manifest, the object, the field and the value.
Stdlib + PyYAML (Debian's /usr/bin/python3).
"""
from gcvla_testing import k8s_resolve
from gcvla_testing.deploy_manifests import (
    ADAPTER_RULES, FILE_FLAGS, K8S_DIR, SIDE_PORT_PATHS, TLS_FLAGS,
    WILDCARD_HOSTS, Findings, adapter_rule_names, by_kind, dockerfile_facts, helpfull_flags,
    host_port, render_all, secret_mount, server_invocation)


def selects(selector_labels, pod_labels):
    return bool(selector_labels) and all(
        pod_labels.get(k) == v for k, v in selector_labels.items())


def cpu_cores(quantity):
    q = str(quantity)
    return float(q[:-1]) / 1000 if q.endswith("m") else float(q)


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


def test_manifests_agree_with_the_binaries(server_binary, client_binary):
    findings = Findings()
    server_flags = helpfull_flags(server_binary)
    client_flags = helpfull_flags(client_binary)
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
    findings.check("test_manifests: static checks")
