"""Reads deploy/k8s: every YAML file (multi-document), and a kustomization
resolved by hand, for machines without kustomize.

The resolver implements the subset of kustomize that deploy/k8s uses, and
refuses anything else by name, so a kustomization field it does not apply
can never pass unchecked:

  resources    files (every document) and directories (their kustomization)
  patches      JSON 6902 operation lists (add, remove, replace, test), from
               `path` or inline `patch`, on the resources their `target`
               (group, version, kind, name) selects
  namespace    sets metadata.namespace on every resource
  images       newName / newTag / digest for containers whose image name
               (without tag) matches

kustomize applies them in this order too (patches, namespace, images).
tests/deploy/test_kustomize_matches.py compares the result with `kubectl kustomize`
or `kustomize build` wherever one is installed.
"""
import copy
import os

import yaml

SUPPORTED_FIELDS = {"apiVersion", "kind", "resources", "patches", "namespace",
                    "images"}
SUPPORTED_TARGET_FIELDS = {"group", "version", "kind", "name"}


class ResolveError(Exception):
    pass


class Resource:
    """One Kubernetes object and where it came from (file + patches)."""

    def __init__(self, doc, origin):
        self.doc, self.origin = doc, origin

    @property
    def kind(self):
        return self.doc.get("kind", "?")

    @property
    def name(self):
        return (self.doc.get("metadata") or {}).get("name", "?")

    def __repr__(self):
        return f"{self.kind}/{self.name} ({self.origin})"


def load_documents(path):
    """Every non-empty document of a YAML file; errors name the file."""
    with open(path) as f:
        try:
            return [d for d in yaml.safe_load_all(f) if d is not None]
        except yaml.YAMLError as e:
            raise ResolveError(f"{path}: not valid YAML: {e}") from e


def relative(path, root):
    return os.path.relpath(path, root)


def build(kustomize_dir, root):
    """The resources the kustomization in kustomize_dir renders to."""
    kfile = os.path.join(kustomize_dir, "kustomization.yaml")
    if not os.path.isfile(kfile):
        raise ResolveError(f"{relative(kustomize_dir, root)}: no kustomization.yaml")
    docs = load_documents(kfile)
    if len(docs) != 1:
        raise ResolveError(f"{relative(kfile, root)}: {len(docs)} documents, expected 1")
    k = docs[0]
    unsupported = sorted(set(k) - SUPPORTED_FIELDS)
    if unsupported:
        raise ResolveError(
            f"{relative(kfile, root)}: fields {unsupported} are not applied by "
            f"tests/testing/gcvla_testing/k8s_resolve.py (supported: {sorted(SUPPORTED_FIELDS)}); "
            f"extend the resolver or use a JSON 6902 patch")
    resources = []
    for entry in k.get("resources") or []:
        path = os.path.normpath(os.path.join(kustomize_dir, entry))
        if os.path.isdir(path):
            resources += build(path, root)
        elif os.path.isfile(path):
            resources += [Resource(d, relative(path, root))
                          for d in load_documents(path)]
        else:
            raise ResolveError(f"{relative(kfile, root)}: resources: {entry!r} does not exist")
    for i, patch in enumerate(k.get("patches") or []):
        apply_patch(patch, f"{relative(kfile, root)}: patches[{i}]",
                    kustomize_dir, root, resources)
    if "namespace" in k:
        for r in resources:
            r.doc.setdefault("metadata", {})["namespace"] = k["namespace"]
    for image in k.get("images") or []:
        apply_image(image, resources)
    return resources


def target_matches(target, r):
    api = r.doc.get("apiVersion", "")
    group, _, version = api.rpartition("/")
    wanted = {"group": group, "version": version, "kind": r.kind, "name": r.name}
    return all(target[f] == wanted[f] for f in target)


def apply_patch(patch, where, kustomize_dir, root, resources):
    if "path" in patch:
        path = os.path.join(kustomize_dir, patch["path"])
        docs = load_documents(path)
        ops, source = (docs[0] if len(docs) == 1 else docs), relative(path, root)
    elif "patch" in patch:
        ops, source = yaml.safe_load(patch["patch"]), where
    else:
        raise ResolveError(f"{where}: neither path nor patch")
    if not isinstance(ops, list):
        raise ResolveError(
            f"{where} ({source}): a strategic-merge patch; the resolver applies "
            f"JSON 6902 operation lists only")
    target = patch.get("target") or {}
    extra = sorted(set(target) - SUPPORTED_TARGET_FIELDS)
    if extra or "kind" not in target or "name" not in target:
        raise ResolveError(f"{where}: target {target} must give kind and name "
                           f"(and only {sorted(SUPPORTED_TARGET_FIELDS)})")
    selected = [r for r in resources if target_matches(target, r)]
    if not selected:
        raise ResolveError(f"{where} ({source}): target {target} selects no resource")
    for r in selected:
        for j, op in enumerate(ops):
            try:
                apply_operation(r.doc, op)
            except ResolveError as e:
                raise ResolveError(f"{source}[{j}] on {r.kind}/{r.name}: {e}") from e
        r.origin += f" + {source}"


def split_pointer(pointer):
    if pointer == "":
        return []
    if not pointer.startswith("/"):
        raise ResolveError(f"path {pointer!r} does not start with /")
    return [p.replace("~1", "/").replace("~0", "~") for p in pointer[1:].split("/")]


def walk(doc, parts, pointer):
    node = doc
    for p in parts:
        if isinstance(node, list):
            if not p.isdigit() or int(p) >= len(node):
                raise ResolveError(f"path {pointer!r}: no element {p!r}")
            node = node[int(p)]
        elif isinstance(node, dict):
            if p not in node:
                raise ResolveError(f"path {pointer!r}: no member {p!r}")
            node = node[p]
        else:
            raise ResolveError(f"path {pointer!r}: {p!r} inside a scalar")
    return node


def apply_operation(doc, op):
    kind, pointer = op.get("op"), op.get("path")
    if kind not in ("add", "remove", "replace", "test") or pointer is None:
        raise ResolveError(f"operation {op}: op must be add, remove, replace or "
                           f"test, with a path")
    parts = split_pointer(pointer)
    if not parts:
        raise ResolveError(f"path {pointer!r}: the whole document")
    parent, last = walk(doc, parts[:-1], pointer), parts[-1]
    value = copy.deepcopy(op.get("value"))
    if kind == "test":
        if walk(doc, parts, pointer) != value:
            raise ResolveError(f"test {pointer} == {value!r} fails "
                               f"(is {walk(doc, parts, pointer)!r})")
    elif isinstance(parent, list):
        if kind == "add":
            if last == "-":
                parent.append(value)
            elif last.isdigit() and int(last) <= len(parent):
                parent.insert(int(last), value)
            else:
                raise ResolveError(f"path {pointer!r}: bad index {last!r}")
        else:
            walk(doc, parts, pointer)  # must exist
            if kind == "remove":
                del parent[int(last)]
            else:
                parent[int(last)] = value
    elif isinstance(parent, dict):
        if kind != "add":
            walk(doc, parts, pointer)
        if kind == "remove":
            del parent[last]
        else:
            parent[last] = value
    else:
        raise ResolveError(f"path {pointer!r}: parent is a scalar")


def pod_spec(doc):
    spec = doc.get("spec") or {}
    return (spec.get("template") or {}).get("spec")


def apply_image(image, resources):
    for r in resources:
        spec = pod_spec(r.doc)
        if not spec:
            continue
        for c in (spec.get("containers") or []) + (spec.get("initContainers") or []):
            ref = c.get("image", "")
            name = ref.split("@")[0]
            if ":" in name.rsplit("/", 1)[-1]:
                name = name.rsplit(":", 1)[0]
            if name != image["name"]:
                continue
            new = image.get("newName", name)
            if "digest" in image:
                c["image"] = f"{new}@{image['digest']}"
            elif "newTag" in image:
                c["image"] = f"{new}:{image['newTag']}"
            else:
                c["image"] = new + ref[len(name):]


def kustomization_dirs(k8s_dir):
    """Every directory under k8s_dir that holds a kustomization.yaml."""
    found = []
    for dirpath, _, files in os.walk(k8s_dir):
        if "kustomization.yaml" in files:
            found.append(dirpath)
    return sorted(found)


def yaml_files(k8s_dir):
    found = []
    for dirpath, _, files in os.walk(k8s_dir):
        found += [os.path.join(dirpath, f) for f in files
                  if f.endswith((".yaml", ".yml"))]
    return sorted(found)
