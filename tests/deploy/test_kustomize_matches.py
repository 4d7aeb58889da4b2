"""The hand resolution of deploy/k8s (gcvla_testing.k8s_resolve, which
the other deploy suites check) equals `kustomize build` / `kubectl
kustomize`; skipped where neither is installed (ctest
deploy_kustomize_matches reports it skipped)."""
import json
import os
import shutil
import subprocess

import pytest
import yaml

from gcvla_testing import k8s_resolve
from gcvla_testing.deploy_manifests import K8S_DIR, REPO, Findings


def normalized(docs):
    """Documents as JSON values (octal 0440 and 288 compare equal), sorted."""
    values = [json.loads(json.dumps(d, sort_keys=True)) for d in docs]
    return sorted(values, key=lambda d: (d.get("kind", ""), d.get("metadata", {}).get("name", "")))


def test_resolver_equals_kustomize():
    tool = None
    if shutil.which("kustomize"):
        tool = ["kustomize", "build"]
    elif shutil.which("kubectl"):
        tool = ["kubectl", "kustomize"]
    if tool is None:
        pytest.skip("neither kustomize nor kubectl is installed")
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
    findings.check(f"test_manifests: resolver == {' '.join(tool)}")
